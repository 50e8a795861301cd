"""The host daemon: Telemetry → estimator → controller → torque → PWM duty → Command, logged, made safe.

The thin loop that joins the parts: a :class:`~twiplab.link.Link` to the device, the
:class:`~twiplab.pipeline.ControlPipeline` (estimator, controller, inverse motor model), and sinks (the MCAP
log, a live view). Rows are built by :mod:`twiplab.recorder`.

Sequence (``protocols/README.md``, "Handshake"):

1. HostHello (:mod:`twiplab.protocol.handshake`), repeated until DeviceInfo answers
   (``transport.handshake_timeout_s``). No answer: exit 2. A DeviceInfo whose hash differs: refuse to arm,
   print the handshake's mismatch message, exit 2.
2. Configure the board: ParamSet of every device setting the experiment makes (watchdog, tilt cut-off,
   telemetry rate), then ParamGet of all parameters; a value the board did not take refuses arming
   (exit 2). The board's parameters are logged as the ``twiplab.device`` metadata.
3. A DISARMED Command (it also starts the lockstep clock of a simulated device). t = 0 is the device time
   of the first Telemetry after that.
4. Upright check: for the first :func:`~twiplab.pipeline.arm_after_samples` Telemetry samples the host
   sends DISARMED Commands and checks that the board is at rest and upright in the frame it expects
   (accelerometer ≈ 1 g along +up, pitch within ``safety.tilt_limit_rad``, gyro near rest). Otherwise:
   one line saying what it saw, exit 2, no armed Command ever sent.
5. Then each Telemetry: estimate, control, send the Command echoing its sequence number, in mode ARMED
   (ONBOARD when ``controller.type: none``: the firmware controls and the host logs), and only then log
   the bytes read, the Telemetry and the tick's rows, in that order (a stop before the Command logs them
   right after its DISARMED Commands went out). Armed means the board says so: the host's armed state
   follows Telemetry.device_mode. Not confirmed within ``safety.arm_timeout_ms`` of device time: stop
   with the board's reason. A board that leaves the commanded mode mid-run: a safety stop naming its
   flags.
6. Every way out — the end of ``run.duration_s``, a safety stop, an error, a log that cannot be written,
   any catchable signal — sends DISARMED Commands first, then finalises the log. A second signal during
   the shutdown is noted, never interrupts it.

Safety stops: |θ̂| beyond ``safety.tilt_limit_rad``; no Telemetry for ``safety.silence_timeout_ms``; a burst of
``safety.crc_burst_count`` rejected frames (:func:`twiplab.link.rejected_frames`) within
``safety.crc_burst_window_ms`` of device time (frozen while only garbage arrives, so such a burst stops the
run); the device's own watchdog or tilt cut-off; a device reset (unless ``safety.on_device_reset:
continue``); a controller output that is not finite.

Loss is counted two ways, each named: ``sequence_gaps`` (frames missing by sequence number, as the spec
counts them) and ``missing_samples`` (Telemetry periods with no sample, by ``time_us``).
"""

from __future__ import annotations

import gc
import json
import math
import signal
import sys
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from twiplab import protocol
from twiplab.analysis import summarise
from twiplab.config import Experiment
from twiplab.errors import ExpressionError, TwiplabError
from twiplab.link import Link
from twiplab.log.device_records import ESTIMATOR_STATE, LINK_RX, LINK_STATS, LINK_TX, SIM_TRUTH
from twiplab.log.records import ACTUATOR, CONTROLLER_STATE, EVENT, PLANT_STATE
from twiplab.log.schema import RecordSpec
from twiplab.log.sink import Sink
from twiplab.log.wire_records import log_record_specs
from twiplab.pipeline import ControlPipeline, DeviceClock, arm_after_samples, duty_bp
from twiplab.protocol.handshake import HELLO_INTERVAL_S, hash_mismatch_message, host_hello
from twiplab.recorder import actuator_row, controller_state_row, plant_state_row
from twiplab.sensors import STANDARD_GRAVITY_M_S2

Mode = protocol.Mode
StatusFlags = protocol.StatusFlags

WIRE_SPECS: dict[type, RecordSpec] = {
    info.message_class: spec for info, spec in zip(protocol.MESSAGE_INFOS, log_record_specs(), strict=True)
}

META_DEVICE = "twiplab.device"  # the board's parameters as read back, and the host's arming rule

_ARMED_FLAG = int(StatusFlags.ARMED)  # plain ints on the 1 kHz path (IntFlag arithmetic is slow)
_DISARMED = int(Mode.DISARMED)
_new_tuple = tuple.__new__  # a Command from its values without NamedTuple's Python-level __new__
_Command = protocol.Command
_isfinite = math.isfinite
_monotonic_ns = time.monotonic_ns  # a log row's host time (the 1 kHz path: no module attribute look-up)


# A sink with a ``wake`` (the log's ProcessSink) is woken this often, right after a Command went out: it hands
# its rows off in the loop's idle time instead of when the next Telemetry arrives (its own schedule by log
# time remains the fallback).
WAKE_SINKS_EVERY_S = 0.01


def _log_time_ns(t: float) -> int:
    """A record's log time (ns) from experiment time t (s): the log has no times before t = 0."""
    return max(0, round(t * 1e9))


# Latched device faults that end a run (and forbid arming).
_LATCHED_FLAGS = (
    StatusFlags.WATCHDOG_TRIPPED | StatusFlags.TILT_CUTOFF | StatusFlags.ESTOP | StatusFlags.LOW_BATTERY
)

# The upright check before arming (over the first arm_after_samples Telemetry samples).
UPRIGHT_ACCEL_NORM_G = (0.8, 1.2)  # the accelerometer's mean magnitude at rest
UPRIGHT_GYRO_REST_RAD_S = 0.5  # mean angular rate magnitude below this: at rest

