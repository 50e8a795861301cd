"""Section 3's design reproduces the paper's printed numbers (eqs. 35-40) and refuses bad δ."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS
from twiplab.design import design_smc
from twiplab.errors import DesignError
from twiplab.model import Coefficients, TwipParameters, linearise

C = Coefficients.from_parameters(TwipParameters())
LIN = linearise(C)
PAPER_DELTA = (6.9, 2.2, 13.7)


@pytest.fixture(scope="module")
def design():
    return design_smc(C, LIN, PAPER_DELTA)


def test_regular_form(design):
    assert design.Theta == pytest.approx(0.7686, abs=5e-5)
    np.testing.assert_allclose(
        design.A_bar,
        [[0, 1, 0, -0.7686], [0, 0, 31.4484, 0], [0, 0, 0, 1], [0, 0, 219.2744, 0]],
        atol=5e-5,
    )
    np.testing.assert_allclose(design.B_bar, [0, 0, 0, -400.4251], atol=5e-5)
    # Ā = T_r A T_r⁻¹ really is the coordinate change of eq. (12)
    np.testing.assert_allclose(design.A_bar @ design.T_r, design.T_r @ LIN.A, atol=1e-9)


def test_reduced_sliding_dynamics_eq38(design):
    np.testing.assert_allclose(
        design.A11s, [[5.3034, 2.6910, 10.53], [0, 0, 31.4484], [-6.9, -2.2, -13.7]], atol=5e-5
    )
    assert design.lemma1.holds
    assert np.all(design.A11s_eigenvalues.real < 0)


def test_characteristic_polynomial_eq23(design):
    a = C.n3 / (C.n2 + C.n4)
    d1, d2, d3 = PAPER_DELTA
    expected = [1, d3 - design.Theta * d1, a * d2, a * d1]
    np.testing.assert_allclose(np.poly(design.A11s), expected, rtol=1e-9)


def test_lyapunov_P_eq39(design):
    np.testing.assert_allclose(
        design.P,
        [[2.9859, 0.4012, 2.3675], [0.4012, 0.2210, 0.7180], [2.3675, 0.7180, 3.5043]],
        atol=5e-5,
    )
    residual = design.A11s.T @ design.P + design.P @ design.A11s + np.eye(3)
    assert np.abs(residual).max() < 1e-9
    assert np.all(np.linalg.eigvalsh(design.P) > 0)


def test_control_law_eq40(design):
    assert design.scale == pytest.approx(0.0025, abs=5e-5)
    assert design.scale == pytest.approx(0.0024973, abs=1e-7)  # erratum 6
    assert design.k_omega2 == pytest.approx(6.9)
    assert design.k_omega3 == pytest.approx(288.4607, abs=5e-5)
    assert design.k_omega4 == pytest.approx(8.3966, abs=5e-5)
    assert design.switching_gain_factor == pytest.approx(3.2)
    assert abs(design.B2) == pytest.approx(400.4251, abs=5e-5)


@pytest.mark.parametrize(
    "delta, inequality",
    [
        ((-1.0, 2.2, 13.7), "δ1 > 0"),
        ((6.9, 2.2, 5.0), "δ3 > Θ·δ1"),
        ((6.9, 0.5, 13.7), "δ2 > δ1/(δ3 − Θ·δ1)"),
    ],
)
def test_lemma1_violations_are_refused_by_name(delta, inequality):
    with pytest.raises(DesignError) as err:
        design_smc(C, LIN, delta)
    assert inequality in str(err.value)
    assert "(22)" in str(err.value)


def test_design_json_cli(cli):
    r = cli("design", str(EXPERIMENTS / "paper_sim.yaml"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["A"][1][2] == pytest.approx(-137.0893, abs=5e-5)
    assert d["A"][3][2] == pytest.approx(219.2744, abs=5e-5)
    assert d["B"] == pytest.approx([0, 307.7729, 0, -400.4251], abs=5e-5)
    assert d["f_u2"] == pytest.approx([0, -153.7336, 0, 154.0393], abs=5e-5)
    assert d["Theta"] == pytest.approx(0.7686, abs=5e-5)
    assert np.allclose(d["A11s"], [[5.3034, 2.6910, 10.53], [0, 0, 31.4484], [-6.9, -2.2, -13.7]], atol=5e-5)
    assert np.allclose(
        d["P"], [[2.9859, 0.4012, 2.3675], [0.4012, 0.2210, 0.7180], [2.3675, 0.7180, 3.5043]], atol=5e-5
    )
    assert d["lemma1_holds"] is True
    assert all(re < 0 for re, _ in d["A11s_eigenvalues"])
    for key in ("A_bar", "B_bar"):
        assert key in d
    c = d["control"]
    assert c["scale"] == pytest.approx(0.0025, abs=5e-5)
    assert c["k_omega2"] == pytest.approx(6.9)
    assert c["k_omega3"] == pytest.approx(288.4607, abs=5e-5)
    assert c["k_omega4"] == pytest.approx(8.3966, abs=5e-5)
    assert c["switching_gain_factor"] == pytest.approx(3.2)


def test_design_report_is_readable(cli):
    r = cli("design", str(EXPERIMENTS / "paper_sim.yaml"))
    assert r.returncode == 0, r.stderr
    assert "Θ (eq. 13) = 0.7686" in r.stdout
    assert "288.4607" in r.stdout and "Hurwitz" in r.stdout


def test_design_cli_refuses_bad_delta(cli, tmp_path):
    r = cli("design", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "controller.delta=[6.9, 0.5, 13.7]")
    assert r.returncode == 2
    assert "controller.delta" in r.stderr and "δ2 > δ1/(δ3 − Θ·δ1)" in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
