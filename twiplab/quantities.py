"""The paper's quantities as the figures show them: field, label, unit and one colour each.

``twiplab report`` (matplotlib) and ``twiplab view`` (Rerun) both draw x1..x4, e1..e4, σ and u; this table
is what they share, so a quantity has one label and one colour in every figure and panel (x1 and e1 alike:
e1 is x1's error). Field names and units come from the log package's field tables
(:mod:`twiplab.log.records`); the labels are plain text that every renderer shows (no combining
characters: "dΨ_W/dt", not a dotted Ψ, which the Rerun viewer drops).

This module imports no plotting library.
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass

from twiplab.log.records import ACTUATOR, CONTROLLER_STATE, PLANT_STATE
from twiplab.log.schema import RecordSpec

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Quantity:
    field: str  # the log field (``/twip/state`` or ``/twip/control``)
    symbol: str  # e.g. "x2 = dΨ_W/dt"
    unit: str  # from the field table, "" when dimensionless
    colour: RGB

    @property
    def label(self) -> str:
        return f"{self.symbol} [{self.unit}]" if self.unit else self.symbol


def _unit(spec: RecordSpec, name: str) -> str:
    for f in spec.fields:
        if f.name == name:
            return f.unit
    raise KeyError(f"{spec.topic}: no field {name!r}")


def _q(spec: RecordSpec, name: str, symbol: str, colour: RGB) -> Quantity:
    return Quantity(name, symbol, _unit(spec, name), colour)


# Colours read on the viewer's dark background and on a report's white page alike.
# One colour per state component (matplotlib's tab10 first four): x_i and e_i share it.
X_COLOURS: tuple[RGB, RGB, RGB, RGB] = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))

STATES: tuple[Quantity, ...] = (
    _q(PLANT_STATE, "wheel_angle_rad", "x1 = Ψ_W", X_COLOURS[0]),
    _q(PLANT_STATE, "wheel_rate_rad_s", "x2 = dΨ_W/dt", X_COLOURS[1]),
    _q(PLANT_STATE, "pitch_rad", "x3 = θ_p", X_COLOURS[2]),
    _q(PLANT_STATE, "pitch_rate_rad_s", "x4 = dθ_p/dt", X_COLOURS[3]),
)
ERRORS: tuple[Quantity, ...] = (
    _q(CONTROLLER_STATE, "e1_rad", "e1 = x1 − x1,d", X_COLOURS[0]),
    _q(CONTROLLER_STATE, "e2_rad_s", "e2 = x2 − x2,d", X_COLOURS[1]),
    _q(CONTROLLER_STATE, "e3_rad", "e3 = x3 − x3,d", X_COLOURS[2]),
    _q(CONTROLLER_STATE, "e4_rad_s", "e4 = x4 − x4,d", X_COLOURS[3]),
)
SIGMA = _q(CONTROLLER_STATE, "sigma", "σ", (148, 103, 189))
U_TOTAL = _q(CONTROLLER_STATE, "u_Nm", "u (commanded)", (255, 200, 40))
U_APPLIED = _q(CONTROLLER_STATE, "u_applied_Nm", "u (applied)", (150, 150, 150))
U_EQUIVALENT = _q(CONTROLLER_STATE, "u_equivalent_Nm", "u_eq", (23, 190, 207))
U_SWITCHING = _q(CONTROLLER_STATE, "u_switching_Nm", "u_sw", (227, 119, 194))
BETA = _q(CONTROLLER_STATE, "beta", "β", (140, 86, 75))
GAMMA = _q(CONTROLLER_STATE, "gamma", "γ", (188, 189, 34))
SWITCHING_GAIN = _q(CONTROLLER_STATE, "switching_gain", "switching gain", (255, 152, 150))
LEFT = (31, 119, 180)  # left wheel: blue
RIGHT = (214, 39, 40)  # right wheel: red
TORQUE_LEFT = _q(ACTUATOR, "torque_left_Nm", "left motor", LEFT)
TORQUE_RIGHT = _q(ACTUATOR, "torque_right_Nm", "right motor", RIGHT)
DUTY_LEFT = _q(ACTUATOR, "duty_left", "duty left", LEFT)
DUTY_RIGHT = _q(ACTUATOR, "duty_right", "duty right", RIGHT)
REFERENCE: RGB = (110, 110, 110)  # x_d, ±φ, thresholds

STATE_FIELDS: tuple[str, ...] = tuple(q.field for q in STATES)
ERROR_FIELDS: tuple[str, ...] = tuple(q.field for q in ERRORS)
CONTROL_QUANTITIES: tuple[Quantity, ...] = (
    *ERRORS, SIGMA, U_TOTAL, U_APPLIED, U_EQUIVALENT, U_SWITCHING, BETA, GAMMA, SWITCHING_GAIN
)  # fmt: skip
ACTUATOR_QUANTITIES: tuple[Quantity, ...] = (TORQUE_LEFT, TORQUE_RIGHT, DUTY_LEFT, DUTY_RIGHT)


def lighter(colour: RGB, amount: float = 0.55) -> RGB:
    """``colour`` mixed with white (the simulated truth beside the estimate of the same quantity)."""
    r, g, b = (int(round(c + (255 - c) * amount)) for c in colour)
    return (r, g, b)


def hex_colour(colour: RGB) -> str:
    return "#{:02x}{:02x}{:02x}".format(*colour)


def renders(text: str) -> bool:
    """True if ``text`` has no combining characters (which some viewers drop or misplace)."""
    return not any(unicodedata.combining(ch) for ch in text)
