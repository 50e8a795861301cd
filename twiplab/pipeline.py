"""The host's computation for one Telemetry sample, without I/O: estimate → control → torque → PWM duty.

The daemon runs it live; ``twiplab replay --mode controller`` runs the very same code on recorded Telemetry,
so a log made by this version with the same settings reproduces its Commands exactly.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import replace
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.control import ControlOutput
from twiplab.control.factory import make_controller
from twiplab.estimation import State, StateEstimator
from twiplab.motor import DutyLaw
from twiplab.sensors import Counts3, ImuMounting, SensorScales

_U32_HALF = 1 << 31


def unwrap_time_us(raw: np.ndarray) -> np.ndarray:
    """A recorded u32 µs device-time column, unwrapped (int64) by the rule of :class:`DeviceClock`: a step
    back of more than half the range is a wrap; a smaller one (a device reset) stays a jump back."""
    t = np.asarray(raw).astype(np.int64)
    wraps = np.concatenate([[0], np.cumsum((np.diff(t) < -_U32_HALF).astype(np.int64))])
    return t + (wraps << 32)


class DeviceClock:
    """Device time (u32 µs, wrapping every 71.6 min) → experiment seconds, t = 0 at the first sample."""

    def __init__(self) -> None:
        self.t0_us: int | None = None
        self._last = 0
        self._wraps = 0

    def seconds(self, time_us: int) -> float:
        if time_us - self._last < -_U32_HALF:
            self._wraps += 1
        self._last = time_us
        full = time_us + (self._wraps << 32)
        if self.t0_us is None:
            self.t0_us = full
        return (full - self.t0_us) * 1e-6


def saturate_torque(u_Nm: float, limit_Nm: float | None) -> tuple[float, bool]:
    """(the total torque within ±``limit_Nm``, whether it was limited); None = no limit. A NaN torque is
    no torque (and counts as limited): a NaN must never reach the motors."""
    if u_Nm != u_Nm:
        return 0.0, True
    if limit_Nm is not None and (u_Nm > limit_Nm or u_Nm < -limit_Nm):
        return (limit_Nm if u_Nm > 0 else -limit_Nm), True
    return u_Nm, False


class Step(NamedTuple):
    x: tuple[float, float, float, float]  # estimated (Ψ_W, Ψ̇_W, θ_p, θ̇_p)
    control: ControlOutput | None  # None for controller.type none (the firmware controls)
    u_commanded_Nm: float  # the controller's total torque
    u_applied_Nm: float  # after the torque limit (plant.torque_limit_Nm)
    duty_left: float  # −1..1
    duty_right: float
    saturated: bool  # torque or duty limited

    @property
    def duty_bp(self) -> tuple[int, int]:
        """The Command's duty fields (basis points, ±10000 = ±100 %): :func:`duty_bp`."""
        return duty_bp(self.duty_left), duty_bp(self.duty_right)


def duty_bp(duty: float) -> int:
    """A Command's duty field for a duty of −1..1: basis points (±10000 = ±100 %), rounded half to even."""
    return round(duty * 1e4)


def duty_bp_array(duty: npt.ArrayLike) -> np.ndarray:
    """:func:`duty_bp` of many duties at once (int64): the same product, the same rounding (half to even)."""
    return np.rint(np.asarray(duty, dtype=float) * 1e4).astype(np.int64)


def sensor_scales(info: p.DeviceInfo) -> SensorScales:
    """The count scales the device reported in its DeviceInfo."""
    return SensorScales(
        counts_per_rev=info.encoder_counts_per_rev,
        gyro_full_scale_dps=info.gyro_full_scale_dps,
        accel_full_scale_g=info.accel_full_scale_g,
        mag_full_scale_uT=info.mag_full_scale_uT,
    )


def controller_experiment(exp: Experiment, telemetry_rate_hz: float) -> Experiment:
    """The controller runs once per Telemetry sample: its rate is the device's telemetry rate."""
    if exp.controller.rate_hz == telemetry_rate_hz:
        return exp
    return replace(exp, controller=replace(exp.controller, rate_hz=float(telemetry_rate_hz)))


class SensorFrame:
    """Raw Telemetry counts in the host's body frame: the IMU's mounting (``estimator.imu_axes``) and the
    encoders' signs (``estimator.encoder_signs``) undone, so the estimator sees forward, left, up."""

    def __init__(self, exp: Experiment) -> None:
        self.mounting = ImuMounting(tuple(exp.estimator.imu_axes))  # type: ignore[arg-type]
        self.encoder_signs = tuple(exp.estimator.encoder_signs)
        self.identity = self.mounting.identity and self.encoder_signs == (1, 1)

    def counts(self, tel: Any) -> tuple[Any, Any, Counts3, Counts3, Counts3]:
        """(encoder left, right, gyro, accel, mag) in body axes, of a Telemetry (ints), or of an object
        holding a Telemetry's count fields as int64 arrays (arrays: the same integer arithmetic)."""
        gyro = (tel.gyro_x, tel.gyro_y, tel.gyro_z)
        accel = (tel.accel_x, tel.accel_y, tel.accel_z)
        mag = (tel.mag_x, tel.mag_y, tel.mag_z)
        if self.identity:
            return tel.encoder_left, tel.encoder_right, gyro, accel, mag
        m = self.mounting
        sl, sr = self.encoder_signs
        return (
            sl * tel.encoder_left,
            sr * tel.encoder_right,
            m.to_body(gyro),
            m.to_body(accel),
            m.to_body(mag),
        )


