"""``twiplab run EXPERIMENT.yaml``: the host daemon against the robot (serial, CAN) or the simulated one."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from twiplab.analysis import format_summary, json_safe
from twiplab.commands import add_force_option, add_set_option
from twiplab.config import Experiment, load_experiment
from twiplab.control.factory import make_controller
from twiplab.daemon import Daemon, stop_signals
from twiplab.errors import TwiplabError
from twiplab.log.paths import default_log_path, output_path
from twiplab.log.process import ProcessSink
from twiplab.log.records import META_SUMMARY
from twiplab.realtime import apply as apply_realtime
from twiplab.session import open_link, place_log_writer, short_waits, write_run_header


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p_ = sub.add_parser("run", help="run an experiment on the robot (or the simulated STM32) and log it")
    p_.add_argument("experiment", help="experiment YAML file")
    p_.add_argument("-o", "--output", help="log file (default: a new runs/<name>_<date-time>[_N].mcap)")
    p_.add_argument("--view", choices=["off", "spawn", "connect", "serve", "save"], help="override view.mode")
    add_set_option(p_)
    add_force_option(p_)
    return p_


def _live_sinks(exp: Experiment, args: argparse.Namespace, log_path: Path) -> list[Any]:
    mode = args.view or exp.view.mode
    if mode == "off":
        return []
    from twiplab.view.live import make_live_sink

    sink = make_live_sink(
        exp.view, log_path, mode=mode, recording_name=f"{exp.name} · {exp.controller.type}", experiment=exp
    )
    if sink is None:
        return []
    print(f"view: {sink.target.describe()}")
    return [sink]


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _open_log(out: Path, flush_interval_s: float, lockstep: bool) -> ProcessSink:
    """The log, written by a process of its own (:class:`~twiplab.log.process.ProcessSink`) to the file
    opened here. The file's first bytes go through to the disk at once, so a full disk (or ``-o
    /dev/full``) is one line, exit 2, before anything is armed; later, a chunk that cannot be written
    stops the run (the daemon disarms first)."""
    existed = out.exists()
    try:
        file = open(out, "wb")  # noqa: SIM115 - this process's copy, closed once the writer has its own
    except OSError as exc:
        raise TwiplabError(f"{out}: cannot create the log: {exc.strerror or exc}") from None
    try:
        with file:
            file.write(_MCAP_MAGIC)  # through to the disk now (the writer buffers its header)
            file.flush()
            file.seek(0)
            return ProcessSink(file, flush_interval_s=flush_interval_s, background=lockstep)
    except OSError as exc:
        if not existed and out.is_file():
            out.unlink()
        raise TwiplabError(f"{out}: cannot write the log: {exc.strerror or exc}") from None


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment, args.overrides)
    if exp.controller.type != "none":
        make_controller(exp)  # a design error is reported before anything is opened
    if args.output:
        out = output_path(args.output, force=args.force, inputs=[args.experiment])
    else:
        out = default_log_path(exp.name)
    with stop_signals() as signals:
        link, truth, _server = open_link(exp)  # a missing or busy port: one line, exit 2, nothing written
        try:
            # its process starts while we shake hands; in lockstep a background one (no deadline is at
            # stake, and the loop should not wait for it)
            lockstep = exp.transport.kind == "sim" and exp.device.sim.clock == "lockstep"
            log = _open_log(out, exp.log.flush_interval_s, lockstep)
        except TwiplabError:
            link.close()
            raise
        sinks: list[Any] = [log]
        log_error: str | None = None
        try:
            write_run_header(log, exp, link)
            sinks.extend(_live_sinks(exp, args, out))
            daemon = Daemon(exp, link, sinks, truth=truth, signals=signals)
            rt = exp.run.realtime
            scheduling = apply_realtime(rt.priority, rt.cpu, rt.lock_memory)  # each answer said
            if scheduling.grants:  # (asked for no realtime: nothing to say)
                waits = short_waits(link, scheduling)
                if waits is not None:
                    scheduling.grants.append(waits)
                scheduling.grants.append(place_log_writer(log.pid, scheduling))
            for grant in scheduling.grants:
                print(grant.line(), file=sys.stderr)
            if scheduling.grants:
                log.metadata(
                    "twiplab.realtime",
                    {g.what: "granted" if g.granted else f"refused: {g.reason}" for g in scheduling.grants},
                )
            try:
                outcome = daemon.run()
            finally:
                scheduling.restore()
            summary = json_safe(outcome.summary)
            for s in daemon.sinks:
                try:
                    s.metadata(META_SUMMARY, {"json": json.dumps(summary)})
                except OSError as exc:  # (the log's writer failed after the loop's last record)
                    if s is not log:
                        raise
                    log_error = exc.strerror or str(exc)
        finally:
            signals.quiet()  # the log is finalised whatever arrives now
            for s in sinks[1:]:
                s.close()
            try:
                log.close()  # the rest handed off, the writer's file finished, its error raised
            except OSError as exc:
                log_error = log_error or exc.strerror or str(exc)
            link.close()
    if log_error is not None and outcome.reason != "log_write":
        outcome.reason, outcome.exit_code = "log_write", 1
        outcome.message = f"cannot write the log: {log_error}"
    print(
        f"{exp.name}: {outcome.message or outcome.reason} ({daemon.telemetry_count} samples, "
        f"{daemon.missing_samples} missing samples, {summary.get('sequence_gaps', 0)} sequence gaps, "
        f"latency p50 {summary.get('latency_p50_us') or float('nan'):.0f} µs "
        f"p99 {summary.get('latency_p99_us') or float('nan'):.0f} µs)"
    )
    if "reaching_time_s" in summary:
        print(format_summary({k: (float("nan") if v is None else v) for k, v in summary.items()}))
    if outcome.reason == "log_write":
        print(f"log: {out} (incomplete: `twiplab log recover {out}` reads what was written)")
        print(f"twiplab: {out}: {outcome.message}", file=sys.stderr)
        return 1
    print(f"log: {out}")
    if outcome.exit_code == 2:  # refused to arm: the one-line form of every refusal
        print(f"twiplab: error: {outcome.message}", file=sys.stderr)
    elif outcome.exit_code:
        print(f"twiplab: {outcome.message}", file=sys.stderr)
    return outcome.exit_code
