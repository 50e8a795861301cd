"""``twiplab sweep report DIR``: robustness maps from a sweep's results table.

* a heat map of the fraction of balanced runs over two axes (the other axes aggregated: the fraction over
  them, and the worst case, i.e. whether all balanced), one panel per controller when ``controller.type``
  is an axis (SMC, LQR, PID side by side);
* the critical value along the x axis: for each y value, the smallest x at which a run is not balanced;
* ``summary.md``: runs, balanced fraction and the region of attraction (the critical values) per
  controller.

Random axes (uniform, normal, Latin hypercube draws) are binned into 10 intervals.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from twiplab.sweep.run import SweepError, read_results

CONTROLLER_AXIS = "controller.type"


def _levels(values: list[Any], random: bool) -> tuple[list[Any], np.ndarray]:
    """The distinct values of an axis (numbers sorted, None first as 'none'), and each row's level; a
    random axis's draws in 10 bins (their centres)."""
    numeric = [
        v for v in values if isinstance(v, int | float) and not (isinstance(v, float) and math.isnan(v))
    ]
    if random and numeric and len(numeric) == len(values):
        edges = np.linspace(min(numeric), max(numeric), 11)
        idx = np.clip(np.searchsorted(edges, numeric, side="right") - 1, 0, 9)
        return [float(0.5 * (edges[i] + edges[i + 1])) for i in range(10)], idx
    keyed = sorted({_key(v) for v in values})
    order = {k: i for i, k in enumerate(keyed)}
    return [k[1] for k in keyed], np.array([order[_key(v)] for v in values])


def _key(v: Any) -> tuple[int, Any]:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return (0, None)
    if isinstance(v, int | float):
        return (1, float(v))
    return (2, str(v))


def _label(v: Any) -> str:
    if v is None:
        return "none"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _stopped_note(stopped_by: list[Any]) -> list[str]:
    """A line on the runs an undefined expression stopped early (they count as not balanced)."""
    stopped = [v for v in stopped_by if v]
    if not stopped:
        return []
    runs = f"{len(stopped)} run{'s' * (len(stopped) != 1)}"
    return [f"{runs} stopped early where an expression was undefined (column `stopped_by`; counted as "
            f"not balanced), the first: {stopped[0]}", ""]  # fmt: skip


def _balanced_pitch_rad(meta: dict[str, Any]) -> float:
    """The base experiment's analysis.balanced_pitch_rad (a sweep of an older version: its own key)."""
    base = meta.get("base_experiment", {}).get("analysis", {}).get("balanced_pitch_rad")
    return float(base if base is not None else meta.get("sweep", {}).get("balanced_pitch_rad", 0.05))


