"""The host's per-sample computation (twiplab.pipeline): its 1 kHz shortcuts give what the plain forms give,
bit for bit — the duty law against the motor model's inverse, the count-wise estimator entry against the
vector one, a non-identity IMU mounting through the whole pipeline."""

from __future__ import annotations

import math
import random
import struct
from dataclasses import replace

import numpy as np
import pytest

from tests.conftest import ROOT
from twiplab import protocol as p
from twiplab.config import load_experiment
from twiplab.estimation import StateEstimator
from twiplab.motor import DCMotorParams, DutyLaw, duty_for_torque, motor_torque
from twiplab.pipeline import (
    ControlPipeline,
    DeviceClock,
    SensorFrame,
    duty_bp,
    duty_bp_array,
    make_estimator,
    sensor_scales,
)
from twiplab.sensors import SensorScales


def _bits(v: float) -> bytes:
    return struct.pack("<d", v)


@pytest.mark.parametrize("params", [DCMotorParams(), DCMotorParams(max_duty=0.8, gear_ratio=50.0)])
def test_the_duty_law_inverts_the_motor_model_and_clips(params: DCMotorParams) -> None:
    # the law the pipeline applies every sample, against the forward model it inverts (motor_torque)
    law = DutyLaw(params)
    rng = random.Random(3)
    for _ in range(2000):
        torque, speed = rng.uniform(-3, 3), rng.uniform(-40, 40)
        duty, saturated = law(torque, speed)
        if not saturated:
            assert abs(duty) <= params.max_duty
            assert motor_torque(duty, speed, params) == pytest.approx(torque, rel=1e-12, abs=1e-12)
        else:  # the motor cannot deliver it: full duty towards it still gives less than asked
            assert abs(duty) == params.max_duty
            delivered = motor_torque(duty, speed, params)
            assert delivered < torque if duty > 0 else delivered > torque
    assert law(math.nan, 1.0) == (0.0, True)  # a NaN never drives a motor
    assert law(math.inf, 0.0) == (params.max_duty, True) and law(-math.inf, 0.0) == (-params.max_duty, True)
    assert law(0.0, 0.0) == (0.0, False)


Frame = tuple[float, int, int, tuple[int, ...], tuple[int, ...], tuple[int, ...]]


def _frames(n: int, seed: int) -> list[Frame]:
    rng = random.Random(seed)
    out = []
    t = 0.0
    for k in range(n):
        t += 0.001 if k % 50 else 0.003  # a lost frame now and then: another dt
        out.append(
            (
                t,
                k * 7 - 3 + rng.randint(-2, 2),
                k * 7 + rng.randint(-2, 2),
                tuple(rng.randint(-300, 300) for _ in range(3)),
                (rng.randint(-900, 900), rng.randint(-200, 200), 16384 + rng.randint(-900, 900)),
                tuple(rng.randint(-2000, 2000) for _ in range(3)),
            )
        )
    return out


@pytest.mark.parametrize("use_mag", [True, False])
def test_estimator_count_wise_entry_is_the_vector_one(use_mag: bool) -> None:
    a = StateEstimator(SensorScales(), use_magnetometer=use_mag)
    b = StateEstimator(SensorScales(), use_magnetometer=use_mag)
    for k, (t, el, er, g, acc, m) in enumerate(_frames(600, 5)):
        mag = None if k % 3 == 0 else m  # a sample without a magnetometer reading now and then
        want = a.update(t, el, er, g, acc, mag)
        got = b.update_counts(t, el, er, (*g, *acc, *(mag if mag is not None else (0, 0, 0))))
        assert list(map(_bits, got)) == list(map(_bits, want))
        assert a.quaternion == b.quaternion and a.gyro_bias == b.gyro_bias


def _telemetry(t_us: int, el: int, er: int, g: tuple, acc: tuple, m: tuple) -> p.Telemetry:
    values = dict.fromkeys(p.Telemetry._fields, 0)
    values.update(time_us=t_us, encoder_left=el, encoder_right=er)
    values.update(zip(("gyro_x", "gyro_y", "gyro_z"), g, strict=True))
    values.update(zip(("accel_x", "accel_y", "accel_z"), acc, strict=True))
    values.update(zip(("mag_x", "mag_y", "mag_z"), m, strict=True))
    return p.Telemetry(**values)


