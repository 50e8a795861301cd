"""Progress on a terminal, silence elsewhere: a bar for work of known size and a ticker for work that is not.

Both draw on stderr only when stderr is a terminal (a pipe, a file or a test sees nothing), at most
10 times a second, and erase their line when done::

    with Progress(total=n_messages, label="trim") as bar:
        for i, m in enumerate(messages):
            bar.update(i + 1)

    with working("simulating 600 s"):
        result = simulate(exp)
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO

_WIDTH = 30
_PERIOD_S = 0.1


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class Progress:
    """A bar ``label [#####.....]  45% 12.3 s`` for ``total`` units of work."""

    def __init__(self, total: float, label: str, stream: TextIO | None = None) -> None:
        self.total = max(float(total), 1e-12)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = _is_terminal(self.stream)
        self._t0 = time.monotonic()
        self._last = 0.0
        self._drawn = False

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < _PERIOD_S and done < self.total:
            return
        self._last = now
        frac = min(max(done / self.total, 0.0), 1.0)
        fill = int(round(frac * _WIDTH))
        self.stream.write(
            f"\r{self.label} [{'#' * fill}{'.' * (_WIDTH - fill)}] {frac:4.0%} {now - self._t0:.1f} s\x1b[K"
        )
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def working(label: str, stream: TextIO | None = None) -> Iterator[None]:
    """``label ... 12.3 s`` ticking on a terminal while the block runs (work whose size is not known)."""
    out = stream if stream is not None else sys.stderr
    if not _is_terminal(out):
        yield
        return
    stop = threading.Event()
    t0 = time.monotonic()

    def tick() -> None:
        while not stop.wait(_PERIOD_S):
            out.write(f"\r{label} ... {time.monotonic() - t0:.1f} s\x1b[K")
            out.flush()

    thread = threading.Thread(target=tick, name="twiplab-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        out.write("\r\x1b[K")
        out.flush()
