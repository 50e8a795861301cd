"""DC gearmotor model: PWM duty <-> output torque at the wheel, and its exact inverse.

The paper (eq. 1) uses the TOTAL torque ``u`` of both motors on the wheels as its input; the body feels
``-u``. Its Figure 4 shows the control as PWM duty at 12 V, but the paper gives no motor model (erratum 7),
so this module supplies the torque <-> duty conversion, with every constant configurable.

Conventions (shared with :mod:`twiplab.sensors` and :mod:`twiplab.estimation`)
-----------------------------------------------------------------------------
* Paper state ``x = [Ψ_W, Ψ̇_W, θ_p, θ̇_p]``: wheel angle to the ground-fixed vertical (rad), its rate,
  body pitch (rad, positive = top leans forward, a rotation about +y = axle to the robot's left) and its
  rate. Positive Ψ_W (also about +y) rolls the robot forward.
* The motors sit in the body, so each motor turns its wheel RELATIVE to the body:
  ``relative_speed_rad_s = Ψ̇_W - θ̇_p`` at the gearbox OUTPUT (wheel side); the motor shaft turns
  ``gear_ratio`` times faster.
* Positive duty drives positive torque on the wheel (about +y, rolling forward); each of the two motors
  supplies half of ``u`` (:func:`torque_per_motor`).

Model (steady-state electrical, inductance neglected: L/R ≈ 1 ms is below the 1 kHz control period)::

    V   = clip(duty, -max_duty, max_duty) * supply_voltage_V
    I   = (V - k_e * G * ω_rel) / R_a                      (armature current, A)
    τ   = η * G * k_t * I                                  (output torque of ONE motor, N·m)

with ``G = gear_ratio``, ``η = gearbox_efficiency`` (a constant factor, so the inverse stays exact).
The driver is assumed to be a locked-antiphase / sign-magnitude H-bridge that applies ``V`` in both
directions, so braking and back-driving follow the same linear law (no current limit is modelled).

Default constants: a Pololu 37D-class 30:1 12 V gearmotor with a 64 CPR encoder (1920 counts per output
revolution). Datasheet figures at 12 V, at the output shaft: stall current 5.5 A, stall torque ≈ 1.4 N·m
(14 kg·cm), free-run speed 330 rpm. With efficiency 1 (losses lumped into k_t, see below)::

    R_a = V / I_stall                    = 12 / 5.5                 = 2.181818 Ω
    k_t = τ_stall / (G * I_stall)        = 1.4 / (30 * 5.5)         = 8.484848e-3 N·m/A
    k_e = V / (G * ω_free)               = 12 / (30 * 330·2π/60)    = 1.157482e-2 V·s/rad

so the model reproduces the stall torque and free speed exactly (:meth:`DCMotorParams.from_datasheet`).
k_t < k_e (an ideal SI motor has k_t = k_e) because the measured stall torque already contains the
gearbox loss: k_t/k_e ≈ 0.73 is the effective gearbox efficiency at stall. The free-run current (≈0.2 A)
is neglected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

__all__ = [
    "DEFAULT_MOTOR_PARAMS",
    "DCMotorParams",
    "DutyCommand",
    "DutyLaw",
    "duty_for_torque",
    "duty_for_torque_array",
    "duty_for_total_torque",
    "motor_torque",
    "motor_torque_array",
    "torque_per_motor",
    "total_torque",
]

RPM_TO_RAD_S = 2.0 * math.pi / 60.0

# Datasheet figures of the default motor (Pololu 37D-class 30:1, 12 V, 64 CPR encoder), at the output shaft.
_DATASHEET_SUPPLY_V = 12.0
_DATASHEET_GEAR_RATIO = 30.0
_DATASHEET_STALL_CURRENT_A = 5.5
_DATASHEET_STALL_TORQUE_NM = 1.4
_DATASHEET_FREE_SPEED_RPM = 330.0

_DEFAULT_R_A = _DATASHEET_SUPPLY_V / _DATASHEET_STALL_CURRENT_A
_DEFAULT_K_T = _DATASHEET_STALL_TORQUE_NM / (_DATASHEET_GEAR_RATIO * _DATASHEET_STALL_CURRENT_A)
_DEFAULT_K_E = _DATASHEET_SUPPLY_V / (_DATASHEET_GEAR_RATIO * _DATASHEET_FREE_SPEED_RPM * RPM_TO_RAD_S)


@dataclass(frozen=True, slots=True)
class DCMotorParams:
    """Constants of ONE DC gearmotor with its driver. Units are in the field names.

    ``torque_constant_Nm_per_A`` and ``back_emf_V_s_per_rad`` are MOTOR-shaft constants (before the
    gearbox); :func:`motor_torque` applies ``gear_ratio`` to both.
    """

    supply_voltage_V: float = _DATASHEET_SUPPLY_V
    gear_ratio: float = _DATASHEET_GEAR_RATIO
    torque_constant_Nm_per_A: float = _DEFAULT_K_T
    back_emf_V_s_per_rad: float = _DEFAULT_K_E
    armature_resistance_ohm: float = _DEFAULT_R_A
    gearbox_efficiency: float = 1.0
    max_duty: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"DCMotorParams.{f.name} must be a finite number, got {value!r}")
        for name in ("supply_voltage_V", "gear_ratio", "torque_constant_Nm_per_A", "armature_resistance_ohm"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"DCMotorParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.back_emf_V_s_per_rad < 0.0:
            raise ValueError(
                f"DCMotorParams.back_emf_V_s_per_rad must be >= 0, got {self.back_emf_V_s_per_rad!r}"
            )
        if not 0.0 < self.gearbox_efficiency <= 1.0:
            raise ValueError(
                f"DCMotorParams.gearbox_efficiency must be in (0, 1], got {self.gearbox_efficiency!r}"
            )
        if not 0.0 < self.max_duty <= 1.0:
            raise ValueError(f"DCMotorParams.max_duty must be in (0, 1], got {self.max_duty!r}")

    # --- construction -------------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, values: Mapping[str, float], base: DCMotorParams | None = None) -> DCMotorParams:
        """Parameters from an experiment file's ``motor`` table: ``base`` (default: the datasheet
        defaults) with the given keys overridden. An unknown key raises ``ValueError`` naming it."""
        return (base if base is not None else cls()).with_overrides(values)

    def with_overrides(self, values: Mapping[str, float]) -> DCMotorParams:
        """A copy with the given fields replaced; unknown keys raise ``ValueError`` naming the key."""
        known = {f.name for f in fields(self)}
        for key in values:
            if key not in known:
                raise ValueError(f"unknown DC motor parameter {key!r} (known: {', '.join(sorted(known))})")
        converted: dict[str, float] = {}
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"DC motor parameter {key!r} must be a number, got {value!r}")
            converted[key] = float(value)
        return replace(self, **converted)

    def to_dict(self) -> dict[str, float]:
        """All fields as a plain dict (the inverse of :meth:`from_dict`)."""
        return asdict(self)

    @classmethod
    def from_datasheet(
        cls,
        *,
        supply_voltage_V: float,
        gear_ratio: float,
        stall_current_A: float,
        stall_torque_Nm: float,
        free_speed_rpm: float,
        max_duty: float = 1.0,
    ) -> DCMotorParams:
        """Constants reproducing a datasheet's stall current, stall torque and free speed (all at the
        OUTPUT shaft, at ``supply_voltage_V``) exactly, with efficiency 1 (see the module docstring)."""
        free_speed_rad_s = free_speed_rpm * RPM_TO_RAD_S
        return cls(
            supply_voltage_V=supply_voltage_V,
            gear_ratio=gear_ratio,
            torque_constant_Nm_per_A=stall_torque_Nm / (gear_ratio * stall_current_A),
            back_emf_V_s_per_rad=supply_voltage_V / (gear_ratio * free_speed_rad_s),
            armature_resistance_ohm=supply_voltage_V / stall_current_A,
            gearbox_efficiency=1.0,
            max_duty=max_duty,
        )

    # --- derived figures (at the output shaft, at full supply voltage) ------------------------------

    @property
    def torque_per_volt_Nm_per_V(self) -> float:
        """Output torque per volt across the armature: η·G·k_t/R_a."""
        return (
            self.gearbox_efficiency
            * self.gear_ratio
            * self.torque_constant_Nm_per_A
            / self.armature_resistance_ohm
        )

    @property
    def stall_torque_Nm(self) -> float:
        """Output torque at duty 1 and zero speed: η·G·k_t·V/R_a (``max_duty`` aside)."""
        return self.torque_per_volt_Nm_per_V * self.supply_voltage_V

    @property
    def back_emf_damping_Nm_s_per_rad(self) -> float:
        """Output torque lost per rad/s of relative speed: η·G²·k_t·k_e/R_a. One motor's torque is
        ``stall_torque_Nm · duty − back_emf_damping_Nm_s_per_rad · ω_rel``."""
        return self.torque_per_volt_Nm_per_V * self.gear_ratio * self.back_emf_V_s_per_rad

    @property
    def stall_current_A(self) -> float:
        return self.supply_voltage_V / self.armature_resistance_ohm

    @property
    def free_speed_rad_s(self) -> float:
        """Output speed at duty 1 where the torque is zero (``inf`` if there is no back-EMF)."""
        if self.back_emf_V_s_per_rad == 0.0:
            return math.inf
        return self.supply_voltage_V / (self.gear_ratio * self.back_emf_V_s_per_rad)


DEFAULT_MOTOR_PARAMS = DCMotorParams()


class DutyCommand(NamedTuple):
    """Result of :func:`duty_for_torque`: the (clipped) duty and whether clipping happened."""

    duty: float
    saturated: bool


def motor_torque(
    duty: float, relative_speed_rad_s: float, params: DCMotorParams = DEFAULT_MOTOR_PARAMS
) -> float:
    """Output torque (N·m) of ONE motor on its wheel.

    ``duty`` in [-1, 1] (clipped to ±``max_duty``); ``relative_speed_rad_s`` is the wheel speed relative to
    the body at the gearbox output, ``Ψ̇_W - θ̇_p``. Positive back-EMF opposes positive duty:
    τ = η·G·k_t·(duty·V_supply − G·k_e·ω_rel)/R_a = stall torque · duty − back-EMF damping · ω_rel.
    """
    max_duty = params.max_duty
    if duty > max_duty:
        duty = max_duty
    elif duty < -max_duty:
        duty = -max_duty
    return params.stall_torque_Nm * duty - params.back_emf_damping_Nm_s_per_rad * relative_speed_rad_s


class DutyLaw:
    """:func:`duty_for_torque` for one motor's parameters, with its derived figures (stall torque, back-EMF
    damping) computed once: for a loop that calls it every sample. ``law(torque_Nm, relative_speed_rad_s)``
    is ``(duty, saturated)``: the exact inverse of :func:`motor_torque` inside ±``max_duty``; outside, the
    duty is clipped and ``saturated`` is True (the motor then delivers ``motor_torque(duty, ...)``, not
    ``torque_Nm``). A NaN torque gives duty 0.0 and ``saturated=True``."""

    __slots__ = ("_damping", "_max_duty", "_stall")

    def __init__(self, params: DCMotorParams = DEFAULT_MOTOR_PARAMS) -> None:
        self._damping = params.back_emf_damping_Nm_s_per_rad
        self._stall = params.stall_torque_Nm
        self._max_duty = params.max_duty

    def __call__(self, torque_Nm: float, relative_speed_rad_s: float) -> tuple[float, bool]:
        duty = (torque_Nm + self._damping * relative_speed_rad_s) / self._stall
        max_duty = self._max_duty
        if duty > max_duty:
            return max_duty, True
        if duty < -max_duty:
            return -max_duty, True
        if duty != duty:  # NaN
            return 0.0, True
        return duty, False


def duty_for_torque(
    torque_Nm: float, relative_speed_rad_s: float, params: DCMotorParams = DEFAULT_MOTOR_PARAMS
) -> DutyCommand:
    """Duty that makes ONE motor deliver ``torque_Nm`` at its output at the given relative speed
    (:class:`DutyLaw`, the one definition)."""
    return DutyCommand(*DutyLaw(params)(torque_Nm, relative_speed_rad_s))


def torque_per_motor(total_torque_Nm: float) -> float:
    """Each of the two motors supplies half of the paper's total torque ``u``."""
    return 0.5 * total_torque_Nm


