"""Baseline: a PID cascade — outer wheel loop (PD on Ψ_W) setting the pitch reference of an inner PID.

Inner loop: u = kp_θ (θ − θ_ref) + ki_θ ∫(θ − θ_ref) dt + kd_θ θ̇. A positive u accelerates the wheels forward
and pitches the body back (eq. 1), so a forward lean (θ > 0) is answered by a positive torque.
Outer loop: θ_ref = −(kp_Ψ (Ψ_W − Ψ_d) + kd_Ψ Ψ̇_W), clipped to ±max_pitch_ref. Its sign is that of an
inverted pendulum (non-minimum phase): to roll back to Ψ_d the body must first lean back, which the inner
loop achieves by driving the wheels further forward for a moment.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from twiplab.control.base import ControlOutput


class PidController:
    kind = "pid"

    def __init__(
        self,
        pitch_kp: float,
        pitch_ki: float,
        pitch_kd: float,
        wheel_kp: float,
        wheel_kd: float,
        max_pitch_ref_rad: float,
        integral_limit: float,
        dt: float,
        x_d: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    ) -> None:
        self.kp, self.ki, self.kd = pitch_kp, pitch_ki, pitch_kd
        self.wkp, self.wkd = wheel_kp, wheel_kd
        self.max_ref = max_pitch_ref_rad
        self.i_limit = integral_limit
        self.dt = dt
        self.x_d: tuple[Any, ...] = tuple(float(v) for v in x_d)
        self.integral: Any = 0.0
        self._clip: Callable[[Any, Any, Any], Any] = _clip

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, t: Any, x1: Any, x2: Any, x3: Any, x4: Any) -> ControlOutput:
        clip = self._clip
        ref = clip(
            -(self.wkp * (x1 - self.x_d[0]) + self.wkd * (x2 - self.x_d[1])), -self.max_ref, self.max_ref
        )
        err = x3 - ref
        self.integral = clip(self.integral + err * self.dt, -self.i_limit, self.i_limit)
        u = self.kp * err + self.ki * self.integral + self.kd * x4
        return ControlOutput(u)

    @classmethod
    def batch(cls, controllers: Sequence[PidController]) -> PidController:
        """One controller stepping many runs at once: gains, limits and state become arrays."""
        out = copy.copy(controllers[0])
        for name in ("kp", "ki", "kd", "wkp", "wkd", "max_ref", "i_limit", "dt", "integral"):
            setattr(out, name, np.array([float(getattr(c, name)) for c in controllers]))
        out.x_d = tuple(np.array([c.x_d[i] for c in controllers]) for i in range(4))
        out._clip = np.clip
        return out


def _clip(v: float, lo: float, hi: float) -> float:
    return max(lo, min(hi, v))
