"""One copy of the physics: the simulator, the simulated board and the array path integrate the same plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS
from twiplab import protocol as p
from twiplab.config import load_experiment, load_experiment_text
from twiplab.device.simstm32 import SimulatedStm32
from twiplab.expr import array_function, parse_expression
from twiplab.integrate import ZERO, plant_derivative, rk4_held_step, rk4_step
from twiplab.log import read_log
from twiplab.log.sim_log import write_sim_log
from twiplab.model import Coefficients, F, G, TwipParameters, eq4_terms, f_u1_direction, make_eq4_terms
from twiplab.motor import DCMotorParams, duty_for_torque
from twiplab.sim import simulate

C = Coefficients.from_parameters(TwipParameters())
N_PERIODS = 400  # 0.4 s at 1 kHz


def _board(overrides: list[str]) -> SimulatedStm32:
    base = [
        "device.telemetry_rate_hz=1000",
        "device.sim.substeps=1",
        "device.sim.hold_until_armed=false",
        "device.watchdog_ms=1000",
        "device.tilt_cutoff_rad=1.5",
    ]
    return SimulatedStm32(load_experiment(EXPERIMENTS / "paper_sil.yaml", base + overrides))


def _sim_states(text: str) -> np.ndarray:
    exp = load_experiment_text(text + "\nsimulation: {duration_s: 0.4, substeps: 1}", "sim.yaml")
    r = simulate(exp)
    assert len(r.t) == N_PERIODS
    return r.x


def test_unpowered_board_and_sim_fall_the_same_way_under_the_same_disturbances():
    """Motors off: both integrate eq. (3) under time- and state-dependent τ_B, τ_W, period by period."""
    tau_B, tau_W = "0.02*sin(7*t)", "0.003*x2 - 0.001"
    board = _board(
        ["plant.x0=[0.01, 0.0, 0.01, 0.0]", f"disturbance.tau_B={tau_B}", f"disturbance.tau_W={tau_W}"]
    )
    xs = _sim_states(
        "plant: {x0: [0.01, 0.0, 0.01, 0.0]}\ncontroller: {type: none}\n"
        f"disturbance: {{tau_B: '{tau_B}', tau_W: '{tau_W}'}}"
    )
    for k in range(N_PERIODS):
        np.testing.assert_allclose(board.x, xs[k], rtol=0, atol=1e-12)
        board.advance()
    assert abs(xs[-1, 2]) > 0.3  # it really fell: the comparison covers a large motion


def test_driven_board_and_sim_integrate_the_same_motor_torque():
    """Board armed at fixed duties through the DC motor (back-EMF re-evaluated at every RK4 stage); the
    simulator applies the same torque law written as a matched disturbance τ_B(x) with u = 0."""
    motor = DCMotorParams()  # the default motors of paper_sil (motor: {})
    k = (
        motor.gearbox_efficiency
        * motor.gear_ratio
        * motor.torque_constant_Nm_per_A
        / motor.armature_resistance_ohm
    )
    duty_l, duty_r = 0.03, 0.04
    drive = k * motor.supply_voltage_V * (duty_l + duty_r)
    damping = 2.0 * k * motor.gear_ratio * motor.back_emf_V_s_per_rad
    board = _board(["plant.x0=[0.0, 0.0, 0.05, 0.0]", "device.sim.hold_until_armed=true"])
    board.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    board.advance()  # held at x0: one IMU sample, so the board has the attitude it needs to arm
    xs = _sim_states(
        "plant: {x0: [0.0, 0.0, 0.05, 0.0]}\ncontroller: {type: none}\n"
        f"disturbance: {{tau_B: '{drive!r} - {damping!r}*(x2 - x4)'}}"
    )
    for i in range(N_PERIODS):
        board.handle(p.Command(round(duty_l * 1e4), round(duty_r * 1e4), int(p.Mode.ARMED), i + 1), i + 1)
        assert board.armed
        np.testing.assert_allclose(board.x, xs[i], rtol=0, atol=1e-12)
        board.advance()
    assert xs[-1, 0] > 0.2 and xs[-1, 2] < -0.3  # the wheels rolled and the body pitched back


def test_the_array_path_integrates_each_run_as_the_float_path_does():
    """rk4_step on arrays of runs (one perturbed plant each) equals the float path run by run."""
    rng = np.random.default_rng(1)
    n = 16
    scale = 1.0 + 0.3 * rng.uniform(-1, 1, n)
    params = [TwipParameters(M_B=1.008 * s, L=0.09 / s) for s in scale]
    coeffs = Coefficients(
        *(
            np.array([getattr(Coefficients.from_parameters(q), f) for q in params])
            for f in ("n1", "n2", "n3", "n4")
        )
    )
    tb = parse_expression("0.01*sin(3*t) + (0.002 if x3 > 0 else -0.002)")
    tw = parse_expression("0.001*x2")
    f_arr = plant_derivative(coeffs, tb, tw, arrays=True)
    x = [rng.uniform(-0.1, 0.1, n), rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, n)]
    u, damping = rng.uniform(-0.5, 0.5, n), 0.01
    X = tuple(x)
    t = 0.0
    for _ in range(50):
        X = rk4_step(f_arr, t, 1e-3, *X, u, damping)
        t += 1e-3
    for i in range(n):
        f = plant_derivative(Coefficients.from_parameters(params[i]), tb, tw)
        xi = tuple(float(v[i]) for v in x)
        t = 0.0
        for _ in range(50):
            xi = rk4_step(f, t, 1e-3, *xi, float(u[i]), damping)
            t += 1e-3
        np.testing.assert_allclose([v[i] for v in X], xi, rtol=1e-12, atol=1e-13)


def test_eq4_terms_are_the_model_s_F_G_and_f_u1():
    theta = np.linspace(-1.4, 1.4, 9)
    rate = np.linspace(-5, 5, 9)
    tr = eq4_terms(C, theta, rate)
    for i in range(9):
        x = np.array([0.0, 0.0, theta[i], rate[i]])
        assert F(x, C)[1] == pytest.approx(tr.F_psi[i], rel=1e-13, abs=1e-13)
        assert F(x, C)[3] == pytest.approx(tr.F_theta[i], rel=1e-13, abs=1e-13)
        assert G(x, C)[1] == pytest.approx(tr.G_psi[i], rel=1e-13)
        assert G(x, C)[3] == pytest.approx(tr.G_theta[i], rel=1e-13)
        assert f_u1_direction(x, C)[1] == pytest.approx(tr.f_psi[i], rel=1e-13)
        assert f_u1_direction(x, C)[3] == pytest.approx(tr.f_theta[i], rel=1e-13)


@pytest.mark.parametrize(
    "text",
    [
        "abs(x4)/40 + 7/200*sin(x4)**2",
        "0.1 if x3 > 0 else -0.2",
        "min(x1, x2, 0.1) + max(x3, -x4) + sat(5*x2) + sign(x4)",
        "1.0 if -0.1 < x3 < 0.1 else 0.0",
        "atan2(x1, x2) + hypot(x3, x4) + sqrt(abs(x1)) + exp(-t) + 3 % 2",
        "0.5",
    ],
)
def test_array_expressions_agree_with_the_float_expressions(text):
    e = parse_expression(text)
    rng = np.random.default_rng(2)
    args = [rng.uniform(0, 2, 50)] + [rng.uniform(-1, 1, 50) for _ in range(4)]
    values = np.broadcast_to(array_function(e)(*args), (50,))
    expected = [e.fn(*(float(a[i]) for a in args)) for i in range(50)]
    np.testing.assert_allclose(values, expected, rtol=1e-14, atol=1e-15)


def test_sim_logs_the_pwm_duty_of_the_default_motor(tmp_path):
    exp = load_experiment(EXPERIMENTS / "paper_sim_nominal.yaml", ["simulation.duration_s=0.5"])
    result = simulate(exp)
    path = write_sim_log(result, exp, tmp_path / "run.mcap")
    act = read_log(path).topic("/twip/actuator")
    duty = np.asarray(act["duty_left"])
    assert np.isfinite(duty).all() and np.array_equal(duty, np.asarray(act["duty_right"]))
    for k in (0, 10, 250, len(duty) - 1):
        x = result.x[k]
        want = duty_for_torque(result.u_applied[k] / 2, x[1] - x[3], exp.motor_params()).duty
        assert duty[k] == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert 0.1 < np.max(np.abs(duty)) <= 1.0  # a real command, within the duty range


def _bits(values: tuple[float, ...]) -> tuple[str, ...]:
    return tuple(v.hex() for v in values)  # equal bits: NaN to NaN, and the sign of a zero


def test_the_held_step_is_the_generic_step_bit_for_bit():
    """rk4_held_step (the board's and the simulator's undisturbed step) does the operations of
    rk4_step(plant_derivative(c)): the same state to the last bit, a held torque and a motor law alike,
    from ordinary states to a zero's sign and non-finite values."""
    rng = np.random.default_rng(4)
    terms = make_eq4_terms(C)
    f = plant_derivative(C)
    specials = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e300]
    for k in range(3000):
        x = [float(v) for v in rng.uniform([-20, -20, -1.5, -20], [20, 20, 1.5, 20])]
        if k % 10 == 0:
            x[int(rng.integers(4))] = specials[int(rng.integers(len(specials)))]
        drive, h = float(rng.uniform(-3, 3)), float(rng.choice([1e-3, 2e-3, 1e-3 / 3]))
        for damping in (ZERO, float(rng.uniform(0, 0.5)), -0.0):
            try:
                expected = rk4_step(f, 0.0, h, *x, drive, damping)
            except ValueError:  # sin(±inf): both refuse it
                with pytest.raises(ValueError):
                    rk4_held_step(terms, h, *x, drive, damping)
                continue
            assert _bits(rk4_held_step(terms, h, *x, drive, damping)) == _bits(expected)
            at_x = terms(x[2], x[3])  # the terms at x, passed in: the same step
            assert _bits(rk4_held_step(terms, h, *x, drive, damping, at_x)) == _bits(expected)


def test_a_board_whose_state_is_set_between_periods_samples_it_afresh():
    """The board reuses eq. (4)'s terms of its latest sample for the next step only while its state is
    that sample's; a state set from outside (a replay's anchor, the lab setting the robot up) is used as
    set: the run equals one that was never given the terms."""
    overrides = ["plant.x0=[0.0, 0.0, 0.05, 0.0]"]
    a, b = _board(overrides), _board(overrides)
    for board in (a, b):
        board.handle(p.HostHello(p.PROTOCOL_HASH), 0)
        board.advance()  # one IMU sample: the attitude it needs to arm
    for i in range(N_PERIODS):
        cmd = p.Command(300 + i, 200 - i, int(p.Mode.ARMED), i + 1)
        for board in (a, b):
            board.handle(cmd, i + 1)
            if i % 50 == 25:
                board.x = [0.01, 0.2, -0.03 + 1e-4 * i, 0.5]  # set from outside
        b._sample_terms = None  # b never reuses them
        a.advance()
        b.advance()
        assert a.armed and _bits(tuple(a.x)) == _bits(tuple(b.x))
        assert a.take_outbox() == b.take_outbox()
    assert abs(a.x[0] - 0.01) > 1e-3  # driven: the wheels turned since the state was last set
