"""A sink whose MCAP writer runs in a process of its own: the control loop only hands rows off.

:class:`ProcessSink` takes the calls every sink takes (:class:`~twiplab.log.sink.Sink`). ``write``
packs a fixed-layout row as the writer's channel packs it (one ``struct.pack`` with the channel's own
layout, :func:`~twiplab.log.writer.packed_row`) onto its topic's buffer here; any other row (text or
bytes fields, or a value the packed layout does not take) is kept as a tuple of its values. This process
keeps ``LogWriter.write``'s rule of when the held rows are written (a block: ``block_s`` of log time, or
a channel full), and marks each block's end. A batch — in call order: each topic's packed rows as one
``bytes``, the rows kept as values, the blocks' ends, metadata and columns — goes to the writer process
as one pickle through a pipe, at the first :meth:`~ProcessSink.wake` after a block ended (the daemon
wakes its sinks right after a Command went out, every 10 ms), or in a ``write`` once the rows held span
``2 × ship_interval_s`` of log time without a wake, and with every metadata, columns and ``close``. The
process (``python -c``, :data:`_WRITER_MAIN`) appends the packed rows to its channels' buffers (no call per
row), holds the others as ``LogWriter.write`` holds them, and writes the held rows at each block's end,
so the file is byte for byte the one a ``LogWriter`` in the loop's process writes with the same epoch.
Encoding, compression and file writes run on another core, outside the loop's interpreter lock; the
writer wakes once per block.

The hand-off never blocks the loop: the pipe is made large (``F_SETPIPE_SZ``), its end is non-blocking,
and what does not fit waits in a queue in this process (a writer that falls behind costs memory, not
the loop's time). Rows reach the writer at most ``2 × ship_interval_s`` (``ship_interval_s`` is at most
``flush_interval_s / 5``, 0.1 s) of log time after they were written (with the daemon's wakes: their
block's end and 10 ms), and the writer closes chunks as ``LogWriter`` does, so a SIGKILL of both
processes loses at most ``2 × ship_interval_s + flush_interval_s`` of log; a SIGKILL of this process
loses only the rows not shipped: the writer sees the end of the pipe and finishes a complete file of all
it received.

The file is opened here, before the run (an existing file, a missing directory, a full disk: the
caller's error, nothing started); the writer gets its descriptor. It runs in a session of its own, so
the terminal's Ctrl-C reaches only this process, which disarms and then closes the sink; a catchable
signal sent to the writer itself (SIGTERM, SIGINT, SIGHUP) makes it finish the file with what it has and
exit. A write that fails in the writer (a full disk) is sent back (errno and text), the writer exits,
and the failure is raised here as ``OSError`` by the next ``write`` that ships (and every call after it:
``write``, ``metadata``, ``close``), as a writer in this process would raise it; ``wake`` never raises
(the daemon wakes its sinks outside its error handling; the next ``write`` raises). A writer that ended
without a report is an ``OSError`` naming its PID and how it ended. ``close`` hands off the rest, ends
the pipe and waits for the writer, at most ``close_timeout_s`` without progress (then it stops the
writer, SIGKILL by its PID, and raises).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import pickle
import select
import signal
import site
import subprocess
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from numpy.typing import NDArray

from twiplab.log.schema import RecordCodec, RecordSpec
from twiplab.log.writer import (
    MAX_PENDING_ROWS,
    PACK_ERRORS,
    block_interval_s,
    check_epoch,
    check_flush_interval,
    packed_row,
)
from twiplab.pipe_blocks import framed, take_blocks

# Each batch goes through the pipe as one pickle of its list of calls, framed by twiplab.pipe_blocks.
# What a batch holds, in the order of the writer's calls: a row as its values (topic, log time, values,
# sequence: a str first), else its kind first: a topic's spec (its channel opened), a topic's rows packed
# (topic, bytes), the end of a block (LogWriter.write_pending), columns, metadata
_SPEC, _COLUMNS, _METADATA, _PACKED, _BLOCK = 0, 1, 2, 3, 4
PIPE_BYTES = 1 << 20  # asked of F_SETPIPE_SZ (the kernel's limit for a user: /proc/sys/fs/pipe-max-size)
MAX_BATCH_CALLS = 8192  # a batch ships when it holds this many calls, whatever their log times
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)
_STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
_SIGPIPE = (signal.SIGPIPE,)
BACKGROUND_NICE = 10  # the writer's nice value with background=True


class ProcessSink:
    """The MCAP log of ``path`` (a path, or an open file whose descriptor the writer takes; the caller
    may close its own copy at once), written by a process of its own with ``LogWriter``'s options.

    ``background=True`` (``twiplab run`` in lockstep, where the loop runs as fast as it can and no
    deadline is at stake) makes the writer a background process, SCHED_BATCH at nice +10: on a machine
    with no free core its wake-ups do not preempt the loop, which it would otherwise slow by about a
    third; its rows wait in the pipe and the queue here, and it catches up when the loop waits or
    ends. (With a free core it changes nothing.) In real time the writer keeps normal priority (see
    :func:`twiplab.session.place_log_writer`)."""

    def __init__(
        self,
        path: str | Path | IO[bytes],
        *,
        flush_interval_s: float = 0.5,
        max_chunk_bytes: int = 1 << 20,
        epoch_ns: int | None = None,
        indexes: bool = True,
        foxglove: bool = True,
        close_timeout_s: float = 30.0,
        background: bool = False,
    ) -> None:
        check_flush_interval(flush_interval_s)
        if not (math.isfinite(close_timeout_s) and close_timeout_s > 0):
            raise ValueError(f"close_timeout_s must be > 0, not {close_timeout_s!r}")
        # the wall clock now, as a LogWriter opened here would read it (and say so: clock "wall")
        clock = "wall" if epoch_ns is None else None
        self.epoch_ns = check_epoch(time.time_ns() if epoch_ns is None else int(epoch_ns))
        self.close_timeout_s = close_timeout_s
        self.ship_interval_s = block_interval_s(flush_interval_s)  # (a block of rows: LogWriter's)
        self._block_ns = int(self.ship_interval_s * 1e9)
        own: IO[bytes] | None = None
        file: IO[bytes]
        if isinstance(path, str | Path):
            own = file = open(path, "wb")  # noqa: SIM115 - this process's copy, closed below
            self.path: Path | None = Path(path)
        else:
            file = path
            file.flush()
            self.path = None
        options: dict[str, Any] = {
            "flush_interval_s": flush_interval_s,
            "max_chunk_bytes": max_chunk_bytes,
            "epoch_ns": self.epoch_ns,
            "clock": clock,
            "indexes": indexes,
            "foxglove": foxglove,
        }
        rows_r, rows_w = os.pipe()
        status_r, status_w = os.pipe()
        try:
            with contextlib.suppress(OSError):  # (refused: the default size, the queue here takes more)
                fcntl.fcntl(rows_w, _F_SETPIPE_SZ, PIPE_BYTES)
            os.set_blocking(rows_w, False)
            options["fds"] = [rows_r, status_w, file.fileno()]
            # Stop signals are blocked in the writer until its handlers are in place (it inherits the mask).
            blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
            try:
                self._process = subprocess.Popen(
                    [sys.executable, "-P", "-c", _WRITER_MAIN, json.dumps(options)],
                    pass_fds=(rows_r, status_w, file.fileno()),
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,  # the terminal's Ctrl-C is for the loop, which closes this sink
                    env=_same_twiplab(),
                )
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        except BaseException:
            for fd in (rows_r, rows_w, status_r, status_w):
                os.close(fd)
            if own is not None:
                own.close()
            raise
        os.close(rows_r)
        os.close(status_w)
        if own is not None:
            own.close()
        self.pid = self._process.pid
        self.background = background and _to_background(self.pid)
        self._rows_fd = rows_w
        self._status_fd = status_r
        self._calls: list[tuple[Any, ...]] = []  # the next batch, in the order of the writer's calls
        self._topics: dict[str, _Topic] = {}  # every topic the writer has been given, in that order
        self._by_topic: dict[str, _Entry] = {}  # how write() holds a row of each topic
        self._start_ns: int | None = None  # the log time of the block's first row (LogWriter's rule)
        self._due_ns: int | None = None  # when the rows held ship, without a wake (None: no row held)
        self._ended = False  # a block ended since the last batch shipped
        self._next_ns = _NEVER_YET  # the earlier of the block's end and the due time (the next row's check)
        self._backlog: deque[memoryview] = deque()  # batches (and parts) the pipe has not taken yet
        self.batches = 0  # batches handed off so far
        self.error: OSError | None = None
        self.closed = False

    @property
    def backlog_bytes(self) -> int:
        """Bytes handed off that the pipe has not taken yet (the writer is behind by at least the pipe)."""
        return sum(len(part) for part in self._backlog)

    # -- the calls of a sink -----------------------------------------------------------------------------

    def write(self, spec: RecordSpec, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        """One record: :meth:`write_rows` of one row."""
        self.write_rows(t_ns, ((spec, values, sequence),))

    def write_rows(self, t_ns: int, rows: Sequence[tuple[RecordSpec, Sequence[Any], int]]) -> None:
        """Records at one log time, each ``(spec, values, sequence)``, in turn (the loop's rows of a tick:
        one call, the look-ups once). A fixed-layout row is packed here, as the writer's channel packs it
        (one ``struct.pack``); any other row (text or bytes fields, or a value the packed layout does not
        take: then the topic's rows until the block ends) goes as a plain tuple of its values (a
        namedtuple's class would cost microseconds of pickling per row, a list could change before its
        batch ships)."""
        by_topic = self._by_topic
        t_ns += self.epoch_ns
        for spec, values, sequence in rows:
            try:
                pack, packed, limit, topic = by_topic[spec.topic]
            except KeyError:
                pack, packed, limit, topic = self._open(spec)
            if pack is not None:
                try:
                    packed += pack(sequence, t_ns, t_ns, *values)  # type: ignore[operator]
                except PACK_ERRORS:
                    full = self._hold(topic, t_ns, values, sequence)
                else:
                    full = len(packed) >= limit
            else:
                full = self._hold(topic, t_ns, values, sequence)
            if full or t_ns >= self._next_ns:
                self._rules(t_ns, full)

    def write_columns(
        self, spec: RecordSpec, t_ns: Sequence[int] | NDArray[Any], columns: Sequence[Any]
    ) -> None:
        if not len(t_ns):
            return
        if self._start_ns is not None:  # (as LogWriter: the rows written before these go first)
            self._end_block()
        if spec.topic not in self._topics:
            self._open(spec)
        self._calls.append((_COLUMNS, spec.topic, t_ns, columns))
        self._ship()

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record, shipped at once (the writer puts it on the file at once)."""
        self._raise_if_failed()
        self._flush_packed()
        self._calls.append((_METADATA, name, dict(values)))
        self._ship()

    def wake(self) -> None:
        """Ship what is held if a block of rows has ended since the last batch (the loop has nothing to do
        for a while). Never raises: a failure found here is raised by the next ``write`` (whatever its
        time), ``metadata`` or ``close``."""
        if self.error is None and self._ended:
            with contextlib.suppress(OSError):
                self._ship()

    def close(self) -> None:
        """Hand off the rest, end the pipe and wait for the writer to finish the file; raise its error."""
        if self.closed:
            return
        self.closed = True
        try:
            try:
                if self.error is None:
                    self._ship()
                    self._drain_within(self.close_timeout_s)
            except OSError:
                pass  # (kept in self.error, raised below)
            finally:
                os.close(self._rows_fd)  # the end of the writer's input: it finishes the file
            try:
                self._process.wait(self.close_timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(OSError):
                    self._stop_writer(f"did not finish the log within {self.close_timeout_s:g} s")
            if self.error is None:
                report = self._report()
                if self._process.returncode != 0 or report.get("ok") is not True:
                    self.error = self._error_of(report)
        finally:
            os.close(self._status_fd)
        self._raise_if_failed()

    # -- hand-off ------------------------------------------------------------------------------------------

    def _open(self, spec: RecordSpec) -> _Entry:
        topic = self._topics[spec.topic] = _Topic(spec)
        self._calls.append((_SPEC, spec))
        entry = self._by_topic[spec.topic] = topic.entry()
        return entry

    def _hold(self, topic: _Topic, log_time: int, values: Sequence[Any], sequence: int) -> bool:
        """A row that goes as its values; whether the topic's block is full (LogWriter's count)."""
        if topic.pack is not None and not topic.by_values:  # the first of the block that does not pack
            self._flush_topic(topic)  # (its rows packed so far counted in the block's, for the full rule)
            topic.by_values = True
            self._by_topic[topic.name] = topic.entry()
        if values.__class__ is not tuple:
            values = tuple(values)
        calls = self._calls
        calls.append((topic.name, log_time, values, sequence))
        if len(calls) >= MAX_BATCH_CALLS:
            self._ship()
        topic.rows += 1
        return topic.rows >= MAX_PENDING_ROWS

    def _rules(self, t_ns: int, full: bool) -> None:
        """LogWriter.write's rule of when the held rows are written (the block), then when they ship."""
        self._raise_if_failed()
        start = self._start_ns
        if start is None:
            self._start_ns = t_ns
        elif full or t_ns - start >= self._block_ns:
            self._end_block()
        if full:
            self._ship()
        elif self._due_ns is None:
            self._due_ns = t_ns + 2 * self._block_ns
        elif t_ns >= self._due_ns:
            self._ship()
        self._next_ns = _next_check(self._start_ns, self._block_ns, self._due_ns)

    def _end_block(self) -> None:
        """The writer writes the rows held now (LogWriter.write_pending); each topic's block starts anew."""
        self._flush_packed()
        self._calls.append((_BLOCK,))
        self._ended = True
        for topic in self._topics.values():
            if topic.rows or topic.by_values:
                topic.rows = 0
                topic.by_values = False
                self._by_topic[topic.name] = topic.entry()
        self._start_ns = None
        self._next_ns = _NEVER_YET

    def _flush_topic(self, topic: _Topic) -> None:
        packed = topic.packed
        if packed:
            self._calls.append((_PACKED, topic.name, packed))
            topic.rows += len(packed) // topic.size
            topic.packed = bytearray()
            self._by_topic[topic.name] = topic.entry()

    def _flush_packed(self) -> None:
        """The rows packed so far, into the batch (each topic's in one part)."""
        for topic in self._topics.values():
            if topic.packed:
                self._flush_topic(topic)

    def _ship(self) -> None:
        self._raise_if_failed()
        self._flush_packed()
        calls = self._calls
        if calls:
            try:
                data = pickle.dumps(calls, protocol=pickle.HIGHEST_PROTOCOL)
            except Exception as exc:  # (a value no writer could take: the run stops as for a full disk)
                self._fail(OSError(errno.EINVAL, f"a record the log writer cannot be given: {exc}"))
            calls.clear()
            self.batches += 1
            self._backlog.append(memoryview(framed(data)))
            self._due_ns = None  # (set by the next row)
            self._ended = False
            self._next_ns = _NEVER_YET
        if self._backlog:
            self._drain()

    def _drain(self) -> bool:
        """Put on the pipe what it takes now, never waiting; whether anything went. A write to the pipe of
        a writer that has ended raises SIGPIPE, which the daemon catches as a stop signal: it is blocked
        here, and the one such a write raised is taken back (the error is the writer's report)."""
        backlog, fd = self._backlog, self._rows_fd
        moved = broken = False
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGPIPE)
        try:
            while backlog:
                head = backlog[0]
                try:
                    n = os.write(fd, head)
                except BlockingIOError:
                    break
                except BrokenPipeError:  # the writer has ended
                    broken = True
                    break
                moved = True
                if n == len(head):
                    backlog.popleft()
                else:
                    backlog[0] = head[n:]
        finally:
            if broken and signal.SIGPIPE not in mask:
                signal.sigtimedwait(_SIGPIPE, 0)  # (None if SIGPIPE is ignored: then none was raised)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        if broken:
            self._writer_ended()
        return moved

    def _drain_within(self, timeout_s: float) -> None:
        """Put the whole backlog on the pipe, waiting at most ``timeout_s`` for the writer to take any."""
        deadline = time.monotonic() + timeout_s
        while self._backlog:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([], [self._rows_fd], [], left)[1]:
                self._stop_writer(f"took nothing of the rows left to write for {timeout_s:g} s")
            if self._drain():
                deadline = time.monotonic() + timeout_s

    # -- the writer's end ------------------------------------------------------------------------------------

    def _writer_ended(self) -> None:
        """The pipe is broken: the writer has exited (its report says why)."""
        try:
            self._process.wait(self.close_timeout_s)
        except subprocess.TimeoutExpired:  # (it closed its input and hangs)
            self._stop_writer("closed its input but did not exit")
        self._fail(self._error_of(self._report()))

    def _stop_writer(self, why: str) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)  # ours, by its PID
        self._process.wait()
        self._fail(
            OSError(
                errno.ETIMEDOUT,
                f"the log writer process (pid {self.pid}) {why}: stopped it (SIGKILL); the log is incomplete",
            )
        )

    def _fail(self, error: OSError) -> None:
        """The writer cannot take more: every call from now on raises ``error`` (the next ``write`` too,
        whatever its time); nothing more is held."""
        self.error = error
        self._backlog.clear()
        self._raise_if_failed()

    def _report(self) -> dict[str, Any]:
        """The writer's last word (it has exited: its end of the status pipe is closed)."""
        chunks: list[bytes] = []
        deadline = time.monotonic() + 1.0  # (bounded even if another process holds its end)
        while time.monotonic() < deadline:
            if not select.select([self._status_fd], [], [], deadline - time.monotonic())[0]:
                break
            chunk = os.read(self._status_fd, 65536)
            if not chunk:
                break
            chunks.append(chunk)
        try:
            report = json.loads(b"".join(chunks) or b"{}")
        except ValueError:
            report = {}
        return report if isinstance(report, dict) else {}

    def _error_of(self, report: dict[str, Any]) -> OSError:
        who = f"the log writer process (pid {self.pid})"
        code = self._process.returncode
        if isinstance(report.get("errno"), int):
            return OSError(report["errno"], str(report.get("strerror") or "write failed"))
        if report.get("error"):
            return OSError(errno.EIO, f"{who} failed: {report['error']}")
        if report.get("signal"):
            return OSError(
                errno.EIO, f"{who} was stopped by {report['signal']}: the log ends with the rows it had"
            )
        if code is not None and code < 0:
            return OSError(errno.EIO, f"{who} was killed by {signal.Signals(-code).name}")
        return OSError(errno.EIO, f"{who} exited with status {code} without a report")

    def _raise_if_failed(self) -> None:
        error = self.error
        if error is not None:
            self._calls.clear()
            for topic in self._topics.values():
                topic.packed.clear()
            self._next_ns = _NEVER_YET  # the next write raises too, whatever its time
            raise OSError(error.errno, error.strerror)  # a fresh one: the caller's traceback


