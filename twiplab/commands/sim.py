"""``twiplab sim EXPERIMENT.yaml -o run.mcap``: closed-loop simulation, log and summary."""

from __future__ import annotations

import argparse
import sys
import time

from twiplab.analysis import format_summary
from twiplab.commands import add_force_option, add_set_option
from twiplab.config import load_experiment
from twiplab.control.factory import make_controller
from twiplab.log.paths import default_log_path, output_path
from twiplab.log.sim_log import write_sim_log
from twiplab.progress import working
from twiplab.sim import simulate


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("sim", help="simulate the closed loop (nonlinear plant, RK4) and write an MCAP log")
    p.add_argument("experiment", help="experiment YAML file")
    p.add_argument("-o", "--output", help="log file (default: a new runs/<name>_<date-time>[_N].mcap)")
    p.add_argument(
        "--view",
        choices=("off", "spawn", "connect", "serve", "save"),
        help="live Rerun view, overriding the experiment's view.mode: spawn a viewer (no display: save), "
        "connect to view.url, serve a web viewer on view.bind, save <log>.rrd, or off",
    )
    add_set_option(p)
    add_force_option(p)
    return p


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment, args.overrides)
    controller = make_controller(exp)  # design errors surface before anything is written
    if args.output:
        out = output_path(args.output, force=args.force, inputs=[args.experiment])
    else:
        out = default_log_path(exp.name)
    from twiplab.view.live import make_live_sink

    live = make_live_sink(exp.view, out, mode=args.view, recording_name=f"{exp.name} · {controller.kind}")
    t0 = time.perf_counter()
    with working(f"simulating {exp.simulation.duration_s:g} s"):
        result = simulate(exp, controller)
    try:
        write_sim_log(result, exp, out, extra_sinks=[live] if live else [])
        elapsed = time.perf_counter() - t0
    finally:
        if live is not None:
            live.close()  # waits for the view to take everything (e.g. the .rrd to be written)
    for t, severity, _code, text in result.events:
        print(f"{severity}: t = {t:.3f} s: {text}", file=sys.stderr)
    print(
        f"{exp.name}: {result.controller_kind} controller, {exp.simulation.duration_s:g} s "
        f"at {exp.controller.rate_hz:g} Hz, simulated in {elapsed:.3f} s "
        f"({exp.simulation.duration_s / elapsed:.0f}× real time)"
    )
    print(format_summary(result.summary))
    print(f"log: {out}")
    if live is not None:
        print(f"view: {live.target.describe()}")
    return 0
