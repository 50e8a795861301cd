"""Many closed loops at once: ``twiplab sim``'s loop, vectorised over runs.

The same plant and RK4 step (:mod:`twiplab.integrate`, on arrays), the same controllers
(:meth:`~twiplab.control.SlidingModeController.batch` and its LQR/PID peers: the scalar classes' own
``step`` on arrays of per-run gains), the same zero-order hold and torque saturation, the bound and
disturbance expressions evaluated on arrays. Runs that share what cannot be an array (controller type,
switching function, expression texts, rate, substeps, duration) form a group; everything numeric (plant
parameters, initial state, gains, torque limit, boundary layer, ...) may differ run by run.

Outcome figures are accumulated while the loop runs (memory does not grow with the duration), with the
definitions of :mod:`twiplab.analysis`; a run whose |θ| exceeds π/2 has fallen and is dropped from the
arrays, so it stops costing time. A run whose bound or disturbance expression gives NaN or ±inf (where
``twiplab sim`` of that run would stop with the expression's error) stops there too, with that error in
its ``stopped_by`` column; the other runs go on.
"""

from __future__ import annotations

import copy
import inspect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from twiplab.analysis import FALLEN_PITCH_RAD, is_balanced
from twiplab.config import Experiment
from twiplab.control import Controller, LqrController, NoController, PidController, SlidingModeController
from twiplab.errors import ExpressionError
from twiplab.integrate import plant_derivative, rk4_step
from twiplab.model import Coefficients, TwipParameters

OUTCOME_COLUMNS = (
    "balanced",
    "fell",
    "fell_at_s",
    "reaching_time_s",
    "settling_time_s",
    "peak_abs_pitch_rad",
    "peak_abs_u_Nm",
    "ultimate_bound_error_norm",
    "u_sign_changes_per_s",
    "saturation_fraction",
    "final_pitch_rad",
)


@dataclass(frozen=True)
class Run:
    """One closed loop: the plant it runs (``plant``) and the controller designed on ``design``'s model."""

    plant: Experiment
    controller: Controller


def group_key(exp: Experiment, controller: Controller) -> tuple[Any, ...]:
    """What runs of one batch share (the rest may differ run by run)."""
    c = exp.controller
    d = exp.disturbance
    active = d.active
    smc = controller if isinstance(controller, SlidingModeController) else None
    return (
        controller.kind,
        smc.switching if smc else "",
        smc.beta.text if smc else "",
        smc.gamma.text if smc else "",
        d.tau_B_expr.text if active and d.tau_B_expr else "",
        d.tau_W_expr.text if active and d.tau_W_expr else "",
        c.rate_hz,
        exp.simulation.substeps,
        exp.simulation.duration_s,
        tuple(exp.reference.x_d),
        exp.analysis.sigma_threshold,
        exp.analysis.settle_fraction,
    )


def _stack_controllers(controllers: Sequence[Controller]) -> Controller:
    first = controllers[0]
    if isinstance(first, SlidingModeController):
        return SlidingModeController.batch(controllers)  # type: ignore[arg-type]
    if isinstance(first, LqrController):
        return LqrController.batch(controllers)  # type: ignore[arg-type]
    if isinstance(first, PidController):
        return PidController.batch(controllers)  # type: ignore[arg-type]
    return NoController()


def _take(obj: Any, keep: np.ndarray, m: int) -> Any:
    """A copy of a batch controller with only the runs ``keep`` (every per-run array indexed)."""
    out = copy.copy(obj)
    for name, value in vars(obj).items():
        if isinstance(value, np.ndarray) and value.shape == (m,):
            setattr(out, name, value[keep])
        elif (
            isinstance(value, tuple)
            and value
            and all(isinstance(v, np.ndarray) and v.shape == (m,) for v in value)
        ):
            setattr(out, name, tuple(v[keep] for v in value))
        elif inspect.ismethod(value) and value.__self__ is obj:  # e.g. the array switching function
            setattr(out, name, getattr(out, value.__func__.__name__))
    return out