class _Topic:
    """One topic's rows in this process: its rows packed since they last went into the batch (a fixed
    layout), and, for LogWriter's rule of a full block, how many of the block's rows went already."""

    __slots__ = ("by_values", "name", "pack", "packed", "rows", "size")

    def __init__(self, spec: RecordSpec) -> None:
        self.name = spec.topic
        codec = RecordCodec(spec)
        row = packed_row(codec) if codec.fixed_layout else None
        self.pack = None if row is None else row.pack
        self.size = 0 if row is None else row.size
        self.packed = bytearray()
        self.rows = 0  # the block's rows in the batch already (packed or as values)
        self.by_values = False  # a row of the block did not pack: the block's rows go as values

    def entry(self) -> _Entry:
        if self.pack is None or self.by_values:
            return (None, None, 0, self)
        return (self.pack, self.packed, (MAX_PENDING_ROWS - self.rows) * self.size, self)


# per topic: (the row's struct.pack, the bytearray it packs onto, its length when the block is full, the
# topic); the first two None when rows go as values
_Entry = tuple[Callable[..., bytes] | None, bytearray | None, int, _Topic]
_NEVER_YET = -(1 << 63)  # (the next row's check: every row is later)


def _next_check(start_ns: int | None, block_ns: int, due_ns: int | None) -> int:
    """The log time from which a row must look at the rules (a block to start, or end; a batch due)."""
    if start_ns is None or due_ns is None:
        return _NEVER_YET
    return min(start_ns + block_ns, due_ns)


