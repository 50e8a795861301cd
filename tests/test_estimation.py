"""Estimators: Mahony attitude filter, encoder tracking observer and the combined StateEstimator,
fed by SensorModel readings of known trajectories (1 kHz unless stated)."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import numpy as np
import pytest

from twiplab.estimation import (
    DEFAULT_MAHONY_KI,
    DEFAULT_MAHONY_KP,
    AngleTrackingObserver,
    MahonyFilter,
    StateEstimator,
    quaternion_from_pitch,
    quaternion_pitch,
)
from twiplab.sensors import SensorModel, SensorParams, SensorScales

DT = 1e-3
PAPER_TILT = 0.4363
Trajectory = Callable[[float], tuple[list[float], list[float]]]


def static(theta: float, psi: float = 0.0) -> Trajectory:
    return lambda t: ([psi, 0.0, theta, 0.0], [0.0, 0.0, 0.0, 0.0])


def pitch_sine(amplitude: float, freq_hz: float) -> Trajectory:
    w = 2 * math.pi * freq_hz

    def f(t: float) -> tuple[list[float], list[float]]:
        th, thd, thdd = (
            amplitude * math.sin(w * t),
            amplitude * w * math.cos(w * t),
            -amplitude * w * w * math.sin(w * t),
        )
        return [0.0, 0.0, th, thd], [0.0, 0.0, thd, thdd]  # wheel held still on the ground

    return f


def paper_like(t: float) -> tuple[list[float], list[float]]:
    """θ = 0.4·e^(−t)·cos 6t (from the paper's 0.4 rad start), Ψ = 0.02 + t + 0.8·sin 2t (driving forward)."""
    e, c, s = math.exp(-t), math.cos(6 * t), math.sin(6 * t)
    th, thd, thdd = 0.4 * e * c, 0.4 * e * (-c - 6 * s), 0.4 * e * (12 * s - 35 * c)
    psi, psid, psidd = 0.02 + t + 0.8 * math.sin(2 * t), 1 + 1.6 * math.cos(2 * t), -3.2 * math.sin(2 * t)
    return [psi, psid, th, thd], [psid, psidd, thd, thdd]


def run_mahony(
    flt: MahonyFilter, traj: Trajectory, duration_s: float, params: SensorParams, use_mag: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(t, pitch error) for a MahonyFilter on SensorModel readings (gyro sample at the step's end)."""
    model = SensorModel(params)
    sc = model.scales
    n = round(duration_s / DT)
    err = np.empty(n)
    for k in range(n):
        x, xd = traj(k * DT)
        g, a, m = model.imu_counts(x, xd)
        flt.update(sc.gyro_to_rad_s(g), sc.accel_to_m_s2(a), DT, sc.mag_to_uT(m) if use_mag else None)
        err[k] = flt.pitch - x[2]
    return np.arange(n) * DT, err


def run_estimator(
    est: StateEstimator,
    traj: Trajectory,
    duration_s: float,
    params: SensorParams,
    drop_fraction: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, estimates, truth) for every sample the estimator received."""
    model = SensorModel(params)
    rnd = random.Random(params.seed)
    ts, est_out, truth = [], [], []
    for k in range(round(duration_s / DT) + 1):
        t = k * DT
        x, xd = traj(t)
        left, right = model.encoder_counts(x)
        g, a, m = model.imu_counts(x, xd)
        if k > 0 and rnd.random() < drop_fraction:
            continue  # frame lost on the link
        est_out.append(est.update(t, left, right, g, a, m))
        ts.append(t)
        truth.append(x)
    return np.array(ts), np.array(est_out), np.array(truth)


# --- Mahony filter ---------------------------------------------------------------------------------------


def test_quaternion_helpers() -> None:
    for theta in (-1.2, -0.3, 0.0, 0.4363, 1.5):
        assert quaternion_pitch(quaternion_from_pitch(theta)) == pytest.approx(theta, abs=1e-12)


def test_first_sample_initialises_at_the_paper_tilt() -> None:
    flt = MahonyFilter()
    model = SensorModel(SensorParams(seed=11))
    sc = model.scales
    g, a, m = model.imu_counts([0.02, 0.0, PAPER_TILT, 0.0], [0.0] * 4)
    flt.update(sc.gyro_to_rad_s(g), sc.accel_to_m_s2(a), DT, sc.mag_to_uT(m))
    assert flt.initialised
    assert flt.pitch == pytest.approx(PAPER_TILT, abs=0.01)  # one noisy accel sample: σ ≈ 0.0025 rad
    assert abs(flt.roll) < 0.01 and abs(flt.yaw) < 0.05


def test_converges_to_static_tilt_from_wrong_guess() -> None:
    params = SensorParams(seed=1)
    # proportional only: e(t) ≈ e0·exp(−kP·t)
    t, err = run_mahony(
        MahonyFilter(ki=0.0, initial_quaternion=(1, 0, 0, 0)), static(PAPER_TILT), 4.0, params
    )
    assert err[0] == pytest.approx(-PAPER_TILT, abs=0.01)
    assert abs(err[t >= 1.0][0]) < PAPER_TILT * math.exp(-DEFAULT_MAHONY_KP * 1.0) * 1.2
    assert np.max(np.abs(err[t >= 3.0])) < 0.005
    # with the integral term (defaults) the bias estimate winds up on the way and the error overshoots,
    # decaying with the slow pole of s² + kP s + kI (≈ 3.4 s); it still converges
    flt = MahonyFilter(initial_quaternion=quaternion_from_pitch(-0.3))
    t, err = run_mahony(flt, static(PAPER_TILT), 25.0, params)
    assert np.max(np.abs(err[t >= 20.0])) < 0.005
    assert max(abs(b) for b in flt.gyro_bias) < 0.005


def test_tracks_sinusoidal_pitch() -> None:
    # IMU on the axle (h = 0) and the wheel turning with the body: the accelerometer sees pure gravity
    params = SensorParams(seed=2, imu_height_m=0.0)
    t, err = run_mahony(MahonyFilter(), pitch_sine(0.3, 1.0), 6.0, params)
    steady = err[t >= 1.0]
    # measured over seeds 0-4: max 0.0014, rms 0.00077 (mostly the half-step lag of a rectangular
    # gyro integration, θ̇·dt/2; StateEstimator integrates with the trapezoidal rule)
    assert np.max(np.abs(steady)) < 0.003
    assert np.sqrt(np.mean(steady**2)) < 0.0012


def test_rejects_constant_gyro_bias_with_ki() -> None:
    bias = (0.02, -0.03, 0.01)
    params = SensorParams(seed=4, gyro_bias_rad_s=bias, imu_height_m=0.0)
    traj = pitch_sine(0.2, 0.5)
    flt = MahonyFilter()
    t, err = run_mahony(flt, traj, 30.0, params)
    assert flt.gyro_bias == pytest.approx(bias, abs=1e-3)
    assert np.max(np.abs(err[t >= 20.0])) < 0.002
    # without the integral term the pitch keeps a steady error ≈ bias_y / kP
    t, err = run_mahony(MahonyFilter(ki=0.0), traj, 30.0, params)
    assert np.mean(err[t >= 20.0]) == pytest.approx(bias[1] / DEFAULT_MAHONY_KP, rel=0.2)


def test_yaw_bias_needs_the_magnetometer() -> None:
    params = SensorParams(seed=5, gyro_bias_rad_s=(0.0, 0.0, 0.02))
    with_mag = MahonyFilter()
    run_mahony(with_mag, static(0.1), 30.0, params)
    assert with_mag.gyro_bias[2] == pytest.approx(0.02, abs=1.5e-3)
    assert abs(with_mag.yaw) < 0.01
    without = MahonyFilter()
    run_mahony(without, static(0.1), 30.0, params, use_mag=False)
    assert abs(without.gyro_bias[2]) < 0.005  # heading is unobservable from gravity alone
    assert abs(without.pitch - 0.1) < 0.003  # ... but pitch is unaffected


def test_large_dt_and_degenerate_inputs() -> None:
    flt = MahonyFilter(initial_quaternion=quaternion_from_pitch(0.2))
    q = flt.quaternion
    assert flt.update((0.0, 1.0, 0.0), (0.0, 0.0, 9.81), 0.0) == q  # dt <= 0: unchanged
    flt.update((0.0, 1.0, 0.0), (0.0, 0.0, 0.0), 0.1)  # zero accel: gyro only, exact rotation
    assert flt.pitch == pytest.approx(0.3, abs=1e-12)
    assert math.fsum(v * v for v in flt.quaternion) == pytest.approx(1.0, abs=1e-15)
    with pytest.raises(ValueError):
        MahonyFilter().initialise((0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        MahonyFilter(kp=-1.0)


# --- encoder tracking observer ---------------------------------------------------------------------------


@pytest.mark.parametrize("zeta", [0.5, 1 / math.sqrt(2), 1.0, 1.5])
@pytest.mark.parametrize("dt", [1e-3, 4e-3, 0.05])
def test_observer_discrete_poles_are_exact(zeta: float, dt: float) -> None:
    obs = AngleTrackingObserver(50.0, zeta)
    alpha, beta = obs.gains(dt)
    wn = 2 * math.pi * 50.0
    z_exact = np.exp(np.roots([1.0, 2 * zeta * wn, wn * wn]) * dt)
    # z² − (2−α−β) z + (1−α) must have the roots exp(s·dt): compare sum and product of the roots
    assert 2.0 - alpha - beta == pytest.approx(float(np.sum(z_exact).real), rel=1e-9, abs=1e-15)
    assert 1.0 - alpha == pytest.approx(float(np.prod(z_exact).real), rel=1e-9, abs=1e-15)
    assert np.all(np.abs(np.roots([1.0, -(2.0 - alpha - beta), 1.0 - alpha])) < 1.0)


def _quantised(angle: float, q: float = 2 * math.pi / 1920) -> float:
    return math.floor(angle / q + 0.5) * q


def _track(rate_of: Callable[[float], float], angle_of: Callable[[float], float], n: int = 3000):
    obs = AngleTrackingObserver()
    est_err, raw_err = [], []
    prev = None
    for k in range(n):
        t = k * DT
        meas = _quantised(angle_of(t))
        _, rate = obs.update(meas, DT)
        if prev is not None and t >= 0.1:
            est_err.append(rate - rate_of(t))
            raw_err.append((meas - prev) / DT - rate_of(t - DT / 2))
        prev = meas
    return np.array(est_err), np.array(raw_err), obs


def test_observer_tracks_constant_speed_far_less_noisy_than_raw_difference() -> None:
    est_err, raw_err, _ = _track(lambda t: 5.3, lambda t: 0.7 + 5.3 * t)
    assert abs(np.mean(est_err)) < 0.01  # type 2: no steady-state error at constant speed
    est_rms, raw_rms = np.sqrt(np.mean(est_err**2)), np.sqrt(np.mean(raw_err**2))
    assert est_rms < 0.15 and np.max(np.abs(est_err)) < 0.5
    assert raw_rms > 1.0  # one-count steps are 3.27 rad/s at 1 kHz
    assert est_rms < raw_rms / 8


def test_observer_ramp_lag_matches_design() -> None:
    accel = 40.0
    est_err, _, obs = _track(lambda t: 1.0 + accel * t, lambda t: t + 0.5 * accel * t * t)
    assert obs.rate_delay_s == pytest.approx(2 / math.sqrt(2) / (2 * math.pi * 50), rel=1e-12)
    expected_lag = accel * (obs.rate_delay_s - DT / 2)  # α·(2ζ/ωn − dt/2) = 0.16 rad/s; measured 0.1615
    assert np.mean(est_err) == pytest.approx(-expected_lag, abs=0.01)
    assert np.max(np.abs(est_err)) < expected_lag + 0.5


def test_observer_irregular_and_large_dt() -> None:
    obs = AngleTrackingObserver()
    rnd = random.Random(3)
    t = 0.0
    obs.update(_quantised(0.0), 0.0)
    errors = []
    for _ in range(3000):
        dt = rnd.choice((1e-3, 1e-3, 1e-3, 2e-3, 3e-3, 7e-3, 50e-3))
        t += dt
        _, rate = obs.update(_quantised(-4.0 * t), dt)
        if t > 0.2:
            errors.append(rate + 4.0)
    assert np.max(np.abs(errors)) < 1.0
    assert abs(np.mean(errors)) < 0.02
    assert obs.update(obs.angle + 1.0, 0.0) == (obs.angle, obs.rate)  # dt <= 0: unchanged


# --- StateEstimator ---------------------------------------------------------------------------------------


def test_state_estimator_first_sample_at_rest_tilted() -> None:
    params = SensorParams(seed=21)
    model = SensorModel(params)
    est = StateEstimator(params.scales)
    x = [0.02, 0.0, PAPER_TILT, 0.0]
    out = est.update(0.0, *model.encoder_counts(x), *model.imu_counts(x, [0.0] * 4))
    assert all(isinstance(v, float) for v in out)
    wheel_angle, wheel_rate, pitch, pitch_rate = out
    assert pitch == pytest.approx(PAPER_TILT, abs=0.01)
    assert wheel_angle == pytest.approx(0.02, abs=0.01 + math.pi / 1920)
    assert abs(pitch_rate) < 0.015 and wheel_rate == pitch_rate
    assert est.samples == 1 and est.initialised


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_state_estimator_recovers_known_trajectory(seed: int) -> None:
    params = SensorParams(seed=seed)
    t, y, x = run_estimator(StateEstimator(params.scales), paper_like, 5.0, params)
    err = y - x
    after = t >= 1.0  # transient: the first sample's accelerometer includes h·θ̈(0) = −0.7 m/s²
    max_err = np.max(np.abs(err[after]), axis=0)
    rms_err = np.sqrt(np.mean(err[after] ** 2, axis=0))
    # tolerances on (Ψ_W, Ψ̇_W, θ_p, θ̇_p); measured worst over seeds 0-5: max 0.012/0.44/0.011/0.025,
    # rms 0.005/0.10/0.005/0.011
    assert np.all(max_err < [0.025, 0.7, 0.02, 0.04]), max_err
    assert np.all(rms_err < [0.008, 0.13, 0.008, 0.015]), rms_err
    assert np.max(np.abs(err[:, 2])) < 0.1  # even the transient stays bounded


def test_state_estimator_with_lost_frames() -> None:
    params = SensorParams(seed=9)
    est = StateEstimator(params.scales)
    t, y, x = run_estimator(est, paper_like, 5.0, params, drop_fraction=0.2)
    assert len(t) < 0.85 * 5001
    err = y[t >= 1.0] - x[t >= 1.0]
    assert np.all(np.max(np.abs(err), axis=0) < [0.025, 0.8, 0.02, 0.04])
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < [0.008, 0.15, 0.008, 0.015])
    assert est.gap_resets == 0 and est.rejected_samples == 0
    assert est.last_dt_s > 0.0


def test_state_estimator_learns_gyro_bias() -> None:
    bias = (0.01, -0.02, 0.005)
    params = SensorParams(seed=6, gyro_bias_rad_s=bias)
    est = StateEstimator(params.scales)
    t, y, x = run_estimator(est, paper_like, 15.0, params)
    assert est.gyro_bias == pytest.approx(bias, abs=1.5e-3)
    err = y[t >= 8.0] - x[t >= 8.0]
    assert np.sqrt(np.mean(err[:, 3] ** 2)) < 0.006
    assert np.max(np.abs(err[:, 2])) < 0.01


def test_acceleration_compensation_reduces_pitch_error() -> None:
    params = SensorParams(seed=0)
    errs = {}
    for tau in (0.0, 0.01):
        t, y, x = run_estimator(
            StateEstimator(params.scales, accel_compensation_filter_s=tau), paper_like, 4.0, params
        )
        errs[tau] = np.sqrt(np.mean((y[t >= 1.0, 2] - x[t >= 1.0, 2]) ** 2))
    assert errs[0.01] < 0.6 * errs[0.0]


def test_state_estimator_is_bit_deterministic() -> None:
    params = SensorParams(seed=13, gyro_bias_rad_s=(0.003, 0.004, -0.002))
    runs = [run_estimator(StateEstimator(params.scales), paper_like, 1.0, params, 0.1)[1] for _ in range(2)]
    assert np.array_equal(runs[0], runs[1])
    est = StateEstimator(params.scales)
    first = run_estimator(est, paper_like, 1.0, params, 0.1)[1]
    est.reset()
    assert np.array_equal(run_estimator(est, paper_like, 1.0, params, 0.1)[1], first)


def test_encoder_wraparound_and_offsets_do_not_change_the_estimate() -> None:
    traj = pitch_sine(0.2, 1.0)

    def moving(t: float) -> tuple[list[float], list[float]]:  # wheel drives forward ~95 counts/s
        x, xd = traj(t)
        return [x[0] + 0.3 * t, x[1] + 0.3, x[2], x[3]], xd

    base = SensorParams(seed=2)
    _, reference, _ = run_estimator(StateEstimator(base.scales), moving, 2.0, base)
    # counters start just below the int32 limit and wrap after ~50 counts; the estimator knows the offsets
    near_wrap = 2**31 - 50
    wrapped = SensorParams(
        seed=2, encoder_offset_left_counts=near_wrap, encoder_offset_right_counts=near_wrap
    )
    est = StateEstimator(
        base.scales, encoder_offset_left_counts=near_wrap, encoder_offset_right_counts=near_wrap
    )
    _, y, _ = run_estimator(est, moving, 2.0, wrapped)
    assert est.encoder_counts_unwrapped[0] > 100
    assert np.array_equal(y, reference)
    # opposite per-side offsets cancel in the mean of the two sides
    skewed = SensorParams(seed=2, encoder_offset_left_counts=40, encoder_offset_right_counts=-40)
    _, y, _ = run_estimator(StateEstimator(base.scales), moving, 2.0, skewed)
    assert np.array_equal(y, reference)


def test_duplicate_timestamps_and_long_gaps() -> None:
    params = SensorParams(seed=3)
    model = SensorModel(params)
    est = StateEstimator(params.scales, reset_after_gap_s=0.5)
    x = [0.0, 0.0, 0.1, 0.0]
    frame = (*model.encoder_counts(x), *model.imu_counts(x, [0.0] * 4))
    assert est.update(0.5, 0, 0, (0, 0, 0), (0, 0, 0), None) == (0.0, 0.0, 0.0, 0.0)  # no gravity: no init
    assert not est.initialised and est.rejected_samples == 1
    est.reset()
    first = est.update(1.0, *frame)
    assert est.update(1.0, *frame) == first  # same timestamp: ignored
    assert est.update(0.9, *frame) == first  # out of order: ignored
    assert est.rejected_samples == 2 and est.samples == 1
    est.update(1.001, *frame)
    # the robot was moved to another tilt during a 2 s outage: restart from the accelerometer
    x = [0.5, 0.0, -0.2, 0.0]
    out = est.update(3.0, *model.encoder_counts(x), *model.imu_counts(x, [0.0] * 4))
    assert est.gap_resets == 1 and est.last_dt_s == pytest.approx(1.999)
    assert out[2] == pytest.approx(-0.2, abs=0.01)
    assert out[0] == pytest.approx(0.5, abs=0.01 + math.pi / 1920)


def test_magnetometer_optional_and_internals_exposed() -> None:
    params = SensorParams(seed=4)
    model = SensorModel(params)
    for use_mag in (True, False):
        est = StateEstimator(SensorScales(), use_magnetometer=use_mag)
        for k in range(500):
            x, xd = paper_like(k * DT)
            g, a, m = model.imu_counts(x, xd)
            est.update(k * DT, *model.encoder_counts(x), g, a, None if k % 2 else m)
        assert est.state[2] == pytest.approx(paper_like(499 * DT)[0][2], abs=0.05)
        assert math.fsum(v * v for v in est.quaternion) == pytest.approx(1.0, abs=1e-12)
        assert len(est.gyro_bias) == 3
        assert est.attitude.ki == DEFAULT_MAHONY_KI and est.attitude.kp == DEFAULT_MAHONY_KP
        assert est.encoder_angle == pytest.approx(x[0] - x[2], abs=0.02)
        assert isinstance(est.encoder_rate, float)
