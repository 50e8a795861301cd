"""One place that turns a control step into log rows, by field name (``twiplab run``, ``sim``, replay).

The records of :mod:`twiplab.log.records` are positional (their field order is the schema). Building an
18-value ControllerState row by position in several places let them drift; here every row is built from a
mapping of field names, checked against the record, and missing numeric fields are NaN. The same functions
work on scalars (one sample, the daemon) and on numpy columns (a whole simulation,
:mod:`twiplab.log.sim_log`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from twiplab.control.base import ControlOutput
from twiplab.log.records import ACTUATOR, CONTROLLER_CODES, CONTROLLER_STATE, PLANT_STATE
from twiplab.log.schema import RecordSpec

# ControllerState field ← ControlOutput attribute (the SMC's internals; NaN for other controllers)
CONTROL_OUTPUT_FIELDS: dict[str, str] = {
    "omega1": "omega1",
    "omega2": "omega2",
    "omega3": "omega3",
    "omega4": "omega4",
    "sigma": "sigma",
    "beta": "beta",
    "gamma": "gamma",
    "switching_gain": "switching_gain",
    "u_equivalent_Nm": "u_equivalent",
    "u_switching_Nm": "u_switching",
}

_FLOAT_TYPES = frozenset({"f64", "f32"})
_FIELD_NAMES: dict[str, tuple[str, ...]] = {}


def row(spec: RecordSpec, values: Mapping[str, Any]) -> list[Any]:
    """The record's values in schema order from ``values`` by field name; a float field not given is NaN.

    An unknown name, or a missing non-float field, is a programming error (KeyError naming it).
    """
    names = _FIELD_NAMES.get(spec.full_name)
    if names is None:
        names = _FIELD_NAMES[spec.full_name] = tuple(f.name for f in spec.fields)
    unknown = set(values) - set(names)
    if unknown:
        raise KeyError(f"{spec.name} has no field {sorted(unknown)[0]!r}")
    out: list[Any] = []
    for f in spec.fields:
        if f.name in values:
            out.append(values[f.name])
        elif f.type in _FLOAT_TYPES:
            out.append(math.nan)
        else:
            raise KeyError(f"{spec.name}.{f.name} is required")
    return out


def plant_state_row(t_s: Any, x: Sequence[Any], wheel_radius_m: float, is_estimate: Any) -> list[Any]:
    return row(
        PLANT_STATE,
        {
            "t_s": t_s,
            "wheel_angle_rad": x[0],
            "wheel_rate_rad_s": x[1],
            "pitch_rad": x[2],
            "pitch_rate_rad_s": x[3],
            "wheel_travel_m": wheel_radius_m * x[0],
            "is_estimate": is_estimate,
        },
    )


def controller_state_row(
    t_s: Any,
    controller_kind: str,
    x: Sequence[Any],
    x_d: Sequence[float],
    control: ControlOutput | Mapping[str, Any] | None,
    u_Nm: Any,
    u_applied_Nm: Any,
    **extra: Any,
) -> list[Any]:
    """A ControllerState row: errors e = x − x_d (eq. 10), the controller's internals, the torques.

    ``control`` is one :class:`ControlOutput`, a mapping of its attribute names to columns (a simulation),
    or None (nothing but what ``extra`` gives, e.g. σ from the board). ``extra`` sets fields by name
    (e.g. ``controller`` as a column of codes for a whole simulation).
    """
    values: dict[str, Any] = {
        "t_s": t_s,
        "controller": CONTROLLER_CODES[controller_kind],
        "e1_rad": x[0] - x_d[0],
        "e2_rad_s": x[1] - x_d[1],
        "e3_rad": x[2] - x_d[2],
        "e4_rad_s": x[3] - x_d[3],
        "u_Nm": u_Nm,
        "u_applied_Nm": u_applied_Nm,
    }
    if isinstance(control, ControlOutput):
        for field, attr in CONTROL_OUTPUT_FIELDS.items():
            values[field] = getattr(control, attr)
    elif control is not None:
        for field, attr in CONTROL_OUTPUT_FIELDS.items():
            values[field] = control[attr]
    values.update(extra)
    return row(CONTROLLER_STATE, values)


def actuator_row(
    t_s: Any,
    torque_total_Nm: Any,
    duty_left: Any,
    duty_right: Any,
    saturated: Any,
    armed: Any,
) -> list[Any]:
    """An ActuatorCommand row; the total torque is shared equally by the two motors."""
    return row(
        ACTUATOR,
        {
            "t_s": t_s,
            "torque_total_Nm": torque_total_Nm,
            "torque_left_Nm": 0.5 * torque_total_Nm,
            "torque_right_Nm": 0.5 * torque_total_Nm,
            "duty_left": duty_left,
            "duty_right": duty_right,
            "saturated": saturated,
            "armed": armed,
        },
    )
