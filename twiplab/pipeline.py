"""The host's computation for one Telemetry sample, without I/O: estimate → control → torque → PWM duty.

The daemon runs it live; ``twiplab replay --mode controller`` runs the very same code on recorded Telemetry,
so a log made by this version with the same settings reproduces its Commands exactly.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.control import ControlOutput, make_controller
from twiplab.estimation import StateEstimator
from twiplab.motor import duty_for_torque
from twiplab.sensors import SensorScales


class DeviceClock:
    """Device time (u32 µs, wrapping every 71.6 min) → experiment seconds, t = 0 at the first sample."""

    def __init__(self) -> None:
        self.t0_us: int | None = None
        self._last = 0
        self._wraps = 0

    def seconds(self, time_us: int) -> float:
        if time_us < self._last and self._last - time_us > 0x80000000:
            self._wraps += 1
        self._last = time_us
        full = time_us + (self._wraps << 32)
        if self.t0_us is None:
            self.t0_us = full
        return (full - self.t0_us) * 1e-6


class Step(NamedTuple):
    x: tuple[float, float, float, float]  # estimated (Ψ_W, Ψ̇_W, θ_p, θ̇_p)
    out: ControlOutput | None  # None for controller.type none (the firmware controls)
    u_cmd: float  # commanded total torque, N·m
    u: float  # after the torque limit
    duty_left: float  # −1..1
    duty_right: float
    saturated: bool

    @property
    def duty_bp(self) -> tuple[int, int]:
        """The Command's duty fields (basis points, ±10000 = ±100 %)."""
        return round(self.duty_left * 1e4), round(self.duty_right * 1e4)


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


class ControlPipeline:
    def __init__(self, exp: Experiment, info: p.DeviceInfo) -> None:
        self.estimator = make_estimator(exp, sensor_scales(info))
        self.kind = exp.controller.type
        self.controller = (
            make_controller(controller_experiment(exp, info.telemetry_rate_Hz))
            if self.kind != "none"
            else None
        )
        self.motor = exp.motor_params()
        self.torque_limit = exp.plant.torque_limit_Nm
        self.wheel_start = exp.plant.x0[0]
        self.wheel_offset: float | None = None

    def step(self, t: float, tel: p.Telemetry) -> Step:
        x1, x2, x3, x4 = self.estimator.update(
            t,
            tel.encoder_left,
            tel.encoder_right,
            (tel.gyro_x, tel.gyro_y, tel.gyro_z),
            (tel.accel_x, tel.accel_y, tel.accel_z),
            (tel.mag_x, tel.mag_y, tel.mag_z),
        )
        if self.wheel_offset is None:
            # Encoders count from the device's reset: the wheel angle is measured from the start of the run,
            # where it is plant.x0[0] (the paper's x1(0)).
            self.wheel_offset = self.wheel_start - x1
        x1 += self.wheel_offset
        x = (x1, x2, x3, x4)
        if self.controller is None:
            return Step(x, None, 0.0, 0.0, 0.0, 0.0, False)
        out = self.controller.step(t, x1, x2, x3, x4)
        u = u_cmd = out.u
        lim = self.torque_limit
        if lim is not None and abs(u) > lim:
            u = math.copysign(lim, u)
        d = duty_for_torque(0.5 * u, x2 - x4, self.motor)
        sat = d.saturated or (lim is not None and abs(u_cmd) > lim)
        return Step(x, out, u_cmd, u, d.duty, d.duty, sat)
