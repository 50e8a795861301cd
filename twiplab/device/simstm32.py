"""The simulated STM32: the firmware's behaviour around the simulator's plant, without any I/O.

:class:`SimulatedStm32` is the board as the host sees it through the protocol (``protocols/README.md``):

* Boot: sends DeviceInfo (``handshake`` NO_HELLO) and an Event RESET. A HostHello is answered with
  DeviceInfo; its ``handshake`` says whether the host's protocol hash matches (arming is refused if not).
* Commands: mode DISARMED / ARMED / ESTOP / ONBOARD; the duties go through the DC-motor model
  (:mod:`twiplab.motor`) into the nonlinear plant of eq. (3); the duty limit parameter clips them.
* Every telemetry period: the plant advances (RK4, ``device.sim.substeps`` steps, the motor torques
  re-evaluated at every stage, the experiment's disturbances applied), encoder counts and raw IMU counts
  are produced by :class:`~twiplab.sensors.SensorModel` (seeded noise), and a Telemetry is sent.
* Safety as on the board (the C firmware, ``firmware/core/twip_fw.c``, is the reference): the watchdog
  disarms when no Command arrived for ``watchdog_timeout_ms`` while armed; the tilt cut-off disarms beyond
  ``tilt_limit_rad`` of the board's OWN pitch estimate (:meth:`SimulatedStm32.update_pitch`: a
  complementary filter of its raw IMU counts, as the firmware's, never the plant's true state), checked on
  each IMU sample before its Telemetry goes out; both latch a status flag and send an Event. Arming is
  refused while that estimate is beyond ``tilt_limit_rad`` or there is none yet (ARM_REFUSED, detail
  TILT_CUTOFF; not latched: a block, not a fault).
* A mismatching HostHello while armed disarms at once (Event DISARMED, detail 1): another host with
  another definition has taken the link.
* ONBOARD mode (log-only runs, ``controller.type: none`` on the host): the board runs its own estimator and
  the experiment's SMC and streams DeviceControl (σ, u) with every Telemetry.
* Faults on request (``device.sim.faults``): going silent, a reset mid-run, Command latency, a broken
  receive line (``deaf_after_s``: Commands stop arriving, so the watchdog trips); frame drops and
  corruption are applied on the board's outgoing side (:class:`twiplab.device.faults.FaultInjector`).
* A new session is a fresh robot: a HostHello that arrives, disarmed, after a host has commanded the board
  (the previous host left) restarts the firmware (reset cause SOFTWARE) with the plant back at
  ``plant.x0`` — as if the lab had reset the board and set the robot up again.
* ARM_REFUSED (detail: the StatusFlags that forbid arming) is sent at the first refused Command, then
  at most every 100 ms while the host keeps asking, and at once when its detail changes. Switching
  between ARMED and ONBOARD without disarming is refused (detail ARMED), as is ONBOARD on a board without
  an on-board controller.

Time: ``self.t`` is the plant's time in seconds. The clock that drives :meth:`advance` belongs to the
server: ``lockstep`` advances one period per Command received (deterministic, as fast as the host), and
``realtime`` advances by the wall clock.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from twiplab import __version__
from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.integrate import plant_derivative, rk4_held_step, rk4_step
from twiplab.model import Coefficients, make_eq4_terms
from twiplab.motor import DCMotorParams, duty_for_torque
from twiplab.sensors import ImuMounting, SensorModel, SensorParams

_FW_VERSION = tuple(int(v) for v in __version__.split(".")[:3])
# Status bits as plain ints: IntFlag arithmetic costs microseconds, and this runs every period.
_ARMED = int(p.StatusFlags.ARMED)
_WATCHDOG = int(p.StatusFlags.WATCHDOG_TRIPPED)
_TILT = int(p.StatusFlags.TILT_CUTOFF)
_ESTOP = int(p.StatusFlags.ESTOP)
_HANDSHAKE_OK = int(p.StatusFlags.HANDSHAKE_OK)
_DUTY_SATURATED = int(p.StatusFlags.DUTY_SATURATED)
_RX_ERRORS = int(p.StatusFlags.RX_ERRORS)
_LOW_BATTERY = int(p.StatusFlags.LOW_BATTERY)
LOW_BATTERY_HOLD_S = 1.0  # armed below low_battery_cutoff_V this long: disarm (spec §14 item 10)
_LATCHED = _WATCHDOG | _TILT | _ESTOP
_CLEARED_EACH_PERIOD = ~(_DUTY_SATURATED | _RX_ERRORS)  # the flags a period's sample reports once (a mask)
_MODE_DISARMED = int(p.Mode.DISARMED)
_MODE_ARMED = int(p.Mode.ARMED)
_MODE_ONBOARD = int(p.Mode.ONBOARD)
_MODE_ESTOP = int(p.Mode.ESTOP)
_ARMED_MODES = (_MODE_ARMED, _MODE_ONBOARD)  # the H-bridges are driven
_DISARMED_BY_HOST_HELLO = 1  # Event DISARMED detail: a mismatching HostHello (0: a DISARMED Command)
_FALLEN_PITCH_RAD = 1.45  # the body lies on the ground beyond this (about 83°)
_ARM_REFUSED_REPEAT_S = 0.1  # ARM_REFUSED at most this often while the host keeps asking
# The tilt cut-off's pitch estimate, as the C firmware's (firmware/core/twip_fw.c, update_pitch): a
# complementary filter of the gyro's body-y rate and atan2(−a_forward, a_up) of the raw accelerometer.
PITCH_FILTER_TIME_S = 0.5  # trusts the accelerometer below ~0.3 Hz
# a gap longer than this between IMU samples restarts the filter from the accelerometer
_PITCH_RESTART_S = 0.5


def _param_defaults() -> dict[int, float]:
    return {info.id: float(info.default) for info in p.PARAMS}


class SimulatedStm32:
    """The board: call :meth:`handle` for each received message, :meth:`advance` once per period, and
    send what :meth:`take_outbox` returns."""

    def __init__(self, exp: Experiment) -> None:
        self.exp = exp
        dev = exp.device.sim
        self.protocol_hash = p.PROTOCOL_HASH if dev.protocol_hash is None else int(dev.protocol_hash)
        self.coefficients = Coefficients.from_parameters(exp.plant.params)
        self._terms = make_eq4_terms(self.coefficients)  # eq. (4)
        self.motor = exp.device_motor_params()
        self._substeps = dev.substeps
        self._battery_V = dev.battery_voltage_V
        self._battery_mV = round(dev.battery_voltage_V * 1e3)
        sensor_values: dict[str, Any] = {
            "wheel_radius_m": exp.plant.params.R,
            "gravity_m_s2": exp.plant.params.g,
            "seed": dev.seed,
        }
        sensor_values.update(dev.sensors)
        self.sensor_params = SensorParams(**sensor_values)
        self.sensors = SensorModel(self.sensor_params)
        # the board reads its IMU in body axes (update_pitch): (sign, sensor axis) of forward, left, up
        m = self.sensors.mounting
        self._body_axes = tuple(zip(m.sign, m.index, strict=True))
        # _tilt_cutoff's view of a Telemetry: (sign, field index) of a_forward, a_up, the gyro's body-y rate
        (s_fwd, i_fwd), (s_left, i_left), (s_up, i_up) = self._body_axes
        self._pitch_fields = (s_fwd, _TEL_ACCEL + i_fwd, s_up, _TEL_ACCEL + i_up, s_left, _TEL_GYRO + i_left)
        self._gyro_rad_s_per_count = self.sensors.scales.gyro_rad_s_per_count
        dist = exp.disturbance
        tau_B = dist.tau_B_expr if dist.active else None
        tau_W = dist.tau_W_expr if dist.active else None
        self._plant = plant_derivative(self.coefficients, tau_B, tau_W)
        # undisturbed: the RK4 steps call eq. (4)'s terms directly (rk4_held_step, the same operations)
        self._undisturbed = tau_B is None and tau_W is None
        # eq. (4)'s terms at the latest sample's (θ_p, θ̇_p) — the objects of self.x — for the next step
        self._sample_terms: tuple[float, float, tuple[float, float, float, float, float, float]] | None = None
        self.x = [float(v) for v in exp.plant.x0]
        self.t = 0.0
        self.faults = f = dev.faults
        self._latency_s = f.latency_ms * 1e-3
        self.outbox: list[Any] = []
        self.resets = 0
        self.silent = False
        self._reset_done = False
        self.held = dev.hold_until_armed
        self._pending: list[tuple[float, p.Command, int]] = []
        self.params = self._stored_params()
        self.device_id = zlib.crc32(f"twiplab-simdevice-{dev.seed}".encode())
        self.onboard: Callable[[float, p.Telemetry], tuple[float, float]] | None = None
        self.onboard_saturated = False  # set by the on-board controller when it clipped its duty
        self._boot(p.ResetCause.POWER_ON)

    # -- state --------------------------------------------------------------------------------------------

    def _stored_params(self) -> dict[int, float]:
        """The parameters after a reset: the definition's defaults with the experiment's device settings
        (what this board has "stored")."""
        exp = self.exp
        params = _param_defaults()
        params[p.Param.WATCHDOG_TIMEOUT_MS] = float(exp.device.watchdog_ms)
        params[p.Param.TELEMETRY_RATE_HZ] = float(exp.device.telemetry_rate_hz)
        params[p.Param.TILT_LIMIT_RAD] = float(exp.device.tilt_cutoff_rad)
        params[p.Param.GYRO_FULL_SCALE_DPS] = self.sensor_params.gyro_full_scale_dps
        params[p.Param.ACCEL_FULL_SCALE_G] = self.sensor_params.accel_full_scale_g
        return params

    def _boot(self, cause: int) -> None:
        self.params = self._stored_params()  # any reset: what a host set does not outlive it (spec §14)
        self.boot_t = self.t
        self.mode = p.Mode.DISARMED
        self.duty = (0.0, 0.0)  # fractions −1..1
        self.handshake = p.Handshake.NO_HELLO
        self.flags = 0
        self.last_command_t: float | None = None
        self.last_command_seq = 0
        self.last_telemetry_sent_t: dict[int, float] = {}
        self.round_trip_us = 0xFFFF
        self.rx_ok = 0
        self.rx_rejected = 0
        self.telemetry_seq = 0
        self.last_heartbeat_t = -math.inf
        self.last_arm_refused_t = -math.inf
        self.last_arm_refused_detail: int | None = None  # None: no ARM_REFUSED since the last arming
        self.pitch_rad = 0.0  # the board's own estimate (update_pitch); valid after the first IMU sample
        self.pitch_valid = False
        self._pitch_t = -math.inf
        self._low_battery_since_t: float | None = None  # armed, below the battery cut-off since (device s)
        self.commanded = False  # a Command arrived since reset (a host has been here)
        self.reset_cause = cause
        self._pending.clear()
        enc = self.sensors.encoder_counts(self.x)
        self._encoder_zero = enc  # counts since reset
        self.outbox.append(self.device_info())
        self.outbox.append(p.Event(self.time_us, p.EventCode.RESET, int(cause)))

    @property
    def motor(self) -> DCMotorParams:
        """The board's two motors (both alike)."""
        return self._motor

    @motor.setter
    def motor(self, motor: DCMotorParams) -> None:
        self._motor = motor
        # the held command's constants (_held_command): duty limit, stall torque, both motors' damping
        self._motor_constants = (
            motor.max_duty,
            motor.stall_torque_Nm,
            2.0 * motor.back_emf_damping_Nm_s_per_rad,
        )

    @property
    def period_s(self) -> float:
        return 1.0 / self.params[p.Param.TELEMETRY_RATE_HZ]

    @property
    def time_us(self) -> int:
        return round((self.t - self.boot_t) * 1e6) & 0xFFFFFFFF

    @property
    def battery_low(self) -> bool:
        return self._battery_V < self.params[_P_LOW_BATTERY_CUTOFF]

    @property
    def armed(self) -> bool:
        return self.mode == _MODE_ARMED or self.mode == _MODE_ONBOARD

    def device_info(self) -> p.DeviceInfo:
        sp = self.sensor_params
        return p.DeviceInfo(
            protocol_hash=self.protocol_hash,
            firmware_major=_FW_VERSION[0],
            firmware_minor=_FW_VERSION[1],
            firmware_patch=_FW_VERSION[2],
            firmware_build=0,
            telemetry_rate_Hz=int(self.params[p.Param.TELEMETRY_RATE_HZ]),
            accel_full_scale_g=int(sp.accel_full_scale_g),
            device_id=self.device_id,
            encoder_counts_per_rev=sp.counts_per_rev,
            reset_cause=int(self.reset_cause),
            gyro_full_scale_dps=int(sp.gyro_full_scale_dps),
            mag_full_scale_uT=int(sp.mag_full_scale_uT),
            handshake=int(self.handshake),
            watchdog_timeout_ms=int(self.params[p.Param.WATCHDOG_TIMEOUT_MS]),
        )

    def take_outbox(self) -> list[Any]:
        out, self.outbox = self.outbox, []
        return [] if self.silent else out

    def _event(self, code: int, detail: int = 0) -> None:
        self.outbox.append(p.Event(self.time_us, code, max(-32768, min(32767, int(detail)))))

    def _disarm(self, flag: int, code: int, detail: int) -> None:
        self.mode = p.Mode.DISARMED
        self.duty = (0.0, 0.0)
        self.flags |= flag
        self._event(code, detail)

    # -- receiving ----------------------------------------------------------------------------------------

    def note_rejected_frames(self, n: int) -> None:
        if n > 0:
            self.rx_rejected += n
            self.flags |= _RX_ERRORS

    def handle(self, msg: Any, seq: int) -> None:
        """React to one message from the host (received at the current device time)."""
        if self.silent:
            return
        t = self.t
        deaf = self.faults.deaf_after_s
        if deaf is not None and t >= deaf:
            return  # the receive line is broken: nothing from the host arrives
        self.rx_ok += 1
        if type(msg) is _Command:
            self.commanded = True
            self.last_command_t = t
            sent = self.last_telemetry_sent_t.get(msg.telemetry_seq_echo)
            if sent is not None:
                rtt = round((t - sent) * 1e6)
                self.round_trip_us = rtt if rtt < 0xFFFE else 0xFFFE
            latency = self._latency_s
            if latency > 0:
                self._pending.append((t + latency, msg, seq))
            else:
                self._apply(msg, seq)
        elif isinstance(msg, p.HostHello):
            if self.commanded and not self.armed:
                self.new_session()
            match = msg.protocol_hash == self.protocol_hash
            self.handshake = p.Handshake.MATCH if match else p.Handshake.MISMATCH
            if match:
                self.flags |= _HANDSHAKE_OK
            else:
                self.flags &= ~_HANDSHAKE_OK
                if self.armed:  # another host with another definition has taken the link
                    self.mode = p.Mode.DISARMED
                    self.duty = (0.0, 0.0)
                    self._event(p.EventCode.DISARMED, _DISARMED_BY_HOST_HELLO)
            self.outbox.append(self.device_info())
        elif isinstance(msg, p.ParamGet):
            ids = [info.id for info in p.PARAMS] if msg.param_id == p.PARAM_ALL else [msg.param_id]
            for pid in ids:
                if pid in self.params:
                    self.outbox.append(p.ParamValue(pid, self.params[pid], p.ParamStatus.OK))
                else:
                    self.outbox.append(p.ParamValue(pid, 0.0, p.ParamStatus.UNKNOWN_PARAM))
        elif isinstance(msg, p.ParamSet):
            self.outbox.append(self._set_param(msg.param_id, msg.value))

    def new_session(self) -> None:
        """A new host after the previous one left: the firmware restarts, the robot is set up at x0."""
        self.x = [float(v) for v in self.exp.plant.x0]
        self.held = self.exp.device.sim.hold_until_armed
        self.resets += 1
        self._boot(p.ResetCause.SOFTWARE)

    def _set_param(self, pid: int, value: float) -> p.ParamValue:
        """ParamSet by the definition's rule (the one the C firmware's generated table applies): a value
        outside the domain, NaN included, is OUT_OF_RANGE and leaves the parameter as it was."""
        info = p.PARAM_BY_ID.get(pid)
        if info is None:
            return p.ParamValue(pid, 0.0, p.ParamStatus.UNKNOWN_PARAM)
        current = self.params[pid]
        if info.writable == "never":
            return p.ParamValue(pid, current, p.ParamStatus.READ_ONLY)
        if not info.writable_now(self.armed):
            return p.ParamValue(pid, current, p.ParamStatus.REJECTED_WHILE_ARMED)
        if not info.accepts(value):
            return p.ParamValue(pid, current, p.ParamStatus.OUT_OF_RANGE)
        self.params[pid] = float(value)
        self._event(p.EventCode.PARAM_CHANGED, pid)
        return p.ParamValue(pid, float(value), p.ParamStatus.OK)

    def _apply(self, cmd: p.Command, seq: int) -> None:
        self.last_command_seq = seq
        duty_left_bp, duty_right_bp, mode, _ = cmd
        current = self.mode
        if mode == _MODE_ARMED and current == _MODE_ARMED:  # (most Commands: armed, staying armed)
            self._set_duty(duty_left_bp, duty_right_bp)
            return
        if mode == _MODE_DISARMED:
            if current != _MODE_DISARMED:
                self._event(p.EventCode.DISARMED)
            self.mode = p.Mode.DISARMED
            self.duty = (0.0, 0.0)
            self.flags &= ~(_LATCHED | _ARMED)
            return
        if mode == _MODE_ESTOP:
            if not self.flags & _ESTOP:
                self._disarm(_ESTOP, p.EventCode.ESTOP, 0)
            self.mode = p.Mode.ESTOP
            return
        if mode in _ARMED_MODES:
            if self.armed and current != mode:
                self._refuse_arming(_ARMED)  # ARMED <-> ONBOARD: the host must disarm first
                return
            if not self.armed:
                forbidding = self.flags & _LATCHED
                if self.handshake != p.Handshake.MATCH:
                    forbidding |= _HANDSHAKE_OK
                if not self.pitch_valid or not abs(self.pitch_rad) <= self.params[p.Param.TILT_LIMIT_RAD]:
                    forbidding |= _TILT  # tilted (or no attitude yet): a block, not a latched fault
                if forbidding or (mode == p.Mode.ONBOARD and self.onboard is None):
                    self._refuse_arming(forbidding)
                    return
                self.last_arm_refused_detail = None
                self.mode = p.Mode(mode)
                self.held = False
                self._event(p.EventCode.ARMED, int(mode))
            if self.mode == _MODE_ARMED:
                self._set_duty(duty_left_bp, duty_right_bp)

    def _set_duty(self, duty_left_bp: int, duty_right_bp: int) -> None:
        """An ARMED Command's duties, clipped to ``duty_limit_pct`` (DUTY_SATURATED in the sample if so)."""
        limit = self.params[_P_DUTY_LIMIT] / 100.0
        dl, dr = duty_left_bp * 1e-4, duty_right_bp * 1e-4
        if abs(dl) > limit or abs(dr) > limit:
            self.flags |= _DUTY_SATURATED
        # max(−limit, min(limit, duty)), written out (the same comparisons, so the same zero's sign)
        dl = dl if dl < limit else limit
        dl = dl if dl > -limit else -limit
        dr = dr if dr < limit else limit
        dr = dr if dr > -limit else -limit
        self.duty = (dl, dr)

    def _refuse_arming(self, detail: int) -> None:
        """ARM_REFUSED for the first refused Command, then at most every 100 ms, and at once when the
        reason changes."""
        if (
            detail != self.last_arm_refused_detail
            or self.t - self.last_arm_refused_t >= _ARM_REFUSED_REPEAT_S - 1e-9
        ):
            self.last_arm_refused_t = self.t
            self.last_arm_refused_detail = detail
            self._event(p.EventCode.ARM_REFUSED, int(detail))

    # -- the board's own attitude -------------------------------------------------------------------------

    def update_pitch(self, gyro: tuple[int, int, int], accel: tuple[int, int, int]) -> None:
        """The board's pitch estimate from one raw IMU sample (the sensor's axes, as sent in Telemetry),
        as the C firmware's ``update_pitch``: the counts in body axes (the board knows how its IMU is
        mounted), ``atan2(−a_forward, a_up)`` blended with the integrated body-y gyro rate by a
        complementary filter of time constant ``PITCH_FILTER_TIME_S``. The first sample (or one after a
        gap) starts it from the accelerometer; a NaN never survives."""
        (s_fwd, i_fwd), (s_left, i_left), (s_up, i_up) = self._body_axes  # ImuMounting.to_body
        self._update_pitch(s_fwd * accel[i_fwd], s_up * accel[i_up], s_left * gyro[i_left])

    def _update_pitch(self, a_forward: int, a_up: int, gyro_left: int) -> None:
        """:meth:`update_pitch` on the sample's body-axis counts it uses."""
        if a_forward == 0 and a_up == 0:
            return  # no gravity reference in this sample
        accel_pitch = math.atan2(-a_forward, a_up)
        t = self.t
        dt = t - self._pitch_t
        self._pitch_t = t
        if not self.pitch_valid or not 0.0 < dt <= _PITCH_RESTART_S:
            self.pitch_rad = accel_pitch
            self.pitch_valid = True
            return
        rate = gyro_left * self._gyro_rad_s_per_count
        pitch = self.pitch_rad + rate * dt
        pitch += dt / (PITCH_FILTER_TIME_S + dt) * (accel_pitch - pitch)
        self.pitch_rad = pitch if pitch == pitch else accel_pitch

    def _tilt_cutoff(self, tel: p.Telemetry) -> p.Telemetry:
        """The period's IMU sample updates the pitch estimate; armed beyond the cut-off, or armed with the
        battery below its cut-off for 1 s (spec §14 item 10), the board disarms before the sample goes out
        (the Telemetry reports it, as the firmware's does)."""
        s_fwd, i_fwd, s_up, i_up, s_left, i_left = self._pitch_fields  # ImuMounting.to_body
        self._update_pitch(s_fwd * tel[i_fwd], s_up * tel[i_up], s_left * tel[i_left])
        mode = self.mode
        if mode not in _ARMED_MODES:  # not self.armed
            self._low_battery_since_t = None
            return tel
        if not abs(self.pitch_rad) <= self.params[_P_TILT_LIMIT]:  # a NaN counts as tilted
            self._disarm(_TILT, p.EventCode.TILT_LIMIT, round(self.pitch_rad * 1e3))
        elif self._battery_V < self.params[_P_LOW_BATTERY_CUTOFF]:  # self.battery_low
            if self._low_battery_since_t is None:
                self._low_battery_since_t = self.t
            if self.t - self._low_battery_since_t < LOW_BATTERY_HOLD_S - 1e-9:
                return tel
            self._disarm(_LOW_BATTERY, p.EventCode.LOW_BATTERY, tel.battery_voltage_mV)
        else:
            self._low_battery_since_t = None
            return tel
        self._low_battery_since_t = None
        return tel._replace(
            status_flags=int(self.flags),
            device_mode=int(self.mode),
            applied_duty_left_bp=0,
            applied_duty_right_bp=0,
        )

    # -- time ---------------------------------------------------------------------------------------------

    def _held_command(self) -> tuple[float, float]:
        """The held motor command as (drive, damping): u = drive − damping·(Ψ̇_W − θ̇_p), N·m.

        Both motors obey τ = stall torque · duty − back-EMF damping · ω_rel
        (:func:`twiplab.motor.motor_torque`), so their sum has these two constants (duties clipped once).
        """
        mode = self.mode
        if mode not in _ARMED_MODES:  # not self.armed (inlined)
            return 0.0, 0.0  # H-bridges off: the wheels coast
        lim, stall, damping = self._motor_constants
        dl, dr = self.duty
        # max(−lim, min(lim, duty)), written out (the same comparisons, a NaN included)
        dl = dl if dl < lim else lim
        dl = dl if dl > -lim else -lim
        dr = dr if dr < lim else lim
        dr = dr if dr > -lim else -lim
        return stall * (dl + dr), damping

    def _integrate(self, duration: float) -> tuple[float, float]:
        """RK4 over one period with the duties held (:func:`twiplab.integrate.rk4_step`, the simulator's;
        :func:`~twiplab.integrate.rk4_held_step` without disturbances);
        the motor torque is re-evaluated at every stage. Beyond ``_FALLEN_PITCH_RAD`` the body lies on
        the ground. Returns the held command (:meth:`_held_command`)."""
        drive, damping = held = self._held_command()
        n = self._substeps
        h = duration / n
        x1, x2, x3, x4 = self.x
        t = self.t
        at_x = None
        cached = self._sample_terms
        if cached is not None and cached[0] is x3 and cached[1] is x4:  # still the sampled state
            at_x = cached[2]
        for _ in range(n):
            if self._undisturbed:
                x1, x2, x3, x4 = rk4_held_step(self._terms, h, x1, x2, x3, x4, drive, damping, at_x)
                at_x = None
            else:
                x1, x2, x3, x4 = rk4_step(self._plant, t, h, x1, x2, x3, x4, drive, damping)
                t += h
            if abs(x3) > _FALLEN_PITCH_RAD:  # lying on the ground
                x3 = math.copysign(_FALLEN_PITCH_RAD, x3)
                x4 = 0.0
        self.x = [x1, x2, x3, x4]
        return held

    def advance(self) -> None:
        """One telemetry period: plant, safety, faults, and the period's outgoing messages."""
        if self.silent:
            self.t += self.period_s
            return
        params = self.params
        period = 1.0 / params[_P_TELEMETRY_RATE]  # self.period_s
        if self._pending:
            due = [item for item in self._pending if item[0] <= self.t + period]
            for item in due:
                self._pending.remove(item)
                self._apply(item[1], item[2])
        # the held command the period integrated with (the sample's too, unless the watchdog disarms)
        held = None if self.held else self._integrate(period)
        t = self.t = self.t + period
        f = self.faults
        if f.silent_after_s is not None and t >= f.silent_after_s:
            self.silent = True
            self.outbox.clear()
            return
        if f.reset_at_s is not None and not self._reset_done and t >= f.reset_at_s:
            self._reset_done = True
            self.resets += 1
            self._boot(p.ResetCause.SOFTWARE)
            return
        if self.mode in _ARMED_MODES:
            last = self.last_command_t
            since = math.inf if last is None else t - last
            if since > params[_P_WATCHDOG] * 1e-3:
                self._disarm(_WATCHDOG, p.EventCode.WATCHDOG_TRIP, round(since * 1e3))
                held = None
        tel = self._tilt_cutoff(self.telemetry(held))
        outbox = self.outbox
        outbox.append(tel)
        if self.mode == _MODE_ONBOARD and self.onboard is not None:
            sigma, u = self.onboard(t - self.boot_t, tel)
            outbox.append(p.DeviceControl(self.telemetry_seq & 0xFF, sigma, u))
        self.flags &= _CLEARED_EACH_PERIOD
        if self.onboard_saturated:  # the on-board controller's duty was clipped: the next sample says so
            self.flags |= _DUTY_SATURATED
            self.onboard_saturated = False
        if t - self.last_heartbeat_t >= 1.0 / params[_P_HEARTBEAT_RATE] - 1e-9:  # the heartbeat period
            self.last_heartbeat_t = t
            outbox.append(
                p.Heartbeat(
                    uptime_ms=round((t - self.boot_t) * 1e3) & 0xFFFFFFFF,
                    device_mode=int(self.mode),
                    status_flags=int(self.flags | (_ARMED if self.armed else 0)),
                    round_trip_us=self.round_trip_us,
                    rx_frames_ok=self.rx_ok & 0xFFFF,
                    rx_frames_rejected=self.rx_rejected & 0xFFFF,
                    cpu_load_pct=0,  # not measured (a simulated board has no loop load), as the firmware
                )
            )
            self.round_trip_us = 0xFFFF

    def telemetry(self, held: tuple[float, float] | None = None) -> p.Telemetry:
        """The period's sample: the sensors at the plant's state (and its accelerations under the held
        command, for the accelerometer; ``held``: :meth:`_held_command` when the caller has it)."""
        x1, x2, x3, x4 = self.x
        if self.held:
            wheel_accel = pitch_accel = 0.0  # held still
        else:
            drive, damping = self._held_command() if held is None else held
            u = drive - damping * (x2 - x4)  # the held torque (_held_command)
            terms = self._terms(x3, x4)
            self._sample_terms = (x3, x4, terms)
            F_psi, F_theta, G_psi, G_theta, f_psi, f_theta = terms
            tau_W = 0.0
            wheel_accel = F_psi + G_psi * u + f_psi * tau_W  # eq. (4), as model.make_fast_dynamics
            pitch_accel = F_theta + G_theta * u + f_theta * tau_W
        gx, gy, gz, ax, ay, az, mx, my, mz = self.sensors.sample(x3, x4, wheel_accel, pitch_accel)
        enc_l, enc_r = self.sensors.encoder_counts_of(x1, x3)
        z_l, z_r = self._encoder_zero
        mode = self.mode
        self.telemetry_seq += 1
        duty_l, duty_r = self.duty
        # positional, in Telemetry's field order (checked at import, below), as the codec's decoder
        # builds a message (tuple.__new__: no keyword handling)
        return _new_tuple(
            _Telemetry,
            (
                round((self.t - self.boot_t) * 1e6) & 0xFFFFFFFF,  # time_us
                int(self.flags | (_ARMED if mode in _ARMED_MODES else 0)),
                int(mode),
                ((enc_l - z_l + 0x80000000) & 0xFFFFFFFF) - 0x80000000,  # wrap_i32
                round(duty_l * 1e4),
                self.last_command_seq & 0xFF,
                ((enc_r - z_r + 0x80000000) & 0xFFFFFFFF) - 0x80000000,
                round(duty_r * 1e4),
                gx,
                gy,
                gz,
                ax,
                ay,
                az,
                mx,
                my,
                mz,
                self._battery_mV,
                3150,  # imu_temperature_cdegC
            ),
        )

    def mark_sent(self, seq: int) -> None:
        """The serving link tells the board which frame sequence number a Telemetry went out with."""
        self.last_telemetry_sent_t[seq & 0xFF] = self.t


