"""One classical RK4 step of the plant (eq. 3) with the actuator command held, on floats or arrays.

Used by the simulator (:mod:`twiplab.sim`), the simulated board (:mod:`twiplab.device.simstm32`) and the
batch simulator of :mod:`twiplab.sweep`: one implementation, so they integrate the same plant to the same
state. The held actuator command is affine in the wheel speed relative to the body,

    u = drive − damping · (Ψ̇_W − θ̇_p)        (N·m, the total torque of both motors)

``damping = 0`` is a held torque (the simulator's zero-order hold of u); a held PWM duty through the DC
motor model is ``drive = stall torque · (duty_left + duty_right)``, ``damping = 2 · back-EMF damping``
(:class:`twiplab.motor.DCMotorParams`), re-evaluated at every stage. τ_B(t, x) and τ_W(t, x) are evaluated
at every stage too.

On arrays (``arrays=True``) every argument may be a numpy array of many runs (shape ``(n,)``), including
the plant's coefficients (one perturbed plant per run) and the held command; they broadcast.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from twiplab.expr import Expression, array_function
from twiplab.model import Coefficients, Eq4TermsFn, make_eq4_terms

ZERO = 0.0  # the default damping, a held torque: skipped by identity (drive − 0·y is drive, exactly)

# f(t, x1, x2, x3, x4, drive, damping) -> (ẋ1, ẋ2, ẋ3, ẋ4)
Derivative = Callable[[Any, Any, Any, Any, Any, Any, Any], tuple[Any, Any, Any, Any]]


def plant_derivative(
    c: Coefficients,
    tau_B: Expression | None = None,
    tau_W: Expression | None = None,
    *,
    arrays: bool = False,
) -> Derivative:
    """Eq. (3) under the held command ``(drive, damping)`` and the disturbances (None: zero)."""
    terms = make_eq4_terms(c, arrays=arrays)
    if tau_B is None and tau_W is None:

        def smooth(t: Any, x1: Any, x2: Any, x3: Any, x4: Any, drive: Any, damping: Any) -> tuple:
            F_psi, F_theta, G_psi, G_theta, _, _ = terms(x3, x4)
            v = drive - damping * (x2 - x4) if damping is not ZERO else drive  # (exact: x − 0·y = x)
            return x2, F_psi + G_psi * v, x4, F_theta + G_theta * v

        return smooth

    def fn(e: Expression | None) -> Callable[..., Any]:
        if e is None:
            return _zero
        return array_function(e) if arrays else e.fn

    tb, tw = fn(tau_B), fn(tau_W)

    def disturbed(t: Any, x1: Any, x2: Any, x3: Any, x4: Any, drive: Any, damping: Any) -> tuple:
        F_psi, F_theta, G_psi, G_theta, f_psi, f_theta = terms(x3, x4)
        v = (drive - damping * (x2 - x4) if damping is not ZERO else drive) + tb(t, x1, x2, x3, x4)
        w = tw(t, x1, x2, x3, x4)
        return x2, F_psi + G_psi * v + f_psi * w, x4, F_theta + G_theta * v + f_theta * w

    return disturbed


def rk4_step(
    f: Derivative, t: Any, h: Any, x1: Any, x2: Any, x3: Any, x4: Any, drive: Any, damping: Any = ZERO
) -> tuple[Any, Any, Any, Any]:
    """x(t + h) by one classical Runge–Kutta step of ``f`` with the command held."""
    h2 = 0.5 * h
    a1, a2, a3, a4 = f(t, x1, x2, x3, x4, drive, damping)
    th = t + h2
    b1, b2, b3, b4 = f(th, x1 + h2 * a1, x2 + h2 * a2, x3 + h2 * a3, x4 + h2 * a4, drive, damping)
    c1, c2, c3, c4 = f(th, x1 + h2 * b1, x2 + h2 * b2, x3 + h2 * b3, x4 + h2 * b4, drive, damping)
    d1, d2, d3, d4 = f(t + h, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, drive, damping)
    h6 = h / 6.0
    return (
        x1 + h6 * (a1 + 2.0 * (b1 + c1) + d1),
        x2 + h6 * (a2 + 2.0 * (b2 + c2) + d2),
        x3 + h6 * (a3 + 2.0 * (b3 + c3) + d3),
        x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4),
    )


def rk4_held_step(
    terms: Eq4TermsFn,
    h: float,
    x1: float,
    x2: float,
    x3: float,
    x4: float,
    drive: float,
    damping: Any = ZERO,
    at_x: tuple[float, float, float, float, float, float] | None = None,
) -> tuple[float, float, float, float]:
    """:func:`rk4_step` of the undisturbed plant on floats, with eq. (4)'s ``terms``
    (:func:`~twiplab.model.make_eq4_terms`) called at each stage directly.

    The same operations in the same order as ``rk4_step(plant_derivative(c), t, h, ...)`` — so the same
    state, bit for bit — without a derivative call per stage: the inner loop of the simulated board and of
    the simulator when there are no disturbances. At each stage (Ψ̇_W, θ̇_p) is the stage's own state, and
    (Ψ̈_W, θ̈_p) = F + G·v with the held command v = drive − damping·(Ψ̇_W − θ̇_p). ``at_x``: the terms at
    x itself, ``terms(x3, x4)``, when the caller has them already.
    """
    held = damping is not ZERO  # (exact: x − 0·y is x)
    h2 = 0.5 * h
    # stage a, at x
    F_psi, F_theta, G_psi, G_theta, _, _ = terms(x3, x4) if at_x is None else at_x
    v = drive - damping * (x2 - x4) if held else drive
    a2, a4 = F_psi + G_psi * v, F_theta + G_theta * v
    # stage b, at x + h/2·a
    b1, b3 = x2 + h2 * a2, x4 + h2 * a4
    F_psi, F_theta, G_psi, G_theta, _, _ = terms(x3 + h2 * x4, b3)
    v = drive - damping * (b1 - b3) if held else drive
    b2, b4 = F_psi + G_psi * v, F_theta + G_theta * v
    # stage c, at x + h/2·b
    c1, c3 = x2 + h2 * b2, x4 + h2 * b4
    F_psi, F_theta, G_psi, G_theta, _, _ = terms(x3 + h2 * b3, c3)
    v = drive - damping * (c1 - c3) if held else drive
    c2, c4 = F_psi + G_psi * v, F_theta + G_theta * v
    # stage d, at x + h·c
    d1, d3 = x2 + h * c2, x4 + h * c4
    F_psi, F_theta, G_psi, G_theta, _, _ = terms(x3 + h * c3, d3)
    v = drive - damping * (d1 - d3) if held else drive
    d2, d4 = F_psi + G_psi * v, F_theta + G_theta * v
    h6 = h / 6.0
    return (
        x1 + h6 * (x2 + 2.0 * (b1 + c1) + d1),
        x2 + h6 * (a2 + 2.0 * (b2 + c2) + d2),
        x3 + h6 * (x4 + 2.0 * (b3 + c3) + d3),
        x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4),
    )


def _zero(t: Any, x1: Any, x2: Any, x3: Any, x4: Any) -> float:
    return 0.0
