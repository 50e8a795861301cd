"""Regular-form sliding mode design (paper Section 3, eqs. 12-28).

From the linearisation (A, B) and the design parameters δ = (δ1, δ2, δ3), Q:

* T_r, Θ of eq. (13); the regular form Ā = T_r A T_r⁻¹, B̄ = T_r B of eq. (15), whose only input entry is
  B2 = B̄[3] (the paper's 𝓑₂, −400.4251 for Table 1);
* the switching function σ = δ1 ω1 + δ2 ω2 + δ3 ω3 + ω4 (eq. 18);
* the reduced sliding dynamics Ā11^s (eq. 21), Lemma 1's sufficient conditions (eq. 22), the Hurwitz check
  and the Lyapunov matrix P of eq. (25);
* the gains of the control law (28) in the form of eq. (40), with |B2| in the switching gain (erratum 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from twiplab.errors import DesignError
from twiplab.model import Coefficients, Linearisation, is_controllable


@dataclass(frozen=True)
class Lemma1:
    """The three inequalities of eq. (22) and whether each holds."""

    delta1_positive: bool  # δ1 > 0
    delta2_bound: bool  # δ2 > δ1 / (δ3 − Θ δ1)
    delta3_bound: bool  # δ3 > Θ δ1

    @property
    def holds(self) -> bool:
        return self.delta1_positive and self.delta2_bound and self.delta3_bound

    def violated(self) -> list[str]:
        out = []
        if not self.delta1_positive:
            out.append("δ1 > 0")
        if not self.delta3_bound:
            out.append("δ3 > Θ·δ1")
        if not self.delta2_bound:
            out.append("δ2 > δ1/(δ3 − Θ·δ1)")
        return out


@dataclass(frozen=True)
class SmcDesign:
    coefficients: Coefficients
    lin: Linearisation
    delta: tuple[float, float, float]
    Q: np.ndarray
    Theta: float  # Θ, eq. (13)
    T_r: np.ndarray  # eq. (13)
    A_bar: np.ndarray  # eq. (15)
    B_bar: np.ndarray  # eq. (15)
    A11s: np.ndarray  # Ā11^s, eq. (21)
    lemma1: Lemma1  # eq. (22)
    A11s_eigenvalues: np.ndarray
    A_norm: float  # ‖A‖ (spectral norm), in the switching gain of (28)

    @cached_property
    def P(self) -> np.ndarray:
        """P of eq. (25), Ā11sᵀ P + P Ā11s = −Q (made on first use: the controller does not need it)."""
        import scipy.linalg  # here, not at import: scipy costs every command ~0.2 s of start-up

        P = scipy.linalg.solve_continuous_lyapunov(self.A11s.T, -self.Q)
        return 0.5 * (P + P.T)  # type: ignore[no-any-return]

    @property
    def B2(self) -> float:
        """𝓑₂: the input entry of the regular form (B̄[3])."""
        return float(self.B_bar[3])

    @property
    def scale(self) -> float:
        """−1/𝓑₂, the leading factor of eq. (40) (0.0025 there, rounded)."""
        return -1.0 / self.B2

    @property
    def k_omega2(self) -> float:
        """Coefficient of ω2 in (28): δ1."""
        return self.delta[0]

    @property
    def k_omega3(self) -> float:
        """Coefficient of ω3 in (28): n3 n4/(n1 n4 − n2²) + δ2 n3/(n2 + n4) (288.4607 in eq. 40)."""
        c = self.coefficients
        return c.n3 * c.n4 / c.det0 + self.delta[1] * c.n3 / (c.n2 + c.n4)

    @property
    def k_omega4(self) -> float:
        """Coefficient of ω4 in (28): δ3 − Θ δ1 (8.3966 in eq. 40)."""
        return self.delta[2] - self.Theta * self.delta[0]

    @property
    def switching_gain_factor(self) -> float:
        """|δ2| + 1, the factor of the unmatched bound in (28) (3.2 in eq. 40)."""
        return abs(self.delta[1]) + 1.0

    @property
    def hurwitz(self) -> bool:
        return bool(np.all(self.A11s_eigenvalues.real < 0))

    def to_json(self) -> dict:
        def m(a: np.ndarray) -> list:
            return np.asarray(a, dtype=float).tolist()

        return {
            "n": {
                "n1": self.coefficients.n1,
                "n2": self.coefficients.n2,
                "n3": self.coefficients.n3,
                "n4": self.coefficients.n4,
            },
            "A": m(self.lin.A),
            "B": m(self.lin.B),
            "f_u2": m(self.lin.f_u2),
            "f_u2_norm": self.lin.f_u2_norm,
            "controllable": is_controllable(self.lin.A, self.lin.B),
            "Theta": self.Theta,
            "T_r": m(self.T_r),
            "A_bar": m(self.A_bar),
            "B_bar": m(self.B_bar),
            "B2": self.B2,
            "delta": list(self.delta),
            "A11s": m(self.A11s),
            "A11s_eigenvalues": [[float(z.real), float(z.imag)] for z in self.A11s_eigenvalues],
            "hurwitz": self.hurwitz,
            "lemma1_holds": self.lemma1.holds,
            "lemma1": {
                "delta1 > 0": self.lemma1.delta1_positive,
                "delta2 > delta1/(delta3 - Theta*delta1)": self.lemma1.delta2_bound,
                "delta3 > Theta*delta1": self.lemma1.delta3_bound,
            },
            "Q": m(self.Q),
            "P": m(self.P),
            "A_norm": self.A_norm,
            "control": {
                "scale": self.scale,
                "k_omega2": self.k_omega2,
                "k_omega3": self.k_omega3,
                "k_omega4": self.k_omega4,
                "switching_gain_factor": self.switching_gain_factor,
                "abs_B2": abs(self.B2),
            },
        }


def check_lemma1(delta: tuple[float, float, float], Theta: float) -> Lemma1:
    d1, d2, d3 = delta
    gap = d3 - Theta * d1
    return Lemma1(
        delta1_positive=d1 > 0,
        delta3_bound=gap > 0,
        delta2_bound=gap > 0 and d2 > d1 / gap,
    )


def design_smc(
    coefficients: Coefficients,
    lin: Linearisation,
    delta: tuple[float, float, float],
    Q: np.ndarray | None = None,
) -> SmcDesign:
    """Carry out Section 3's design; raises :class:`DesignError` if an assumption or (22) fails."""
    c = coefficients
    if not is_controllable(lin.A, lin.B):
        raise DesignError("Assumption 1 fails: (A, B) is not controllable", key="plant.params")
    Theta = (c.n1 + c.n2) / (c.n2 + c.n4)
    T_r = np.eye(4)
    T_r[1, 3] = Theta
    A_bar = T_r @ lin.A @ np.linalg.inv(T_r)
    B_bar = T_r @ lin.B
    if abs(B_bar[3]) < 1e-12:
        raise DesignError("Assumption 3 fails: B2 is zero", key="plant.params")
    a23 = c.n3 / (c.n2 + c.n4)
    if abs(a23) < 1e-12:
        raise DesignError("Assumption 4 fails: n3/(n2 + n4) is zero", key="plant.params")
    d1, d2, d3 = (float(v) for v in delta)
    lemma = check_lemma1((d1, d2, d3), Theta)
    if not lemma.holds:
        raise DesignError(
            f"δ = ({d1:g}, {d2:g}, {d3:g}) violates Lemma 1, inequality (22): "
            + "; ".join(lemma.violated())
            + f" does not hold (Θ = {Theta:.4f})",
            key="controller.delta",
        )
    A11s = np.array(
        [
            [Theta * d1, Theta * d2 + 1.0, Theta * d3],
            [0.0, 0.0, a23],
            [-d1, -d2, -d3],
        ]
    )
    eig = np.linalg.eigvals(A11s)
    if not np.all(eig.real < 0):
        raise DesignError(f"Ā11^s is not Hurwitz: eigenvalues {eig}", key="controller.delta")
    Q = np.eye(3) if Q is None else np.asarray(Q, dtype=float)
    if Q.shape != (3, 3) or not np.allclose(Q, Q.T) or np.any(np.linalg.eigvalsh(Q) <= 0):
        raise DesignError("Q must be a symmetric positive definite 3×3 matrix", key="controller.Q")
    # eq. (25): Ā11sᵀ P + P Ā11s = −Q  ⇔  solve_continuous_lyapunov(Ā11sᵀ, −Q): SmcDesign.P
    return SmcDesign(
        coefficients=c,
        lin=lin,
        delta=(d1, d2, d3),
        Q=Q,
        Theta=Theta,
        T_r=T_r,
        A_bar=A_bar,
        B_bar=B_bar,
        A11s=A11s,
        lemma1=lemma,
        A11s_eigenvalues=eig,
        A_norm=float(np.linalg.norm(lin.A, 2)),
    )