# The device settings the host writes at session start: parameter ← experiment key.
_DEVICE_PARAMETERS: tuple[tuple[int, str], ...] = (
    (protocol.Param.WATCHDOG_TIMEOUT_MS, "device.watchdog_ms"),
    (protocol.Param.TELEMETRY_RATE_HZ, "device.telemetry_rate_hz"),
    (protocol.Param.TILT_LIMIT_RAD, "device.tilt_cutoff_rad"),
)

# Signals that end a run cleanly: disarm first, then finalise the log (exit 128 + signal number).
STOP_SIGNALS = tuple(
    getattr(signal, name)
    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGPIPE")
    if hasattr(signal, name)
)


class HandshakeError(TwiplabError):
    """The device never answered, answered with another protocol, or refused the settings: nothing was
    armed."""


class Interrupted(BaseException):
    """A stop signal arrived (BaseException, like KeyboardInterrupt: no ``except Exception`` swallows it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum
        self.name = signal.Signals(signum).name


class SinkError(Exception):
    """A sink (the log file) could not be written: the run stops at once."""


@dataclass
class Outcome:
    reason: str  # end | tilt_limit | telemetry_silence | crc_burst | device_safety | signal | log_write ...
    message: str
    exit_code: int
    summary: dict[str, Any] = field(default_factory=dict)


class _Stop(Exception):
    def __init__(self, reason: str, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.exit_code = exit_code


class StopSignals:
    """Turns every catchable stop signal into :class:`Interrupted`, once: the first one raises, every later
    one is only noted (:attr:`late`), so the shutdown — disarm, finalise the log — is never interrupted."""

    def __init__(self) -> None:
        self.first: int | None = None
        self.late: list[int] = []
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.first is not None:
            self.late.append(signum)
            return
        self.first = signum
        raise Interrupted(signum)

    def quiet(self) -> None:
        """From now on every signal is only noted (the shutdown has begun)."""
        if self.first is None:
            self.first = -1

    def install(self) -> None:
        for s in STOP_SIGNALS:
            try:
                self._previous[s] = signal.signal(s, self._handler)
            except (ValueError, OSError):  # not the main thread
                return

    def restore(self) -> None:
        for s, previous in self._previous.items():
            signal.signal(s, previous)
        self._previous.clear()


@contextmanager
def stop_signals() -> Iterator[StopSignals]:
    guard = StopSignals()
    guard.install()
    try:
        yield guard
    finally:
        guard.quiet()
        guard.restore()


def percentiles(values: Sequence[float], qs: Sequence[float]) -> list[float]:
    """numpy's default ("linear") percentiles of ``values`` at each q in ``qs`` (0-100), NaN if empty.

    The same arithmetic as ``np.percentile`` (virtual index (n − 1)·q, then its two-sided lerp), on one
    ``sorted`` list: for the ~100 latencies of a /link/stats window numpy's set-up costs 30 times the sort.
    """
    if not values:
        return [math.nan] * len(qs)
    ordered = sorted(values)
    last = len(ordered) - 1
    out = []
    for q in qs:
        index = last * (q / 100)
        below = min(math.floor(index), last)
        above = min(below + 1, last)
        gamma = index - below
        a, b = ordered[below], ordered[above]
        diff = b - a
        out.append(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)
    return out


def _flag_names(flags: int) -> str:
    names = [f.name for f in StatusFlags if f & flags and f.name]
    return "|".join(names) if names else "none"


def _event_name(code: int) -> str:
    try:
        return protocol.EventCode(code).name
    except ValueError:
        return f"code {code}"


def _axis_label(index: int, sign: float) -> str:
    return f"{'+' if sign > 0 else '−'}{'xyz'[index]}"


class Daemon:
    """One run against one device. ``truth`` (optional) returns the simulated plant's true state."""

    def __init__(
        self,
        exp: Experiment,
        link: Link,
        sinks: Sequence[Sink],
        *,
        out: IO[str] = sys.stderr,
        truth: Callable[[], tuple[float, float, float, float]] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        signals: StopSignals | None = None,
    ) -> None:
        self.exp = exp
        self.link = link
        self.sinks = list(sinks)
        self.failed_sinks: list[tuple[Any, BaseException]] = []
        self.out = out
        self.truth = truth
        self.clock = clock
        self.signals = signals
        # Silence is timed on the device's own clock when the link offers one (a lockstep simulated
        # device runs only while the host waits, so wall-clock gaps say nothing about it: a stall of this
        # machine must not read as a silent device); on hardware, on the wall clock.
        self.silence_clock = link.device_time or clock
        self.t = 0.0  # experiment time of the newest Telemetry
        self.device_clock = DeviceClock()
        self.device_info: protocol.DeviceInfo | None = None
        self.device_params: dict[int, float] = {}
        self.telemetry_rate_hz = 0.0
        self.arm_after = 0  # Telemetry samples of the upright check before the first armed Command
        self.armed = False  # what the board reports (Telemetry.device_mode)
        self.arm_requested_t: float | None = None
        self.arm_refused_detail: int | None = None
        self.disarm_written: bool | None = None  # None: never tried
        self.events: list[tuple[float, str, str, str]] = []
        self.latencies_us: list[float] = []
        self._window_latencies: list[float] = []
        self.telemetry_count = 0
        self.missing_samples = 0
        self.commands_sent = 0
        self._rejected_times: deque[float] = deque()
        self._rejected_seen = 0
        self._last_stats_t = -math.inf
        self._last_status_wall = 0.0
        self._window_start_wall = 0.0
        self._window_ticks = 0
        self.loop_rate_hz = math.nan
        self.round_trip_us = math.nan
        # the run's columns for its summary, as C doubles (numpy takes them whole); x: 4 a sample
        self._rows: dict[str, array[float]] = {name: array("d") for name in ("t", "x", "u", "sigma")}
        self._last_cmd_seq = 0
        self.pipeline: ControlPipeline | None = None
        self._estimator_internals: Callable[[], tuple[float, ...]] = tuple  # the pipeline's, once made
        self._pending_items: list[protocol.Decoded] = []
        # What the loop read and has not logged yet: it acts first (the Command), then logs (see
        # _log_received). Each is (log time in ns, rows); the link's bytes first, then the Telemetry's.
        self._unlogged_rx: tuple[int, tuple[tuple[RecordSpec, Sequence[Any], int], ...]] | None = None
        self._unlogged_tel: tuple[int, tuple[tuple[RecordSpec, Sequence[Any], int], ...]] | None = None
        # (accel, gyro in body axes, pitch estimate, accel as the sensor reads it) per checked sample
        self._upright: list[tuple[Sequence[int], Sequence[int], float, Sequence[int]]] = []
        self.status_tty = hasattr(out, "isatty") and out.isatty()
        cfg = exp.controller
        self.controller_kind = cfg.type
        self.onboard = cfg.type == "none"
        self.mode = Mode.ONBOARD if self.onboard else Mode.ARMED
        self.last_x: tuple[float, float, float, float] = (math.nan,) * 4
        self.last_sigma = math.nan
        self.last_u_Nm = math.nan
        self._last_duty = (0.0, 0.0)
        # what the 1 kHz path reads every sample, looked up once
        self._mode_int = int(self.mode)
        self._arm = exp.run.arm
        self._x_d = tuple(exp.reference.x_d)
        self._wheel_radius_m = exp.plant.params.R
        self._telemetry_spec = WIRE_SPECS[protocol.Telemetry]
        self._command_spec = WIRE_SPECS[protocol.Command]
        self._seconds = self.device_clock.seconds
        self._tilt_limit_rad = exp.safety.tilt_limit_rad
        self._t_column = self._rows["t"]
        self._x_column = self._rows["x"]
        self._u_column = self._rows["u"]
        self._sigma_column = self._rows["sigma"]
        self._wakers: list[Callable[[], None]] = [s.wake for s in self.sinks if hasattr(s, "wake")]
        self._next_wake_t = -math.inf

    # -- sinks ------------------------------------------------------------------------------------------

    def _write(
        self, spec: RecordSpec, values: Sequence[Any], t: float | None = None, sequence: int = 0
    ) -> None:
        self._log_received()  # (the sinks get every record in the order it happened)
        t_ns = _log_time_ns(self.t if t is None else t)
        for s in self.sinks:
            try:
                s.write(spec, t_ns, values, sequence)
            except OSError as exc:
                self._sink_failed(s, exc)

    def _write_rows(self, t_ns: int, rows: Sequence[tuple[RecordSpec, Sequence[Any], int]]) -> None:
        """Several records at one time (the 1 kHz path: one call per sink, not per record)."""
        for s in self.sinks:
            try:
                s.write_rows(t_ns, rows)
            except OSError as exc:
                self._sink_failed(s, exc)

    def _metadata(self, name: str, values: dict[str, str]) -> None:
        self._log_received()
        for s in self.sinks:
            try:
                s.metadata(name, values)
            except OSError as exc:
                self._sink_failed(s, exc)

    def _sink_failed(self, sink: Any, exc: OSError) -> None:
        self.sinks.remove(sink)
        self.failed_sinks.append((sink, exc))
        raise SinkError(f"cannot write the log: {exc.strerror or exc}") from None

    def _log_received(self) -> None:
        """Log what was read and not yet logged: the link's bytes, then the Telemetry's rows (and the
        simulated plant's truth at that sample).

        The loop holds them while it computes and sends the tick's Command, and logs them after it, with
        the tick's other rows, in the order they would have been written before it: a sink's slow call
        (a block of rows handed off, a file write) then lands after the Command, not in its latency.
        Whatever writes the next record first calls this (``_write``, ``_metadata``), and so does
        :meth:`disarm` on a stop before the Command, right after its DISARMED Commands went out."""
        self._log_received_bytes()
        tel = self._unlogged_tel
        if tel is not None:
            self._unlogged_tel = None
            self._write_rows(*tel)

    def _log_received_bytes(self) -> None:
        """The held ``/link/rx`` row, if any (the first of what :meth:`_log_received` logs)."""
        rx = self._unlogged_rx
        if rx is not None:
            self._unlogged_rx = None
            self._write_rows(*rx)

    def _log_rx(self, raw: bytes, wall_ns: int) -> None:
        if raw:
            t = self.t
            self._write_rows(_log_time_ns(t), ((LINK_RX, (t, wall_ns, self.link.kind, raw), 0),))

    def _log_wire(self, msg: Any, seq: int = 0) -> None:
        """A decoded wire message; the frame's sequence number goes in the MCAP message's ``sequence``."""
        spec = WIRE_SPECS.get(type(msg))
        if spec is not None:
            self._write(spec, msg, None, seq)  # a message is the tuple of its raw values, in field order

    def event(self, severity: str, code: str, message: str, *, echo: bool = True) -> None:
        self.events.append((self.t, severity, code, message))
        if echo:
            self._print(f"{severity}: t = {self.t:.3f} s: {message}")
        self._write(EVENT, (self.t, severity, code, message))

    def _print(self, text: str) -> None:
        try:
            if self.status_tty:
                self.out.write("\r\x1b[2K")
            print(text, file=self.out, flush=True)
        except (BrokenPipeError, ValueError):  # the terminal went away: the log keeps the record
            pass

    # -- sending ----------------------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        seq = self.link.tx_seq
        raw = self.link.send(msg)
        if isinstance(msg, protocol.Command):
            self.commands_sent += 1
        self._write(LINK_TX, (self.t, time.monotonic_ns(), self.link.kind, raw))
        self._log_wire(msg, seq)

    def disarm(self, repeats: int = 3) -> None:
        """DISARMED Commands (repeated, so one lost frame does not leave the motors on), written to the
        link before anything is logged; :attr:`disarm_written` says whether any reached the link."""
        cmd = protocol.Command(0, 0, int(Mode.DISARMED), self._last_cmd_seq)
        written: list[tuple[int, bytes]] = []
        error: TwiplabError | None = None
        for _ in range(repeats):
            seq = self.link.tx_seq
            try:
                written.append((seq, self.link.send(cmd)))
            except TwiplabError as exc:
                error = exc
                break
        self.commands_sent += len(written)
        self.disarm_written = bool(written)
        self.disarm_error = error
        self.armed = False
        with suppress(SinkError):  # what the loop read before it stopped, then the disarm
            self._log_received()
        for seq, raw in written:
            try:
                self._write(LINK_TX, (self.t, time.monotonic_ns(), self.link.kind, raw))
                self._log_wire(cmd, seq)
            except SinkError:
                pass

    # -- handshake and configuration --------------------------------------------------------------------

    def _exchange(
        self, what: str, send: Callable[[], None], done: Callable[[protocol.Decoded], bool], hint: str = ""
    ) -> None:
        """Send, and resend every HELLO_INTERVAL_S, until ``done`` accepts a received item or the handshake
        timeout passes (HandshakeError naming ``what``). Items after the accepted one go to the loop."""
        timeout = self.exp.transport.handshake_timeout_s
        deadline = self.clock() + timeout
        while True:
            now = self.clock()
            if now >= deadline:
                raise HandshakeError(f"{self.link.name}: {what} within {timeout:g} s{hint}")
            send()
            until = min(deadline, now + HELLO_INTERVAL_S)
            while self.clock() < until:
                items = self.link.receive(max(0.0, until - self.clock()))
                self._log_rx(self.link.last_rx_raw, time.monotonic_ns())
                for i, item in enumerate(items):
                    self._log_wire(item.message, item.seq)
                    if done(item):
                        self._pending_items.extend(items[i + 1 :])
                        return

    def handshake(self) -> protocol.DeviceInfo:
        found: list[protocol.DeviceInfo] = []

        def answered(item: protocol.Decoded) -> bool:
            msg = item.message
            if isinstance(msg, protocol.DeviceInfo) and msg.handshake != protocol.Handshake.NO_HELLO:
                found.append(msg)
                return True
            return False

        self._exchange(
            "no answer to the handshake",
            lambda: self.send(host_hello()),
            answered,
            " (is the device powered, the port right, the firmware running?)",
        )
        info = found[0]
        self.device_info = info
        mismatch = hash_mismatch_message(info)
        if mismatch is not None:
            raise HandshakeError(f"{self.link.name}: {mismatch}")
        if info.handshake != protocol.Handshake.MATCH:
            raise HandshakeError(
                f"{self.link.name}: the device did not accept the handshake (refusing to arm)"
            )
        return info

    def configure(self) -> None:
        """ParamSet of the experiment's device settings, ParamGet of all, and the check that they took."""
        values = {"device.watchdog_ms": float(self.exp.device.watchdog_ms)}
        values["device.telemetry_rate_hz"] = float(self.exp.device.telemetry_rate_hz)
        values["device.tilt_cutoff_rad"] = float(self.exp.device.tilt_cutoff_rad)
        infos = {info.id: info for info in protocol.PARAMS}
        for pid, key in _DEVICE_PARAMETERS:
            want = values[key]
            answers: list[protocol.ParamValue] = []

            def is_answer(
                item: protocol.Decoded, pid: int = pid, answers: list[protocol.ParamValue] = answers
            ) -> bool:
                msg = item.message
                if isinstance(msg, protocol.ParamValue) and msg.param_id == pid:
                    answers.append(msg)
                    return True
                return False

            name = infos[pid].name

            def send_set(pid: int = pid, want: float = want) -> None:
                self.send(protocol.ParamSet(pid, want))

            self._exchange(f"no answer to ParamSet {name}", send_set, is_answer)
            got = answers[0]
            status = (
                protocol.ParamStatus(got.status).name
                if got.status in protocol.ParamStatus._value2member_map_
                else str(got.status)
            )
            if got.status != protocol.ParamStatus.OK or not math.isclose(
                got.value, want, rel_tol=1e-6, abs_tol=1e-6
            ):
                raise HandshakeError(
                    f"{self.link.name}: the device did not accept {key} = {want:g} (parameter {name}: "
                    f"{status}, reads {got.value:g}); refusing to arm"
                )
        read: dict[int, float] = {}

        def all_read(item: protocol.Decoded) -> bool:
            msg = item.message
            if isinstance(msg, protocol.ParamValue) and msg.status == protocol.ParamStatus.OK:
                read[msg.param_id] = float(msg.value)
            return len(read) >= len(infos)

        self._exchange(
            "no answer to ParamGet (all parameters)",
            lambda: self.send(protocol.ParamGet(protocol.PARAM_ALL)),
            all_read,
        )
        for pid, key in _DEVICE_PARAMETERS:
            if not math.isclose(read[pid], values[key], rel_tol=1e-6, abs_tol=1e-6):
                raise HandshakeError(
                    f"{self.link.name}: {key} = {values[key]:g} written, but the device reads "
                    f"{infos[pid].name} = {read[pid]:g}; refusing to arm"
                )
        self.device_params = read
        self.telemetry_rate_hz = read[protocol.Param.TELEMETRY_RATE_HZ]

    # -- the loop ---------------------------------------------------------------------------------------

    def _check_upright(self) -> None:
        """The board at rest, upright, in the frame the host expects — or one line saying what it saw."""
        samples = self._upright
        assert self.pipeline is not None
        scales = self.pipeline.estimator.scales
        g = STANDARD_GRAVITY_M_S2
        accel = np.mean([s[0] for s in samples], axis=0) * scales.accel_m_s2_per_count
        gyro = np.mean([s[1] for s in samples], axis=0) * scales.gyro_rad_s_per_count
        pitch = samples[-1][2]
        norm_g = float(np.linalg.norm(accel)) / g
        lo, hi = UPRIGHT_ACCEL_NORM_G
        axes = self.exp.estimator.imu_axes
        if not lo <= norm_g <= hi:
            raise _Stop(
                "not_upright",
                f"refusing to arm: the accelerometer reads {norm_g:.2f} g at rest "
                f"(expected {lo:g}..{hi:g} g)",
                2,
            )
        up = accel[2] / (norm_g * g)
        if up < math.cos(self.exp.safety.tilt_limit_rad) or abs(accel[1]) > abs(accel[2]):
            # the sensor axis gravity reads along (the largest component of the raw mean)
            raw = np.mean([s[3] for s in samples], axis=0)
            i = int(np.argmax(np.abs(raw)))
            up_axis = axes[2]
            raise _Stop(
                "not_upright",
                f"refusing to arm: gravity reads along {_axis_label(i, raw[i])} of the IMU, expected "
                f"{up_axis.replace('-', '−')} (up per estimator.imu_axes = [{', '.join(axes)}]): "
                "check estimator.imu_axes, or set the robot upright",
                2,
            )
        if not abs(pitch) <= self.exp.safety.tilt_limit_rad:
            raise _Stop(
                "not_upright",
                f"refusing to arm: pitch reads {pitch:+.3f} rad, beyond safety.tilt_limit_rad = "
                f"{self.exp.safety.tilt_limit_rad:g}: set the robot upright",
                2,
            )
        rate = float(np.linalg.norm(gyro))
        if not rate <= UPRIGHT_GYRO_REST_RAD_S:
            raise _Stop(
                "not_upright",
                f"refusing to arm: the gyro reads {rate:.2f} rad/s (at rest: below "
                f"{UPRIGHT_GYRO_REST_RAD_S:g}): hold the robot still",
                2,
            )

    def _on_telemetry(self, tel: protocol.Telemetry, seq: int, t_rx: float) -> None:
        prev_t = self.t
        index = self.telemetry_count
        t = self.t = self._seconds(tel.time_us)
        t_ns = round(t * 1e9)  # _log_time_ns(t), inline
        if t_ns < 0:
            t_ns = 0
        self.telemetry_count = index + 1
        if index:
            missing = round((t - prev_t) * self.telemetry_rate_hz) - 1
            if missing > 0:
                self.missing_samples += missing
        radius = self._wheel_radius_m
        truth = self.truth
        received: tuple[tuple[RecordSpec, Sequence[Any], int], ...]
        if truth is not None:  # (the plant's state now: before the Command reaches it)
            received = (
                (self._telemetry_spec, tel, seq),
                (SIM_TRUTH, plant_state_row(t, truth(), radius, False), 0),
            )
        else:
            received = ((self._telemetry_spec, tel, seq),)
        self._unlogged_tel = (t_ns, received)  # logged after the Command (or by a stop's disarm)
        pipeline = self.pipeline
        assert pipeline is not None
        # armed means the board says so
        board_mode = tel.device_mode
        was_armed = self.armed
        armed = self.armed = board_mode == self._mode_int and (tel.status_flags & _ARMED_FLAG) != 0
        if was_armed != armed:
            if was_armed:
                latched = tel.status_flags & _LATCHED_FLAGS
                known = board_mode in Mode._value2member_map_
                mode_name = Mode(board_mode).name if known else str(board_mode)
                raise _Stop(
                    "device_safety",
                    f"the device left {self.mode.name} (now {mode_name}, flags {_flag_names(latched)})",
                )
            # the event, logged with the sample (an event written now would log the sample now)
            armed_event = (t, "info", "armed", f"the device reports {self.mode.name}")
            self.events.append(armed_event)
            self._unlogged_tel = (t_ns, (*received, (EVENT, armed_event, 0)))
        if not armed and self.arm_requested_t is not None:
            waited = t - self.arm_requested_t
            if waited * 1e3 > self.exp.safety.arm_timeout_ms:
                reason = f"flags {_flag_names(tel.status_flags & ~StatusFlags.ARMED)}"
                if self.arm_refused_detail is not None:
                    reason = f"ARM_REFUSED, forbidden by {_flag_names(self.arm_refused_detail)}"
                raise _Stop(
                    "arm_refused",
                    f"the device did not arm within safety.arm_timeout_ms = "
                    f"{self.exp.safety.arm_timeout_ms:g} ({reason})",
                )
        x, control, u_commanded, u_applied, duty_left, duty_right, saturated = pipeline.step(t, tel)  # Step
        self.last_x = x
        checking = index < self.arm_after
        if checking:
            sensor = (tel.accel_x, tel.accel_y, tel.accel_z)
            _enc_l, _enc_r, gyro_b, accel_b, _mag = pipeline.frame.counts(tel)
            self._upright.append((accel_b, gyro_b, x[2], sensor))
        if control is not None and not _isfinite(u_commanded):
            raise _Stop(
                "controller_output",
                f"the controller's torque is {u_commanded} at t = {t:.3f} s "
                "(an expression or the state is not finite)",
            )
        arming = self._arm and not checking
        seq_echo = seq & 0xFF
        if arming:  # the Command's duty fields (Step.duty_bp; one rounding when both duties are the same)
            bp_l = duty_bp(duty_left)
            bp_r = bp_l if duty_right == duty_left else duty_bp(duty_right)
            cmd = _new_tuple(_Command, (bp_l, bp_r, self._mode_int, seq_echo))
        else:
            cmd = _new_tuple(_Command, (0, 0, _DISARMED, seq_echo))
        link = self.link
        cmd_seq = link.tx_seq
        raw = link.send(cmd)
        latency = (self.clock() - t_rx) * 1e6
        self.commands_sent += 1
        self._last_cmd_seq = seq_echo
        if arming and self.arm_requested_t is None:
            self.arm_requested_t = t
            self.event("info", "arming", f"commanding {self.mode.name}", echo=False)
        self.latencies_us.append(latency)
        self._window_latencies.append(latency)
        self._window_ticks += 1
        # log (after the Command is on the wire: the latency covers only what the loop must do): the
        # link's bytes, the Telemetry (both held since they were read), then this tick's own rows
        self._log_received_bytes()
        held = self._unlogged_tel  # (None: an event of this tick's, written before, logged it already)
        self._unlogged_tel = None
        tx_row = (t, _monotonic_ns(), link.kind, raw)
        estimated = plant_state_row(t, x, radius, True)
        estimator = (t, *self._estimator_internals())
        sent = (
            *(held[1] if held is not None else ()),
            (LINK_TX, tx_row, 0),
            (self._command_spec, cmd, cmd_seq),
            (PLANT_STATE, estimated, 0),
            (ESTIMATOR_STATE, estimator, 0),
        )
        if control is not None:
            self._write_rows(
                t_ns,
                (
                    *sent,
                    (
                        CONTROLLER_STATE,
                        controller_state_row(
                            t, self.controller_kind, x, self._x_d, control, u_commanded, u_applied
                        ),
                        0,
                    ),
                    (
                        ACTUATOR,
                        actuator_row(t, u_applied, duty_left, duty_right, saturated, armed),
                        0,
                    ),
                ),
            )
            sigma = control.sigma
            self.last_sigma = sigma
            self.last_u_Nm = u_applied
            self._sigma_column.append(sigma)
            self._u_column.append(u_applied)
        else:
            self._write_rows(t_ns, sent)
            # ONBOARD: what the board did (its σ and u arrive in DeviceControl, its duties in Telemetry)
            self._last_duty = (tel.applied_duty_left_bp * 1e-4, tel.applied_duty_right_bp * 1e-4)
            self._sigma_column.append(math.nan)
            self._u_column.append(0.0 if not armed else math.nan)
        self._t_column.append(t)
        self._x_column.extend(x)
        if self._wakers and t >= self._next_wake_t:  # this tick's rows are queued, its Command is out
            self._next_wake_t = t + WAKE_SINKS_EVERY_S
            for wake in self._wakers:
                wake()
        if checking and index == self.arm_after - 1:
            try:
                self._check_upright()
            except _Stop as refused:
                if self.exp.run.arm:
                    raise
                # a log-only run (run.arm: false) is how the signs are checked: say it, keep logging
                self.event("warning", refused.reason, refused.message.replace("refusing to arm: ", ""))
        if armed and abs(x[2]) > self._tilt_limit_rad:
            raise _Stop(
                "tilt_limit",
                f"|θ| = {abs(x[2]):.3f} rad beyond safety.tilt_limit_rad = "
                f"{self._tilt_limit_rad:g}: disarmed",
            )

    def _on_device_control(self, msg: protocol.DeviceControl) -> None:
        sigma = float(msg.sigma)
        u = float(msg.u_Nm)
        self.last_sigma, self.last_u_Nm = sigma, u
        self._write(
            CONTROLLER_STATE,
            controller_state_row(
                self.t, "device", self.last_x, self.exp.reference.x_d, None, u, u, sigma=sigma
            ),
        )
        dl, dr = self._last_duty
        self._write(ACTUATOR, actuator_row(self.t, u, dl, dr, False, self.armed))
        if self._rows["t"]:  # the sample this DeviceControl follows
            self._rows["sigma"][-1] = sigma
            self._rows["u"][-1] = u

    def _check_rejected(self, now: float, rejected: int) -> None:
        """The CRC-burst rule at time ``now``; ``rejected``: the link's count of rejected frames."""
        times = self._rejected_times
        new = rejected - self._rejected_seen
        if new > 0:
            self._rejected_seen = rejected
            times.extend([now] * new)
        elif not times:  # nothing rejected within the window (the rule needs at least one frame)
            return
        window = self.exp.safety.crc_burst_window_ms * 1e-3
        while times and now - times[0] > window:
            times.popleft()
        if len(times) >= self.exp.safety.crc_burst_count:
            stats = self.link.rx_stats()
            raise _Stop(
                "crc_burst",
                f"{len(times)} rejected frames within "
                f"{self.exp.safety.crc_burst_window_ms:g} ms on {self.link.name} "
                f"({stats.get('bytes_discarded', 0)} bytes discarded): disarmed",
            )

    def _link_stats(self, now_wall: float) -> None:
        stats = self.link.rx_stats()
        elapsed = now_wall - self._window_start_wall
        if elapsed > 0 and self._window_ticks:
            self.loop_rate_hz = self._window_ticks / elapsed
        lat = self._window_latencies
        p50, p99 = percentiles(lat, (50, 99))
        self._write(
            LINK_STATS,
            (
                self.t,
                stats.get("frames_ok", stats.get("messages_ok", 0)),
                stats.get("crc_errors", 0),
                stats.get("framing_errors", 0),
                stats.get("unknown_ids", 0),
                stats.get("oversize_frames", 0),
                stats.get("length_errors", 0),
                stats.get("torn_samples", 0),
                stats.get("sequence_gaps", 0),
                stats.get("bytes_discarded", 0),
                self.telemetry_count,
                self.missing_samples,
                self.commands_sent,
                self.loop_rate_hz,
                p50,
                p99,
                max(lat) if lat else math.nan,
                self.round_trip_us,
            ),
        )
        self._window_latencies = []
        self._window_ticks = 0
        self._window_start_wall = now_wall

    def _status(self) -> None:
        gaps = self.link.rx_stats().get("sequence_gaps", 0)
        line = (
            f"t={self.t:7.3f} s  θ={self.last_x[2]:+.4f} rad  σ={self.last_sigma:+.4f}  "
            f"u={self.last_u_Nm:+.3f} N·m  {'armed' if self.armed else 'DISARMED'}  "
            f"loop {self.loop_rate_hz:6.1f} Hz  missing samples {self.missing_samples}  "
            f"sequence gaps {gaps}"
        )
        try:
            if self.status_tty:
                self.out.write("\r\x1b[2K" + line)
                self.out.flush()
            else:
                print(line, file=self.out, flush=True)
        except (BrokenPipeError, ValueError):
            pass

    def run(self) -> Outcome:
        """Handshake, configure, check, arm, loop, and always disarm and summarise.

        Raises HandshakeError (exit 2) when nothing was armed because the device did not answer, runs
        another protocol or refused a setting.
        """
        exp = self.exp
        outcome = Outcome("end", "", 0)
        silence = exp.safety.silence_timeout_ms * 1e-3
        status_period = 1.0 / exp.run.status_rate_hz if exp.run.status_rate_hz > 0 else math.inf
        # The collector's pauses would land in the loop at random: freeze what exists, collect the young
        # generation ourselves right after a Command went out, and restore the collector at the end.
        gc_was_enabled = gc.isenabled()
        switch_interval = sys.getswitchinterval()
        refused: HandshakeError | None = None
        try:
            info = self.handshake()
            self.configure()
            self.pipeline = ControlPipeline(exp, info, telemetry_rate_hz=self.telemetry_rate_hz)
            self._estimator_internals = self.pipeline.estimator.internals
            self.arm_after = arm_after_samples(self.telemetry_rate_hz)
            self._metadata(META_DEVICE, self._device_metadata())
            self.event(
                "info",
                "connected",
                f"{self.link.name}: device 0x{info.device_id:08x}, firmware {info.firmware_major}."
                f"{info.firmware_minor}.{info.firmware_patch}, protocol 0x{info.protocol_hash:08x}, "
                f"telemetry {self.telemetry_rate_hz:g} Hz, reset cause {_reset_cause(info.reset_cause)}",
                echo=False,
            )
            gc.freeze()
            gc.disable()
            sys.setswitchinterval(0.00005)  # a sink's thread (the live view's) yields the lock within 50 µs
            self.send(protocol.Command(0, 0, int(Mode.DISARMED), 0))
            now = self.clock()
            last_rx = now
            last_heard = self.silence_clock()
            self._window_start_wall = now
            self._last_status_wall = now
            # the loop's own lookups, once
            link = self.link
            receive = link.receive
            rejected_frames = link.rejected
            link_kind = link.kind
            clock = self.clock
            silence_clock = self.silence_clock
            on_telemetry = self._on_telemetry
            duration_s = exp.run.duration_s
            telemetry_type = protocol.Telemetry
            while True:
                if self._pending_items:  # read during the handshake (and logged as raw bytes there)
                    items, self._pending_items = self._pending_items, []
                    t_rx = clock()
                else:
                    items = receive(max(0.0, min(silence - (clock() - last_rx), 0.05)))
                    t_rx = clock()
                    raw = link.last_rx_raw
                    if raw:  # held: logged after the Command (_log_received), stamped as read now
                        t = self.t
                        self._unlogged_rx = (
                            _log_time_ns(t),
                            ((LINK_RX, (t, _monotonic_ns(), link_kind, raw), 0),),
                        )
                for msg, seq, _frame in items:
                    if type(msg) is telemetry_type:
                        last_rx = t_rx
                        last_heard = silence_clock()
                        on_telemetry(msg, seq, t_rx)
                        if self.t >= duration_s:
                            raise _Stop("end", f"{duration_s:g} s done", 0)
                        continue
                    self._log_received_bytes()
                    self._log_wire(msg, seq)
                    if isinstance(msg, protocol.DeviceControl):
                        self._on_device_control(msg)
                    elif isinstance(msg, protocol.Event):
                        self._on_event(msg)
                    elif isinstance(msg, protocol.DeviceInfo):
                        self._on_device_info(msg)
                    elif isinstance(msg, protocol.Heartbeat) and msg.round_trip_us != 0xFFFF:
                        self.round_trip_us = float(msg.round_trip_us)
                if self._unlogged_rx is not None:  # bytes with no whole Telemetry in them
                    self._log_received_bytes()
                # device time: the same in lockstep as on hardware (nothing new, none in the window: no call)
                rejected = rejected_frames()
                if rejected != self._rejected_seen or self._rejected_times:
                    self._check_rejected(self.t, rejected)
                quiet = silence_clock() - last_heard
                if quiet > silence:
                    raise _Stop(
                        "telemetry_silence",
                        f"no Telemetry from {self.link.name} for {quiet * 1e3:.0f} ms "
                        f"(safety.silence_timeout_ms = {exp.safety.silence_timeout_ms:g}): disarmed",
                    )
                if self.t - self._last_stats_t >= 0.1:
                    self._last_stats_t = self.t
                    self._link_stats(t_rx)
                    gc.collect(0)
                if t_rx - self._last_status_wall >= status_period:
                    self._last_status_wall = t_rx
                    self._status()
        except _Stop as stop:
            outcome = Outcome(stop.reason, stop.message, stop.exit_code)
        except Interrupted as sig:
            if sig.signum == signal.SIGINT:
                outcome = Outcome("interrupted", "interrupted (Ctrl-C, SIGINT): disarmed", 130)
            elif sig.signum == signal.SIGTERM:
                outcome = Outcome("terminated", "terminated (SIGTERM): disarmed", 143)
            else:
                outcome = Outcome("signal", f"stopped by {sig.name}: disarmed", 128 + sig.signum)
        except KeyboardInterrupt:  # SIGINT without our handler (not the main thread's signals)
            outcome = Outcome("interrupted", "interrupted (Ctrl-C, SIGINT): disarmed", 130)
        except SinkError as exc:
            outcome = Outcome("log_write", f"{exc}: disarmed, stopped", 1)
        except HandshakeError as exc:
            refused = exc
        except ExpressionError as exc:  # β, γ (the controller) or τ_B, τ_W (an in-process simulated plant)
            outcome = Outcome("expression", f"{exc}: disarmed, stopped", 1)
        except TwiplabError as exc:
            outcome = Outcome("link_error", f"{exc}", 1)
        finally:
            if self.signals is not None:
                self.signals.quiet()  # nothing interrupts the shutdown from here on
            self.disarm()
            gc.unfreeze()
            sys.setswitchinterval(switch_interval)
            if gc_was_enabled:
                gc.enable()
        if refused is not None:
            raise refused
        if not self.disarm_written:
            outcome.exit_code = outcome.exit_code or 1
            why = "" if str(self.disarm_error) == outcome.message else f" ({self.disarm_error})"
            outcome.message = (
                outcome.message.removesuffix(": disarmed, stopped").removesuffix(": disarmed")
                + f"; the DISARMED Command could not be written{why}: NOT disarmed by the host, "
                "only the board's own watchdog can disarm it"
            )
        if outcome.reason == "link_error" and self.disarm_written:
            outcome.message += ": disarmed"
        try:
            if outcome.reason != "end":
                self.event(
                    "error" if outcome.exit_code else "info",
                    outcome.reason,
                    outcome.message,
                    echo=outcome.exit_code != 2,  # a refusal (exit 2) is the one line the CLI prints
                )
            elif self.status_tty:
                self.out.write("\r\x1b[2K")
            self._link_stats(self.clock())
        except SinkError:
            pass
        if self.failed_sinks and outcome.reason != "log_write":
            failure = self.failed_sinks[0][1]
            message = f"cannot write the log: {failure}: disarmed, stopped"
            if outcome.reason != "end":  # (it failed while the stop was logged: say both)
                message += f" (the run had stopped: {outcome.message})"
            outcome = Outcome("log_write", message, 1)
        outcome.summary = self.summary(outcome)
        return outcome

    def _device_metadata(self) -> dict[str, str]:
        names = {info.id: info.name for info in protocol.PARAMS}  # the names carry their unit
        return {
            "parameters": json.dumps(
                {names.get(k, str(k)): v for k, v in sorted(self.device_params.items())}
            ),
            "arm_after_samples": str(self.arm_after),
        }

    def _on_event(self, ev: protocol.Event) -> None:
        name = _event_name(ev.code)
        if ev.code == protocol.EventCode.ARM_REFUSED:
            self.arm_refused_detail = ev.detail & 0xFFFF
            self.event(
                "warning",
                "device_arm_refused",
                f"the device refused to arm (forbidden by {_flag_names(ev.detail & 0xFFFF)})",
            )
            return
        severity = protocol.EVENT_CODE_SEVERITY.get(ev.code, "warning")  # a code this host does not know
        severe = severity == "error"
        self.event(
            severity,
            f"device_{name.lower()}",
            f"device event {name} (detail {ev.detail})",
            echo=severity != "info",
        )
        if severe and self.armed:
            raise _Stop(
                f"device_{name.lower()}", f"the device reported {name} (detail {ev.detail}): disarmed"
            )

    def _on_device_info(self, info: protocol.DeviceInfo) -> None:
        cause = _reset_cause(info.reset_cause)
        if info.handshake == protocol.Handshake.NO_HELLO:
            self.event("error", "device_reset", f"device reset detected (reset cause {cause})")
            if self.exp.safety.on_device_reset == "stop":
                raise _Stop("device_reset", f"the device reset mid-run (reset cause {cause}): stopped")

    def summary(self, outcome: Outcome) -> dict[str, Any]:
        t = np.asarray(self._rows["t"], dtype=float)
        x = np.asarray(self._rows["x"], dtype=float).reshape(-1, 4)
        sigma = np.asarray(self._rows["sigma"], dtype=float)
        u = np.asarray(self._rows["u"], dtype=float)
        s: dict[str, Any] = {}
        if len(t):
            a = self.exp.analysis
            s = summarise(
                t,
                x,
                np.nan_to_num(u, nan=0.0),
                sigma,
                np.asarray(self.exp.reference.x_d),
                sigma_threshold=a.sigma_threshold,
                settle_fraction=a.settle_fraction,
                balanced_pitch_rad=a.balanced_pitch_rad,
            )
        lat = self.latencies_us
        p50, p99 = percentiles(lat, (50, 99))
        stats = self.link.rx_stats()
        s.update(
            {
                "controller": self.controller_kind,
                "stop_reason": outcome.reason,
                "stop_message": outcome.message,
                "telemetry_received": self.telemetry_count,
                "missing_samples": self.missing_samples,
                "sequence_gaps": stats.get("sequence_gaps", 0),
                "rejected_frames": self.link.rejected(),
                "bytes_discarded": stats.get("bytes_discarded", 0),
                "commands_sent": self.commands_sent,
                "disarm_written": bool(self.disarm_written),
                "rx_stats": stats,
                "latency_p50_us": p50,
                "latency_p99_us": p99,
                "latency_max_us": max(lat) if lat else math.nan,
            }
        )
        return s


def _reset_cause(code: int) -> str:
    try:
        return protocol.ResetCause(code).name
    except ValueError:
        return f"code {code}"
