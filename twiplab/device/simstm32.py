"""The simulated STM32: the firmware's behaviour around the simulator's plant, without any I/O.

:class:`SimulatedStm32` is the board as the host sees it through the protocol (``protocols/README.md``):

* Boot: sends DeviceInfo (``handshake`` NO_HELLO) and an Event RESET. A HostHello is answered with
  DeviceInfo; its ``handshake`` says whether the host's protocol hash matches (arming is refused if not).
* Commands: mode DISARMED / ARMED / ESTOP / ONBOARD; the duties go through the DC-motor model
  (:mod:`twiplab.motor`) into the nonlinear plant of eq. (3); the duty limit parameter clips them.
* Every telemetry period: the plant advances (RK4, ``device.sim.substeps`` steps, the motor torques
  re-evaluated at every stage, the experiment's disturbances applied), encoder counts and raw IMU counts
  are produced by :class:`~twiplab.sensors.SensorModel` (seeded noise), and a Telemetry is sent.
* Safety as on the board: the watchdog disarms when no Command arrived for ``watchdog_timeout_ms`` while
  armed; the tilt cut-off disarms beyond ``tilt_limit_rad``; both latch a status flag and send an Event.
* ONBOARD mode (log-only runs, ``controller.type: none`` on the host): the board runs its own estimator and
  the experiment's SMC and streams DeviceControl (σ, u) with every Telemetry.
* Faults on request (``device.sim.faults``): going silent, a reset mid-run, Command latency, a broken
  receive line (``deaf_after_s``: Commands stop arriving, so the watchdog trips); frame drops and
  corruption are applied on the board's outgoing side (:class:`twiplab.device.faults.FaultInjector`).
* A new session is a fresh robot: a HostHello that arrives, disarmed, after a host has commanded the board
  (the previous host left) restarts the firmware (reset cause SOFTWARE) with the plant back at
  ``plant.x0`` — as if the lab had reset the board and set the robot up again.
* ARM_REFUSED (detail: the StatusFlags that forbid arming) is sent at the first refused Command and then
  at most every 100 ms while the host keeps asking.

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
from twiplab.integrate import plant_derivative, rk4_step
from twiplab.model import Coefficients, make_fast_dynamics
from twiplab.motor import duty_for_torque
from twiplab.sensors import ImuMounting, SensorModel, SensorParams, wrap_i32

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
_LATCHED = _WATCHDOG | _TILT | _ESTOP
_MODE_ARMED = int(p.Mode.ARMED)
_MODE_ONBOARD = int(p.Mode.ONBOARD)
_FALLEN_PITCH_RAD = 1.45  # the body lies on the ground beyond this (about 83°)
_ARM_REFUSED_REPEAT_S = 0.1  # ARM_REFUSED at most this often while the host keeps asking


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
        self._f = make_fast_dynamics(self.coefficients)
        self.motor = exp.device_motor_params()
        sensor_values: dict[str, Any] = {
            "wheel_radius_m": exp.plant.params.R,
            "gravity_m_s2": exp.plant.params.g,
            "seed": dev.seed,
        }
        sensor_values.update(dev.sensors)
        self.sensor_params = SensorParams(**sensor_values)
        self.sensors = SensorModel(self.sensor_params)
        dist = exp.disturbance
        self._plant = plant_derivative(
            self.coefficients,
            dist.tau_B_expr if dist.active else None,
            dist.tau_W_expr if dist.active else None,
        )
        self.x = [float(v) for v in exp.plant.x0]
        self.t = 0.0
        self.faults = dev.faults
        self.outbox: list[Any] = []
        self.resets = 0
        self.silent = False
        self._reset_done = False
        self.held = dev.hold_until_armed
        self._pending: list[tuple[float, p.Command, int]] = []
        self.params = _param_defaults()
        self.params[p.Param.WATCHDOG_TIMEOUT_MS] = float(exp.device.watchdog_ms)
        self.params[p.Param.TELEMETRY_RATE_HZ] = float(exp.device.telemetry_rate_hz)
        self.params[p.Param.TILT_LIMIT_RAD] = float(exp.device.tilt_cutoff_rad)
        self.params[p.Param.GYRO_FULL_SCALE_DPS] = self.sensor_params.gyro_full_scale_dps
        self.params[p.Param.ACCEL_FULL_SCALE_G] = self.sensor_params.accel_full_scale_g
        self.device_id = zlib.crc32(f"twiplab-simdevice-{dev.seed}".encode())
        self.onboard: Callable[[float, p.Telemetry], tuple[float, float]] | None = None
        self._boot(p.ResetCause.POWER_ON)

    # -- state --------------------------------------------------------------------------------------------

    def _boot(self, cause: int) -> None:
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
        self.commanded = False  # a Command arrived since reset (a host has been here)
        self.reset_cause = cause
        self._pending.clear()
        enc = self.sensors.encoder_counts(self.x)
        self._encoder_zero = enc  # counts since reset
        self.outbox.append(self.device_info())
        self.outbox.append(p.Event(self.time_us, p.EventCode.RESET, int(cause)))

    @property
    def period_s(self) -> float:
        return 1.0 / self.params[p.Param.TELEMETRY_RATE_HZ]

    @property
    def time_us(self) -> int:
        return round((self.t - self.boot_t) * 1e6) & 0xFFFFFFFF

    @property
    def battery_low(self) -> bool:
        return self.exp.device.sim.battery_voltage_V < self.params[p.Param.LOW_BATTERY_CUTOFF_V]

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
        deaf = self.faults.deaf_after_s
        if deaf is not None and self.t >= deaf:
            return  # the receive line is broken: nothing from the host arrives
        self.rx_ok += 1
        if isinstance(msg, p.Command):
            self.commanded = True
            self.last_command_t = self.t
            sent = self.last_telemetry_sent_t.get(msg.telemetry_seq_echo)
            if sent is not None:
                self.round_trip_us = min(0xFFFE, round((self.t - sent) * 1e6))
            latency = self.faults.latency_ms * 1e-3
            if latency > 0:
                self._pending.append((self.t + latency, msg, seq))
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
        info = next((i for i in p.PARAMS if i.id == pid), None)
        if info is None:
            return p.ParamValue(pid, 0.0, p.ParamStatus.UNKNOWN_PARAM)
        current = self.params[pid]
        if info.writable == "never":
            return p.ParamValue(pid, current, p.ParamStatus.READ_ONLY)
        if info.writable == "disarmed" and self.armed:
            return p.ParamValue(pid, current, p.ParamStatus.REJECTED_WHILE_ARMED)
        bad_range = (info.minimum is not None and value < info.minimum) or (
            info.maximum is not None and value > info.maximum
        )
        if (
            bad_range
            or (info.allowed and value not in info.allowed)
            or (info.integer and value != int(value))
        ):
            return p.ParamValue(pid, current, p.ParamStatus.OUT_OF_RANGE)
        self.params[pid] = float(value)
        self._event(p.EventCode.PARAM_CHANGED, pid)
        return p.ParamValue(pid, float(value), p.ParamStatus.OK)

    def _apply(self, cmd: p.Command, seq: int) -> None:
        self.last_command_seq = seq
        mode = cmd.mode
        if mode == p.Mode.DISARMED:
            if self.mode != p.Mode.DISARMED:
                self._event(p.EventCode.DISARMED)
            self.mode = p.Mode.DISARMED
            self.duty = (0.0, 0.0)
            self.flags &= ~(_LATCHED | _ARMED)
            return
        if mode == p.Mode.ESTOP:
            if not self.flags & _ESTOP:
                self._disarm(_ESTOP, p.EventCode.ESTOP, 0)
            self.mode = p.Mode.ESTOP
            return
        if mode in (p.Mode.ARMED, p.Mode.ONBOARD):
            if not self.armed:
                forbidding = self.flags & _LATCHED
                if self.battery_low:  # latched while the battery is below the cut-off
                    self.flags |= _LOW_BATTERY
                    forbidding |= _LOW_BATTERY
                if self.handshake != p.Handshake.MATCH:
                    forbidding |= _HANDSHAKE_OK
                if forbidding:
                    if self.t - self.last_arm_refused_t >= _ARM_REFUSED_REPEAT_S - 1e-9:
                        self.last_arm_refused_t = self.t
                        self._event(p.EventCode.ARM_REFUSED, int(forbidding))
                    return
                self.mode = p.Mode(mode)
                self.held = False
                self._event(p.EventCode.ARMED, int(mode))
            if self.mode == p.Mode.ARMED:
                limit = self.params[p.Param.DUTY_LIMIT_PCT] / 100.0
                dl, dr = cmd.duty_left_bp * 1e-4, cmd.duty_right_bp * 1e-4
                sat = abs(dl) > limit or abs(dr) > limit
                self.duty = (max(-limit, min(limit, dl)), max(-limit, min(limit, dr)))
                if sat:
                    self.flags |= _DUTY_SATURATED

    # -- time ---------------------------------------------------------------------------------------------

    def _held_command(self) -> tuple[float, float]:
        """The held motor command as (drive, damping): u = drive − damping·(Ψ̇_W − θ̇_p), N·m.

        Both motors obey τ = stall torque · duty − back-EMF damping · ω_rel
        (:func:`twiplab.motor.motor_torque`), so their sum has these two constants (duties clipped once).
        """
        if not self.armed:
            return 0.0, 0.0  # H-bridges off: the wheels coast
        m = self.motor
        lim = m.max_duty
        dl = max(-lim, min(lim, self.duty[0]))
        dr = max(-lim, min(lim, self.duty[1]))
        return m.stall_torque_Nm * (dl + dr), 2.0 * m.back_emf_damping_Nm_s_per_rad

    def _torque(self, x2: float, x4: float) -> float:
        drive, damping = self._held_command()
        return drive - damping * (x2 - x4)

    def _integrate(self, duration: float) -> None:
        """RK4 over one period with the duties held (:func:`twiplab.integrate.rk4_step`, the simulator's);
        the motor torque is re-evaluated at every stage. Beyond ``_FALLEN_PITCH_RAD`` the body lies on
        the ground."""
        drive, damping = self._held_command()
        f = self._plant
        n = self.exp.device.sim.substeps
        h = duration / n
        x1, x2, x3, x4 = self.x
        t = self.t
        for _ in range(n):
            x1, x2, x3, x4 = rk4_step(f, t, h, x1, x2, x3, x4, drive, damping)
            t += h
            if abs(x3) > _FALLEN_PITCH_RAD:  # lying on the ground
                x3 = math.copysign(_FALLEN_PITCH_RAD, x3)
                x4 = 0.0
        self.x = [x1, x2, x3, x4]

    def advance(self) -> None:
        """One telemetry period: plant, safety, faults, and the period's outgoing messages."""
        if self.silent:
            self.t += self.period_s
            return
        period = self.period_s
        due = [item for item in self._pending if item[0] <= self.t + period]
        for item in due:
            self._pending.remove(item)
            self._apply(item[1], item[2])
        if not self.held:
            self._integrate(period)
        self.t += period
        f = self.faults
        if f.silent_after_s is not None and self.t >= f.silent_after_s:
            self.silent = True
            self.outbox.clear()
            return
        if f.reset_at_s is not None and not self._reset_done and self.t >= f.reset_at_s:
            self._reset_done = True
            self.resets += 1
            self._boot(p.ResetCause.SOFTWARE)
            return
        if self.armed:
            wd = self.params[p.Param.WATCHDOG_TIMEOUT_MS] * 1e-3
            since = math.inf if self.last_command_t is None else self.t - self.last_command_t
            if since > wd:
                self._disarm(_WATCHDOG, p.EventCode.WATCHDOG_TRIP, round(since * 1e3))
            elif abs(self.x[2]) > self.params[p.Param.TILT_LIMIT_RAD]:
                self._disarm(_TILT, p.EventCode.TILT_LIMIT, round(self.x[2] * 1e3))
        tel = self.telemetry()
        self.outbox.append(tel)
        if self.mode == p.Mode.ONBOARD and self.onboard is not None:
            sigma, u = self.onboard(self.t - self.boot_t, tel)
            self.outbox.append(p.DeviceControl(self.telemetry_seq & 0xFF, sigma, u))
        self.flags &= ~(_DUTY_SATURATED | _RX_ERRORS)
        hb_period = 1.0 / self.params[p.Param.HEARTBEAT_RATE_HZ]
        if self.t - self.last_heartbeat_t >= hb_period - 1e-9:
            self.last_heartbeat_t = self.t
            self.outbox.append(
                p.Heartbeat(
                    uptime_ms=round((self.t - self.boot_t) * 1e3) & 0xFFFFFFFF,
                    device_mode=int(self.mode),
                    status_flags=int(self.flags | (_ARMED if self.armed else 0)),
                    round_trip_us=self.round_trip_us,
                    rx_frames_ok=self.rx_ok & 0xFFFF,
                    rx_frames_rejected=self.rx_rejected & 0xFFFF,
                    cpu_load_pct=12,
                )
            )
            self.round_trip_us = 0xFFFF

    def telemetry(self) -> p.Telemetry:
        x = self.x
        u = self._torque(x[1], x[3])
        xdot = (0.0, 0.0, 0.0, 0.0) if self.held else self._f(x[1], x[2], x[3], u, 0.0)
        imu = self.sensors.imu_counts(x, xdot)
        enc_l, enc_r = self.sensors.encoder_counts(x)
        z_l, z_r = self._encoder_zero
        flags = self.flags | (_ARMED if self.armed else 0)
        self.telemetry_seq += 1
        return p.Telemetry(
            time_us=self.time_us,
            status_flags=int(flags),
            device_mode=int(self.mode),
            encoder_left=wrap_i32(enc_l - z_l),
            applied_duty_left_bp=round(self.duty[0] * 1e4),
            last_command_seq=self.last_command_seq & 0xFF,
            encoder_right=wrap_i32(enc_r - z_r),
            applied_duty_right_bp=round(self.duty[1] * 1e4),
            gyro_x=imu.gyro[0],
            gyro_y=imu.gyro[1],
            gyro_z=imu.gyro[2],
            accel_x=imu.accel[0],
            accel_y=imu.accel[1],
            accel_z=imu.accel[2],
            mag_x=imu.mag[0],
            mag_y=imu.mag[1],
            mag_z=imu.mag[2],
            battery_voltage_mV=round(self.exp.device.sim.battery_voltage_V * 1e3),
            imu_temperature_cdegC=3150,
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
        board.duty = (d, d)
        return float(out.sigma), float(out.u)

    return step