def onboard_controller(
    exp: Experiment, board: SimulatedStm32
) -> Callable[[float, p.Telemetry], tuple[float, float]]:
    """The board's own estimator + SMC for ONBOARD mode: returns (σ, u) and sets the board's duties."""
    from twiplab.control.factory import make_controller
    from twiplab.pipeline import make_estimator

    smc_exp = replace(exp, controller=replace(exp.controller, type="smc"))
    ctrl = make_controller(smc_exp)
    # the firmware runs the same algorithms with the same settings as the host would
    est = make_estimator(exp, board.sensor_params.scales)
    mounting = ImuMounting(board.sensor_params.imu_axes)  # the firmware knows how its IMU is mounted
    sl, sr = board.sensor_params.encoder_signs

    def step(t: float, tel: p.Telemetry) -> tuple[float, float]:
        x = est.update(
            t,
            sl * tel.encoder_left,
            sr * tel.encoder_right,
            mounting.to_body((tel.gyro_x, tel.gyro_y, tel.gyro_z)),
            mounting.to_body((tel.accel_x, tel.accel_y, tel.accel_z)),
            mounting.to_body((tel.mag_x, tel.mag_y, tel.mag_z)),
        )
        out = ctrl.step(t, *x)
        rel = x[1] - x[3]
        d = duty_for_torque(out.u / 2, rel, board.motor).duty
        limit = board.params[p.Param.DUTY_LIMIT_PCT] / 100.0  # clipped as Command duties (spec §14.11)
        if abs(d) > limit:
            d = math.copysign(limit, d)
            board.onboard_saturated = True
        board.duty = (d, d)
        return float(out.sigma), float(out.u)

    return step


