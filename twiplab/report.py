"""``twiplab report``: the paper's Figures 2-4 for one or more logs, and their performance figures.

For every log (simulation or device) the report takes

* t and x = [Ψ_W, Ψ̇_W, θ_p, θ̇_p] from ``/twip/state`` (the state the controller acted on);
* e1..e4, σ and u (``u_applied_Nm``, the torque after saturation) from ``/twip/control``, matched to the
  state samples by log time;
* the PWM duty per wheel from ``/twip/actuator`` (−1..1, shown in %);
* x_d, the reaching threshold and the settling band from the experiment recorded in the log
  (``reference.x_d``, ``analysis.sigma_threshold``, ``analysis.settle_fraction``; defaults 0, 0.05, 2 %);
* frames lost: the last ``telemetry_lost`` of ``/link/stats`` (device runs), 0 for a simulation (nothing is
  sent over a link), n/a otherwise;

and writes ``fig2_states.png`` (x1..x4 with x_d), ``fig3_errors.png`` (e1..e4), ``fig4_control.png`` (u and
the duty per wheel), each with the reaching time t_r (first |σ| below the threshold: the instant sliding
starts) marked, plus ``summary.json`` and ``summary.md``. The figures come from
:func:`twiplab.analysis.summarise`, the same code ``twiplab sim`` and ``twiplab run`` print. Several logs are
overlaid, one colour each, labelled by experiment name and controller.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from twiplab.analysis import json_safe, summarise
from twiplab.errors import LogFormatError
from twiplab.log import Log, TopicData
from twiplab.quantities import (
    DUTY_LEFT,
    DUTY_RIGHT,
    ERROR_FIELDS,
    ERRORS,
    REFERENCE,
    SIGMA,
    STATE_FIELDS,
    STATES,
    U_APPLIED,
    Quantity,
    hex_colour,
)

STATE_AXES = tuple(q.label for q in STATES)
ERROR_AXES = tuple(q.label for q in ERRORS)
FIGURE_NAMES = {"2": "fig2_states", "3": "fig3_errors", "4": "fig4_control", "sigma": "fig_sigma"}
FIGURE_KEYS = tuple(FIGURE_NAMES)
FORMATS = ("png", "pdf", "svg")
FIGURES = tuple(f"{FIGURE_NAMES[k]}.png" for k in ("2", "3", "4"))  # the default set
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")
ENVELOPE_BINS = 1200  # a series with more samples than this is drawn as its min/max envelope per bin


@dataclass(frozen=True)
class FigureOptions:
    """What ``twiplab report`` draws: which figures (keys of :data:`FIGURE_NAMES`), in which format."""

    figures: tuple[str, ...] = ("2", "3", "4")
    format: str = "png"
    dpi: float = 110.0

    def file_name(self, key: str) -> str:
        return f"{FIGURE_NAMES[key]}.{self.format}"


@dataclass
class Run:
    """One log's series, aligned on the state's time stamps."""

    path: Path
    label: str
    name: str
    controller: str
    kind: str
    t: np.ndarray
    x: np.ndarray  # (N, 4)
    x_d: np.ndarray  # (4,)
    e: np.ndarray  # (N, 4) NaN where the controller did not log
    sigma: np.ndarray
    u: np.ndarray
    duty_left: np.ndarray
    duty_right: np.ndarray
    sigma_threshold: float = 0.05
    settle_fraction: float = 0.02
    balanced_pitch_rad: float = 0.05
    boundary_layer: float | None = None  # φ, when the switching is sat or tanh
    frames_lost: int | None = None
    notes: list[str] = field(default_factory=list)
    cut_short: str | None = None  # where a log cut short ends (in the summary with the notes)
    metrics: dict[str, Any] = field(default_factory=dict)

    def all_notes(self) -> list[str]:
        return [*self.notes, *([self.cut_short] if self.cut_short else [])]


def _matched(src_t: np.ndarray, dst_t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (at ``src_t``) at the times ``dst_t``; NaN where there is no sample at exactly that time."""
    out = np.full(dst_t.size, np.nan)
    if src_t.size == 0:
        return out
    idx = np.clip(np.searchsorted(src_t, dst_t), 0, src_t.size - 1)
    hit = src_t[idx] == dst_t
    out[hit] = np.asarray(values, dtype=np.float64)[idx[hit]]
    return out


def _experiment_time_s(data: TopicData) -> np.ndarray:
    """Each record's experiment time: its ``t_s`` field, else its log time."""
    if "t_s" in data.columns:
        return np.asarray(data.columns["t_s"], dtype=np.float64)
    return np.asarray(data.log_time_ns, dtype=np.float64) * 1e-9


