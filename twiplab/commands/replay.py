"""``twiplab replay LOG.mcap --mode controller|plant|closed-loop``: a recorded session through this version.

* ``controller``: re-decode the raw frames, run this version's estimator and controller on the recorded
  Telemetry, compare with the recorded Commands (exit 1 if they differ and ``--expect-exact`` was given).
* ``plant``: drive the simulated board with the recorded Commands; RMS of simulated − recorded per sensor
  and estimated state, and when each first diverges beyond its threshold.
* ``closed-loop``: re-run the recorded experiment in simulation from its recorded initial state with
  ``--set`` overrides; a new log and a comparison (``--report DIR``: the report's overlay figures).
* ``--check replay/NAME.yaml``: run the modes a reference recording's YAML names and check its expectations
  (what ``pytest`` does for every file in ``replay/``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from twiplab.analysis import json_safe
from twiplab.commands import add_force_option, add_set_option, add_window_options, check_window
from twiplab.errors import LogFormatError, TwiplabError
from twiplab.log.paths import derived_path, output_dir, output_path
from twiplab.progress import working


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "replay",
        help="feed a recorded session back through this version's estimator, controller or plant model",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "log", nargs="?", help="MCAP log of `twiplab run` (closed-loop also takes `twiplab sim` logs)"
    )
    p.add_argument("--mode", choices=("controller", "plant", "closed-loop"), default="controller")
    p.add_argument("-o", "--output", help="closed-loop: the new log (default: a new <log>.replay[_N].mcap)")
    p.add_argument("--report", metavar="DIR", help="closed-loop: write the overlay report (figures 2-4) here")
    p.add_argument(
        "--horizon",
        type=float,
        metavar="S",
        help="plant: re-anchor the simulated state on the recorded estimate every S seconds "
        "(default: free run)",
    )
    p.add_argument(
        "--threshold",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="plant: divergence threshold for a quantity, e.g. pitch_rad=0.02 (repeatable)",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument(
        "--expect-exact", action="store_true", help="controller: exit 1 unless the replay matches exactly"
    )
    p.add_argument(
        "--check", metavar="YAML", help="check a reference recording's expectations (replay/*.yaml)"
    )
    add_set_option(p)
    add_window_options(p, "samples")
    add_force_option(p)
    return p


def _thresholds(items: list[str]) -> dict[str, float]:
    from twiplab.replay import DEFAULT_THRESHOLDS

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in DEFAULT_THRESHOLDS:
            raise TwiplabError(
                f"--threshold {item}: expected NAME=VALUE with NAME one of {', '.join(DEFAULT_THRESHOLDS)}"
            )
        try:
            out[name] = float(value)
        except ValueError:
            raise TwiplabError(f"--threshold {item}: {value!r} is not a number") from None
    return out


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    return f"{v:.4g}" if math.isfinite(v) else str(v)


def _print_controller(res: Any) -> None:
    rec = res.recording
    print(f"{rec.path}: controller replay of {res.samples} samples ({rec.link_kind} link, "
          f"{res.recording.experiment.controller.type})")  # fmt: skip
    print(f"  {'quantity':<18} {'max |Δ|':>12} {'RMS Δ':>12}  first differing sample")
    for d in res.differences:
        first = "-" if d.first_index is None else f"#{d.first_index} (t = {d.first_t:.4f} s)"
        print(f"  {d.name:<18} {_fmt(d.max_abs):>12} {_fmt(d.rms):>12}  {first}")
    print("  result: " + ("identical: every Command reproduced exactly" if res.exact else "DIFFERS"))
    print(f"  {rec.end_note}")


def _print_plant(res: Any) -> None:
    rec = res.recording
    how = f"re-anchored every {res.horizon_s:g} s" if res.horizon_s else "free run"
    x0 = ", ".join(f"{v:.4g}" for v in res.x0)
    print(f"{rec.path}: plant replay of {res.samples} samples ({how}) from x0 = [{x0}]")
    print(f"  {'quantity':<24} {'RMS':>10} {'max |Δ|':>10} {'threshold':>10}  diverges at")
    for d in res.differences:
        when = "-" if d.first_t is None else f"{d.first_t:.3f} s"
        print(f"  {d.name:<24} {_fmt(d.rms):>10} {_fmt(d.max_abs):>10} {_fmt(d.threshold):>10}  {when}")
    for note in res.notes:
        print(f"  note: {note}")
    print(f"  {rec.end_note}")


def _print_closed_loop(res: Any) -> None:
    with_ = f" with {', '.join(res.overrides)}" if res.overrides else ""
    print(f"{res.recording_path}: re-run in simulation{with_} -> {res.output} ({res.message})")
    rows = (
        ("reaching_time_s", "reaching time t_r [s]"),
        ("settling_time_s", "settling time of θ [s]"),
        ("peak_abs_pitch_rad", "peak |θ| [rad]"),
        ("peak_abs_u_Nm", "peak |u| [N·m]"),
        ("rms_u_Nm", "RMS u [N·m]"),
        ("ultimate_bound_error_norm", "max ‖e‖, last 1 s"),
        ("u_sign_changes_per_s", "sign changes of u [1/s]"),
        ("frames_lost", "frames lost"),
    )
    print(f"  {'':<28} {'recorded':>12} {'replayed':>12}")
    for key, label in rows:
        a, b = res.recorded_metrics.get(key), res.replayed_metrics.get(key)
        fa = "n/a" if a is None or a != a else _fmt(float(a))
        fb = "n/a" if b is None or b != b else _fmt(float(b))
        print(f"  {label:<28} {fa:>12} {fb:>12}")
    for d in res.differences:
        print(f"  RMS replayed − recorded {d.name}: {_fmt(d.rms)} {d.unit}")
    if res.report:
        print(f"  report: {', '.join(str(v) for v in res.report.values())}")


def run(args: argparse.Namespace) -> int:
    start, end = check_window(args)
    if (start is None and end is None) or not args.log or args.check:
        return _run(args)
    if start is not None and args.mode != "closed-loop":
        raise TwiplabError(
            f"--start: {args.mode} replay starts at the recorded handshake; give only --end "
            "(or --mode closed-loop, which re-runs from the recorded state at --start)"
        )
    # a window: replay a trimmed copy of the session (closed-loop: from the recorded state at --start)
    import tempfile

    from twiplab.log.edit import trim

    if args.mode == "closed-loop" and not args.output:
        args.output, args.force = str(derived_path(args.log, ".replay.mcap")), True
    with tempfile.TemporaryDirectory() as d:
        part = Path(d) / Path(args.log).name
        trim(args.log, part, start_s=start, end_s=end)
        args.log = str(part)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from twiplab import replay as r

    if args.check:
        failures, results = r.run_check(Path(args.check))
        if args.json:
            print(json.dumps(json_safe({"failures": failures, "results": results})))
        for f in failures:
            print(f"{args.check}: {f}")
        if not failures:
            print(f"{args.check}: all expectations hold ({', '.join(k for k in results)})")
        return 1 if failures else 0
    if not args.log:
        raise TwiplabError("replay: give a LOG (or --check replay/NAME.yaml)")
    if args.mode == "closed-loop":
        if args.report:
            from twiplab.report import FIGURES

            names = [*FIGURES, "summary.json", "summary.md"]
            output_dir(args.report, names, force=args.force, inputs=[args.log])
        out = (
            output_path(args.output, force=args.force, inputs=[args.log])
            if args.output
            else derived_path(args.log, ".replay.mcap")
        )
        with working("closed-loop replay"):
            res: Any = r.replay_closed_loop(args.log, args.overrides, out, report_dir=args.report)
        if args.json:
            print(json.dumps(json_safe(res.to_json())))
        else:
            _print_closed_loop(res)
        return 0
    if args.mode == "controller":
        res = r.replay_controller_log(args.log, args.overrides)
        if args.json:
            print(json.dumps(json_safe(res.to_json())))
        else:
            _print_controller(res)
        _bad_input(res.recording)  # a damaged file: the replay of what it holds is printed, then exit 2
        return 1 if args.expect_exact and not res.exact else 0
    rec = r.load_recording(args.log)
    if args.overrides:
        raise TwiplabError("--set applies to --mode controller and closed-loop, not plant")
    res = r.replay_plant(rec, horizon_s=args.horizon, thresholds=_thresholds(args.threshold))
    if args.json:
        print(json.dumps(json_safe(res.to_json())))
    else:
        _print_plant(res)
    _bad_input(rec)
    return 0


def _bad_input(rec: Any) -> None:
    """The one rule for a damaged log: what it holds was used and shown; one line naming it, exit 2."""
    if not rec.log.complete or rec.log.damage:
        raise LogFormatError(f"{rec.path}: {rec.end_note}")
