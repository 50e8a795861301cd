"""One place that turns a control step into log rows, by field name (``twiplab run``, ``sim``, replay).

The records of :mod:`twiplab.log.records` are positional (their field order is the schema). Building an
18-value ControllerState row by position in several places let them drift; here every row is named field
by field, checked against the record, and missing numeric fields are NaN. The same functions work on
scalars (one sample, the daemon) and on numpy columns (a whole simulation, :mod:`twiplab.log.sim_log`).

The daemon builds these rows at 1 kHz, so the names are resolved once, at import: a :class:`RowLayout`
maps the values a builder gives (in the builder's own order) to the schema's order with one C-level
``itemgetter`` call per row, no dictionary per sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from operator import itemgetter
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


class RowLayout:
    """The fields of ``spec`` a builder gives, in the builder's order; :meth:`row` puts them in schema
    order, with NaN for every float field not given. A name None is a value the builder gives that the
    record does not take (so a whole tuple, e.g. a :class:`ControlOutput`, can be passed as it is).

    An unknown name, or a non-float field not given, is a programming error: KeyError naming it, raised
    when the layout is made (at import for the builders below), not per row.
    """

    def __init__(self, spec: RecordSpec, names: Sequence[str | None]) -> None:
        known = spec.field_names
        unknown = [n for n in names if n is not None and n not in known]
        if unknown:
            raise KeyError(f"{spec.name} has no field {unknown[0]!r}")
        self.spec = spec
        self.names = tuple(names)
        given = {name: i for i, name in enumerate(self.names) if name is not None}
        missing = len(self.names)  # the index of the NaN appended to the values
        order = []
        for f in spec.fields:
            if f.name in given:
                order.append(given[f.name])
            elif f.type in _FLOAT_TYPES:
                order.append(missing)
            else:
                raise KeyError(f"{spec.name}.{f.name} is required")
        self._order = itemgetter(*order)
        # the 1 kHz path: values already in schema order are the row; without a NaN to add, no padding
        self._as_given = order == list(range(len(self.names)))
        self._padded = missing in order
        # the builders' fast path: the itemgetter from the given values (None when padding is needed)
        self.order: Callable[[Sequence[Any]], Any] | None = None if self._padded else self._order

    @property
    def as_given(self) -> bool:
        """The values a builder gives are the row as they are (schema order, nothing to pad)."""
        return self._as_given

    def row(self, values: Sequence[Any]) -> tuple[Any, ...]:
        """``values`` (one per name, the layout's order) in schema order."""
        if self._as_given:
            return tuple(values)
        if self._padded:
            return self._order((*values, math.nan))  # type: ignore[no-any-return]
        return self._order(values)  # type: ignore[no-any-return]


def row(spec: RecordSpec, values: Mapping[str, Any]) -> tuple[Any, ...]:
    """The record's values in schema order from ``values`` by field name; a float field not given is NaN."""
    return RowLayout(spec, tuple(values)).row(tuple(values.values()))


_PLANT = RowLayout(
    PLANT_STATE,
    (
        "t_s",
        "wheel_angle_rad",
        "wheel_rate_rad_s",
        "pitch_rad",
        "pitch_rate_rad_s",
        "wheel_travel_m",
        "is_estimate",
    ),
)


def plant_state_row(t_s: Any, x: Sequence[Any], wheel_radius_m: float, is_estimate: Any) -> tuple[Any, ...]:
    # the layout gives every field in schema order (checked below, at import): the values are the row
    return (t_s, x[0], x[1], x[2], x[3], wheel_radius_m * x[0], is_estimate)


if not _PLANT.as_given:
    raise ImportError(f"plant_state_row: {PLANT_STATE.name} is not {_PLANT.names}")


_CONTROLLER_BASE = ("t_s", "controller", "e1_rad", "e2_rad_s", "e3_rad", "e4_rad_s", "u_Nm", "u_applied_Nm")
_CONTROL_FIELD_OF = {attr: field for field, attr in CONTROL_OUTPUT_FIELDS.items()}
# the base values, then a whole ControlOutput (its total torque u is u_Nm already: not taken twice)
_CONTROLLER_WITH_OUTPUT = RowLayout(
    CONTROLLER_STATE, _CONTROLLER_BASE + tuple(_CONTROL_FIELD_OF.get(a) for a in ControlOutput._fields)
)
_CONTROLLER_BARE = RowLayout(CONTROLLER_STATE, _CONTROLLER_BASE)
# a ControlOutput gives every field: the row is one itemgetter call on the values (no NaN to add)
_with_output_order = _CONTROLLER_WITH_OUTPUT.order
if _with_output_order is None:
    raise ImportError(f"{CONTROLLER_STATE.name}: a ControlOutput no longer gives every field")
_WITH_OUTPUT_ORDER: Callable[[Sequence[Any]], Any] = _with_output_order


def controller_state_row(
    t_s: Any,
    controller_kind: str,
    x: Sequence[Any],
    x_d: Sequence[float],
    control: ControlOutput | Mapping[str, Any] | None,
    u_Nm: Any,
    u_applied_Nm: Any,
    **extra: Any,
) -> tuple[Any, ...]:
    """A ControllerState row: errors e = x − x_d (eq. 10), the controller's internals, the torques.

    ``control`` is one :class:`ControlOutput`, a mapping of its attribute names to columns (a simulation),
    or None (nothing but what ``extra`` gives, e.g. σ from the board). ``extra`` sets fields by name
    (e.g. ``controller`` as a column of codes for a whole simulation).
    """
    base = (
        t_s,
        CONTROLLER_CODES[controller_kind],
        x[0] - x_d[0],
        x[1] - x_d[1],
        x[2] - x_d[2],
        x[3] - x_d[3],
        u_Nm,
        u_applied_Nm,
    )
    if not extra:
        if isinstance(control, ControlOutput):
            return _WITH_OUTPUT_ORDER((*base, *control))  # type: ignore[no-any-return]
        if control is None:
            return _CONTROLLER_BARE.row(base)
    values: dict[str, Any] = dict(zip(_CONTROLLER_BASE, base, strict=True))
    if isinstance(control, ControlOutput):
        for field, attr in CONTROL_OUTPUT_FIELDS.items():
            values[field] = getattr(control, attr)
    elif control is not None:
        for field, attr in CONTROL_OUTPUT_FIELDS.items():
            values[field] = control[attr]
    values.update(extra)
    return row(CONTROLLER_STATE, values)


_ACTUATOR = RowLayout(
    ACTUATOR,
    (
        "t_s",
        "torque_total_Nm",
        "torque_left_Nm",
        "torque_right_Nm",
        "duty_left",
        "duty_right",
        "saturated",
        "armed",
    ),
)


def actuator_row(
    t_s: Any,
    torque_total_Nm: Any,
    duty_left: Any,
    duty_right: Any,
    saturated: Any,
    armed: Any,
) -> tuple[Any, ...]:
    """An ActuatorCommand row; the total torque is shared equally by the two motors."""
    half = 0.5 * torque_total_Nm
    # the layout gives every field in schema order (checked below, at import): the values are the row
    return (t_s, torque_total_Nm, half, half, duty_left, duty_right, saturated, armed)


if not _ACTUATOR.as_given:
    raise ImportError(f"actuator_row: {ACTUATOR.name} is not {_ACTUATOR.names}")
