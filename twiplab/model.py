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
from typing import Any, NamedTuple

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


# -- eq. (4): the one implementation of the plant's accelerations --------------------------------------


class Eq4Terms(NamedTuple):
    """The terms of eq. (4) in the two acceleration channels: (Ψ̈_W, θ̈_p) = F + G·(u + τ_B) + f·τ_W."""

    F_psi: Any
    F_theta: Any
    G_psi: Any
    G_theta: Any
    f_psi: Any
    f_theta: Any


Eq4TermsFn = Callable[[Any, Any], tuple[Any, Any, Any, Any, Any, Any]]


def make_eq4_terms(c: Coefficients, *, arrays: bool = False) -> Eq4TermsFn:
    """Eq. (4)'s terms as a fast function ``terms(θ_p, θ̇_p) -> (F_Ψ, F_θ, G_Ψ, G_θ, f_Ψ, f_θ)``.

    The one place the plant's equations are written. With ``arrays=False`` it runs on plain floats
    (:mod:`math`, the integrator's inner loop); with ``arrays=True`` on numpy arrays that broadcast —
    many runs at once, a whole log, or coefficients that are themselves arrays (one plant per run).
    """
    n1, n2, n3, n4 = c.n1, c.n2, c.n3, c.n4
    n1n4 = n1 * n4
    n2sq = n2 * n2
    n2n3 = n2 * n3
    n1n2 = n1 * n2
    n3n4 = n3 * n4
    sin, cos = (np.sin, np.cos) if arrays else (math.sin, math.cos)

    def terms(theta: Any, theta_rate: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
        s = sin(theta)
        co = cos(theta)
        inv_d = 1.0 / (n1n4 - n2sq * co * co)
        s_d = s * inv_d
        rate_sq = theta_rate * theta_rate
        n2co = n2 * co
        return (
            (n1n2 * rate_sq - n2n3 * co) * s_d,  # F_Ψ
            (n3n4 - n2sq * co * rate_sq) * s_d,  # F_θ
            (n1 + n2co) * inv_d,  # G_Ψ
            -(n2co + n4) * inv_d,  # G_θ
            -n1 * inv_d,  # f_Ψ: f_u1/τ_W
            n2co * inv_d,  # f_θ
        )

    return terms


def eq4_terms(c: Coefficients, theta: Any, theta_rate: Any) -> Eq4Terms:
    """Eq. (4)'s terms at pitch ``theta`` and pitch rate ``theta_rate`` (floats or numpy arrays)."""
    arrays = isinstance(theta, np.ndarray) or isinstance(theta_rate, np.ndarray)
    return Eq4Terms(*make_eq4_terms(c, arrays=arrays)(theta, theta_rate))


def F(x: np.ndarray, c: Coefficients) -> np.ndarray:
    """Drift F(x) of eq. (4)."""
    tr = eq4_terms(c, float(x[2]), float(x[3]))
    return np.array([x[1], tr.F_psi, x[3], tr.F_theta])


def G(x: np.ndarray, c: Coefficients) -> np.ndarray:
    """Input vector G(x) of eq. (4)."""
    tr = eq4_terms(c, float(x[2]), float(x[3]))
    return np.array([0.0, tr.G_psi, 0.0, tr.G_theta])


def f_u1_direction(x: np.ndarray, c: Coefficients) -> np.ndarray:
    """f_u1 / τ_W of eq. (4): the unmatched channel through which the wheel–ground torque acts."""
    tr = eq4_terms(c, float(x[2]), float(x[3]))
    return np.array([0.0, tr.f_psi, 0.0, tr.f_theta])


def xdot(x: np.ndarray, u: float, tau_B: float, tau_W: float, c: Coefficients) -> np.ndarray:
    """Eq. (3): ẋ = F(x) + G(x)(u + τ_B) + f_u1(x) τ_W."""
    return F(x, c) + G(x, c) * (u + tau_B) + f_u1_direction(x, c) * tau_W


def make_fast_dynamics(
    c: Coefficients, *, arrays: bool = False
) -> Callable[[Any, Any, Any, Any, Any], tuple[Any, Any, Any, Any]]:
    """Eq. (3) for the integrator: ``f(x2, x3, x4, v, tau_W) -> (ẋ1..ẋ4)``, ``v = u + τ_B`` the torque
    through the input channel; on floats, or on broadcasting numpy arrays with ``arrays=True``."""
    terms = make_eq4_terms(c, arrays=arrays)

    def f(x2: Any, x3: Any, x4: Any, v: Any, tau_W: Any) -> tuple[Any, Any, Any, Any]:
        F_psi, F_theta, G_psi, G_theta, f_psi, f_theta = terms(x3, x4)
        return x2, F_psi + G_psi * v + f_psi * tau_W, x4, F_theta + G_theta * v + f_theta * tau_W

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
