"""The controller interface."""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

NAN = math.nan


class ControlOutput(NamedTuple):
    """One controller sample. SMC-only quantities are NaN for the other controllers."""

    u: float  # commanded total torque, N·m (before saturation)
    sigma: float = NAN  # σ, eq. (18)
    omega1: float = NAN  # ω = T_r e, eq. (12)
    omega2: float = NAN
    omega3: float = NAN
    omega4: float = NAN
    beta: float = NAN  # β(t, x)
    gamma: float = NAN  # γ(t, x)
    switching_gain: float = NAN  # the bracket of eq. (28)
    u_equivalent: float = NAN  # linear part of (28)
    u_switching: float = NAN  # switching part of (28)


class Controller(Protocol):
    kind: str  # smc | lqr | pid | none

    def reset(self) -> None: ...

    def step(self, t: float, x1: float, x2: float, x3: float, x4: float) -> ControlOutput: ...


class NoController:
    """``controller.type: none``: zero torque (log-only runs where the firmware controls)."""

    kind = "none"

    def reset(self) -> None:
        pass

    def step(self, t: float, x1: float, x2: float, x3: float, x4: float) -> ControlOutput:
        return ControlOutput(0.0)
