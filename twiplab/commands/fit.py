"""``twiplab fit LOG.mcap [LOG2.mcap ...]``: motor and friction parameters fitted to device recordings.

The numerics are :mod:`twiplab.fit` (method, identifiability, intervals). This module reads the logs, takes
the fixed parameters from the experiment recorded in the first log (or ``--experiment``), prints a table
(or ``--json``) and, with ``-o``, writes that experiment with the fitted values substituted.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
from pathlib import Path
from typing import Any

import yaml

from twiplab import __version__
from twiplab.commands import add_force_option, add_set_option, output_path
from twiplab.config import (
    Experiment,
    experiment_from_data,
    experiment_from_log_metadata,
    load_experiment,
    load_experiment_text,
)
from twiplab.config.roundtrip import edit_experiment_text
from twiplab.config.template import differences
from twiplab.errors import ConfigError, LogFormatError, TwiplabError
from twiplab.fit import (
    FitOptions,
    FitParameter,
    FitResult,
    fit_recordings,
    fitted_experiment_data,
    recording_from_log,
)
from twiplab.log import Log, read_log
from twiplab.log.paths import write_text_atomically

_TOPICS = ("/wire/telemetry", "/wire/device_info", "/twip/state")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "fit",
        help="fit motor constants and friction (optionally L, J_θp) to device recordings",
        description="Least-squares system identification on recordings of `twiplab run`: the stall torque "
        "and back-EMF damping of the drive motors, a Coulomb joint friction and a viscous ground friction "
        "(and with --geometry L and J_θp), with 95 % confidence intervals. Several recordings are fitted "
        "together. -o writes the recorded experiment with the fitted values.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="device recording(s) of twiplab run")
    p.add_argument("-o", "--output", metavar="FITTED.yaml", help="write an experiment file with the fit")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    p.add_argument("--geometry", action="store_true", help="also estimate L and J_θp (plant.params)")
    p.add_argument(
        "--experiment",
        metavar="FILE",
        help="take the fixed parameters (and the base of -o) from this experiment file instead of the "
        "experiment recorded in the first log",
    )
    d = FitOptions()
    p.add_argument(
        "--window",
        type=float,
        default=d.window_s,
        metavar="S",
        help=f"Savitzky-Golay window of the acceleration filter (default {d.window_s:g} s)",
    )
    p.add_argument(
        "--rate-window",
        type=float,
        default=d.rate_window_s,
        metavar="S",
        help=f"Savitzky-Golay window of the smooth rate reconstruction (default {d.rate_window_s:g} s)",
    )
    p.add_argument(
        "--coulomb-width",
        type=float,
        default=d.coulomb_width_rad_s,
        metavar="RAD_S",
        help=f"ω_s of the Coulomb law τ_B = −f_B·tanh(ω_rel/ω_s) (default {d.coulomb_width_rad_s:g} rad/s)",
    )
    p.add_argument(
        "--no-battery", action="store_true", help="ignore the logged battery voltage (use supply_voltage_V)"
    )
    add_set_option(p)
    add_force_option(p)
    return p


def _read(path: str) -> Log:
    try:
        return read_log(path, topics=_TOPICS)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _recorded_experiment(log: Log, path: str, overrides: list[str]) -> Experiment:
    meta = log.metadata.get("twiplab.experiment", {})
    if not meta.get("resolved"):
        raise LogFormatError(
            f"{path}: no experiment recorded in this log (metadata twiplab.experiment); "
            "pass --experiment FILE"
        )
    try:
        return experiment_from_log_metadata(meta, f"{path} (recorded experiment)", overrides)
    except ConfigError as exc:
        if exc.source.startswith("--set"):
            raise
        raise ConfigError(
            exc.source, exc.key, f"{exc.problem} (a log of another twiplab version? pass --experiment FILE)"
        ) from None


def run(args: argparse.Namespace) -> int:
    for name, value, unit in (
        ("--window", args.window, "s"),
        ("--rate-window", args.rate_window, "s"),
        ("--coulomb-width", args.coulomb_width, "rad/s"),
    ):
        if not (math.isfinite(value) and value > 0):
            raise TwiplabError(f"{name} must be positive ({unit}), got {value:g}")
    out = (
        output_path(args.output, force=args.force, inputs=[*args.logs, args.experiment])
        if args.output
        else None
    )
    logs = [_read(path) for path in args.logs]
    recordings = [recording_from_log(log, path) for log, path in zip(logs, args.logs, strict=True)]
    if args.experiment:
        exp = load_experiment(args.experiment, args.overrides)
        resolved = exp.resolved()
        base = str(args.experiment)
    else:
        exp = _recorded_experiment(logs[0], args.logs[0], args.overrides)
        resolved = exp.resolved()
        base = f"{args.logs[0]} (recorded experiment)"
        first = logs[0].experiment()
        for log, path in zip(logs[1:], args.logs[1:], strict=True):
            other = log.experiment()
            if other and (
                other.get("motor") != first.get("motor")
                or other.get("plant", {}).get("params") != first.get("plant", {}).get("params")
            ):
                print(
                    f"twiplab: warning: {path}: its experiment's plant.params or motor differ from "
                    f"{args.logs[0]}'s; the fit uses {args.logs[0]}'s fixed values",
                    file=sys.stderr,
                )
    options = FitOptions(
        geometry=args.geometry,
        window_s=args.window,
        rate_window_s=args.rate_window,
        coulomb_width_rad_s=args.coulomb_width,
        use_battery=not args.no_battery,
    )
    result = fit_recordings(recordings, exp, options)
    names = ", ".join(args.logs)
    written = None
    if out is not None:
        if "motor.torque_constant_Nm_per_A" not in result.derived:
            raise TwiplabError(
                f"{out}: not written: the fitted motor is not physical ({'; '.join(result.warnings)})"
            )
        written = _write_experiment(out, exp, resolved, result, names)
    for w in result.warnings:
        print(f"twiplab: warning: {w}", file=sys.stderr)
    if args.json:
        doc: dict[str, Any] = {
            "logs": list(args.logs),
            "experiment": base,
            "options": {
                "geometry": options.geometry,
                "window_s": options.window_s,
                "rate_window_s": options.rate_window_s,
                "coulomb_width_rad_s": options.coulomb_width_rad_s,
                "use_battery": options.use_battery,
            },
            **result.as_dict(),
            "output": str(written) if written else None,
        }
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print(format_result(result, names, base, options, exp))
        if written is not None:
            print(f"wrote {written}")
    return 0


# -- output -------------------------------------------------------------------------------------------


def _g(v: float, digits: int = 4) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:.{digits}g}"


def _row(q: FitParameter) -> list[str]:
    change = q.relative_change
    return [
        q.label,
        _g(q.estimate),
        f"±{_g(q.ci95, 2)}",
        f"±{100 * q.relative_ci:.1f} %" if math.isfinite(q.relative_ci) else "n/a",
        _g(q.experiment),
        f"{100 * change:+.1f} %" if math.isfinite(change) else "n/a",
        q.unit,
    ]


def format_result(result: FitResult, names: str, base: str, options: FitOptions, exp: Experiment) -> str:
    """The human-readable table."""
    bat = f", battery {result.battery_V:.2f} V" if math.isfinite(result.battery_V) else ""
    lines = [
        f"fit of {names}: {result.duration_s:.2f} s in {result.segments} segment"
        f"{'s' if result.segments != 1 else ''}, {result.samples} samples{bat}",
        f"fixed values from {base}; windows {options.window_s:g} s (accelerations), "
        f"{options.rate_window_s:g} s (rates); Coulomb width {options.coulomb_width_rad_s:g} rad/s",
        "",
    ]
    header = ["parameter", "estimate", "± 95 %", "relative", "experiment", "change", "unit"]
    rows = [header] + [_row(q) for q in result.parameters]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    for r in rows:
        lines.append(
            "  ".join(
                c.ljust(w) if i in (0, 6) else c.rjust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            ).rstrip()
        )
    offsets = [q.estimate for q in result.nuisance if q.name.startswith("pitch_offset")]
    if offsets:
        lo, hi = min(offsets) * 1e3, max(offsets) * 1e3
        span = f"{lo:+.2f} mrad" if len(offsets) == 1 else f"{lo:+.2f} .. {hi:+.2f} mrad over the segments"
        lines.append(f"pitch offset δθ (estimator / centre of gravity, not written): {span}")
    lines.append("")
    motor = exp.motor_params().to_dict()
    lines.append("written with -o:")
    for key, value in result.derived.items():
        name = key.rsplit(".", 1)[-1]
        before = motor[name] if key.startswith("motor.") else getattr(exp.plant.params, name)
        lines.append(f"  {key} = {_g(value, 6)}   (experiment {_g(float(before), 6)})")
    for key, text in result.disturbance.items():
        lines.append(f"  disturbance.{key} = {text}")
    rms = result.residual_rms
    lines.append(
        f"residual RMS: wheel {rms['wheel']:.3g} rad/s², pitch {rms['pitch']:.3g} rad/s²; "
        f"condition number {result.condition_number:.3g}"
    )
    return "\n".join(lines)


def _fitted_text(exp: Experiment, data: dict[str, Any], out: Path) -> str:
    """The source experiment's text with only what differs set (its comments kept); without a text that
    loads, every setting."""
    wanted = experiment_from_data(copy.deepcopy(data), str(out))
    if exp.text:
        try:
            base = load_experiment_text(exp.text, exp.source)
        except ConfigError:
            base = None
        if base is not None:
            text = edit_experiment_text(exp.text, differences(wanted, base))
            if load_experiment_text(text, str(out)).resolved() == wanted.resolved():
                return text
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


def _write_experiment(
    out: Path, exp: Experiment, resolved: dict[str, Any], result: FitResult, names: str
) -> Path:
    data = fitted_experiment_data(resolved, result, names)
    header = [
        f"# Written by `twiplab fit` (twiplab {__version__}) from {names}.",
        "# The source experiment with the fitted values substituted (everything else as it was):",
    ]
    for q in result.parameters:
        header.append(f"#   {q.name} = {q.estimate:.6g} ± {q.ci95:.2g} {q.unit} (95 %) -> {q.written_as}")
    header += [
        "# motor.torque_constant_Nm_per_A and motor.back_emf_V_s_per_rad reproduce a and b with the",
        "# unchanged supply_voltage_V, gear_ratio, armature_resistance_ohm and gearbox_efficiency;",
        "# disturbance.tau_B and tau_W are the fitted friction (they replace the recorded disturbances).",
    ]
    text = "\n".join(header) + "\n" + _fitted_text(exp, data, out)
    load_experiment_text(text, str(out))  # what is written loads (a failure here is a bug, not the user's)
    write_text_atomically(out, text)
    return out
