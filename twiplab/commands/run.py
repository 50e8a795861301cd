"""``twiplab run EXPERIMENT.yaml``: the host daemon against the robot (serial, CAN) or the simulated one."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from twiplab import protocol as p
from twiplab.analysis import format_summary, json_safe
from twiplab.commands import add_force_option, add_set_option
from twiplab.config import Experiment, load_experiment
from twiplab.control import make_controller
from twiplab.daemon import Daemon, HandshakeError
from twiplab.link import CanLink, SerialLink
from twiplab.log.paths import default_log_path, output_path
from twiplab.log.records import META_EXPERIMENT, META_RUN, META_SUMMARY
from twiplab.log.threaded import ThreadedSink
from twiplab.log.writer import LogWriter, experiment_metadata, run_metadata
from twiplab.transport import CanTransport, SerialTransport


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p_ = sub.add_parser("run", help="run an experiment on the robot (or the simulated STM32) and log it")
    p_.add_argument("experiment", help="experiment YAML file")
    p_.add_argument("-o", "--output", help="log file (default: a new runs/<name>_<date-time>[_N].mcap)")
    p_.add_argument("--view", choices=["off", "spawn", "connect", "serve", "save"], help="override view.mode")
    add_set_option(p_)
    add_force_option(p_)
    return p_


def open_link(exp: Experiment) -> tuple[SerialLink | CanLink, Any, Any]:
    """(link, truth function or None, in-process device server or None)."""
    t = exp.transport
    if t.kind == "sim":
        from twiplab.device.server import in_process

        host_end, server = in_process(exp)
        return SerialLink(host_end), (lambda: server.board.x), server
    if t.kind == "serial":
        return SerialLink(SerialTransport(t.serial.port, t.serial.baudrate)), None, None
    return CanLink(CanTransport(t.can.interface, t.can.channel, t.can.bitrate)), None, None


def _live_sinks(exp: Experiment, args: argparse.Namespace, log_path: Path) -> list[Any]:
    mode = args.view or exp.view.mode
    if mode == "off":
        return []
    try:
        from twiplab.view.live import make_live_sink
    except ImportError:
        print("warning: live view is not available in this build", file=sys.stderr)
        return []
    sink = make_live_sink(
        exp.view, log_path, mode=mode, recording_name=f"{exp.name} · {exp.controller.type}", experiment=exp
    )
    if sink is None:
        return []
    print(f"view: {sink.target.describe()}")
    return [sink]


def write_run_header(log: Any, exp: Experiment, link: SerialLink | CanLink, **extra: str) -> None:
    """The metadata every device log starts with: the experiment, and what ran it over which link."""
    log.metadata(META_EXPERIMENT, experiment_metadata(exp))
    log.metadata(
        META_RUN,
        run_metadata(
            "device",
            transport=exp.transport.kind,
            link=link.name,
            protocol_hash=f"0x{p.PROTOCOL_HASH:08x}",
            epoch="t = 0 at the first Telemetry after the handshake",
            **extra,
        ),
    )


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment, args.overrides)
    if exp.controller.type != "none":
        make_controller(exp)  # a design error is reported before anything is opened
    if args.output:
        out = output_path(args.output, force=args.force, inputs=[args.experiment])
    else:
        out = default_log_path(exp.name)
    link, truth, _server = open_link(exp)  # a missing or busy port is one line, exit 2, nothing written
    writer = LogWriter(out, flush_interval_s=exp.log.flush_interval_s)
    # On a wall clock, chunk compression and file writes go to a thread, out of the loop's way; in lockstep
    # no deadline is at stake and handing the interpreter lock back and forth only slows the run down.
    lockstep = exp.transport.kind == "sim" and exp.device.clock == "lockstep"
    log: Any = writer if lockstep else ThreadedSink(writer)
    sinks: list[Any] = [log]
    try:
        write_run_header(log, exp, link)
        sinks.extend(_live_sinks(exp, args, out))
        daemon = Daemon(exp, link, sinks, truth=truth)
        try:
            outcome = daemon.run()
        except HandshakeError:
            raise
        summary = json_safe(outcome.summary)
        for s in sinks:
            s.metadata(META_SUMMARY, {"json": json.dumps(summary)})
    finally:
        for s in sinks[1:]:
            s.close()
        log.close()
        link.close()
    print(
        f"{exp.name}: {outcome.message or outcome.reason} ({daemon.telemetry_count} samples, "
        f"{daemon.telemetry_lost} lost, latency p50 {summary.get('latency_p50_us') or float('nan'):.0f} µs "
        f"p99 {summary.get('latency_p99_us') or float('nan'):.0f} µs)"
    )
    if "reaching_time_s" in summary:
        print(format_summary({k: (float("nan") if v is None else v) for k, v in summary.items()}))
    print(f"log: {out}")
    if outcome.exit_code:
        print(f"twiplab: {outcome.message}", file=sys.stderr)
    return outcome.exit_code
