"""The regular-form sliding mode controller, eq. (28) (numerically eq. 40 for the paper's δ)."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from twiplab.control.base import ControlOutput
from twiplab.design import SmcDesign
from twiplab.expr import Expression, array_function

_new_tuple = tuple.__new__  # a ControlOutput without its Python-level __new__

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
        self.x_d: tuple[Any, ...] = tuple(float(v) for v in x_d)
        self._unmatched_offset = design.A_norm * math.sqrt(sum(v * v for v in self.x_d)) + x_d_dot_norm
        self._d1, self._d2, self._d3 = design.delta
        self._theta = design.Theta
        self._scale = design.scale
        self._k2 = design.k_omega2
        self._k3 = design.k_omega3
        self._k4 = design.k_omega4
        self._abs_b2 = abs(design.B2)
        self._factor = design.switching_gain_factor
        self._switch: Callable[[Any], Any] = _scalar_switch(switching, self.phi)
        self._beta_fn: Callable[..., Any] = beta.fn
        self._gamma_fn: Callable[..., Any] = gamma.fn
        self._gains: tuple[Any, ...] = ()
        self._pack_gains()

    def reset(self) -> None:
        pass

    def switch(self, sigma: float) -> float:
        """s(σ) on a float."""
        return self._switch(sigma)

    def switch_array(self, sigma: Any) -> Any:
        """s(σ) element-wise on an array of many runs (φ a number or one per run)."""
        if self.switching == "sign":
            return np.sign(sigma)
        if self.switching == "sat":
            return np.clip(sigma / self.phi, -1.0, 1.0)
        return np.tanh(sigma / self.phi)

    def step(self, t: Any, x1: Any, x2: Any, x3: Any, x4: Any) -> ControlOutput:
        """Eq. (28) at one sample; on floats, or on arrays of runs for a controller from :meth:`batch`."""
        xd0, xd1, xd2, xd3 = self.x_d
        d1, d2, d3, theta, abs_b2, factor, offset, rho, scale, k2, k3, k4 = self._gains
        e1, e2, e3, e4 = x1 - xd0, x2 - xd1, x3 - xd2, x4 - xd3
        # eq. (12): ω = T_r e
        w1, w2, w3, w4 = e1, e2 + theta * e4, e3, e4
        sigma = d1 * w1 + d2 * w2 + d3 * w3 + w4  # eq. (18)
        beta = self._beta_fn(t, x1, x2, x3, x4)
        gamma = self._gamma_fn(t, x1, x2, x3, x4)
        gain = abs_b2 * beta + factor * (gamma + offset) + rho
        u_eq = scale * (k2 * w2 + k3 * w3 + k4 * w4)
        u_sw = scale * gain * self._switch(sigma)
        return _new_tuple(ControlOutput, (u_eq + u_sw, sigma, w1, w2, w3, w4, beta, gamma, gain, u_eq, u_sw))

    def _pack_gains(self) -> None:
        """The numbers :meth:`step` reads, in one tuple (one load per sample, not twelve)."""
        self._gains = (
            self._d1,
            self._d2,
            self._d3,
            self._theta,
            self._abs_b2,
            self._factor,
            self._unmatched_offset,
            self.rho,
            self._scale,
            self._k2,
            self._k3,
            self._k4,
        )

    @classmethod
    def batch(cls, controllers: Sequence[SlidingModeController]) -> SlidingModeController:
        """One controller stepping many runs at once: each number becomes an array over ``controllers``
        (same switching function and bound expressions), :meth:`step` then takes arrays of states."""
        first = controllers[0]
        if len({(c.switching, c.beta.text, c.gamma.text) for c in controllers}) != 1:
            raise ValueError("a batch of sliding mode controllers shares switching, β and γ")
        out = copy.copy(first)
        for name in _NUMBERS:
            setattr(out, name, np.array([getattr(c, name) for c in controllers], dtype=float))
        out.x_d = tuple(np.array([c.x_d[i] for c in controllers], dtype=float) for i in range(4))
        out._switch = out.switch_array
        out._beta_fn = array_function(first.beta)
        out._gamma_fn = array_function(first.gamma)
        out._pack_gains()
        return out


def _scalar_switch(switching: str, phi: float) -> Callable[[float], float]:
    if switching == "sign":

        def sign(sigma: float) -> float:
            return 1.0 if sigma > 0.0 else -1.0 if sigma < 0.0 else 0.0

        return sign
    if switching == "sat":

        def sat(sigma: float) -> float:
            v = sigma / phi
            return 1.0 if v > 1.0 else -1.0 if v < -1.0 else v

        return sat

    def tanh(sigma: float) -> float:
        # numpy's tanh, not math's: they differ in the last bit for a quarter of arguments, and the batch
        # simulator (arrays) must compute what twiplab sim (floats) does
        return float(np.tanh(sigma / phi))

    return tanh


# the per-run numbers of a controller (arrays in a batch)
_NUMBERS = (
    "rho", "phi", "_unmatched_offset", "_d1", "_d2", "_d3", "_theta", "_scale", "_k2", "_k3", "_k4",
    "_abs_b2", "_factor",
)  # fmt: skip
