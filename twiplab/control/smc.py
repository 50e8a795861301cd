"""The regular-form sliding mode controller, eq. (28) (numerically eq. 40 for the paper's δ)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from twiplab.control.base import ControlOutput
from twiplab.design import SmcDesign
from twiplab.expr import Expression

SWITCHING_FUNCTIONS = ("sign", "sat", "tanh")


class SlidingModeController:
    """u = −B2⁻¹{δ1ω2 + k3ω3 + (δ3 − Θδ1)ω4 + [|B2|β + (|δ2|+1)(γ + ‖A‖‖x_d‖ + ‖ẋ_d‖) + ρ] s(σ)}.

    ``switching`` picks s(σ): ``sign`` (the paper's σ/‖σ‖, which is sign(σ) for scalar σ), ``sat``
    (σ/φ clipped to ±1, a boundary layer of width φ) or ``tanh`` (tanh(σ/φ)).
    """

    kind = "smc"

    def __init__(
        self,
        design: SmcDesign,
        rho: float,
        beta: Expression,
        gamma: Expression,
        switching: str = "sign",
        boundary_layer: float = 0.05,
        x_d: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        x_d_dot_norm: float = 0.0,
    ) -> None:
        if switching not in SWITCHING_FUNCTIONS:
            raise ValueError(f"switching must be one of {SWITCHING_FUNCTIONS}")
        self.design = design
        self.rho = float(rho)
        self.beta = beta
        self.gamma = gamma
        self.switching = switching
        self.phi = float(boundary_layer)
        self.x_d = tuple(float(v) for v in x_d)
        self._unmatched_offset = design.A_norm * math.sqrt(sum(v * v for v in self.x_d)) + x_d_dot_norm
        self._d1, self._d2, self._d3 = design.delta
        self._theta = design.Theta
        self._scale = design.scale
        self._k2 = design.k_omega2
        self._k3 = design.k_omega3
        self._k4 = design.k_omega4
        self._abs_b2 = abs(design.B2)
        self._factor = design.switching_gain_factor

    def reset(self) -> None:
        pass

    def switch(self, sigma: float) -> float:
        if self.switching == "sign":
            return 1.0 if sigma > 0.0 else -1.0 if sigma < 0.0 else 0.0
        if self.switching == "sat":
            v = sigma / self.phi
            return 1.0 if v > 1.0 else -1.0 if v < -1.0 else v
        return math.tanh(sigma / self.phi)

    def step(self, t: float, x1: float, x2: float, x3: float, x4: float) -> ControlOutput:
        xd = self.x_d
        e1, e2, e3, e4 = x1 - xd[0], x2 - xd[1], x3 - xd[2], x4 - xd[3]
        # eq. (12): ω = T_r e
        w1, w2, w3, w4 = e1, e2 + self._theta * e4, e3, e4
        sigma = self._d1 * w1 + self._d2 * w2 + self._d3 * w3 + w4  # eq. (18)
        beta = self.beta.fn(t, x1, x2, x3, x4)
        gamma = self.gamma.fn(t, x1, x2, x3, x4)
        gain = self._abs_b2 * beta + self._factor * (gamma + self._unmatched_offset) + self.rho
        u_eq = self._scale * (self._k2 * w2 + self._k3 * w3 + self._k4 * w4)
        u_sw = self._scale * gain * self.switch(sigma)
        return ControlOutput(u_eq + u_sw, sigma, w1, w2, w3, w4, beta, gamma, gain, u_eq, u_sw)