def write_sweep_report(out: Path, *, x_axis: str | None = None, y_axis: str | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table, meta = read_results(out)
    axes = [c for c in meta.get("columns", []) if c != CONTROLLER_AXIS]
    if not axes:
        raise SweepError(f"{out}: the sweep has no axis to map (only {CONTROLLER_AXIS})")
    x_axis = x_axis or axes[0]
    y_axis = y_axis or (axes[1] if len(axes) > 1 else None)
    for name in (x_axis, y_axis):
        if name is not None and name not in table.column_names:
            raise SweepError(
                f"{out}: no axis {name!r} in this sweep (axes: {', '.join(meta.get('columns', []))})"
            )
    cols = {name: table.column(name).to_pylist() for name in table.column_names}
    balanced = np.array(cols["balanced"], dtype=bool)
    ctrl_values = cols.get(CONTROLLER_AXIS, ["(base)"] * len(balanced))
    controllers = sorted(
        {str(v) for v in ctrl_values},
        key=lambda c: ("smc", "lqr", "pid").index(c) if c in ("smc", "lqr", "pid") else 9,
    )
    drawn = {a.get("name") or a["key"] for a in meta.get("sweep", {}).get("axes", [])
             if any(a.get(d) is not None for d in ("uniform", "normal", "latin"))}  # fmt: skip
    xs, xi = _levels(cols[x_axis], x_axis in drawn)
    ys, yi = (
        _levels(cols[y_axis], y_axis in drawn) if y_axis else (["all"], np.zeros(len(balanced), dtype=int))
    )
    fig, panels = plt.subplots(1, len(controllers), figsize=(4.2 * len(controllers) + 1, 3.6), squeeze=False)
    summary = [f"# Sweep {meta.get('sweep', {}).get('name') or meta.get('source', out)}", "",
               f"{len(balanced)} runs; balanced: |θ| never beyond π/2 and |θ(end)| below "
               f"{_balanced_pitch_rad(meta):g} rad (analysis.balanced_pitch_rad).", "",
               *_stopped_note(cols.get("stopped_by", [])),
               f"| controller | runs | balanced | critical {x_axis} (first not balanced) per {y_axis} |",
               "|---|---|---|---|"]  # fmt: skip
    critical_lines = []
    for c, ax in zip(controllers, panels[0], strict=True):
        sel = np.array([str(v) == c for v in ctrl_values])
        frac = np.full((len(ys), len(xs)), np.nan)
        for j in range(len(ys)):
            for i in range(len(xs)):
                cell = sel & (xi == i) & (yi == j)
                if cell.any():
                    frac[j, i] = balanced[cell].mean()
        im = ax.imshow(frac, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="RdYlGn")
        ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=90, fontsize=7)
        ax.set_yticks(range(len(ys)), [_label(v) for v in ys], fontsize=8)
        ax.set_xlabel(x_axis)
        if ax is panels[0][0]:
            ax.set_ylabel(y_axis or "")
        ax.set_title(f"{c}: fraction balanced")
        crit = []
        for j in range(len(ys)):
            row = frac[j]
            bad = np.flatnonzero(np.isfinite(row) & (row < 1.0))
            value = xs[bad[0]] if len(bad) else None
            crit.append(value)
            if len(bad):
                ax.plot([bad[0] - 0.5, bad[0] - 0.5], [j - 0.5, j + 0.5], color="k", linewidth=2)
        critical_lines.append((c, crit))
        text = ", ".join(f"{_label(y)}: {_label(v) if v is not None else 'none (all balanced)'}"
                         for y, v in zip(ys, crit, strict=True))  # fmt: skip
        summary.append(f"| {c} | {int(sel.sum())} | {balanced[sel].mean():.1%} | {text} |")
    fig.colorbar(im, ax=panels[0].tolist(), shrink=0.8)
    fig.suptitle("Region of attraction (black bar: the critical value along x)", fontsize=10)
    files = [out / "robustness_map.png", out / "robustness_map.pdf"]
    for f in files:
        fig.savefig(f, dpi=120, bbox_inches="tight")
    plt.close(fig)
    if y_axis is not None and any(any(isinstance(v, float) for v in crit) for _, crit in critical_lines):
        fig2, ax2 = plt.subplots(figsize=(5.5, 3.6))
        for c, crit in critical_lines:
            pts = [(j, v) for j, v in enumerate(crit) if isinstance(v, float)]
            if pts:
                ax2.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=c)
        ax2.set_xticks(range(len(ys)), [_label(v) for v in ys])
        ax2.set_xlabel(y_axis)
        ax2.set_ylabel(f"critical {x_axis}")
        ax2.legend()
        for ext in ("png", "pdf"):
            f = out / f"critical_value.{ext}"
            fig2.savefig(f, dpi=120, bbox_inches="tight")
            files.append(f)
        plt.close(fig2)
    md = out / "summary.md"
    images = [f"![{f.stem}]({f.name})" for f in files if f.suffix == ".png"]
    md.write_text("\n".join([*summary, "", *images, ""]), encoding="utf-8")
    return [*files, md]