def time_window(log: Log, start_s: float | None = None, end_s: float | None = None) -> Log:
    """``log`` with only the records whose experiment time lies in [start_s, end_s] (None: open)."""
    if start_s is None and end_s is None:
        return log
    lo = -math.inf if start_s is None else start_s
    hi = math.inf if end_s is None else end_s
    topics = {}
    for name, data in log.topics.items():
        t = _experiment_time_s(data)
        keep = (t >= lo) & (t <= hi)
        cols = {k: np.asarray(v)[keep] for k, v in data.columns.items()}
        topics[name] = replace(data, log_time_ns=np.asarray(data.log_time_ns)[keep], columns=cols)
    return replace(log, topics=topics)


def run_from_log(log: Log) -> Run:
    """The report's view of one log (raises LogFormatError if it has no ``/twip/state`` samples)."""
    state = log.topics.get("/twip/state")
    if state is None or len(state) == 0 or any(f not in state.columns for f in STATE_FIELDS):
        have = ", ".join(sorted(log.topics)) or "none"
        raise LogFormatError(f"{log.path}: no /twip/state samples to report on (topics: {have})")
    order = np.argsort(state.log_time_ns, kind="stable")
    t_ns = state.log_time_ns[order]
    t = t_ns * 1e-9
    x = np.column_stack([np.asarray(state[f], dtype=np.float64)[order] for f in STATE_FIELDS])
    exp = log.experiment()
    run_meta = log.metadata.get("twiplab.run", {})
    name = str(exp.get("name") or log.path.stem)
    controller = str(run_meta.get("controller") or (exp.get("controller") or {}).get("type") or "?")
    kind = str(run_meta.get("kind") or "")
    x_d = np.asarray((exp.get("reference") or {}).get("x_d") or (0.0, 0.0, 0.0, 0.0), dtype=np.float64)
    analysis = exp.get("analysis") or {}
    ctrl_cfg = exp.get("controller") or {}
    phi = ctrl_cfg.get("boundary_layer")
    boundary_layer = (
        float(phi)
        if ctrl_cfg.get("switching") in ("sat", "tanh")
        and isinstance(phi, int | float)
        and math.isfinite(phi)
        else None
    )
    notes: list[str] = []
    ctrl = log.topics.get("/twip/control")
    if ctrl is not None and len(ctrl):
        c_order = np.argsort(ctrl.log_time_ns, kind="stable")
        c_t = ctrl.log_time_ns[c_order]

        def col(n: str) -> np.ndarray:
            return (
                _matched(c_t, t_ns, np.asarray(ctrl[n])[c_order])
                if n in ctrl.columns
                else np.full(t.size, np.nan)
            )

        e = np.column_stack([col(f) for f in ERROR_FIELDS])
        sigma = col("sigma")
        u = col("u_applied_Nm")
    else:
        notes.append("no /twip/control: errors computed as x − x_d, no σ, no u")
        e = x - x_d
        sigma = np.full(t.size, np.nan)
        u = np.full(t.size, np.nan)
    if np.isnan(u).all():
        act = log.topics.get("/twip/actuator")
        if act is not None and "torque_total_Nm" in act.columns:
            u = _matched(act.log_time_ns, t_ns, act["torque_total_Nm"])
    act = log.topics.get("/twip/actuator")
    if act is not None and len(act) and "duty_left" in act.columns:
        a_order = np.argsort(act.log_time_ns, kind="stable")
        a_t = act.log_time_ns[a_order]
        duty_left = _matched(a_t, t_ns, np.asarray(act["duty_left"])[a_order])
        duty_right = _matched(a_t, t_ns, np.asarray(act["duty_right"])[a_order])
    else:
        duty_left = duty_right = np.full(t.size, np.nan)
    stats = log.topics.get("/link/stats")
    if stats is not None and len(stats) and "telemetry_lost" in stats.columns:
        frames_lost: int | None = int(np.asarray(stats["telemetry_lost"])[np.argmax(stats.log_time_ns)])
    elif kind == "sim":
        frames_lost = 0
    else:
        frames_lost = None
    cut_short = None
    if not log.complete:
        cut_short = f"log cut short ({log.problem or 'no footer'}): reported up to t = {t[-1]:.3f} s"
    r = Run(
        path=Path(log.path),
        label=f"{name} ({controller})",
        name=name,
        controller=controller,
        kind=kind,
        t=t,
        x=x,
        x_d=x_d,
        e=e,
        sigma=sigma,
        u=u,
        duty_left=duty_left,
        duty_right=duty_right,
        sigma_threshold=float(analysis.get("sigma_threshold", 0.05)),
        settle_fraction=float(analysis.get("settle_fraction", 0.02)),
        balanced_pitch_rad=float(analysis.get("balanced_pitch_rad", 0.05)),
        boundary_layer=boundary_layer,
        frames_lost=frames_lost,
        notes=notes,
        cut_short=cut_short,
    )
    r.metrics = metrics(r)
    return r


