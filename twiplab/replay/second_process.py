"""A forked copy of this process that takes over part of a replay's work: blocks of bytes go to it through
one pipe, its answers come back through another, and a big answer through a file of its own (controller
mode: :mod:`twiplab.replay.controller`).

Whatever goes wrong with the second process (no process to be had, an error in it, its death), the
caller learns it as ``False`` or ``None`` and does that work itself, so an error is raised where it would
be in one process. The pipes carry blocks (:mod:`twiplab.pipe_blocks`); an empty block ends a stream.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import select
import tempfile
import threading
from collections import deque
from collections.abc import Callable
from types import TracebackType
from typing import Any, BinaryIO

from twiplab.pipe_blocks import HEAD, read_block

# Each pipe holds this much (where the system lets a pipe grow: Linux), so the parent runs on while the
# second process is busy with something else (reading its part of a log).
PIPE_BYTES = 1 << 20
_ALIGN = 64  # the side file's buffers start at multiples of this (numpy arrays over them are aligned)


def can_fork() -> bool:
    """An idle second core to use (on a busy machine a second process only waits), and no other thread (a
    fork copies only the calling thread)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        cores = os.cpu_count() or 1
    idle = others_running() < cores - 1
    return cores >= 2 and idle and threading.active_count() == 1 and hasattr(os, "fork")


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


def _side_file() -> int:
    """A file of no name for the second process's big answer: in memory where the system offers one."""
    if hasattr(os, "memfd_create"):
        with contextlib.suppress(OSError):
            return os.memfd_create("twiplab-replay")
    with tempfile.TemporaryFile() as fh:
        return os.dup(fh.fileno())


class SecondProcess:
    """A forked copy of this process running ``work(from_parent, to_parent, side)`` (binary files; ``side``
    for :func:`write_object`, read here by :meth:`side_object`) and exiting: status 0 if ``work`` returned,
    1 if it raised. Raises OSError if no process can be had (a limit on processes, memory). Use it as a
    context manager: on leaving, the pipes and file are closed and it is waited for (it ends when its
    input or its output is closed: no process is left)."""

    def __init__(self, work: Callable[[BinaryIO, BinaryIO, BinaryIO], None]) -> None:
        child_reads, parent_writes = os.pipe()
        parent_reads, child_writes = os.pipe()
        with contextlib.suppress(AttributeError, OSError):  # bigger pipes where there are
            import fcntl

            for fd in (parent_writes, child_writes):
                fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        fds = (child_reads, parent_writes, parent_reads, child_writes)
        try:
            self._side = _side_file()
            pid = os.fork()
        except OSError:
            for fd in fds:
                os.close(fd)
            if hasattr(self, "_side"):
                os.close(self._side)
            raise
        if pid == 0:  # the second process: never returns
            status = 1
            try:
                os.close(parent_writes)
                os.close(parent_reads)
                with (
                    os.fdopen(child_reads, "rb") as src,
                    os.fdopen(child_writes, "wb") as out,
                    os.fdopen(self._side, "wb") as side,
                ):
                    work(src, out, side)
                status = 0
            finally:
                os._exit(status)
        os.close(child_reads)
        os.close(child_writes)
        self.pid = pid
        self.ok = True  # every block went through so far
        os.set_blocking(parent_writes, False)  # (see send)
        self._out: int | None = parent_writes
        self._pending: deque[memoryview] = deque()  # what the pipe did not take yet
        self._back = os.fdopen(parent_reads, "rb")
        self._status: int | None = None

    def send(self, data: bytes) -> bool:
        """Send a block to the second process; False if it is gone (then nothing more is sent). Never
        waits for it: what its pipe does not take now goes with a later block, or at :meth:`end`."""
        if self.ok and self._out is not None:
            self._pending.extend((memoryview(HEAD.pack(len(data))), memoryview(data)))
            self._write(wait=False)
        return self.ok

    def _write(self, wait: bool) -> None:
        """Write what is pending, as far as the pipe takes it (``wait``: all of it)."""
        pending, fd = self._pending, self._out
        assert fd is not None
        while pending and self.ok:
            try:
                written = os.write(fd, pending[0])
            except BlockingIOError:  # the pipe is full
                if not wait:
                    return
                select.select([], [fd], [])
                continue
            except OSError:  # the second process is gone
                self.ok = False
                pending.clear()
                return
            if written == len(pending[0]):
                pending.popleft()
            else:
                pending[0] = pending[0][written:]

    def end(self) -> bool:
        """End its input (an empty block, all of it written, then the pipe closed); False if it is gone."""
        if self._out is not None:
            self.send(b"")
            self._write(wait=True)
            self._close_input()
        return self.ok

    def _close_input(self) -> None:
        if self._out is not None:
            fd, self._out = self._out, None
            self._pending.clear()
            os.close(fd)  # (a block cut short: the second process sees its input end inside it)

    def receive(self) -> bytes | None:
        """Its next block (b"": the end of its stream), None if it is gone."""
        block = read_block(self._back) if self.ok else None
        self.ok = block is not None
        return block

    def side_object(self) -> tuple[Any] | None:
        """The object it wrote to its side file (:func:`write_object`), in a 1-tuple; None if there is
        none whole. Call it once it has said (through its pipe) that the object is written."""
        got = mapped_object(self._side) if self.ok else None
        self.ok = got is not None
        return got

    def close(self) -> bool:
        """Close its input (unless :meth:`end` ended it: then it is not told that its input ended, it sees
        it end: stopped midway) and its output, and wait for it: whether it ended well (status 0) and every
        block went through."""
        if self._status is None:
            self._close_input()
            self._back.close()  # before the wait: a second process still writing gets EPIPE and ends
            os.close(self._side)
            _, self._status = os.waitpid(self.pid, 0)
        return self.ok and self._status == 0

    def __enter__(self) -> SecondProcess:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def write_object(side: BinaryIO, obj: Any) -> None:
    """Pickle ``obj`` to the side file from its start: the count of parts and each one's size, the pickle,
    then each of its out-of-band buffers (numpy arrays' data) as it is in memory, at an aligned offset."""
    buffers: list[pickle.PickleBuffer] = []
    head = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    views = [memoryview(head), *(b.raw() for b in buffers)]
    side.seek(0)
    side.write(len(views).to_bytes(8, "little"))
    for view in views:
        side.write(view.nbytes.to_bytes(8, "little"))
    at = 8 * (1 + len(views))
    for view in views:
        pad = -at % _ALIGN
        side.write(bytes(pad))
        side.write(view)
        at += pad + view.nbytes
    side.flush()


def mapped_object(fd: int) -> tuple[Any] | None:
    """The object :func:`write_object` wrote to file ``fd``, in a 1-tuple: its arrays over the file's
    pages mapped copy-on-write (writable; nothing copied); None if the file does not hold one whole."""
    try:
        size = os.fstat(fd).st_size
        if size < 8:
            return None
        data = mmap.mmap(fd, size, access=mmap.ACCESS_COPY)
    except (OSError, ValueError):
        return None
    view = memoryview(data)
    count = int.from_bytes(view[:8], "little")
    at = 8 * (1 + count)
    if at > size:
        return None
    parts = []
    for k in range(count):
        n = int.from_bytes(view[8 + 8 * k : 16 + 8 * k], "little")
        at += -at % _ALIGN
        if at + n > size:
            return None
        parts.append(view[at : at + n])
        at += n
    if not parts:
        return None
    try:
        return (pickle.loads(parts[0], buffers=parts[1:]),)
    except Exception:  # not what write_object wrote (a second process that died while writing it)
        return None
