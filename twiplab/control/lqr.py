"""Baseline: infinite-horizon LQR on the linearisation (A, B) of eq. (7)."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np

from twiplab.control.base import ControlOutput


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: float) -> np.ndarray:
    """K of u = −K (x − x_d), from the continuous algebraic Riccati equation."""
    b = B.reshape(-1, 1)
    r = np.array([[float(R)]])
    import scipy.linalg  # here, not at import: scipy costs every command ~0.2 s of start-up

    P = scipy.linalg.solve_continuous_are(A, b, Q, r)
    return (np.linalg.solve(r, b.T @ P)).ravel()


class LqrController:
    kind = "lqr"

    def __init__(self, K: Sequence[float], x_d: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> None:
        self.K: tuple[Any, ...] = tuple(float(k) for k in K)
        self.x_d: tuple[Any, ...] = tuple(float(v) for v in x_d)

    def reset(self) -> None:
        pass

    @classmethod
    def batch(cls, controllers: Sequence[LqrController]) -> LqrController:
        """One controller stepping many runs at once: gains and x_d become arrays over ``controllers``."""
        out = copy.copy(controllers[0])
        out.K = tuple(np.array([c.K[i] for c in controllers]) for i in range(4))
        out.x_d = tuple(np.array([c.x_d[i] for c in controllers]) for i in range(4))
        return out

    def step(self, t: Any, x1: Any, x2: Any, x3: Any, x4: Any) -> ControlOutput:
        k1, k2, k3, k4 = self.K
        d = self.x_d
        u = -(k1 * (x1 - d[0]) + k2 * (x2 - d[1]) + k3 * (x3 - d[2]) + k4 * (x4 - d[3]))
        return ControlOutput(u)