def metrics(r: Run) -> dict[str, Any]:
    """:func:`twiplab.analysis.summarise` over the samples where u is known, plus frames lost."""
    ok = np.isfinite(r.u)
    if ok.any():
        m = summarise(r.t[ok], r.x[ok], r.u[ok], r.sigma[ok], r.x_d,
                      sigma_threshold=r.sigma_threshold, settle_fraction=r.settle_fraction,
                      balanced_pitch_rad=r.balanced_pitch_rad)  # fmt: skip
    else:
        m = summarise(r.t, r.x, np.zeros(r.t.size), r.sigma, r.x_d,
                      sigma_threshold=r.sigma_threshold, settle_fraction=r.settle_fraction,
                      balanced_pitch_rad=r.balanced_pitch_rad)  # fmt: skip
        for k in ("peak_abs_u_Nm", "rms_u_Nm", "u_sign_changes_per_s", "rms_delta_u_Nm"):
            m[k] = math.nan
    # The settling time and peak |θ| use every state sample, with or without u.
    full = summarise(r.t, r.x, np.zeros(r.t.size), r.sigma, r.x_d,
                     sigma_threshold=r.sigma_threshold, settle_fraction=r.settle_fraction,
                      balanced_pitch_rad=r.balanced_pitch_rad)  # fmt: skip
    for k in ("duration_s", "samples", "settling_time_s", "peak_abs_pitch_rad", "ultimate_bound_error_norm",
              "reaching_time_s", "final_state_norm"):  # fmt: skip
        m[k] = full[k]
    m["frames_lost"] = r.frames_lost
    return m


# =========================================================================================================
# Figures
# =========================================================================================================


def _labels(runs: list[Run]) -> None:
    seen: dict[str, int] = {}
    for r in runs:
        seen[r.label] = seen.get(r.label, 0) + 1
    for r in runs:
        if seen[r.label] > 1:
            r.label = f"{r.label} — {r.path.stem}"


def _run_colours(runs: list[Run]) -> list[str]:
    return [_COLOURS[i % len(_COLOURS)] for i in range(len(runs))]


def _colours(runs: list[Run], q: Quantity) -> list[str]:
    """One run: the quantity's own colour (as in ``twiplab view``); several: one colour per run."""
    return [hex_colour(q.colour)] if len(runs) == 1 else _run_colours(runs)


def _mark_reaching(ax: Any, runs: list[Run], colours: list[str], text: bool) -> None:
    """A dotted line at each run's t_r; with ``text``, its label, one under the other (never on top)."""
    marks = [(r.metrics.get("reaching_time_s"), c) for r, c in zip(runs, colours, strict=True)]
    k = 0
    for tr, c in marks:
        if tr is None or not math.isfinite(tr):
            continue
        ax.axvline(tr, color=c, linestyle=":", linewidth=1.2)
        if text:
            ax.annotate(
                f"sliding starts\nt_r = {tr:.3f} s",
                xy=(tr, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(4, -4 - 24 * k),  # one label under the other, whatever the t_r
                textcoords="offset points",
                va="top",
                fontsize=7,
                color=c,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            )
            k += 1


def plot_series(ax: Any, t: np.ndarray, y: np.ndarray, bins: int = ENVELOPE_BINS, **style: Any) -> None:
    """``y`` over ``t``; a long series as its min/max envelope per time bin (a pale band) with the mean of
    each bin as a line, so the chattering's amplitude stays visible without a solid block of lines."""
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    if t.size <= bins:
        ax.plot(t, y, **style)
        return
    edges = np.linspace(t[0], t[-1], bins + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, bins - 1)
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
    lo = np.minimum.reduceat(y, starts)
    hi = np.maximum.reduceat(y, starts)
    mean = np.add.reduceat(y, starts) / np.diff(np.r_[starts, y.size])
    tc = t[starts]
    colour = style.get("color")
    ax.fill_between(tc, lo, hi, color=colour, alpha=0.3, linewidth=0, step="post")
    ax.plot(tc, mean, **style)


def _figure(n: int) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    rows = 2 if n == 4 else n
    cols = 2 if n == 4 else 1
    fig, axes = plt.subplots(rows, cols, figsize=(11, 7) if n == 4 else (9, 6.5), sharex=True, squeeze=False)
    return fig, axes.ravel()


def _finish(fig: Any, axes: Any, runs: list[Run], path: Path, title: str, opts: FigureOptions) -> None:
    import matplotlib.pyplot as plt

    for ax in axes:
        ax.grid(True, alpha=0.3)
    for ax in axes[-2:] if len(axes) == 4 else axes[-1:]:
        ax.set_xlabel("t [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:  # above the panels, in rows of at most two runs: long labels never run into each other
        fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 2), fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 0.965))  # fmt: skip
    rows = math.ceil(len(labels) / 2) if handles else 0
    fig.suptitle(title, fontsize=11, y=0.995)
    fig.tight_layout(rect=(0, 0, 1, 0.95 - 0.03 * rows))
    fig.savefig(path, dpi=opts.dpi, format=opts.format)
    plt.close(fig)


