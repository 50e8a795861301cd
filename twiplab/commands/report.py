"""``twiplab report run.mcap [more.mcap ...] -o DIR``: the paper's Figures 2-4 (PNG), summary.json and .md."""

from __future__ import annotations

import argparse
import sys

from twiplab.commands import add_force_option, add_window_options, check_window
from twiplab.errors import LogFormatError
from twiplab.log.paths import output_dir


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "report",
        help="write the paper's Figures 2-4 (PNG), summary.json and summary.md for one or more logs",
        description="Figures equivalent to the paper's Figure 2 (states x1..x4 with x_d), Figure 3 (errors "
        "e1..e4) and Figure 4 (torque u, PWM duty per wheel), with the reaching time t_r (first |σ| below "
        "analysis.sigma_threshold: the instant sliding starts) marked; summary.json / summary.md with the "
        "reaching time, settling time of θ (to analysis.settle_fraction of |θ(0)|), peak |θ|, peak and RMS "
        "|u|, the ultimate bound of ‖e‖ over the last second, chattering (sign changes of u per second, "
        "RMS Δu) and frames lost (/link/stats; 0 for simulations). Several logs are overlaid (legend: "
        "experiment name and controller), e.g. SMC against LQR, or simulation against hardware.",
    )
    p.add_argument("logs", nargs="+", help="MCAP logs (several are overlaid in one set of figures)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory (created)")
    add_window_options(p, "samples")
    add_force_option(p)
    return p


def run(args: argparse.Namespace) -> int:
    from twiplab.log import read_log, what_is_wrong
    from twiplab.log.edit import window_log

    window = check_window(args)
    from twiplab.report import FIGURES, run_from_log, write_report

    names = [*FIGURES, "summary.json", "summary.md"]
    out = output_dir(args.output, names, force=args.force, inputs=args.logs)
    topics = ["/twip/state", "/twip/control", "/twip/actuator", "/link/stats"]
    runs = []
    errors: list[str] = []  # one line per bad log; the others are still reported
    for path in args.logs:
        try:
            log = window_log(read_log(path, topics), *window)
            runs.append(run_from_log(log))
        except LogFormatError as exc:
            errors.append(str(exc))
            continue
        problem = what_is_wrong(log, topics)
        if problem:
            errors.append(f"{path}: {problem}; the report holds what precedes it")
    if not runs:
        for e in errors[:-1]:
            print(f"twiplab: error: {e}", file=sys.stderr)
        raise LogFormatError(errors[-1])
    paths = write_report(runs, out)
    for r in runs:
        for n in r.notes:
            print(f"note: {r.path}: {n}", file=sys.stderr)
        m = r.metrics

        def f(k: str, unit: str, m: dict = m) -> str:
            v = m.get(k)
            return "n/a" if v is None or v != v else f"{v:.4g}{unit}"

        lost = m.get("frames_lost")
        print(
            f"{r.label}: t_r {f('reaching_time_s', ' s')}, settling {f('settling_time_s', ' s')}, "
            f"peak |θ| {f('peak_abs_pitch_rad', ' rad')}, peak |u| {f('peak_abs_u_Nm', ' N·m')}, "
            f"frames lost {lost if lost is not None else 'n/a'}"
        )
    print(f"report: {', '.join(str(p) for p in paths.values())}")
    for e in errors:  # bad input: said once per file, exit code 2 (the report holds what could be read)
        print(f"twiplab: error: {e}", file=sys.stderr)
    return 2 if errors else 0
