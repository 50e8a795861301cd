"""Where records go: the one interface every producer writes to and every consumer implements.

The MCAP :class:`~twiplab.log.writer.LogWriter`, the live Rerun view, and the
:class:`~twiplab.log.process.ProcessSink` (the MCAP writer in a process of its own) take the same calls
with the same records; the daemon, the
simulator's log writer and replay write to a sequence of them without knowing which they are.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

from numpy.typing import NDArray

from twiplab.log.schema import RecordSpec


@runtime_checkable
class Sink(Protocol):
    """A destination of log records; ``t_ns`` is experiment time in ns, values in the spec's field order."""

    def write(self, spec: RecordSpec, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        """One record (``sequence``: the wire frame's sequence number, 0 for host records)."""

    def write_rows(self, t_ns: int, rows: Sequence[tuple[RecordSpec, Sequence[Any], int]]) -> None:
        """Records at one time, each ``(spec, values, sequence)``: the same as :meth:`write` of each in
        turn (the control loop's rows of a tick, in one call)."""

    def write_columns(
        self, spec: RecordSpec, t_ns: Sequence[int] | NDArray[Any], columns: Sequence[Any]
    ) -> None:
        """``len(t_ns)`` records given as per-field columns (spec order)."""

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A named string → string metadata record."""

    def close(self) -> None:
        """Write everything still buffered and release the destination (idempotent)."""


def write_each(
    write: Callable[[RecordSpec, int, Sequence[Any], int], None],
    t_ns: int,
    rows: Sequence[tuple[RecordSpec, Sequence[Any], int]],
) -> None:
    """:meth:`Sink.write_rows` for a sink whose rows cost the same one at a time: ``write`` of each."""
    for spec, values, sequence in rows:
        write(spec, t_ns, values, sequence)