def _to_background(pid: int) -> bool:
    """Make process ``pid`` a background one: SCHED_BATCH (a wake-up does not preempt the running task)
    and nice +10 (a small share against busy processes); whether the kernel took both."""
    try:
        os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, pid, BACKGROUND_NICE)
    except (OSError, AttributeError):  # (not Linux, or the process has ended)
        return False
    return True


def _same_twiplab() -> dict[str, str]:
    """The environment of the writer process: this process's, with this twiplab first on its path when
    it is not the installed one (a source tree named by PYTHONPATH, or the current directory, which
    ``-P`` leaves out of the writer's path)."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    if root not in {str(Path(p).resolve()) for p in [*site.getsitepackages(), site.getusersitepackages()]}:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env


# -- the writer process ------------------------------------------------------------------------------------


def _serve(writer: Any, rows_fd: int, signal_fd: int) -> int | None:
    """Make the calls the pipe brings until its end (None) or a stop signal (its number; the calls the
    pipe holds when it comes are made first)."""
    specs: dict[str, RecordSpec] = {}
    held: dict[str, Any] = {}  # each topic's rows held for the next block (LogWriter.pending_rows)
    write_pending, write_columns, metadata = writer.write_pending, writer.write_columns, writer.metadata
    buf = bytearray()
    stopped: int | None = None
    while stopped is None:
        ready = select.select([rows_fd, signal_fd], [], [])[0]
        if signal_fd in ready:  # what the pipe holds already is written, then the file finished
            stopped = os.read(signal_fd, 64)[0]
            os.set_blocking(rows_fd, False)
            data = bytearray()
            with contextlib.suppress(BlockingIOError):
                while len(data) < 4 * PIPE_BYTES and (part := os.read(rows_fd, PIPE_BYTES)):
                    data += part
        else:
            data = bytearray(os.read(rows_fd, PIPE_BYTES))
            if not data:
                return None  # (an incomplete batch at the end: the parent died writing it)
        buf += data
        for batch in take_blocks(buf):
            for call in pickle.loads(batch):
                kind = call[0]
                if kind.__class__ is str:
                    held[kind].add(call[1], call[3], call[2])
                elif kind == _PACKED:
                    held[call[1]].packed += call[2]
                elif kind == _BLOCK:
                    write_pending()
                elif kind == _SPEC:
                    spec = specs[call[1].topic] = call[1]
                    held[spec.topic] = writer.pending_rows(spec)
                elif kind == _COLUMNS:
                    write_columns(specs[call[1]], call[2], call[3])
                else:
                    metadata(call[1], call[2])
    return stopped


def _writer_main(options: dict[str, Any]) -> int:
    rows_fd, status_fd, file_fd = options["fds"]
    # A stop signal is noted on a pipe (so no call is cut in half) and ends the loop between batches.
    signal_r, signal_w = os.pipe()
    os.set_blocking(signal_w, False)
    signal.set_wakeup_fd(signal_w)
    for signum in _STOP_SIGNALS:
        signal.signal(signum, lambda *_: None)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # (blocked by the parent until now)
    report: dict[str, Any] = {"ok": True}
    code = 0
    writer = file = None
    try:
        from twiplab.log.writer import LogWriter

        file = os.fdopen(file_fd, "wb")
        writer = LogWriter(
            file,
            flush_interval_s=options["flush_interval_s"],
            max_chunk_bytes=options["max_chunk_bytes"],
            epoch_ns=options["epoch_ns"],
            clock=options["clock"],
            indexes=options["indexes"],
            foxglove=options["foxglove"],
        )
        stopped = _serve(writer, rows_fd, signal_r)
        if stopped is not None:
            report, code = {"signal": signal.Signals(stopped).name}, 128 + stopped
        writer.close()
        file.close()
    except OSError as exc:
        report, code = {"errno": exc.errno, "strerror": exc.strerror or str(exc)}, 1
    except Exception as exc:  # a fault of ours: said to the parent, which stops the run
        traceback.print_exc()
        report, code = {"error": f"{type(exc).__name__}: {exc}"}, 1
    if code == 1:
        with contextlib.suppress(Exception):  # the rows before the failure, if the file takes them
            if writer is not None:
                writer.close()
            if file is not None:
                file.close()
    with contextlib.suppress(OSError):  # (the parent may be gone)
        os.write(status_fd, json.dumps(report).encode())
    return code


# The writer process's program: ``-c``, as this module may be compiled (``-m`` runs a source only).
_WRITER_MAIN = (
    "import json, sys; from twiplab.log.process import _writer_main; "
    "sys.exit(_writer_main(json.loads(sys.argv[1])))"
)

if __name__ == "__main__":
    sys.exit(_writer_main(json.loads(sys.argv[1])))
