"""Fixed-step closed-loop simulation of the nonlinear plant (eq. 3) under a sampled controller.

The controller runs at ``controller.rate_hz``; its torque is held between samples (zero-order hold) while
the plant is integrated by classical RK4 with ``simulation.substeps`` steps per period. Disturbances
τ_B(t, x), τ_W(t, x) are evaluated at every RK4 stage. An optional torque limit saturates u.

The plant and the RK4 step are :mod:`twiplab.integrate`'s (the simulated board and the batch simulator use
the same; without disturbances :func:`~twiplab.integrate.rk4_held_step`, the same operations in one call).
The loop runs on plain floats (no numpy in the inner loop): at 1 kHz this is what keeps a 5 s run well
under a tenth of a second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twiplab.analysis import summarise
from twiplab.config import Experiment
from twiplab.control import Controller
from twiplab.control.factory import make_controller
from twiplab.expr import Expression, array_function
from twiplab.integrate import plant_derivative, rk4_held_step, rk4_step
from twiplab.model import Coefficients, linearise, make_eq4_terms
from twiplab.pipeline import saturate_torque

CONTROL_FIELDS = (
    "u",
    "sigma",
    "omega1",
    "omega2",
    "omega3",
    "omega4",
    "beta",
    "gamma",
    "switching_gain",
    "u_equivalent",
    "u_switching",
)


@dataclass
class SimResult:
    """Arrays sampled at the controller instants t_k = k/rate (k = 0..N−1), plus the final state."""

    t: np.ndarray  # (N,) s
    x: np.ndarray  # (N, 4) state at t_k, before u_k acts
    control: dict[str, np.ndarray]  # CONTROL_FIELDS -> (N,)
    u_applied: np.ndarray  # (N,) after saturation
    saturated: np.ndarray  # (N,) bool
    tau_B: np.ndarray  # (N,) disturbance at t_k, x_k
    tau_W: np.ndarray
    beta_bound: np.ndarray  # declared bounds at t_k, x_k
    gamma_bound: np.ndarray
    f_u2_norm_per_tau: float
    x_final: np.ndarray
    t_final: float
    controller_kind: str
    events: list[tuple[float, str, str, str]] = field(default_factory=list)  # (t, severity, code, text)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def matched_within(self) -> np.ndarray:
        return np.abs(self.tau_B) <= self.beta_bound + 1e-12

    @property
    def unmatched_within(self) -> np.ndarray:
        return self.f_u2_norm_per_tau * np.abs(self.tau_W) <= self.gamma_bound + 1e-12


def simulate(exp: Experiment, controller: Controller | None = None) -> SimResult:
    """Run the experiment's closed loop and return the sampled trajectories and summary."""
    c = Coefficients.from_parameters(exp.plant.params)
    lin = linearise(c)
    ctrl = controller if controller is not None else make_controller(exp)
    ctrl.reset()
    rate = exp.controller.rate_hz
    dt = 1.0 / rate
    n = int(round(exp.simulation.duration_s * rate))
    sub = exp.simulation.substeps
    h = dt / sub
    dist = exp.disturbance
    active = dist.active
    tau_B = dist.tau_B_expr if active else None
    tau_W = dist.tau_W_expr if active else None
    f = plant_derivative(c, tau_B, tau_W)
    # undisturbed: each RK4 stage calls eq. (4)'s terms directly (rk4_held_step, the same operations)
    terms = make_eq4_terms(c) if tau_B is None and tau_W is None else None
    limit = exp.plant.torque_limit_Nm
    lim = math.inf if limit is None else limit

    states: list[tuple[float, float, float, float]] = []
    outs: list[tuple[float, ...]] = []
    applied: list[float] = []
    x1, x2, x3, x4 = (float(v) for v in exp.plant.x0)
    ctrl_step = ctrl.step
    events: list[tuple[float, str, str, str]] = []
    diverged = fallen = False
    for k in range(n):
        t = k * dt
        out = ctrl_step(t, x1, x2, x3, x4)
        u, _limited = saturate_torque(out[0], limit)
        states.append((x1, x2, x3, x4))
        outs.append(out)
        applied.append(u)
        if terms is not None:
            for _ in range(sub):
                x1, x2, x3, x4 = rk4_held_step(terms, h, x1, x2, x3, x4, u)
        else:
            ts = t
            for _ in range(sub):
                x1, x2, x3, x4 = rk4_step(f, ts, h, x1, x2, x3, x4, u)
                ts += h
        if not (abs(x3) < 1e6 and math.isfinite(x1 + x2 + x3 + x4)):
            n = k + 1
            diverged = True
            events.append((t, "error", "diverged", f"the simulation diverged at t = {t:.3f} s"))
            break
        if not fallen and abs(x3) > math.pi / 2:
            fallen = True
            events.append((t, "warning", "fallen", f"|θ| exceeded π/2 at t = {t:.3f} s: the robot fell"))

    xs = np.array(states, dtype=float).reshape(n, 4)
    outs_arr = np.array(outs, dtype=float).reshape(n, len(CONTROL_FIELDS))
    u_app = np.array(applied, dtype=float)
    sat = np.abs(outs_arr[:, 0]) > lim
    t_arr = np.arange(n) * dt
    args = (t_arr, xs[:, 0], xs[:, 1], xs[:, 2], xs[:, 3])
    betas, gammas = (
        _on_samples(e, args, math.nan) for e in (exp.controller.beta_expr, exp.controller.gamma_expr)
    )
    tbs, tws = (_on_samples(e, args, 0.0) for e in (tau_B, tau_W))
    result = SimResult(
        t=t_arr,
        x=xs,
        control={name: outs_arr[:, i] for i, name in enumerate(CONTROL_FIELDS)},
        u_applied=u_app,
        saturated=sat,
        tau_B=tbs,
        tau_W=tws,
        beta_bound=betas,
        gamma_bound=gammas,
        f_u2_norm_per_tau=lin.f_u2_norm,
        x_final=np.array([x1, x2, x3, x4]) if not diverged else xs[n - 1].copy(),
        t_final=n * dt,
        controller_kind=ctrl.kind,
        events=events,
    )
    if active:
        bad = ~(result.matched_within & result.unmatched_within)
        if bad.any():
            first = float(t_arr[np.flatnonzero(bad)[0]])
            which = []
            if not result.matched_within.all():
                which.append("τ_B exceeds β (disturbance.tau_B vs controller.beta)")
            if not result.unmatched_within.all():
                which.append("‖f_u2‖ exceeds γ (disturbance.tau_W vs controller.gamma)")
            events.append(
                (
                    first,
                    "warning",
                    "disturbance_exceeds_bound",
                    f"realised disturbance exceeds its declared bound in {int(bad.sum())} of {n} samples, "
                    f"first at t = {first:.3f} s: " + "; ".join(which),
                )
            )
    a = exp.analysis
    result.summary = summarise(
        t_arr,
        result.x,
        result.u_applied,
        result.control["sigma"],
        np.asarray(exp.reference.x_d),
        sigma_threshold=a.sigma_threshold,
        settle_fraction=a.settle_fraction,
        balanced_pitch_rad=a.balanced_pitch_rad,
        x_final=result.x_final,
    )
    result.summary["final_state_norm"] = float(np.linalg.norm(result.x_final))
    result.summary["controller"] = ctrl.kind
    if active:
        result.summary["disturbance_bound_exceeded_samples"] = int(
            (~(result.matched_within & result.unmatched_within)).sum()
        )
    return result


def _on_samples(e: Expression | None, args: tuple[np.ndarray, ...], default: float) -> np.ndarray:
    """An expression of (t, x) at every sample (``default`` where there is none)."""
    n = len(args[0])
    if e is None:
        return np.full(n, default)
    with np.errstate(all="ignore"):
        values = np.asarray(array_function(e)(*args), dtype=float)
    return np.broadcast_to(values, (n,)).copy()
