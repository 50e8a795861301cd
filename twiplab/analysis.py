"""Performance figures of a run, computed from sampled arrays (shared by ``sim``, ``run`` and ``report``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

FALLEN_PITCH_RAD = math.pi / 2  # |θ| beyond this: the robot fell


def is_balanced(peak_abs_pitch_rad: Any, final_pitch_rad: Any, balanced_pitch_rad: float | Any) -> Any:
    """Balanced: |θ| never beyond π/2 (the peak over the run) and |θ(end)| below ``balanced_pitch_rad``
    (``analysis.balanced_pitch_rad``). NaN (a diverged run) is not balanced. On floats or arrays of runs."""
    return (np.asarray(peak_abs_pitch_rad) <= FALLEN_PITCH_RAD) & (
        np.abs(np.asarray(final_pitch_rad)) < balanced_pitch_rad
    )


def reaching_time(t: np.ndarray, sigma: np.ndarray, threshold: float) -> float:
    """First time |σ| falls below ``threshold`` (NaN if never, or if σ is not defined)."""
    ok = np.isfinite(sigma)
    if not ok.any():
        return math.nan
    idx = np.flatnonzero(ok & (np.abs(sigma) < threshold))
    return float(t[idx[0]]) if idx.size else math.nan


def settling_time(t: np.ndarray, y: np.ndarray, fraction: float = 0.02) -> float:
    """First time after which |y| stays within ``fraction``·|y(0)| (NaN if it never settles)."""
    if y.size == 0:
        return math.nan
    band = fraction * abs(float(y[0]))
    if band == 0.0:
        band = fraction
    outside = np.flatnonzero(np.abs(y) > band)
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < t.size else math.nan


def ultimate_bound(t: np.ndarray, e: np.ndarray, window_s: float = 1.0) -> float:
    """max ‖e‖ over the last ``window_s`` of the run."""
    if t.size == 0:
        return math.nan
    sel = t >= t[-1] - window_s
    return float(np.max(np.linalg.norm(e[sel], axis=1)))


def chattering(t: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """(sign changes of u per second, RMS of Δu between samples)."""
    if u.size < 2:
        return math.nan, math.nan
    s = np.sign(u)
    s = s[s != 0]
    changes = int(np.count_nonzero(np.diff(s))) if s.size > 1 else 0
    duration = float(t[-1] - t[0]) or 1.0
    return changes / duration, float(np.sqrt(np.mean(np.diff(u) ** 2)))


def summarise(
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    sigma: np.ndarray,
    x_d: np.ndarray | None = None,
    *,
    sigma_threshold: float = 0.05,
    settle_fraction: float = 0.02,
    balanced_pitch_rad: float = 0.05,
    x_final: np.ndarray | None = None,
) -> dict[str, Any]:
    """The figures every command prints and ``summary.json`` holds (SI units, names carry the unit).
    ``x_final``: the state after the last sample (default: the last sample), judged for ``balanced``."""
    x_d = np.zeros(4) if x_d is None else np.asarray(x_d, dtype=float)
    e = x - x_d
    changes, rms_du = chattering(t, u)
    peak_pitch = float(np.max(np.abs(x[:, 2]))) if t.size else math.nan
    final_pitch = float(x_final[2] if x_final is not None else x[-1, 2]) if t.size else math.nan
    return {
        "balanced": bool(is_balanced(max(peak_pitch, abs(final_pitch)), final_pitch, balanced_pitch_rad)),
        "balanced_pitch_rad": balanced_pitch_rad,
        "duration_s": float(t[-1] - t[0]) if t.size else 0.0,
        "samples": int(t.size),
        "reaching_time_s": reaching_time(t, sigma, sigma_threshold),
        "sigma_threshold": sigma_threshold,
        "settling_time_s": settling_time(t, x[:, 2], settle_fraction),
        "settle_fraction": settle_fraction,
        "peak_abs_pitch_rad": peak_pitch,
        "peak_abs_u_Nm": float(np.max(np.abs(u))) if t.size else math.nan,
        "rms_u_Nm": float(np.sqrt(np.mean(u**2))) if t.size else math.nan,
        "final_state_norm": float(np.linalg.norm(x[-1])) if t.size else math.nan,
        "ultimate_bound_error_norm": ultimate_bound(t, e),
        "u_sign_changes_per_s": changes,
        "rms_delta_u_Nm": rms_du,
    }


def format_summary(summary: dict[str, Any]) -> str:
    def f(v: Any, unit: str = "", digits: int = 4) -> str:
        if isinstance(v, float):
            return "n/a" if math.isnan(v) else f"{v:.{digits}g}{unit}"
        return f"{v}{unit}"

    lines = []
    if "balanced" in summary:
        within = f(summary["balanced_pitch_rad"], " rad")
        verdict = "yes" if summary["balanced"] else "no"
        lines.append(f"  balanced (|θ| never beyond π/2, |θ(end)| < {within}): {verdict}")
    lines += [
        f"  reaching time of σ (|σ| < {summary['sigma_threshold']:g}): {f(summary['reaching_time_s'], ' s')}",
        f"  settling time of θ ({summary['settle_fraction'] * 100:g}% band):  "
        f"{f(summary['settling_time_s'], ' s')}",
        f"  peak |θ|:                          {f(summary['peak_abs_pitch_rad'], ' rad')}",
        f"  peak |u|:                          {f(summary['peak_abs_u_Nm'], ' N·m')}",
        f"  final ‖x‖:                         {f(summary['final_state_norm'])}",
        f"  ultimate bound ‖e‖ (last 1 s):     {f(summary['ultimate_bound_error_norm'])}",
        f"  chattering: {f(summary['u_sign_changes_per_s'], ' sign changes/s')}, "
        f"RMS Δu {f(summary['rms_delta_u_Nm'], ' N·m')}",
    ]
    for k in ("missing_samples", "sequence_gaps", "frames_lost", "disturbance_bound_exceeded_samples"):
        if k in summary:
            lines.append(f"  {k.replace('_', ' ')}: {summary[k]}")
    return "\n".join(lines)


def json_safe(obj: Any) -> Any:
    """NaN and ±inf become null (strict JSON); numpy scalars become Python numbers."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
