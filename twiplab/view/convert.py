"""A whole log → Rerun (``twiplab view``): every topic sent as whole columns, with the shipped blueprint."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from twiplab.log import Log
from twiplab.view.blueprint import Layout, build_blueprint, layout
from twiplab.view.entities import ROBOT, EntityMapper, Send, apply
from twiplab.view.stream import Target, open_recording

# Rows of one Rerun chunk (one entity) when a whole log is sent: 32768 rows keep each of a chunk's
# buffers (values, times, row ids) at or below 512 KiB, which Rerun's allocator reuses; chunks of 131072
# rows cost the SDK 4-6x the system time (fresh pages for every chunk), for the same file.
CHUNK_ROWS = 1 << 15
FLUSH_EVERY_BYTES = 1 << 24  # wait for the recording to write out this much before sending more


@dataclass
class Conversion:
    entities: set[str]
    layout: Layout
    rows: int
    robot_rate_hz: float
    recording_name: str
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def log_sends(log: Log, robot_rate_hz: float = 50.0) -> tuple[EntityMapper, list[Send], int]:
    """Everything to send for ``log`` (metadata first, then each topic's columns), and the mapper used."""
    mapper, groups, rows = _grouped_sends(log, robot_rate_hz)
    return mapper, [s for _, sends in groups for s in sends], rows


def _grouped_sends(log: Log, robot_rate_hz: float) -> tuple[EntityMapper, list[tuple[str, list[Send]]], int]:
    """The sends of ``log`` per topic ("" for the metadata). Its columns are not copied: the Arrow arrays
    are views of them."""
    mapper = EntityMapper(robot_rate_hz=robot_rate_hz)
    groups: list[tuple[str, list[Send]]] = [("", [])]
    for name, values in log.metadata.items():
        groups[0][1].extend(mapper.metadata(name, values))
    rows = 0
    for topic, data in log.topics.items():
        groups.append((topic, mapper.records(topic, data.log_time_ns, data.columns)))
        rows += len(data)
    return mapper, groups, rows


def send_log(
    log: Log,
    target: Target,
    robot_rate_hz: float = 50.0,
    *,
    active_tab: str | None = None,
    collapse_panels: bool = False,
    drop_sent_columns: bool = False,
) -> Conversion:
    """Send ``log`` to ``target`` (a file, a viewer) with the blueprint for what it holds (opened on
    ``active_tab``; ``collapse_panels`` hides the viewer's side panels, for screenshots).

    ``drop_sent_columns``: for a caller done with ``log``: each topic's columns are dropped from it once
    they are sent, so memory holds the log only once, shrinking as it goes."""
    t0 = time.perf_counter()
    mapper, groups, rows = _grouped_sends(log, robot_rate_hz)
    lay = layout(mapper.entities, mapper.ranges)
    name = mapper.context.recording_name
    if name == "twiplab log":
        name = Path(log.path).name
    blueprint = build_blueprint(lay, active_tab=active_tab, collapse_panels=collapse_panels)
    rec = open_recording(target, blueprint, name)
    try:
        # a whole log: Rerun gets it in pieces and writes each out before it gets much more, so what it
        # holds at once stays small next to the log's columns
        while groups:
            topic, sends = groups.pop(0)
            apply(rec, sends, chunk_rows=CHUNK_ROWS, flush_every_bytes=FLUSH_EVERY_BYTES)
            del sends
            if drop_sent_columns and topic:
                rec.flush()  # Rerun is done with the arrays (views of the columns)
                log.topics[topic].columns = {}
        rec.flush()
    finally:
        rec.disconnect()
    conv = Conversion(mapper.entities, lay, rows, robot_rate_hz, name, time.perf_counter() - t0)
    if not mapper.context.from_experiment and ROBOT in mapper.entities:
        conv.notes.append(
            "no twiplab experiment metadata: the 3D robot uses Table 1's R = 0.06 m, L = 0.09 m"
        )
    return conv


def save_rrd(
    log: Log,
    out: str | Path,
    robot_rate_hz: float = 50.0,
    *,
    active_tab: str | None = None,
    collapse_panels: bool = False,
) -> Conversion:
    target = Target(mode="save", rrd_path=Path(out))
    return send_log(log, target, robot_rate_hz, active_tab=active_tab, collapse_panels=collapse_panels)


__all__ = ["Conversion", "log_sends", "save_rrd", "send_log"]
