"""Live view: a log sink that feeds Rerun without slowing the loop that writes to it.

The daemon (and ``twiplab sim``) calls the same three methods on every sink: ``write(spec, t_ns, values)``
row by row at 1 kHz, ``write_columns(spec, t_ns, columns)`` for blocks, ``metadata(name, values)``.
:class:`RerunSink` does nothing expensive in those calls:

* ``write`` appends ``(t_ns, values)`` to a per-topic ``collections.deque`` (thread-safe, no lock, well under
  a microsecond); ``write_columns`` and ``metadata`` append one item to an ordered queue;
* a packer thread wakes ``view.rate_hz`` times a second (10 Hz by default), turns the rows into numpy
  columns and ships them, pickled, through a pipe (a blocked pipe blocks only this thread) to
* a worker process (``python -m twiplab.view.worker``) that owns the Rerun recording: it maps the blocks
  to entities with :class:`~twiplab.view.entities.EntityMapper` (the same mapping ``twiplab view`` uses)
  and sends them as Arrow batches, one ``send_record_batch`` per topic and flush. Rerun's encoding,
  compression and networking therefore never hold the control process's GIL.

If the worker dies, rows are dropped and counted (``dropped_rows``); if nothing drains a topic's buffer for
``max_backlog_s`` of 1 kHz rows, ``write`` drops the oldest (``shed_rows``): memory stays bounded and
``write`` never blocks.
"""

from __future__ import annotations

import collections
import json
import pickle
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, TextIO

import numpy as np
from numpy.typing import NDArray

from twiplab.log.schema import RecordSpec
from twiplab.log.sink import write_each
from twiplab.pipe_blocks import framed
from twiplab.view.stream import Target, resolve, rrd_beside, start_web_server


