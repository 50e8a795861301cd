"""``twiplab report run.mcap [more.mcap ...] -o DIR``: the paper's Figures 2-4 and σ, summary.json, .md."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from twiplab.commands import add_force_option, seconds
from twiplab.errors import LogFormatError, TwiplabError
from twiplab.log.paths import output_dir
from twiplab.report import FIGURE_KEYS, FORMATS


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "report",
        help="write the paper's Figures 2-4 (PNG, PDF or SVG), summary.json and summary.md of logs",
        description="Figures equivalent to the paper's Figure 2 (states x1..x4 with x_d), Figure 3 (errors "
        "e1..e4) and Figure 4 (torque u, PWM duty per wheel), with the reaching time t_r (first |σ| below "
        "analysis.sigma_threshold: the instant sliding starts) marked; summary.json / summary.md with the "
        "reaching time, settling time of θ (to analysis.settle_fraction of |θ(0)|), peak |θ|, peak and RMS "
        "|u|, the ultimate bound of ‖e‖ over the last second, chattering (sign changes of u per second, "
        "RMS Δu) and frames lost (/link/stats; 0 for simulations). Several logs are overlaid (legend: "
        "experiment name and controller), e.g. SMC against LQR, or simulation against hardware. A long log "
        "is drawn as the min/max envelope of each time bin with the bin mean as a line. "
        "Example: twiplab report runs/a.mcap runs/b.mcap -o report --format pdf --figures 2,4,sigma "
        "--start 0 --end 10",
    )
    p.add_argument("logs", nargs="+", help="MCAP logs (several are overlaid in one set of figures)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument(
        "--format",
        choices=FORMATS,
        default="png",
        help="figure format (pdf and svg keep their text as text, for a paper; default png)",
    )
    p.add_argument("--dpi", type=_dpi, default=110.0, help="resolution of png figures (default 110)")
    p.add_argument(
        "--figures",
        type=_figures,
        default=("2", "3", "4"),
        metavar="LIST",
        help="which figures, comma-separated from 2, 3, 4, sigma (default 2,3,4)",
    )
    p.add_argument("--start", type=seconds, metavar="S", help="report from this experiment time on [s]")
    p.add_argument("--end", type=seconds, metavar="S", help="report up to this experiment time [s]")
    add_force_option(p)
    return p


def _dpi(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a number") from None
    if not (math.isfinite(v) and 10 <= v <= 2400):
        raise argparse.ArgumentTypeError(f"{text!r}: must be between 10 and 2400")
    return v


def _figures(text: str) -> tuple[str, ...]:
    keys = tuple(k.strip().lower() for k in text.split(",") if k.strip())
    bad = [k for k in keys if k not in FIGURE_KEYS]
    if not keys or bad:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a comma-separated list of {', '.join(FIGURE_KEYS)}"
        )
    return tuple(dict.fromkeys(keys))


def run(args: argparse.Namespace) -> int:
    from twiplab.log import read_log, what_is_wrong
    from twiplab.report import FIGURE_NAMES, FigureOptions, run_from_log, time_window, write_report

    out = Path(args.output)
    start, end = getattr(args, "start", None), getattr(args, "end", None)
    if start is not None and end is not None and end <= start:
        raise TwiplabError(f"--start {start:g} s, --end {end:g} s: the end must come after the start")
    names = [f"{FIGURE_NAMES[k]}.{args.format}" for k in args.figures] + ["summary.json", "summary.md"]
    output_dir(out, names, force=args.force, inputs=args.logs)  # no report file is ever replaced silently
    topics = ["/twip/state", "/twip/control", "/twip/actuator", "/link/stats"]
    runs = []
    errors: list[str] = []  # one line per bad log; the others are still reported
    for path in args.logs:
        try:
            log = read_log(path, topics)
            runs.append(run_from_log(time_window(log, start, end)))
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
    opts = FigureOptions(figures=args.figures, format=args.format, dpi=args.dpi)
    paths = write_report(runs, out, opts)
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
