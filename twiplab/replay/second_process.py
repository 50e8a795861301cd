"""A forked copy of this process that takes over part of a replay's work: blocks of bytes go to it through
one pipe, its answers come back through another (controller mode: :mod:`twiplab.replay.controller`).

Whatever goes wrong with the second process (no process to be had, an error in it, its death), the
caller learns it as ``False`` or ``None`` and does that work itself, so an error is raised where it would
be in one process. A block is its length (8 bytes, little-endian) and its bytes; an empty block ends a
stream.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from types import TracebackType
from typing import BinaryIO

# The parent's pipe to the second process holds this much (where the system lets a pipe grow: Linux), so
# the parent runs on while the second process is busy with something else (reading its part of a log).
PIPE_BYTES = 1 << 20


def can_fork() -> bool:
    """An idle second core to use (on a busy machine a second process only waits), and no other thread (a
    fork copies only the calling thread)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        cores = os.cpu_count() or 1
    return cores >= 2 and others_running() < cores - 1 and threading.active_count() == 1 and hasattr(os, "fork")


def others_running(loadavg: str = "/proc/loadavg") -> float:
    """How many other tasks want a CPU: where the system tells (Linux: the tasks runnable now, of three
    looks, the fewest, less this one), else the 1-minute load average (it counts this process's own recent
    work too). Infinite if neither can be had."""
    try:
        runnable = []
        for _ in range(3):
            with open(loadavg, "rb") as fh:  # "0.50 0.40 0.30 2/123 4567": 2 runnable of 123
                runnable.append(int(fh.read().split()[3].split(b"/")[0]))
        return min(runnable) - 1.0
    except (OSError, IndexError, ValueError):
        pass
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return float("inf")


class SecondProcess:
    """A forked copy of this process running ``work(from_parent, to_parent)`` (binary files) and exiting:
    status 0 if ``work`` returned, 1 if it raised. Raises OSError if no process can be had (a limit on
    processes, memory). Use it as a context manager: on leaving, its input ends, both pipes are closed
    and it is waited for (it ends when its input ends or its output is closed: no process is left)."""

    def __init__(self, work: Callable[[BinaryIO, BinaryIO], None]) -> None:
        child_reads, parent_writes = os.pipe()
        parent_reads, child_writes = os.pipe()
        with contextlib.suppress(AttributeError, OSError):  # a bigger pipe where there is one
            import fcntl

            fcntl.fcntl(parent_writes, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        try:
            pid = os.fork()
        except OSError:
            for fd in (child_reads, parent_writes, parent_reads, child_writes):
                os.close(fd)
            raise
        if pid == 0:  # the second process: never returns
            status = 1
            try:
                os.close(parent_writes)
                os.close(parent_reads)
                with os.fdopen(child_reads, "rb") as src, os.fdopen(child_writes, "wb") as out:
                    work(src, out)
                status = 0
            finally:
                os._exit(status)
        os.close(child_reads)
        os.close(child_writes)
        self.pid = pid
        self.ok = True  # every block went through so far
        self._out: BinaryIO | None = os.fdopen(parent_writes, "wb")
        self._back = os.fdopen(parent_reads, "rb")
        self._status: int | None = None

    def send(self, data: bytes) -> bool:
        """Write a block to the second process; False if it is gone (then nothing more is sent)."""
        if self.ok and self._out is not None:
            try:
                write_block(self._out, data)
            except OSError:
                self.ok = False
        return self.ok

    def end(self) -> bool:
        """End its input (an empty block, then the pipe closed); False if it is gone."""
        self.send(b"")
        if self._out is not None:
            out, self._out = self._out, None
            try:
                out.close()
            except OSError:  # what a failed write left in the buffer: the second process is gone
                self.ok = False
        return self.ok

    def receive(self) -> bytes | None:
        """Its next block (b"": the end of its stream), None if it is gone."""
        block = read_block(self._back) if self.ok else None
        self.ok = block is not None
        return block

    def close(self) -> bool:
        """End its input, close its output, wait for it: whether it ended well (status 0) and every block
        went through."""
        if self._status is None:
            self.end()
            self._back.close()  # before the wait: a second process still writing gets EPIPE and ends
            _, self._status = os.waitpid(self.pid, 0)
        return self.ok and self._status == 0

    def __enter__(self) -> SecondProcess:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def write_block(out: BinaryIO, data: bytes) -> None:
    out.write(len(data).to_bytes(8, "little"))
    out.write(data)
    out.flush()


def read_block(src: BinaryIO) -> bytes | None:
    """The next block (b"" marks the end), None if the stream ends inside one."""
    head = src.read(8)
    if len(head) < 8:
        return None
    size = int.from_bytes(head, "little")
    data = src.read(size)
    return data if len(data) == size else None