def _vector_text() -> None:
    """Text stays text in PDF and SVG (editable, searchable): TrueType fonts, no glyph paths."""
    import matplotlib

    matplotlib.rcParams["svg.fonttype"] = "none"
    matplotlib.rcParams["pdf.fonttype"] = 42
    matplotlib.rcParams["ps.fonttype"] = 42


def figure_states(runs: list[Run], path: Path, opts: FigureOptions = FigureOptions()) -> None:
    fig, axes = _figure(4)
    for i, ax in enumerate(axes):
        colours = _colours(runs, STATES[i])
        for r, c in zip(runs, colours, strict=True):
            plot_series(ax, r.t, r.x[:, i], color=c, linewidth=1.0, label=r.label)
        xd = {float(r.x_d[i]) for r in runs}
        for v in sorted(xd):
            ax.axhline(v, color=hex_colour(REFERENCE), linestyle="--", linewidth=0.8,
                       label="x_d" if i == 0 else None)  # fmt: skip
        _mark_reaching(ax, runs, colours, text=i == 2)
        ax.set_ylabel(STATE_AXES[i])
    _finish(fig, axes, runs, path, "Fig. 2 — system states (dashed: x_d; dotted: reaching time t_r)", opts)


def figure_errors(runs: list[Run], path: Path, opts: FigureOptions = FigureOptions()) -> None:
    fig, axes = _figure(4)
    for i, ax in enumerate(axes):
        colours = _colours(runs, ERRORS[i])
        for r, c in zip(runs, colours, strict=True):
            plot_series(ax, r.t, r.e[:, i], color=c, linewidth=1.0, label=r.label)
        ax.axhline(0.0, color=hex_colour(REFERENCE), linestyle="--", linewidth=0.8)
        _mark_reaching(ax, runs, colours, text=i == 2)
        ax.set_ylabel(ERROR_AXES[i])
    _finish(fig, axes, runs, path, "Fig. 3 — error system e = x − x_d (dotted: reaching time t_r)", opts)


def figure_control(runs: list[Run], path: Path, opts: FigureOptions = FigureOptions()) -> None:
    fig, axes = _figure(2)
    colours = _colours(runs, U_APPLIED) if len(runs) > 1 else ["#000000"]
    ax_u, ax_d = axes
    for r, c in zip(runs, colours, strict=True):
        plot_series(ax_u, r.t, r.u, color=c, linewidth=0.8, label=r.label)
    for k, r in enumerate(runs):
        if not np.isfinite(r.duty_left).any():
            continue
        one = len(runs) == 1
        left = hex_colour(DUTY_LEFT.colour) if one else _run_colours(runs)[k]
        right = hex_colour(DUTY_RIGHT.colour) if one else _run_colours(runs)[k]
        # left wide and solid underneath, right narrow and dashed on top: both visible where they agree
        plot_series(ax_d, r.t, 100.0 * r.duty_left, color=left, linewidth=2.2, alpha=0.55,
                    label=f"{r.label}: left" if not one else "left")  # fmt: skip
        plot_series(ax_d, r.t, 100.0 * r.duty_right, color=right, linewidth=0.9, linestyle="--",
                    label=f"{r.label}: right" if not one else "right")  # fmt: skip
    if not ax_d.lines:
        ax_d.text(0.5, 0.5, "no PWM duty in these logs", transform=ax_d.transAxes,
                  ha="center", va="center", fontsize=9, color="0.4")  # fmt: skip
    else:  # the key in the title: a legend would cover data or narrow the panels
        ax_d.set_title("wide, solid: left wheel; narrow, dashed: right wheel", fontsize=8, loc="right")
    for ax in axes:
        _mark_reaching(ax, runs, colours, text=ax is ax_u)
    ax_u.set_ylabel("u, total torque [N·m]")
    ax_d.set_ylabel("PWM duty at 12 V [%]")
    _finish(fig, axes, runs, path, "Fig. 4 — control (dotted: reaching time t_r)", opts)


