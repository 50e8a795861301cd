"""DC gearmotor model: datasheet figures, signs, saturation and the exact torque <-> duty inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twiplab.motor import (
    DEFAULT_MOTOR_PARAMS,
    DCMotorParams,
    DutyCommand,
    duty_for_torque,
    duty_for_torque_array,
    duty_for_total_torque,
    motor_torque,
    motor_torque_array,
    torque_per_motor,
    total_torque,
)

FREE_SPEED_RAD_S = 330.0 * 2.0 * math.pi / 60.0


def test_defaults_derived_from_the_datasheet() -> None:
    p = DEFAULT_MOTOR_PARAMS
    assert p.supply_voltage_V == 12.0
    assert p.gear_ratio == 30.0
    assert p.gearbox_efficiency == 1.0
    assert p.max_duty == 1.0
    assert p.armature_resistance_ohm == pytest.approx(12.0 / 5.5, rel=1e-12)
    assert p.torque_constant_Nm_per_A == pytest.approx(1.4 / (30.0 * 5.5), rel=1e-12)
    assert p.back_emf_V_s_per_rad == pytest.approx(12.0 / (30.0 * FREE_SPEED_RAD_S), rel=1e-12)
    assert p == DCMotorParams.from_datasheet(
        supply_voltage_V=12.0, gear_ratio=30.0, stall_current_A=5.5, stall_torque_Nm=1.4, free_speed_rpm=330.0
    )


def test_stall_torque_and_free_speed_match_the_datasheet() -> None:
    p = DEFAULT_MOTOR_PARAMS
    assert motor_torque(1.0, 0.0, p) == pytest.approx(1.4, rel=1e-12)
    assert motor_torque(-1.0, 0.0, p) == pytest.approx(-1.4, rel=1e-12)
    assert p.stall_torque_Nm == pytest.approx(1.4, rel=1e-12)
    assert p.stall_current_A == pytest.approx(5.5, rel=1e-12)
    assert p.free_speed_rad_s == pytest.approx(FREE_SPEED_RAD_S, rel=1e-12)
    assert motor_torque(1.0, FREE_SPEED_RAD_S, p) == pytest.approx(0.0, abs=1e-12)
    assert motor_torque(-1.0, -FREE_SPEED_RAD_S, p) == pytest.approx(0.0, abs=1e-12)
    # linear torque-speed line: half the free speed gives half the stall torque
    assert motor_torque(1.0, 0.5 * FREE_SPEED_RAD_S, p) == pytest.approx(0.7, rel=1e-12)
    # the two motors together: 2.8 N·m total stall torque
    assert total_torque(1.0, 1.0, 0.0, 0.0, p) == pytest.approx(2.8, rel=1e-12)


def test_back_emf_opposes_motion() -> None:
    p = DEFAULT_MOTOR_PARAMS
    # coasting with the driver shorted (duty 0): the torque brakes the relative motion
    assert motor_torque(0.0, 10.0, p) < 0.0
    assert motor_torque(0.0, -10.0, p) > 0.0
    # positive duty drives positive torque; torque falls as the wheel speeds up forward
    assert motor_torque(0.5, 0.0, p) > motor_torque(0.5, 5.0, p) > motor_torque(0.5, 10.0, p)
    # beyond the free speed at that duty the motor brakes (generator)
    assert motor_torque(0.5, 0.6 * FREE_SPEED_RAD_S, p) < 0.0
    # holding a torque at speed needs more duty forward, less backward
    assert (
        duty_for_torque(0.3, 10.0, p).duty
        > duty_for_torque(0.3, 0.0, p).duty
        > duty_for_torque(0.3, -10.0, p).duty
    )


def test_duty_clipped_in_forward_model() -> None:
    p = DCMotorParams(max_duty=0.8)
    assert motor_torque(1.5, 3.0, p) == motor_torque(0.8, 3.0, p)
    assert motor_torque(-7.0, 3.0, p) == motor_torque(-0.8, 3.0, p)


def test_saturation_flag_and_value() -> None:
    p = DEFAULT_MOTOR_PARAMS
    cmd = duty_for_torque(5.0, 0.0, p)
    assert isinstance(cmd, DutyCommand)
    assert cmd == (1.0, True)
    assert duty_for_torque(-5.0, 0.0, p) == (-1.0, True)
    # 1.0 N·m is below stall at rest but not reachable at 80 % of the free speed
    assert duty_for_torque(1.0, 0.0, p).saturated is False
    assert duty_for_torque(1.0, 0.8 * FREE_SPEED_RAD_S, p) == (1.0, True)
    limited = DCMotorParams(max_duty=0.5)
    assert duty_for_torque(0.8, 0.0, limited) == (0.5, True)
    assert duty_for_torque(math.nan, 0.0, p) == (0.0, True)


finite = {"allow_nan": False, "allow_infinity": False}
params_strategy = st.builds(
    DCMotorParams,
    supply_voltage_V=st.floats(3.0, 48.0, **finite),
    gear_ratio=st.floats(1.0, 200.0, **finite),
    torque_constant_Nm_per_A=st.floats(1e-3, 0.5, **finite),
    back_emf_V_s_per_rad=st.floats(0.0, 0.5, **finite),
    armature_resistance_ohm=st.floats(0.05, 50.0, **finite),
    gearbox_efficiency=st.floats(0.3, 1.0, **finite),
    max_duty=st.floats(0.1, 1.0, **finite),
)


@settings(max_examples=300, deadline=None)
@given(
    params=params_strategy,
    torque=st.floats(-20.0, 20.0, **finite),
    speed=st.floats(-100.0, 100.0, **finite),
)
def test_inverse_round_trip(params: DCMotorParams, torque: float, speed: float) -> None:
    duty, saturated = duty_for_torque(torque, speed, params)
    assert -params.max_duty <= duty <= params.max_duty
    achieved = motor_torque(duty, speed, params)
    if not saturated:
        assert achieved == pytest.approx(torque, rel=1e-9, abs=1e-9 * params.stall_torque_Nm)
    else:
        # saturated at the limit on the side of the request, delivering less than asked for
        assert abs(duty) == params.max_duty
        if duty > 0:
            assert achieved <= torque + 1e-9
        else:
            assert achieved >= torque - 1e-9


@settings(max_examples=200, deadline=None)
@given(params=params_strategy, duty=st.floats(-1.0, 1.0, **finite), speed=st.floats(-100.0, 100.0, **finite))
def test_forward_then_inverse_recovers_duty(params: DCMotorParams, duty: float, speed: float) -> None:
    clipped = max(-params.max_duty, min(params.max_duty, duty))
    back, _ = duty_for_torque(motor_torque(duty, speed, params), speed, params)
    assert back == pytest.approx(clipped, abs=1e-9)


def test_total_torque_split_between_two_motors() -> None:
    p = DEFAULT_MOTOR_PARAMS
    assert torque_per_motor(1.6) == 0.8
    left, right = duty_for_total_torque(1.6, 2.0, -1.0, p)
    assert not left.saturated and not right.saturated
    assert motor_torque(left.duty, 2.0, p) == pytest.approx(0.8, rel=1e-12)
    assert motor_torque(right.duty, -1.0, p) == pytest.approx(0.8, rel=1e-12)
    assert total_torque(left.duty, right.duty, 2.0, -1.0, p) == pytest.approx(1.6, rel=1e-12)


def test_array_forms_match_scalar() -> None:
    p = DCMotorParams(max_duty=0.9, gearbox_efficiency=0.8)
    rng = np.random.default_rng(5)
    torque = rng.uniform(-3.0, 3.0, 200)
    speed = rng.uniform(-40.0, 40.0, 200)
    duty, sat = duty_for_torque_array(torque, speed, p)
    for i in range(200):
        assert (duty[i], bool(sat[i])) == duty_for_torque(float(torque[i]), float(speed[i]), p)
    forward = motor_torque_array(duty, speed, p)
    for i in range(200):
        assert forward[i] == pytest.approx(
            motor_torque(float(duty[i]), float(speed[i]), p), rel=1e-14, abs=1e-15
        )
    d_nan, s_nan = duty_for_torque_array([math.nan], [0.0], p)
    assert d_nan[0] == 0.0 and bool(s_nan[0])


def test_from_dict_overrides_and_refuses_unknown_keys() -> None:
    p = DCMotorParams.from_dict({"gear_ratio": 50, "max_duty": 0.95})
    assert p.gear_ratio == 50.0 and isinstance(p.gear_ratio, float)
    assert p.max_duty == 0.95
    assert p.armature_resistance_ohm == DEFAULT_MOTOR_PARAMS.armature_resistance_ohm
    assert DCMotorParams.from_dict({}) == DEFAULT_MOTOR_PARAMS
    assert DCMotorParams.from_dict(p.to_dict()) == p
    base = DCMotorParams(supply_voltage_V=24.0)
    assert DCMotorParams.from_dict({"max_duty": 0.5}, base=base).supply_voltage_V == 24.0
    with pytest.raises(ValueError, match="'gear_ration'"):
        DCMotorParams.from_dict({"gear_ration": 30.0})
    with pytest.raises(ValueError, match="'max_duty'"):
        DCMotorParams.from_dict({"max_duty": "full"})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="max_duty"):
        DCMotorParams.from_dict({"max_duty": 1.5})
    with pytest.raises(ValueError, match="armature_resistance_ohm"):
        DCMotorParams(armature_resistance_ohm=0.0)
    with pytest.raises(ValueError, match="gearbox_efficiency"):
        DCMotorParams(gearbox_efficiency=1.2)
    with pytest.raises(ValueError, match="supply_voltage_V"):
        DCMotorParams(supply_voltage_V=math.inf)
