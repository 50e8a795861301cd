"""The closed loop of Section 4.1: convergence, ultimate boundedness, baselines, disturbances, limits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tests.conftest import EXPERIMENTS
from twiplab.config import load_experiment, load_experiment_text
from twiplab.integrate import plant_derivative, rk4_step
from twiplab.model import Coefficients, TwipParameters, xdot
from twiplab.sim import simulate


def _norm_at(result, t):
    return float(np.linalg.norm(result.x[np.searchsorted(result.t, t - 1e-12)]))


@pytest.fixture(scope="module")
def nominal():
    return simulate(load_experiment(EXPERIMENTS / "paper_sim_nominal.yaml"))


@pytest.fixture(scope="module")
def disturbed():
    return simulate(load_experiment(EXPERIMENTS / "paper_sim.yaml"))


def test_nominal_converges(nominal):
    assert _norm_at(nominal, 3.0) < 0.02
    assert np.max(np.abs(nominal.x[:, 2])) <= 0.45
    assert nominal.t[-1] == pytest.approx(5.0 - 1e-3)


def test_nominal_reaches_the_sliding_surface(nominal):
    sigma = nominal.control["sigma"]
    assert abs(sigma[0]) > 1.0  # starts far from σ = 0 (θ0 = 0.4363)
    reach = nominal.summary["reaching_time_s"]
    assert 0 < reach < 1.0
    # Sampled sign switching at 1 kHz keeps σ in a band around 0 after reaching, not exactly on it:
    # within 5% of σ(0) from then on, and within 0.5% once the states have settled.
    assert np.max(np.abs(sigma[nominal.t >= reach])) < 0.05 * abs(sigma[0])
    assert np.max(np.abs(sigma[nominal.t >= 2.0])) < 0.005 * abs(sigma[0])


def test_disturbed_is_uniformly_ultimately_bounded(disturbed):
    late = disturbed.t >= 2.0
    assert np.max(np.linalg.norm(disturbed.x[late], axis=1)) < 0.5
    assert np.max(np.abs(disturbed.x[:, 2])) <= 0.45


def test_disturbances_act_and_stay_inside_their_bounds(disturbed):
    assert np.max(np.abs(disturbed.tau_B)) > 0 and np.max(np.abs(disturbed.tau_W)) > 0
    assert disturbed.matched_within.all() and disturbed.unmatched_within.all()
    assert not [e for e in disturbed.events if e[2] == "disturbance_exceeds_bound"]


def test_disturbance_beyond_its_bound_is_warned():
    exp = load_experiment(
        EXPERIMENTS / "paper_sim.yaml", ["disturbance.tau_W=0.2", "simulation.duration_s=0.5"]
    )
    r = simulate(exp)
    warnings = [e for e in r.events if e[2] == "disturbance_exceeds_bound"]
    assert warnings and "tau_W" in warnings[0][3]


@pytest.mark.parametrize("kind", ["lqr", "pid"])
def test_baselines_balance_the_nominal_case(kind):
    exp = load_experiment(EXPERIMENTS / "paper_sim_nominal.yaml", [f"controller.type={kind}"])
    r = simulate(exp)
    assert r.controller_kind == kind
    assert _norm_at(r, 3.0) < 0.05
    assert np.max(np.abs(r.x[:, 2])) <= 0.45
    assert np.linalg.norm(r.x_final) < 0.02


def test_torque_limit_saturates():
    exp = load_experiment(EXPERIMENTS / "paper_sim_nominal.yaml", ["plant.torque_limit_Nm=0.5"])
    r = simulate(exp)
    assert np.max(np.abs(r.u_applied)) <= 0.5 + 1e-12
    assert r.saturated.any()
    assert np.max(np.abs(r.control["u"])) > 0.5


@pytest.mark.parametrize("switching", ["sat", "tanh"])
def test_smooth_switching_reduces_chattering(nominal, switching):
    exp = load_experiment(
        EXPERIMENTS / "paper_sim_nominal.yaml",
        [f"controller.switching={switching}", "controller.boundary_layer=0.2"],
    )
    r = simulate(exp)
    assert _norm_at(r, 3.0) < 0.05
    assert r.summary["rms_delta_u_Nm"] < 0.5 * nominal.summary["rms_delta_u_Nm"]


def test_rk4_agrees_with_an_adaptive_integrator():
    """Open loop under a constant torque for 0.3 s: RK4 at 1 ms against solve_ivp at tight tolerance."""
    c = Coefficients.from_parameters(TwipParameters())
    exp = load_experiment_text(
        "controller: {type: none}\ndisturbance: {tau_B: '0.01*sin(5*t)', tau_W: 0.003}", "x"
    )
    f = plant_derivative(c, exp.disturbance.tau_B_expr, exp.disturbance.tau_W_expr)
    x = (0.0, 0.0, 0.1, 0.0)
    t, h, u = 0.0, 1e-3, 0.05
    for _ in range(300):
        x = rk4_step(f, t, h, *x, u)
        t += h

    def rhs(t, y):
        return xdot(y, u, 0.01 * np.sin(5 * t), 0.003, c)

    ref = solve_ivp(rhs, (0, 0.3), [0.0, 0.0, 0.1, 0.0], rtol=1e-11, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(x, ref, atol=1e-8)


def test_same_experiment_same_result(nominal):
    again = simulate(load_experiment(EXPERIMENTS / "paper_sim_nominal.yaml"))
    assert np.array_equal(again.x, nominal.x)
