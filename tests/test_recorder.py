"""The recorder's rows: every field in schema order, named once, NaN where a controller has no value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twiplab.control.base import ControlOutput
from twiplab.log.records import ACTUATOR, CONTROLLER_CODES, CONTROLLER_STATE, PLANT_STATE
from twiplab.recorder import RowLayout, actuator_row, controller_state_row, plant_state_row, row


def _named(spec, values):
    return dict(zip(spec.field_names, values, strict=True))


def test_plant_state_row_puts_each_value_in_its_field() -> None:
    got = _named(PLANT_STATE, plant_state_row(0.5, (1.0, 2.0, 0.1, -0.2), 0.06, True))
    assert got == {
        "t_s": 0.5,
        "wheel_angle_rad": 1.0,
        "wheel_rate_rad_s": 2.0,
        "pitch_rad": 0.1,
        "pitch_rate_rad_s": -0.2,
        "wheel_travel_m": 0.06 * 1.0,
        "is_estimate": True,
    }


def test_controller_state_row_of_an_smc_output() -> None:
    out = ControlOutput(1.5, 0.2, 0.01, 0.02, 0.03, 0.04, 3.0, 4.0, 5.0, 0.5, 1.0)
    got = _named(
        CONTROLLER_STATE,
        controller_state_row(2.0, "smc", (1.0, 2.0, 3.0, 4.0), (0.5, 0, 0, 0), out, 1.5, 1.2),
    )
    assert got == {
        "t_s": 2.0,
        "controller": CONTROLLER_CODES["smc"],
        "e1_rad": 0.5,
        "e2_rad_s": 2.0,
        "e3_rad": 3.0,
        "e4_rad_s": 4.0,
        "omega1": 0.01,
        "omega2": 0.02,
        "omega3": 0.03,
        "omega4": 0.04,
        "sigma": 0.2,
        "beta": 3.0,
        "gamma": 4.0,
        "switching_gain": 5.0,
        "u_equivalent_Nm": 0.5,
        "u_switching_Nm": 1.0,
        "u_Nm": 1.5,
        "u_applied_Nm": 1.2,
    }


def test_a_controller_without_internals_leaves_them_nan() -> None:
    got = _named(
        CONTROLLER_STATE, controller_state_row(0.0, "lqr", (0, 0, 0, 0), (0, 0, 0, 0), None, 1.0, 1.0)
    )
    assert got["u_Nm"] == 1.0 and got["controller"] == CONTROLLER_CODES["lqr"]
    assert all(math.isnan(got[name]) for name in ("sigma", "beta", "omega1", "u_switching_Nm"))
    device = _named(
        CONTROLLER_STATE,
        controller_state_row(0.0, "device", (0, 0, 0, 0), (0, 0, 0, 0), None, 2.0, 2.0, sigma=0.3),
    )
    assert device["sigma"] == 0.3 and math.isnan(device["beta"])


def test_rows_of_columns_for_a_whole_simulation() -> None:
    t = np.array([0.0, 0.001])
    got = _named(ACTUATOR, actuator_row(t, np.array([1.0, -2.0]), t, t, np.array([False, True]), True))
    assert got["torque_left_Nm"].tolist() == [0.5, -1.0] and got["armed"] is True


def test_names_are_checked_when_a_layout_is_made() -> None:
    with pytest.raises(KeyError, match="no field 'pitch'"):
        RowLayout(PLANT_STATE, ("t_s", "pitch"))
    with pytest.raises(KeyError, match="is_estimate is required"):
        RowLayout(PLANT_STATE, ("t_s",))
    with pytest.raises(KeyError, match="no field 'bogus'"):
        row(ACTUATOR, {"t_s": 0.0, "bogus": 1.0})