def make_estimator(exp: Experiment, scales: SensorScales) -> StateEstimator:
    """The state estimator with the experiment's ``estimator`` settings (the host's, and the simulated
    firmware's for ONBOARD mode)."""
    e = exp.estimator
    return StateEstimator(
        scales,
        mahony_kp=e.mahony_kp,
        mahony_ki=e.mahony_ki,
        use_magnetometer=e.use_magnetometer,
        wheel_bandwidth_hz=e.wheel_bandwidth_hz,
        imu_height_m=e.imu_height_m,
        wheel_radius_m=exp.plant.params.R,
        accel_compensation_filter_s=e.accel_compensation_filter_s,
    )


ARM_CHECK_WINDOW_S = 0.05  # the upright check before arming looks at this much Telemetry


def arm_after_samples(telemetry_rate_hz: float) -> int:
    """How many Telemetry samples the host checks (commanding DISARMED) before its first armed Command."""
    return max(1, round(ARM_CHECK_WINDOW_S * telemetry_rate_hz))


# Where the counts sit in a Telemetry (gyro, accel, mag: nine consecutive fields), for the 1 kHz path.
_TELEMETRY_FIELDS = p.Telemetry._fields
_ENCODER_LEFT = _TELEMETRY_FIELDS.index("encoder_left")
_ENCODER_RIGHT = _TELEMETRY_FIELDS.index("encoder_right")
_IMU = _TELEMETRY_FIELDS.index("gyro_x")
_IMU_END = _IMU + 9
assert _TELEMETRY_FIELDS[_IMU:_IMU_END] == (
    *("gyro_x", "gyro_y", "gyro_z"),
    *("accel_x", "accel_y", "accel_z"),
    *("mag_x", "mag_y", "mag_z"),
)
_COUNT_FIELDS = ("encoder_left", "encoder_right", *_TELEMETRY_FIELDS[_IMU:_IMU_END])
_new_tuple = tuple.__new__  # a NamedTuple from its values without its Python-level __new__


class ControlPipeline:
    """``telemetry_rate_hz``: the rate the board runs at (read back after configuring it; default: the
    DeviceInfo's)."""

    def __init__(self, exp: Experiment, info: p.DeviceInfo, telemetry_rate_hz: float | None = None) -> None:
        rate = float(info.telemetry_rate_Hz if telemetry_rate_hz is None else telemetry_rate_hz)
        self.estimator = make_estimator(exp, sensor_scales(info))
        self.frame = SensorFrame(exp)
        self.kind = exp.controller.type
        self.controller = make_controller(controller_experiment(exp, rate)) if self.kind != "none" else None
        self.motor = exp.motor_params()
        self.duty_for_torque = DutyLaw(self.motor)
        self.torque_limit = exp.plant.torque_limit_Nm
        self.wheel_start = exp.plant.x0[0]
        self.wheel_offset: float | None = None
        # the 1 kHz path's bound methods, looked up once
        self._identity_frame = self.frame.identity
        self._update_counts = self.estimator.update_counts
        self._control = self.controller.step if self.controller is not None else None

    def step(self, t: float, tel: p.Telemetry) -> Step:
        """One Telemetry sample at experiment time ``t`` [s]: estimate → control → torque → duty."""
        if self._identity_frame:  # the counts as they are: straight from the Telemetry's fields
            x = self.estimate(t, tel[_ENCODER_LEFT], tel[_ENCODER_RIGHT], tel[_IMU:_IMU_END])
        else:
            enc_l, enc_r, gyro, accel, mag = self.frame.counts(tel)
            x = self.estimate(t, enc_l, enc_r, (*gyro, *accel, *mag))
        return self.control(t, x)

    def estimates(self, t_s: np.ndarray, telemetry: np.ndarray) -> Iterator[State]:
        """:meth:`estimate` of each row of a Telemetry array (raw field values, one row per sample, as
        :func:`~twiplab.protocol.bulk.message_array` holds them) at the times ``t_s`` [s], in order, without a
        message object per sample: the counts are put in body axes column by column (the same integer
        arithmetic as :meth:`step`), then fed to :meth:`estimate` as Python ints."""
        columns = SimpleNamespace(**{name: telemetry[name].astype(np.int64) for name in _COUNT_FIELDS})
        enc_l, enc_r, gyro, accel, mag = self.frame.counts(columns)
        imu = zip(*(np.asarray(c).tolist() for c in (*gyro, *accel, *mag)), strict=True)
        return map(self.estimate, t_s.tolist(), enc_l.tolist(), enc_r.tolist(), imu)

    def estimate(self, t: float, enc_left: int, enc_right: int, imu_counts: Sequence[int]) -> State:
        """The first half of :meth:`step`: the state estimated from a sample's counts in body axes
        (:meth:`SensorFrame.counts`): the encoders, and the IMU's nine counts (gyro, accelerometer,
        magnetometer x, y, z)."""
        x1, x2, x3, x4 = self._update_counts(t, enc_left, enc_right, imu_counts)
        offset = self.wheel_offset
        if offset is None:
            # Encoders count from the device's reset: the wheel angle is measured from the start of the run,
            # where it is plant.x0[0] (the paper's x1(0)).
            offset = self.wheel_offset = self.wheel_start - x1
        return (x1 + offset, x2, x3, x4)

    def control(self, t: float, x: State) -> Step:
        """The second half of :meth:`step`: controller → torque limit → duty, on the estimated state ``x``
        (it does not depend on the estimator: given the estimates, it can run apart from them)."""
        control_step = self._control
        if control_step is None:
            return _new_tuple(Step, (x, None, 0.0, 0.0, 0.0, 0.0, False))
        x1, x2, x3, x4 = x
        control = control_step(t, x1, x2, x3, x4)
        u = control[0]  # ControlOutput.u
        u_applied, limited = saturate_torque(u, self.torque_limit)
        duty, saturated = self.duty_for_torque(0.5 * u_applied, x2 - x4)
        return _new_tuple(Step, (x, control, u, u_applied, duty, duty, saturated or limited))