@dataclass
class BatchResult:
    """Per run (in the order given): the outcome columns; with ``record=True`` also the sampled states."""

    outcomes: dict[str, np.ndarray]
    t: np.ndarray | None = None  # (N,) controller instants
    x: np.ndarray | None = None  # (runs, N, 4), NaN after a run fell
    stopped_by: list[str] | None = None  # per run: the expression error that stopped it early, or ""


def simulate_batch(runs: Sequence[Run], *, record: bool = False) -> BatchResult:
    """Run every closed loop; runs are grouped (:func:`group_key`) and each group is one vectorised loop.
    A run is balanced by :func:`twiplab.analysis.is_balanced` with its ``analysis.balanced_pitch_rad``."""
    n_runs = len(runs)
    outcomes = {name: np.full(n_runs, np.nan) for name in OUTCOME_COLUMNS}
    outcomes["balanced"] = np.zeros(n_runs, dtype=bool)
    outcomes["fell"] = np.zeros(n_runs, dtype=bool)
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, r in enumerate(runs):
        groups.setdefault(group_key(r.plant, r.controller), []).append(i)
    t_rec: np.ndarray | None = None
    x_rec: np.ndarray | None = None
    stopped_by = [""] * n_runs
    for members in groups.values():
        res = _simulate_group([runs[i] for i in members], record)
        idx = np.array(members)
        for name in OUTCOME_COLUMNS:
            outcomes[name][idx] = res.outcomes[name]
        for i, why in zip(members, res.stopped_by or (), strict=False):
            stopped_by[i] = why
        if record and res.x is not None:
            if x_rec is None or t_rec is None or len(res.t) > len(t_rec):  # type: ignore[arg-type]
                t_rec = res.t
                grown = np.full((n_runs, len(res.t), 4), np.nan)  # type: ignore[arg-type]
                if x_rec is not None:
                    grown[:, : x_rec.shape[1]] = x_rec
                x_rec = grown
            x_rec[idx, : res.x.shape[1]] = res.x
    return BatchResult(outcomes, t_rec, x_rec, stopped_by)


def _coefficients(params: Sequence[TwipParameters]) -> Coefficients:
    """One plant per run: n1..n4 as arrays over the runs (plain numbers when every run has the same plant:
    they broadcast alike, and a fallen run then costs nothing to drop)."""
    distinct = {p: Coefficients.from_parameters(p) for p in set(params)}
    if len(distinct) == 1:
        return next(iter(distinct.values()))
    cs = [distinct[p] for p in params]
    arrays: list[Any] = [np.array([getattr(c, f) for c in cs]) for f in ("n1", "n2", "n3", "n4")]
    return Coefficients(*arrays)


def _keep_coefficients(c: Coefficients, keep: np.ndarray) -> Coefficients:
    if not isinstance(c.n1, np.ndarray):
        return c
    return Coefficients(c.n1[keep], c.n2[keep], c.n3[keep], c.n4[keep])  # type: ignore[index]


class _Figures:
    """The outcome figures of the runs still in the arrays, accumulated sample by sample in place
    (analysis.summarise's definitions), and written to the per-run results when a run leaves the arrays."""

    def __init__(self, m: int, band: np.ndarray) -> None:
        self.band = band  # |θ| beyond this is outside the settling band
        self.peak_theta = np.zeros(m)
        self.peak_u = np.zeros(m)
        self.ubound = np.zeros(m)
        self.last_sign = np.zeros(m)
        self.changes = np.zeros(m)
        self.saturated = np.zeros(m)
        self.reach = np.full(m, np.nan)
        self.last_outside = np.full(m, -1)
        self.unreached = np.ones(m, dtype=bool)
        self.abs_x3 = np.empty(m)
        self.flag = np.empty(m, dtype=bool)
        self.scratch = np.empty(m)

    ARRAYS = ("band", "peak_theta", "peak_u", "ubound", "last_sign", "changes", "saturated", "reach",
              "last_outside", "unreached", "abs_x3", "flag", "scratch")  # fmt: skip
    RESULTS = ("peak_theta", "peak_u", "ubound", "changes", "saturated", "reach", "last_outside")

    def keep(self, keep: np.ndarray) -> None:
        for name in self.ARRAYS:
            setattr(self, name, getattr(self, name)[keep])

    def store(self, into: dict[str, np.ndarray], runs: np.ndarray, which: np.ndarray | slice) -> None:
        for name in self.RESULTS:
            into[name][runs] = getattr(self, name)[which]


