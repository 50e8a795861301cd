"""Fixed-step closed-loop simulation of the nonlinear plant (eq. 3) under a sampled controller.

The controller runs at ``controller.rate_hz``; its torque is held between samples (zero-order hold) while
the plant is integrated by classical RK4 with ``simulation.substeps`` steps per period. Disturbances
τ_B(t, x), τ_W(t, x) are evaluated at every RK4 stage. An optional torque limit saturates u.

The loop runs on plain floats (no numpy in the inner loop): at 1 kHz this is what keeps a 5 s run well
under a tenth of a second.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twiplab.analysis import summarise
from twiplab.config import Experiment
from twiplab.control import Controller, make_controller
from twiplab.expr import Expression
from twiplab.model import Coefficients, linearise, make_fast_dynamics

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


def rk4_stepper(
    coefficients: Coefficients,
    tau_B: Expression | None,
    tau_W: Expression | None,
) -> Callable[[float, float, float, float, float, float, float], tuple[float, float, float, float]]:
    """One classical RK4 step of eq. (3) with u held: ``step(t, h, x1, x2, x3, x4, u) -> x(t + h)``."""
    f = make_fast_dynamics(coefficients)

    if tau_B is None and tau_W is None:

        def step(t: float, h: float, x1: float, x2: float, x3: float, x4: float, u: float):
            h2 = 0.5 * h
            a1, a2, a3, a4 = f(x2, x3, x4, u, 0.0)
            b1, b2, b3, b4 = f(x2 + h2 * a2, x3 + h2 * a3, x4 + h2 * a4, u, 0.0)
            c1, c2, c3, c4 = f(x2 + h2 * b2, x3 + h2 * b3, x4 + h2 * b4, u, 0.0)
            d1, d2, d3, d4 = f(x2 + h * c2, x3 + h * c3, x4 + h * c4, u, 0.0)
            h6 = h / 6.0
            return (
                x1 + h6 * (a1 + 2.0 * (b1 + c1) + d1),
                x2 + h6 * (a2 + 2.0 * (b2 + c2) + d2),
                x3 + h6 * (a3 + 2.0 * (b3 + c3) + d3),
                x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4),
            )

        return step

    zero = lambda t, x1, x2, x3, x4: 0.0  # noqa: E731
    tb = tau_B.fn if tau_B is not None else zero
    tw = tau_W.fn if tau_W is not None else zero

    def g(t: float, x1: float, x2: float, x3: float, x4: float, u: float):
        return f(x2, x3, x4, u + tb(t, x1, x2, x3, x4), tw(t, x1, x2, x3, x4))

    def step(t: float, h: float, x1: float, x2: float, x3: float, x4: float, u: float):
        h2 = 0.5 * h
        a1, a2, a3, a4 = g(t, x1, x2, x3, x4, u)
        b1, b2, b3, b4 = g(t + h2, x1 + h2 * a1, x2 + h2 * a2, x3 + h2 * a3, x4 + h2 * a4, u)
        c1, c2, c3, c4 = g(t + h2, x1 + h2 * b1, x2 + h2 * b2, x3 + h2 * b3, x4 + h2 * b4, u)
        d1, d2, d3, d4 = g(t + h, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, u)
        h6 = h / 6.0
        return (
            x1 + h6 * (a1 + 2.0 * (b1 + c1) + d1),
            x2 + h6 * (a2 + 2.0 * (b2 + c2) + d2),
            x3 + h6 * (a3 + 2.0 * (b3 + c3) + d3),
            x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4),
        )

    return step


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
    step = rk4_stepper(c, tau_B, tau_W)
    limit = exp.plant.torque_limit_Nm
    beta_fn = exp.controller.beta_expr.fn if exp.controller.beta_expr else (lambda *a: math.nan)
    gamma_fn = exp.controller.gamma_expr.fn if exp.controller.gamma_expr else (lambda *a: math.nan)
    tb_fn = tau_B.fn if tau_B is not None else None
    tw_fn = tau_W.fn if tau_W is not None else None

    xs = np.empty((n, 4))
    outs = np.empty((n, len(CONTROL_FIELDS)))
    u_app = np.empty(n)
    sat = np.zeros(n, dtype=bool)
    tbs = np.zeros(n)
    tws = np.zeros(n)
    betas = np.empty(n)
    gammas = np.empty(n)
    x1, x2, x3, x4 = (float(v) for v in exp.plant.x0)
    ctrl_step = ctrl.step
    events: list[tuple[float, str, str, str]] = []
    diverged = False
    for k in range(n):
        t = k * dt
        out = ctrl_step(t, x1, x2, x3, x4)
        u = out[0]
        if limit is not None and (u > limit or u < -limit):
            u = limit if u > 0 else -limit
            sat[k] = True
        xs[k] = (x1, x2, x3, x4)
        outs[k] = out
        u_app[k] = u
        betas[k] = beta_fn(t, x1, x2, x3, x4)
        gammas[k] = gamma_fn(t, x1, x2, x3, x4)
        if tb_fn is not None:
            tbs[k] = tb_fn(t, x1, x2, x3, x4)
        if tw_fn is not None:
            tws[k] = tw_fn(t, x1, x2, x3, x4)
        ts = t
        for _ in range(sub):
            x1, x2, x3, x4 = step(ts, h, x1, x2, x3, x4, u)
            ts += h
        if not (abs(x3) < 1e6 and math.isfinite(x1 + x2 + x3 + x4)):
            n = k + 1
            diverged = True
            events.append((t, "error", "diverged", f"the simulation diverged at t = {t:.3f} s"))
            break
        if abs(x3) > math.pi / 2 and not any(e[2] == "fallen" for e in events):
            events.append((t, "warning", "fallen", f"|θ| exceeded π/2 at t = {t:.3f} s: the robot fell"))

    t_arr = np.arange(n) * dt
    result = SimResult(
        t=t_arr,
        x=xs[:n],
        control={name: outs[:n, i] for i, name in enumerate(CONTROL_FIELDS)},
        u_applied=u_app[:n],
        saturated=sat[:n],
        tau_B=tbs[:n],
        tau_W=tws[:n],
        beta_bound=betas[:n],
        gamma_bound=gammas[:n],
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
    )
    result.summary["final_state_norm"] = float(np.linalg.norm(result.x_final))
    result.summary["controller"] = ctrl.kind
    if active:
        result.summary["disturbance_bound_exceeded_samples"] = int(
            (~(result.matched_within & result.unmatched_within)).sum()
        )
    return result
