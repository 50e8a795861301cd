"""The TWIP's longitudinal dynamics (paper Section 2, eqs. 1-4 and 6-8).

State (eq. 3): x = [x1, x2, x3, x4] = [Ψ_W, Ψ̇_W, θ_p, θ̇_p]:

* Ψ_W — wheel angle (rad), the wheel's rotation relative to the ground-fixed vertical; the robot's travel is
  R·Ψ_W. (An encoder in the body measures Ψ_W − θ_p.)
* θ_p — body pitch (rad); positive leans the top forward, in the direction a positive Ψ_W rolls the robot.
* u — the total torque of both motors on the wheels (N·m); the body feels −u.

Equations of motion, eq. (1) with the erratum of the second line applied (θ̈ where the paper prints θ̇²):

    n1 θ̈ + n2 cosθ Ψ̈ − n3 sinθ      = −u − τ_B
    n4 Ψ̈ + n2 cosθ θ̈ − n2 sinθ θ̇²  =  u + τ_B − τ_W

with n1..n4 of eq. (2). Solving the pair for (Ψ̈, θ̈) gives eq. (4): ẋ = F(x) + G(x)(u + f_m) + f_u1 with
f_m = τ_B (matched: joint friction) and f_u1 ∝ τ_W (unmatched: wheel–ground).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

G_STANDARD = 9.81  # m/s², as used by the paper


@dataclass(frozen=True)
class TwipParameters:
    """Table 1 of the paper (SI units) and g."""

    M_B: float = 1.008  # body mass, kg
    M_W: float = 0.179  # wheel mass, kg
    R: float = 0.06  # wheel radius, m
    L: float = 0.09  # axle to body centre of gravity, m
    J_W: float = 0.00032  # wheel inertia, kg·m²
    J_theta: float = 0.0027  # body pitch inertia about the axle's y axis, kg·m²  (J_θp)
    g: float = G_STANDARD  # m/s²

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class Coefficients:
    """n1..n4 of eq. (2)."""

    n1: float
    n2: float
    n3: float
    n4: float

    @classmethod
    def from_parameters(cls, p: TwipParameters) -> Coefficients:
        return cls(
            n1=p.M_B * p.L**2 + p.J_theta,
            n2=2.0 * p.M_B * p.L * p.R,
            n3=p.M_B * p.g * p.L,
            n4=4.0 * (p.M_B + p.M_W) * p.R**2 + p.J_W,
        )

    @property
    def det0(self) -> float:
        """n1 n4 − n2², the denominator of eq. (4) at θ = 0."""
        return self.n1 * self.n4 - self.n2**2


# -- eq. (4), written as in the paper (numpy, for design, tests and readability) -----------------------


def F(x: np.ndarray, c: Coefficients) -> np.ndarray:
    """Drift F(x) of eq. (4)."""
    _, x2, x3, x4 = x
    s, co = math.sin(x3), math.cos(x3)
    d = c.n1 * c.n4 - c.n2**2 * co**2
    return np.array(
        [
            x2,
            -c.n2 * c.n3 * co * s / d + c.n1 * c.n2 * s / d * x4**2,
            x4,
            c.n3 * c.n4 * s / d - c.n2**2 * s * co / d * x4**2,
        ]
    )


def G(x: np.ndarray, c: Coefficients) -> np.ndarray:
    """Input vector G(x) of eq. (4)."""
    co = math.cos(x[2])
    d = c.n1 * c.n4 - c.n2**2 * co**2
    return np.array([0.0, (c.n1 + c.n2 * co) / d, 0.0, -(c.n2 * co + c.n4) / d])


def f_u1_direction(x: np.ndarray, c: Coefficients) -> np.ndarray:
    """f_u1 / τ_W of eq. (4): the unmatched channel through which the wheel–ground torque acts."""
    co = math.cos(x[2])
    d = c.n1 * c.n4 - c.n2**2 * co**2
    return np.array([0.0, -c.n1 / d, 0.0, c.n2 * co / d])


def xdot(x: np.ndarray, u: float, tau_B: float, tau_W: float, c: Coefficients) -> np.ndarray:
    """Eq. (3): ẋ = F(x) + G(x)(u + τ_B) + f_u1(x) τ_W."""
    return F(x, c) + G(x, c) * (u + tau_B) + f_u1_direction(x, c) * tau_W


def make_fast_dynamics(c: Coefficients) -> Callable[[float, float, float, float, float], tuple]:
    """Eq. (3) on plain floats for the integrator's inner loop: ``f(x2, x3, x4, v, tau_W) -> (ẋ1..ẋ4)``.

    ``v = u + τ_B`` is the torque through the input channel. Bit-for-bit the same arithmetic as
    :func:`xdot` is not promised; agreement to rounding is tested.
    """
    n1, n2, n3, n4 = c.n1, c.n2, c.n3, c.n4
    n1n4 = n1 * n4
    n2sq = n2 * n2
    n2n3 = n2 * n3
    n1n2 = n1 * n2
    n3n4 = n3 * n4
    sin, cos = math.sin, math.cos

    def f(x2: float, x3: float, x4: float, v: float, tau_W: float) -> tuple[float, float, float, float]:
        s = sin(x3)
        co = cos(x3)
        inv_d = 1.0 / (n1n4 - n2sq * co * co)
        x4sq = x4 * x4
        psi_dd = (-n2n3 * co * s + n1n2 * s * x4sq + (n1 + n2 * co) * v - n1 * tau_W) * inv_d
        theta_dd = (n3n4 * s - n2sq * s * co * x4sq - (n2 * co + n4) * v + n2 * co * tau_W) * inv_d
        return x2, psi_dd, x4, theta_dd

    return f


# -- eqs. (7)-(8): linearisation at the upright equilibrium ---------------------------------------------


@dataclass(frozen=True)
class Linearisation:
    A: np.ndarray  # eq. (7)
    B: np.ndarray  # eq. (7), shape (4,)
    f_u2: np.ndarray  # eq. (8) divided by τ_W, shape (4,)

    @property
    def f_u2_norm(self) -> float:
        """‖f_u2/τ_W‖, the 217.6284 of eq. (34)."""
        return float(np.linalg.norm(self.f_u2))


def linearise(c: Coefficients) -> Linearisation:
    """A, B, f_u2 of eqs. (7)-(8) at x_d = 0 (θ = 0, θ̇ = 0)."""
    d = c.det0
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, -c.n2 * c.n3 / d, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, c.n3 * c.n4 / d, 0.0],
        ]
    )
    B = np.array([0.0, (c.n1 + c.n2) / d, 0.0, -(c.n2 + c.n4) / d])
    f_u2 = np.array([0.0, -c.n1 / d, 0.0, c.n2 / d])
    return Linearisation(A=A, B=B, f_u2=f_u2)


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    n = A.shape[0]
    b = B.reshape(n, 1)
    cols = [b]
    for _ in range(n - 1):
        cols.append(A @ cols[-1])
    return np.hstack(cols)


def is_controllable(A: np.ndarray, B: np.ndarray) -> bool:
    """Assumption 1: rank [B, AB, A²B, A³B] = 4."""
    return int(np.linalg.matrix_rank(controllability_matrix(A, B))) == A.shape[0]