class RerunSink:
    """A log sink that streams to a Rerun view through a worker process (see the module docstring)."""

    def __init__(
        self,
        target: Target,
        recording_name: str = "twiplab live",
        *,
        rate_hz: float = 10.0,
        robot_rate_hz: float = 50.0,
        max_backlog_s: float = 30.0,
        stderr: TextIO | None = None,
    ) -> None:
        self.target = target
        self.recording_name = recording_name
        self.rate_hz = max(float(rate_hz), 1.0)
        self._stderr = stderr if stderr is not None else sys.stderr
        self._rows: dict[str, collections.deque] = {}
        self._specs: dict[str, RecordSpec] = {}
        self._queue: collections.deque = collections.deque()
        self._max_backlog_rows = max(int(max_backlog_s * 1000), 1000)  # per topic, at 1 kHz
        self.rows_in = 0  # rows accepted from write() (read after close)
        self.blocks_sent = 0
        self.dropped_rows = 0
        self.shed_rows = 0  # dropped in write() because nothing drained the buffer for max_backlog_s
        self.closed = False
        self._dead: str | None = None
        self._wake = threading.Event()
        self._stop = False
        cmd = [
            sys.executable,
            "-m",
            "twiplab.view.worker",
            json.dumps(target.to_json()),
            recording_name,
            repr(float(robot_rate_hz)),
        ]
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=None, bufsize=0
        )
        self._pipe: IO[bytes] = self._proc.stdin  # type: ignore[assignment]
        self._thread = threading.Thread(target=self._run, name="twiplab-rerun-packer", daemon=True)
        self._thread.start()

    # -- the sink interface (called from the control loop) -----------------------------------------------

    def write(self, spec: RecordSpec, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        q = self._rows.get(spec.topic)
        if q is None:
            q = self._register(spec)
        q.append((t_ns, values))
        if len(q) > self._max_backlog_rows:  # the packer is stuck: keep memory bounded, drop the oldest
            q.popleft()
            self.shed_rows += 1

    def write_rows(self, t_ns: int, rows: Sequence[tuple[RecordSpec, Sequence[Any], int]]) -> None:
        write_each(self.write, t_ns, rows)

    def write_columns(
        self, spec: RecordSpec, t_ns: Sequence[int] | NDArray[Any], columns: Sequence[Any]
    ) -> None:
        self._queue.append(
            (
                "cols",
                spec.topic,
                spec.field_names,
                np.array(t_ns, dtype=np.int64),
                [np.array(c) for c in columns],
            )
        )

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._queue.append(("meta", name, {k: str(v) for k, v in values.items()}))

    def flush(self) -> None:
        """Ask the packer to send what is buffered now (returns at once)."""
        self._wake.set()

    def close(self, timeout_s: float = 300.0) -> None:
        """Send everything still buffered, let the worker finish (e.g. write the .rrd footer), wait for it."""
        if self.closed:
            return
        self.closed = True
        self._stop = True
        self._wake.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():  # the worker stopped reading: stop it, which unblocks the packer
            self._proc.kill()
            self._thread.join()
        try:
            self._pipe.close()
        except OSError:
            pass
        try:
            code = self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            code = self._proc.wait()
            self._warn(f"the Rerun worker did not finish within {timeout_s:g} s and was stopped")
        if code and self._dead is None:
            self._warn(f"the Rerun worker exited with code {code}")
        if self.dropped_rows or self.shed_rows:
            n = self.dropped_rows + self.shed_rows
            self._warn(f"{n} rows were not shown (the view could not keep up or stopped)")

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------------------------

    def _register(self, spec: RecordSpec) -> collections.deque:
        self._specs[spec.topic] = spec
        q: collections.deque = collections.deque()
        self._rows[spec.topic] = q
        return q

    def _warn(self, msg: str) -> None:
        print(f"twiplab: view: {msg}", file=self._stderr)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while True:
            self._wake.wait(period)
            self._wake.clear()
            stopping = self._stop
            self._drain()
            if stopping:
                self._send(("close",))
                return

    def _drain(self) -> None:
        q = self._queue
        while q:
            self._send(q.popleft())
        for topic, rows in list(self._rows.items()):
            n = len(rows)
            if not n:
                continue
            batch = [rows.popleft() for _ in range(n)]
            self.rows_in += n
            if self._dead is not None:
                self.dropped_rows += n
                continue
            self._send(_pack(self._specs[topic], batch))

    def _send(self, item: tuple) -> None:
        if self._dead is not None:
            if item[0] == "cols":
                self.dropped_rows += len(item[3])
            return
        data = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            self._pipe.write(framed(data))
            if item[0] == "cols":
                self.blocks_sent += 1
        except (BrokenPipeError, OSError, ValueError) as exc:
            self._dead = f"the Rerun worker stopped ({exc.__class__.__name__})"
            self._warn(self._dead + "; the log itself is unaffected")
            if item[0] == "cols":
                self.dropped_rows += len(item[3])


_TEXT = ("string", "bytes")


def _pack(spec: RecordSpec, batch: list[tuple[int, Sequence[Any]]]) -> tuple:
    """Rows → ("cols", topic, names, t_ns, columns). Text and bytes fields are left out (the view does not
    show them) except on the event topic, where the text is the point."""
    t = np.fromiter((r[0] for r in batch), dtype=np.int64, count=len(batch))
    values = [r[1] for r in batch]
    if spec.topic != "/twip/event" and any(f.type in _TEXT for f in spec.fields):
        keep = [i for i, f in enumerate(spec.fields) if f.type not in _TEXT]
        names = tuple(spec.fields[i].name for i in keep)
        if not keep:
            return ("cols", spec.topic, (), t, [])
        arr = np.array([[v[i] for i in keep] for v in values], dtype=np.float64)
        return ("cols", spec.topic, names, t, [arr[:, j] for j in range(arr.shape[1])])
    if all(f.type not in _TEXT for f in spec.fields):
        table: np.ndarray | None
        try:
            table = np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            table = None
        if table is not None and table.ndim == 2:
            return ("cols", spec.topic, spec.field_names, t, [table[:, j] for j in range(table.shape[1])])
    cols = [np.array(c, dtype=object) for c in zip(*values, strict=True)]
    return ("cols", spec.topic, spec.field_names, t, cols)


def make_live_sink(
    view_config: Any,
    log_path: str | Path | None,
    *,
    recording_name: str | None = None,
    mode: str | None = None,
    experiment: Any = None,
    stderr: TextIO | None = None,
) -> RerunSink | None:
    """The live view for a run logging to ``log_path``, as the experiment's ``view:`` section asks.

    ``mode`` overrides ``view_config.mode`` (the ``--view`` flag). Returns None for ``off``. ``spawn`` without
    a display, or ``connect`` with no viewer listening, fall back to ``save`` (``<log>.rrd``), saying so on
    stderr. ``serve`` starts (or reuses) a ``rerun --serve-web`` server bound to ``view_config.bind``.
    ``experiment`` (a :class:`~twiplab.config.Experiment`): send its metadata first, for callers that wrote
    it to the log before creating this sink (the view takes R, L, x_d and φ from it).
    """
    m = str(mode or getattr(view_config, "mode", "off"))
    if m == "off":
        return None
    rrd = rrd_beside(log_path) if log_path is not None else None
    target = resolve(
        m,
        rrd_path=rrd,
        url=getattr(view_config, "url", None),
        bind=getattr(view_config, "bind", "127.0.0.1"),
        grpc_port=int(getattr(view_config, "grpc_port", 9876)),
        web_port=int(getattr(view_config, "web_port", 9090)),
        stderr=stderr,
    )
    if target.mode == "serve":
        start_web_server(target, stderr)
    name = recording_name or (Path(log_path).stem if log_path is not None else "twiplab live")
    sink = RerunSink(target, name, rate_hz=float(getattr(view_config, "rate_hz", 10.0)), stderr=stderr)
    if experiment is not None:
        from twiplab.log.records import META_EXPERIMENT
        from twiplab.log.writer import experiment_metadata

        sink.metadata(META_EXPERIMENT, experiment_metadata(experiment))
    return sink


__all__ = ["RerunSink", "make_live_sink"]