def duty_for_total_torque(
    total_torque_Nm: float,
    relative_speed_left_rad_s: float,
    relative_speed_right_rad_s: float,
    params: DCMotorParams = DEFAULT_MOTOR_PARAMS,
) -> tuple[DutyCommand, DutyCommand]:
    """(left, right) duties for the paper's total torque ``u``, each motor giving ``u/2`` at its own speed."""
    half = 0.5 * total_torque_Nm
    return (
        duty_for_torque(half, relative_speed_left_rad_s, params),
        duty_for_torque(half, relative_speed_right_rad_s, params),
    )


def total_torque(
    duty_left: float,
    duty_right: float,
    relative_speed_left_rad_s: float,
    relative_speed_right_rad_s: float,
    params: DCMotorParams = DEFAULT_MOTOR_PARAMS,
) -> float:
    """The paper's ``u``: the sum of both motors' output torques (N·m)."""
    return motor_torque(duty_left, relative_speed_left_rad_s, params) + motor_torque(
        duty_right, relative_speed_right_rad_s, params
    )


# --- vectorised forms (whole logs / simulation results; same formulas, numpy arrays) --------------------


def motor_torque_array(
    duty: npt.ArrayLike, relative_speed_rad_s: npt.ArrayLike, params: DCMotorParams = DEFAULT_MOTOR_PARAMS
) -> npt.NDArray[np.float64]:
    """:func:`motor_torque` element-wise over broadcastable arrays."""
    d = np.clip(np.asarray(duty, dtype=np.float64), -params.max_duty, params.max_duty)
    omega = np.asarray(relative_speed_rad_s, dtype=np.float64)
    return params.stall_torque_Nm * d - params.back_emf_damping_Nm_s_per_rad * omega


def duty_for_torque_array(
    torque_Nm: npt.ArrayLike,
    relative_speed_rad_s: npt.ArrayLike,
    params: DCMotorParams = DEFAULT_MOTOR_PARAMS,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """:func:`duty_for_torque` element-wise: ``(duty, saturated)`` arrays (NaN torque → 0.0, saturated)."""
    torque = np.asarray(torque_Nm, dtype=np.float64)
    omega = np.asarray(relative_speed_rad_s, dtype=np.float64)
    raw = (torque + params.back_emf_damping_Nm_s_per_rad * omega) / params.stall_torque_Nm
    nan = np.isnan(raw)
    saturated = nan | (np.abs(raw) > params.max_duty)
    duty = np.where(nan, 0.0, np.clip(raw, -params.max_duty, params.max_duty))
    return duty, saturated
