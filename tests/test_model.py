"""The plant of paper eqs. (1)-(8) against Table 1 and the printed numbers of eq. (33)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from twiplab.model import (
    Coefficients,
    F,
    G,
    TwipParameters,
    f_u1_direction,
    is_controllable,
    linearise,
    make_fast_dynamics,
    xdot,
)

C = Coefficients.from_parameters(TwipParameters())
LIN = linearise(C)


def test_linearisation_reproduces_eq_33():
    assert LIN.A[1, 2] == pytest.approx(-137.0893, abs=5e-5)
    assert LIN.A[3, 2] == pytest.approx(219.2744, abs=5e-5)
    np.testing.assert_allclose(LIN.B, [0, 307.7729, 0, -400.4251], atol=5e-5)
    np.testing.assert_allclose(LIN.f_u2, [0, -153.7336, 0, 154.0393], atol=5e-5)
    assert LIN.f_u2_norm == pytest.approx(217.6284, abs=5e-5)  # erratum 5


def test_coefficients_from_table_1():
    p = TwipParameters()
    assert C.n1 == pytest.approx(1.008 * 0.09**2 + 0.0027)
    assert C.n2 == pytest.approx(2 * 1.008 * 0.09 * 0.06)
    assert C.n3 == pytest.approx(1.008 * 9.81 * 0.09)
    assert C.n4 == pytest.approx(4 * (1.008 + 0.179) * 0.06**2 + 0.00032)
    assert p.g == 9.81


@given(
    st.floats(-1.2, 1.2),
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-2, 2),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
)
def test_eq4_solves_corrected_eq1(theta, psi_dot, theta_dot, u, tau_B, tau_W):
    """Erratum 1: the accelerations of eq. (4) satisfy both lines of eq. (1) with θ̈ in the second."""
    x = np.array([0.3, psi_dot, theta, theta_dot])
    d = xdot(x, u, tau_B, tau_W, C)
    psi_dd, theta_dd = d[1], d[3]
    s, c = math.sin(theta), math.cos(theta)
    line1 = C.n1 * theta_dd + C.n2 * c * psi_dd - C.n3 * s - (-u - tau_B)
    line2 = C.n4 * psi_dd + C.n2 * c * theta_dd - C.n2 * s * theta_dot**2 - (u + tau_B - tau_W)
    scale = 1 + abs(u) + C.n3 + C.n2 * theta_dot**2
    assert abs(line1) < 1e-9 * scale
    assert abs(line2) < 1e-9 * scale
    assert d[0] == psi_dot and d[2] == theta_dot


@given(st.floats(-1.4, 1.4), st.floats(-30, 30), st.floats(-30, 30), st.floats(-3, 3), st.floats(-1, 1))
def test_fast_dynamics_match_eq4(theta, psi_dot, theta_dot, v, tau_W):
    f = make_fast_dynamics(C)
    x = np.array([0.0, psi_dot, theta, theta_dot])
    ref = F(x, C) + G(x, C) * v + f_u1_direction(x, C) * tau_W
    np.testing.assert_allclose(f(psi_dot, theta, theta_dot, v, tau_W), ref, rtol=1e-12, atol=1e-9)


def test_A_and_B_are_the_jacobians_at_the_origin():
    """Eq. (7) against central differences of eq. (4) — an independent check of the linearisation."""
    h = 1e-6
    J = np.zeros((4, 4))
    for i in range(4):
        dx = np.zeros(4)
        dx[i] = h
        J[:, i] = (F(dx, C) - F(-dx, C)) / (2 * h)
    np.testing.assert_allclose(J, LIN.A, atol=1e-5)
    np.testing.assert_allclose(G(np.zeros(4), C), LIN.B, rtol=1e-12)
    np.testing.assert_allclose(f_u1_direction(np.zeros(4), C), LIN.f_u2, rtol=1e-12)


def test_assumption_1_controllable():
    assert is_controllable(LIN.A, LIN.B)
    assert not is_controllable(LIN.A, np.zeros(4))