def _simulate_group(runs: Sequence[Run], record: bool) -> BatchResult:
    exp = runs[0].plant
    m_all = len(runs)
    rate = exp.controller.rate_hz
    dt = 1.0 / rate
    n = int(round(exp.simulation.duration_s * rate))
    sub = exp.simulation.substeps
    h = dt / sub
    dist = exp.disturbance
    tau_B = dist.tau_B_expr if dist.active else None
    tau_W = dist.tau_W_expr if dist.active else None
    coefficients = _coefficients([r.plant.plant.params for r in runs])
    f = plant_derivative(coefficients, tau_B, tau_W, arrays=True)
    for r in runs:
        r.controller.reset()
    ctrl: Any = _stack_controllers([r.controller for r in runs])  # steps arrays of runs
    smc = isinstance(ctrl, SlidingModeController)  # the others have no σ (no reaching time)
    lim = np.array(
        [math.inf if r.plant.plant.torque_limit_Nm is None else r.plant.plant.torque_limit_Nm for r in runs]
    )
    limited = bool(np.isfinite(lim).any())
    neg_lim = -lim
    x0 = np.array([r.plant.plant.x0 for r in runs], dtype=float).reshape(m_all, 4)
    x1, x2, x3, x4 = (x0[:, i].copy() for i in range(4))
    x_d = tuple(float(v) for v in exp.reference.x_d)
    sigma_threshold = exp.analysis.sigma_threshold
    band = exp.analysis.settle_fraction * np.abs(x0[:, 2])
    band[band == 0.0] = exp.analysis.settle_fraction
    window_start = (n - 1) * dt - 1.0  # the ultimate bound's last second (analysis.ultimate_bound)

    active = np.arange(m_all)  # the runs still in the arrays (indices into runs)
    m = m_all
    fell_at = np.full(m_all, np.nan)
    stopped_at = np.full(m_all, np.nan)  # a run's expression gave NaN/±inf here (t of the sample)
    stopped_by = [""] * m_all
    results = {name: np.zeros(m_all) for name in _Figures.RESULTS}
    acc = _Figures(m_all, band)
    xs = np.full((m_all, n, 4), np.nan) if record else None

    def keep_only(keep: np.ndarray) -> None:
        """Drop every run but ``keep`` (indices into the arrays) from the arrays."""
        nonlocal active, ctrl, x1, x2, x3, x4, lim, neg_lim, m, coefficients, f
        active = active[keep]
        acc.keep(keep)
        ctrl = _take(ctrl, keep, m)
        x1, x2, x3, x4, lim, neg_lim = x1[keep], x2[keep], x3[keep], x4[keep], lim[keep], neg_lim[keep]
        m = len(active)
        coefficients = _keep_coefficients(coefficients, keep)
        f = plant_derivative(coefficients, tau_B, tau_W, arrays=True)

    def stop(e: ExpressionError, t: float) -> np.ndarray:
        """The runs ``e`` names stop at sample time ``t`` (their figures so far kept); returns what stays.
        An error that names no runs (not an array evaluation) is not a run's own: it is raised."""
        bad = e.runs
        if bad is None or np.shape(bad) != (m,) or not bad.any():
            raise e
        stopped_at[active[bad]] = t
        for i in active[bad]:
            stopped_by[i] = str(e)
        acc.store(results, active[bad], bad)
        keep = np.flatnonzero(~bad)
        keep_only(keep)
        return keep

    for k in range(n):
        t = k * dt
        while True:  # a run whose bound expression is undefined here stops; the step is redone without it
            try:
                out = ctrl.step(t, x1, x2, x3, x4)
                break
            except ExpressionError as err:
                stop(err, t)
                if not m:
                    break
        if not m:
            break
        u_cmd = out[0] if np.ndim(out[0]) else np.full(m, float(out[0]))  # (none: a plain 0)
        # the outcome figures of sample k, in place
        if xs is not None:
            xs[active, k] = np.stack([x1, x2, x3, x4], axis=1)
        abs_x3 = np.abs(x3, out=acc.abs_x3)
        np.maximum(acc.peak_theta, abs_x3, out=acc.peak_theta)
        np.copyto(acc.last_outside, k, where=np.greater(abs_x3, acc.band, out=acc.flag))
        if limited:
            u = np.minimum(np.maximum(u_cmd, neg_lim), lim)
            acc.saturated += np.greater(np.abs(u_cmd, out=acc.scratch), lim, out=acc.flag)
        else:
            u = u_cmd
        np.maximum(acc.peak_u, np.abs(u, out=acc.scratch), out=acc.peak_u)
        if smc:
            hit = np.less(np.abs(out[1], out=acc.scratch), sigma_threshold, out=acc.flag)
            hit &= acc.unreached
            if hit.any():
                acc.reach[hit] = t
                acc.unreached &= ~hit
        s = np.sign(u)
        acc.changes += np.less(np.multiply(s, acc.last_sign, out=acc.scratch), 0.0, out=acc.flag)
        np.copyto(acc.last_sign, s, where=np.not_equal(s, 0.0, out=acc.flag))
        if t >= window_start:
            e = np.sqrt((x1 - x_d[0]) ** 2 + (x2 - x_d[1]) ** 2 + (x3 - x_d[2]) ** 2 + (x4 - x_d[3]) ** 2)
            np.maximum(acc.ubound, e, out=acc.ubound)
        while True:  # a run whose disturbance is undefined here stops; the others' step is redone
            try:
                ts = t
                y1, y2, y3, y4 = x1, x2, x3, x4
                for _ in range(sub):
                    y1, y2, y3, y4 = rk4_step(f, ts, h, y1, y2, y3, y4, u)
                    ts += h
                break
            except ExpressionError as err:
                u = u[stop(err, t)] if np.ndim(u) else u
                if not m:
                    break
        if not m:
            break
        x1, x2, x3, x4 = y1, y2, y3, y4
        up = np.less_equal(np.abs(x3, out=acc.scratch), FALLEN_PITCH_RAD, out=acc.flag)
        if not up.all():  # NaN (diverged) counts as fallen
            down = ~up
            fell_at[active[down]] = t
            acc.store(results, active[down], down)
            keep_only(np.flatnonzero(up))
            if not m:
                break
    acc.store(results, active, slice(None))
    balanced_pitch_rad = np.array([r.plant.analysis.balanced_pitch_rad for r in runs])
    final_pitch = np.full(m_all, np.nan)
    final_pitch[active] = x3
    fell = ~np.isnan(fell_at)
    stopped = ~np.isnan(stopped_at)
    samples = np.where(fell, np.rint(np.nan_to_num(fell_at) / dt) + 1, n)
    samples = np.where(stopped, np.rint(np.nan_to_num(stopped_at) / dt) + 1, samples)
    duration = np.maximum((samples - 1) * dt, dt)
    last_outside = results["last_outside"]
    settle = np.where(last_outside < 0, 0.0, (last_outside + 1) * dt)
    settle = np.where(last_outside + 1 >= n, np.nan, settle)
    outcomes = {
        "balanced": ~fell & ~stopped & is_balanced(results["peak_theta"], final_pitch, balanced_pitch_rad),
        "fell": fell,
        "fell_at_s": fell_at,
        "reaching_time_s": results["reach"],
        "settling_time_s": np.where(fell | stopped, np.nan, settle),
        "peak_abs_pitch_rad": results["peak_theta"],
        "peak_abs_u_Nm": results["peak_u"],
        "ultimate_bound_error_norm": np.where(fell | stopped, np.nan, results["ubound"]),
        "u_sign_changes_per_s": results["changes"] / duration,
        "saturation_fraction": results["saturated"] / samples,
        "final_pitch_rad": final_pitch,
    }
    return BatchResult(outcomes, np.arange(n) * dt if record else None, xs, stopped_by)