def _mounted(axes: list[str], signs: list[int]) -> tuple:
    """paper_sil with the IMU's axes and the encoders' signs given, and a DeviceInfo of the board's scales."""
    exp = load_experiment(ROOT / "experiments" / "paper_sil.yaml")
    exp = replace(exp, estimator=replace(exp.estimator, imu_axes=axes, encoder_signs=signs))
    info = p.DeviceInfo(*([0] * len(p.DeviceInfo._fields)))._replace(
        encoder_counts_per_rev=1920, gyro_full_scale_dps=2000, accel_full_scale_g=2, mag_full_scale_uT=4900,
        telemetry_rate_Hz=1000,
    )  # fmt: skip
    return exp, info


@pytest.mark.parametrize(
    "axes_signs", [(["+x", "+y", "+z"], [1, 1]), (["-y", "+x", "+z"], [-1, 1]), (["+x", "-y", "-z"], [1, -1])]
)
def test_pipeline_step_is_the_frame_estimator_and_controller_composed(axes_signs: tuple) -> None:
    """The pipeline's step (straight from the Telemetry's fields when the mounting is the identity) gives what
    the documented composition gives: SensorFrame.counts → StateEstimator.update → controller → duty."""
    exp, info = _mounted(*axes_signs)
    pipe = ControlPipeline(exp, info)
    frame = SensorFrame(exp)
    est = make_estimator(exp, sensor_scales(info))
    clock = DeviceClock()
    offset = None
    for t_s, el, er, g, acc, m in _frames(300, 9):
        tel = _telemetry(round(t_s * 1e6), el, er, g, acc, m)
        t = clock.seconds(tel.time_us)
        step = pipe.step(t, tel)
        x1, x2, x3, x4 = est.update(t, *frame.counts(tel))
        offset = exp.plant.x0[0] - x1 if offset is None else offset
        assert step.x == (x1 + offset, x2, x3, x4)
        assert step.control is not None
        assert step.u_commanded_Nm == step.control.u
        want = duty_for_torque(0.5 * step.u_applied_Nm, step.x[1] - step.x[3], pipe.motor)
        assert (step.duty_left, step.duty_right) == (want.duty, want.duty)


@pytest.mark.parametrize(
    "axes_signs", [(["+x", "+y", "+z"], [1, 1]), (["-y", "+x", "+z"], [-1, 1]), (["+x", "-y", "-z"], [1, -1])]
)
def test_the_pipeline_on_telemetry_columns_is_its_step_on_each_message(axes_signs: tuple) -> None:
    """Replay's entry: a Telemetry array (no message object per sample) through estimates() and control()
    gives, bit for bit, what step() gives message by message, whatever the mounting (extreme counts too:
    −32768 turned by a sign, counters near the int32 wrap)."""
    from twiplab.protocol.bulk import message_array

    exp, info = _mounted(*axes_signs)
    tels = [
        _telemetry(round(t_s * 1e6), (el + 2**31 - 500) % 2**32 - 2**31, er, g, acc, m)
        for t_s, el, er, g, acc, m in _frames(400, 11)
    ]
    tels[7] = tels[7]._replace(gyro_x=-32768, accel_y=-32768, mag_z=-32768)
    one, columns = ControlPipeline(exp, info), ControlPipeline(exp, info)
    clock = DeviceClock()
    t = [clock.seconds(tel.time_us) for tel in tels]
    want = [one.step(ti, tel) for ti, tel in zip(t, tels, strict=True)]
    estimates = list(columns.estimates(np.array(t), message_array("Telemetry", tels)))
    got = [columns.control(ti, x) for ti, x in zip(t, estimates, strict=True)]
    assert [list(map(_bits, s.x)) for s in got] == [list(map(_bits, s.x)) for s in want]
    assert [s[2:] for s in got] == [s[2:] for s in want] and [s.control for s in got] == [
        s.control for s in want
    ]


def test_duty_basis_points_of_many_round_as_of_one() -> None:
    """duty_bp_array (replay, all samples at once) is duty_bp (the daemon's Command) on every value,
    halves included (both round half to even)."""
    rng = random.Random(4)
    duties = [rng.uniform(-1, 1) for _ in range(5000)]
    duties += [k / 2e4 for k in range(-40, 41)] + [0.5, -0.5, 1.0, -1.0, 0.0, -0.0, 0.99995, -0.00015]
    assert duty_bp_array(duties).tolist() == [duty_bp(d) for d in duties]
    assert duty_bp_array(duties).dtype == np.int64
