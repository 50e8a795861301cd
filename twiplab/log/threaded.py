"""A sink that does its work in a background thread, so the control loop only appends to a queue.

The MCAP writer's periodic work — encoding a block of rows, compressing and writing a chunk — takes a few
milliseconds every 100–500 ms. Done in the 1 kHz loop, those pauses would delay the Commands that follow
them. :class:`ThreadedSink` moves it to a thread: ``write`` is a ``deque.append`` (thread-safe, no lock),
and the thread drains the queue every ``interval_s`` — or at once when the producer calls :meth:`wake`:
the daemon does so right after a Command went out, so the drain falls in the loop's idle time, not while
the next Telemetry is being answered. Closing drains everything, so nothing is lost on a
normal end, an error, Ctrl-C or SIGTERM. A write that fails in the thread (a full disk) is not swallowed:
the next ``write`` or ``metadata`` call raises it in the caller's thread, and ``close`` raises it too.
(Use ``sys.setswitchinterval`` to bound how long the loop waits for
the interpreter lock when data arrives; the daemon sets it to 50 µs while it runs.)
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from typing import Any


class ThreadedSink:
    def __init__(self, inner: Any, interval_s: float = 0.02, name: str = "log-writer") -> None:
        self.inner = inner
        self.interval_s = interval_s
        self._queue: deque[tuple] = deque()
        self._wake = threading.Event()
        self._stop = False
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _raise_error(self) -> None:
        error = self.error
        if isinstance(error, OSError):
            raise OSError(
                error.errno, error.strerror
            )  # a fresh one: the caller's traceback, not the thread's
        raise RuntimeError(f"log writer failed: {error!r}")

    def write(self, spec: Any, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        if self.error is not None:
            self._raise_error()
        self._queue.append((0, spec, t_ns, values, sequence))

    def write_columns(self, spec: Any, t_ns: Sequence[int], columns: Sequence[Any]) -> None:
        if self.error is not None:
            self._raise_error()
        self._queue.append((1, spec, t_ns, columns, 0))

    def metadata(self, name: str, values: dict[str, str]) -> None:
        if self.error is not None:
            self._raise_error()
        self._queue.append((2, name, 0, values, 0))

    @property
    def native_id(self) -> int | None:
        """The writer thread's id in the kernel (for its scheduling: :func:`twiplab.realtime.apply`)."""
        return self._thread.native_id

    def wake(self) -> None:
        """Drain now (the caller has nothing to do for a while) instead of at the next interval."""
        self._wake.set()

    def _drain(self) -> None:
        q = self._queue
        inner = self.inner
        while q:
            kind, a, t, v, seq = q.popleft()
            if kind == 0:
                inner.write(a, t, v, seq)
            elif kind == 1:
                inner.write_columns(a, t, v)
            else:
                inner.metadata(a, v)

    def _run(self) -> None:
        while not self._stop and self.error is None:
            self._wake.wait(self.interval_s)
            self._wake.clear()  # (a wake() from here on is for the rows queued after this drain)
            try:
                self._drain()
            except Exception as exc:  # raised in the caller's thread by the next write, and by close
                self._queue.clear()
                self.error = exc

    def close(self) -> None:
        self._stop = True
        self._wake.set()
        self._thread.join()
        if self.error is None:
            try:
                self._drain()
            except Exception as exc:
                self.error = exc
        self._queue.clear()
        if self.error is None:
            self.inner.close()
        if self.error is not None:
            self._raise_error()