def figure_sigma(runs: list[Run], path: Path, opts: FigureOptions = FigureOptions()) -> None:
    fig, axes = _figure(1)
    (ax,) = axes
    colours = _colours(runs, SIGMA)
    for r, c in zip(runs, colours, strict=True):
        plot_series(ax, r.t, r.sigma, color=c, linewidth=0.8, label=r.label)
    for phi in sorted({r.boundary_layer for r in runs if r.boundary_layer is not None}):
        for v in (phi, -phi):
            ax.axhline(v, color=hex_colour(REFERENCE), linestyle="--", linewidth=0.8)
    thresholds = sorted({r.sigma_threshold for r in runs})
    for v in thresholds:
        for s in (v, -v):
            ax.axhline(s, color=hex_colour(REFERENCE), linestyle=":", linewidth=0.8)
    _mark_reaching(ax, runs, colours, text=True)
    ax.set_ylabel(SIGMA.label + " (sliding variable, eq. 18)")
    band = "dashed: ±φ; " if any(r.boundary_layer is not None for r in runs) else ""
    _finish(fig, axes, runs, path, f"σ — {band}dotted: reaching threshold and t_r", opts)


_DRAW = {"2": figure_states, "3": figure_errors, "4": figure_control, "sigma": figure_sigma}


# =========================================================================================================
# The report
# =========================================================================================================

_ROWS = (
    ("reaching_time_s", "reaching time t_r (first |σ| < threshold)", "s"),
    ("sigma_threshold", "  reaching threshold on |σ|", ""),
    ("settling_time_s", "settling time of θ (2 % of |θ(0)|)", "s"),
    ("peak_abs_pitch_rad", "peak |θ|", "rad"),
    ("peak_abs_u_Nm", "peak |u|", "N·m"),
    ("rms_u_Nm", "RMS u", "N·m"),
    ("ultimate_bound_error_norm", "ultimate bound max ‖e‖, last 1 s", ""),
    ("u_sign_changes_per_s", "chattering: sign changes of u", "1/s"),
    ("rms_delta_u_Nm", "chattering: RMS Δu", "N·m"),
    ("frames_lost", "frames lost", ""),
    ("duration_s", "duration", "s"),
    ("samples", "samples", ""),
)


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _md(text: str) -> str:
    return text.replace("|", "\\|")  # a literal | inside a Markdown table cell


def summary_markdown(runs: list[Run], figures: list[str] | tuple[str, ...] = FIGURES) -> str:
    head = "| | " + " | ".join(_md(r.label) for r in runs) + " |"
    lines = ["# twiplab report", "", head, "|---|" + "---|" * len(runs)]
    for key, text, unit in _ROWS:
        label = (
            text.replace("2 %", f"{runs[0].settle_fraction * 100:g} %") if key == "settling_time_s" else text
        )
        cells = " | ".join(_fmt(r.metrics.get(key)) for r in runs)
        lines.append(f"| {_md(label)}{f' [{unit}]' if unit else ''} | {cells} |")
    lines += ["", "Logs:", ""]
    for r in runs:
        lines.append(f"- {r.label}: `{r.path}`" + (f" ({r.kind})" if r.kind else ""))
        for n in r.all_notes():
            lines.append(f"  - note: {n}")
    lines += ["", "Figures: " + ", ".join(f"[{f}]({f})" for f in figures), ""]
    return "\n".join(lines)


def write_report(
    runs: list[Run], out_dir: str | Path, opts: FigureOptions = FigureOptions()
) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _labels(runs)
    _vector_text()
    names = [opts.file_name(k) for k in opts.figures]
    paths = {name: out / name for name in names}
    for key, name in zip(opts.figures, names, strict=True):
        _DRAW[key](runs, paths[name], opts)
    doc = {
        "runs": [
            {
                "label": r.label,
                "log": str(r.path),
                "experiment": r.name,
                "controller": r.controller,
                "kind": r.kind,
                "settle_fraction": r.settle_fraction,
                "metrics": json_safe(r.metrics),
                "notes": r.all_notes(),
            }
            for r in runs
        ],
        "figures": names,
    }
    paths["summary.json"] = out / "summary.json"
    paths["summary.json"].write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    paths["summary.md"] = out / "summary.md"
    paths["summary.md"].write_text(summary_markdown(runs, names), encoding="utf-8")
    return paths