# -- the hot path's constants (advance, telemetry) -------------------------------------------------------
# Parameter ids as plain ints (an IntEnum member costs a Python-level lookup every period), and the field
# order SimulatedStm32.telemetry builds Telemetry in.
_P_TELEMETRY_RATE = int(p.Param.TELEMETRY_RATE_HZ)
_P_DUTY_LIMIT = int(p.Param.DUTY_LIMIT_PCT)
_P_LOW_BATTERY_CUTOFF = int(p.Param.LOW_BATTERY_CUTOFF_V)
_P_WATCHDOG = int(p.Param.WATCHDOG_TIMEOUT_MS)
_P_TILT_LIMIT = int(p.Param.TILT_LIMIT_RAD)
_P_HEARTBEAT_RATE = int(p.Param.HEARTBEAT_RATE_HZ)
_TELEMETRY_ORDER = (
    "time_us", "status_flags", "device_mode", "encoder_left", "applied_duty_left_bp", "last_command_seq",
    "encoder_right", "applied_duty_right_bp", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z",
    "mag_x", "mag_y", "mag_z", "battery_voltage_mV", "imu_temperature_cdegC",
)  # fmt: skip
_TEL_GYRO = _TELEMETRY_ORDER.index("gyro_x")  # gyro_x, gyro_y, gyro_z follow
_TEL_ACCEL = _TELEMETRY_ORDER.index("accel_x")
_Telemetry = p.Telemetry
_Command = p.Command
_new_tuple = tuple.__new__
if p.Telemetry._fields != _TELEMETRY_ORDER:
    raise ImportError(
        f"SimulatedStm32.telemetry builds Telemetry as {_TELEMETRY_ORDER}, not {p.Telemetry._fields}"
    )
if p.Command._fields[:3] != ("duty_left_bp", "duty_right_bp", "mode"):
    raise ImportError(f"SimulatedStm32._apply reads a Command's fields in order, not {p.Command._fields}")
