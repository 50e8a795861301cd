"""The session layer: opening the link an experiment names, and the header every device log starts with.

Used by ``twiplab run`` and by closed-loop replay (which runs the daemon against a recorded board), so
neither imports the other or the CLI.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, NamedTuple

from twiplab import protocol
from twiplab.config import Experiment
from twiplab.link import CanLink, Link, SerialLink
from twiplab.log.records import META_EXPERIMENT, META_RUN
from twiplab.log.writer import experiment_metadata, run_metadata
from twiplab.realtime import Grant, RealtimeState, select_slack_s
from twiplab.transport import CanTransport, SerialTransport
from twiplab.transport.serial_port import WAIT_SLICE_S

State4 = tuple[float, float, float, float]


class OpenedLink(NamedTuple):
    """A link to the experiment's device; for ``transport: sim`` also the in-process board."""

    link: Link
    truth: Callable[[], State4] | None  # the simulated plant's true state (in-process board only)
    server: Any  # the in-process DeviceServer, or None


def open_link(exp: Experiment) -> OpenedLink:
    """Open what ``exp.transport`` names. A missing or busy port raises TransportError (one line)."""
    t = exp.transport
    if t.kind == "sim":
        from twiplab.device.server import in_process

        host_end, server = in_process(exp)
        board = server.board
        lockstep = server.clock == "lockstep"
        link = SerialLink(host_end, device_time=(lambda: board.t) if lockstep else None)
        return OpenedLink(link, lambda: (board.x[0], board.x[1], board.x[2], board.x[3]), server)
    if t.kind == "serial":
        return OpenedLink(SerialLink(SerialTransport(t.serial.port, t.serial.baudrate)), None, None)
    return OpenedLink(CanLink(CanTransport(t.can.interface, t.can.channel, t.can.bitrate)), None, None)


def write_run_header(log: Any, exp: Experiment, link: Link, **extra: str) -> None:
    """The metadata every device log starts with: the experiment, and what ran it over which link."""
    log.metadata(META_EXPERIMENT, experiment_metadata(exp))
    log.metadata(
        META_RUN,
        run_metadata(
            "device",
            transport=exp.transport.kind,
            link=link.name,
            protocol_hash=f"0x{protocol.PROTOCOL_HASH:08x}",
            epoch="t = 0 at the first Telemetry after the handshake",
            **extra,
        ),
    )


def short_waits(link: Link, scheduling: RealtimeState) -> Grant | None:
    """On a CPU of the loop's own (``run.realtime.cpu`` granted), a serial port's waits for the next frame
    become selects that sleep at most :data:`~twiplab.transport.serial_port.WAIT_SLICE_S` (each one's
    timeout is that less the thread's select slack, :func:`~twiplab.realtime.select_slack_s`: none at
    SCHED_FIFO, 50 µs by default otherwise), which keep the core out of deep idle between frames (its
    Python runs 2-5x slower on a core that went cold; a few µs per wake-up). On a shared core the wake-ups
    only cost CPU, so they are left off there. Call it after ``run.realtime`` was applied (the policy sets
    the slack). The answer to report (None: not a serial link)."""
    transport = getattr(link, "transport", None)
    if not isinstance(transport, SerialTransport):
        return None
    slack_s = select_slack_s()
    slice_s = WAIT_SLICE_S - slack_s
    what = f"short waits ({slice_s * 1e6:.0f} µs selects between frames)"
    if not scheduling.pinned:
        return Grant(what, False, "the loop has no CPU of its own (run.realtime.cpu)")
    if slice_s < MIN_WAIT_SLICE_S:
        return Grant(
            "short waits",
            False,
            f"the loop thread's timer slack is {slack_s * 1e6:.0f} µs: a select may sleep longer than "
            f"{WAIT_SLICE_S * 1e6:.0f} µs",
        )
    transport.wait_slice_s = slice_s
    return Grant(what, True)


# the shortest slice measured to pay off (bench_daemon.py, 1 kHz: 100 µs slices 116-128 µs of the loop's CPU a
# tick, one select per wait 164 µs); a thread whose slack leaves less is refused short waits, with the reason
MIN_WAIT_SLICE_S = 100e-6


WRITER_PLACEMENT = "log writer process at normal priority, off the loop's CPU"


def place_log_writer(pid: int, scheduling: RealtimeState) -> Grant:
    """Where the log writer's process (:class:`~twiplab.log.process.ProcessSink`) runs once the loop has
    its real-time settings: at normal priority (SCHED_OTHER: its work has no deadline, and falling behind
    costs memory, never the loop's time; it shares no interpreter lock with the loop), and, when the loop
    was granted a CPU of its own, on the other CPUs, so it never takes the loop's core. The answer to
    report."""
    try:
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))  # (as started: said, and sure)
    except (OSError, AttributeError) as exc:
        return Grant(WRITER_PLACEMENT, False, f"process {pid}: {getattr(exc, 'strerror', exc)}")
    if not scheduling.pinned:
        return Grant(WRITER_PLACEMENT, False, "the loop has no CPU of its own (run.realtime.cpu)")
    try:
        others = os.sched_getaffinity(pid) - os.sched_getaffinity(0)
        if not others:
            return Grant(WRITER_PLACEMENT, False, "this machine has no CPU other than the loop's")
        os.sched_setaffinity(pid, others)
    except OSError as exc:
        return Grant(WRITER_PLACEMENT, False, f"process {pid}: {exc.strerror or exc}")
    return Grant(WRITER_PLACEMENT, True)
