"""The host daemon: Telemetry → estimator → controller → torque → PWM duty → Command, logged, made safe.

The thin loop that joins the parts: a :class:`~twiplab.link.Link` to the device, the
:class:`~twiplab.estimation.StateEstimator`, a controller from :mod:`twiplab.control`, the inverse motor
model of :mod:`twiplab.motor`, and sinks (the MCAP :class:`~twiplab.log.writer.LogWriter`, a live view).

Sequence (``protocols/README.md``, "Handshake"):

1. HostHello with this build's protocol hash, repeated until DeviceInfo answers (``transport.handshake_
   timeout_s``). No answer: exit 2. A DeviceInfo whose hash differs: refuse to arm, print both hashes, exit 2.
2. A DISARMED Command (it also starts the lockstep clock of a simulated device). t = 0 is the device time
   of the first Telemetry after that.
3. Each Telemetry: estimate, control, send the Command echoing its sequence number. The first Command
   arms (ARMED; ONBOARD when ``controller.type: none``, so the firmware controls and the host only logs).
4. Every way out — the end of ``run.duration_s``, a safety stop, an error, Ctrl-C, SIGTERM — sends
   DISARMED Commands first, then finalises the log.

Safety stops: |θ̂| beyond ``safety.tilt_limit_rad``; no Telemetry for ``safety.silence_timeout_ms``; a burst of
``safety.crc_burst_count`` rejected frames within ``safety.crc_burst_window_ms`` of device time (frozen
while only garbage arrives, so such a burst stops the run); the device's own watchdog
or tilt cut-off; a device reset (unless ``safety.on_device_reset: continue``).
"""

from __future__ import annotations

import gc
import math
import signal
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from twiplab import protocol as p
from twiplab.analysis import summarise
from twiplab.config import Experiment
from twiplab.errors import TwiplabError
from twiplab.link import CanLink, SerialLink
from twiplab.log.device_records import ESTIMATOR_STATE, LINK_RX, LINK_STATS, LINK_TX, SIM_TRUTH
from twiplab.log.records import ACTUATOR, CONTROLLER_CODES, CONTROLLER_STATE, EVENT, PLANT_STATE
from twiplab.log.schema import RecordSpec
from twiplab.log.sink import Sink
from twiplab.log.wire_records import log_record_specs, to_log_values
from twiplab.pipeline import ControlPipeline, DeviceClock

WIRE_SPECS: dict[type, RecordSpec] = {
    info.message_class: spec for info, spec in zip(p.MESSAGE_INFOS, log_record_specs(), strict=True)
}

_DEVICE_STOP_FLAGS = p.StatusFlags.WATCHDOG_TRIPPED | p.StatusFlags.TILT_CUTOFF | p.StatusFlags.ESTOP


class HandshakeError(TwiplabError):
    """The device never answered, or answered with another protocol: nothing was armed."""


class Terminated(Exception):
    """SIGTERM arrived."""


@dataclass
class Outcome:
    reason: str  # end | tilt_limit | telemetry_silence | crc_burst | device_watchdog | device_reset | ...
    message: str
    exit_code: int
    summary: dict[str, Any] = field(default_factory=dict)


class _Stop(Exception):
    def __init__(self, reason: str, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.exit_code = exit_code


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


class Daemon:
    """One run against one device. ``truth`` (optional) returns the simulated plant's true state."""

    def __init__(
        self,
        exp: Experiment,
        link: SerialLink | CanLink,
        sinks: Sequence[Sink],
        *,
        out: IO[str] = sys.stderr,
        truth: Any = None,
        clock: Any = time.perf_counter,
    ) -> None:
        self.exp = exp
        self.link = link
        self.sinks = list(sinks)
        self.out = out
        self.truth = truth
        self.clock = clock
        # Silence is timed on the device's own clock when the transport offers one (a lockstep simulated
        # device runs only while the host waits, so wall-clock gaps say nothing about it: a stall of this
        # machine must not read as a silent device); on hardware, on the wall clock.
        device_time = getattr(getattr(link, "transport", None), "device_time", None)
        self.silence_clock = device_time if callable(device_time) else clock
        self.t = 0.0  # experiment time of the newest Telemetry
        self.device_clock = DeviceClock()
        self.device_info: p.DeviceInfo | None = None
        self.armed = False
        self.events: list[tuple[float, str, str, str]] = []
        self.latencies_us: list[float] = []
        self._window_latencies: list[float] = []
        self.telemetry_count = 0
        self.telemetry_lost = 0
        self.commands_sent = 0
        self._rejected_times: deque[float] = deque()
        self._rejected_seen = 0
        self._last_stats_t = -math.inf
        self._last_status_wall = 0.0
        self._window_start_wall = 0.0
        self._window_ticks = 0
        self.loop_rate_hz = math.nan
        self.round_trip_us = math.nan
        self._rows: dict[str, list[Any]] = {"t": [], "x": [], "u": [], "sigma": []}
        self._last_cmd_seq = 0
        self.pipeline: ControlPipeline | None = None
        self._pending_items: list[p.Decoded] = []
        self.status_tty = hasattr(out, "isatty") and out.isatty()
        cfg = exp.controller
        self.controller_kind = cfg.type
        self.mode = p.Mode.ONBOARD if cfg.type == "none" else p.Mode.ARMED
        self.last_x = (math.nan,) * 4
        self.last_out: Any = None

    # -- sinks ------------------------------------------------------------------------------------------

    def _t_ns(self) -> int:
        return max(0, round(self.t * 1e9))

    def _write(
        self, spec: RecordSpec, values: Sequence[Any], t: float | None = None, sequence: int = 0
    ) -> None:
        t_ns = self._t_ns() if t is None else max(0, round(t * 1e9))
        for s in self.sinks:
            s.write(spec, t_ns, values, sequence)

    def _log_rx(self, items: list[p.Decoded], raw: bytes, wall_ns: int) -> None:
        if raw:
            self._write(LINK_RX, (self.t, wall_ns, self.link.kind, raw))

    def _log_wire(self, msg: Any, seq: int = 0) -> None:
        """A decoded wire message; the frame's sequence number goes in the MCAP message's ``sequence``."""
        spec = WIRE_SPECS.get(type(msg))
        if spec is not None:
            self._write(spec, to_log_values(msg), None, seq)

    def event(self, severity: str, code: str, message: str, *, echo: bool = True) -> None:
        self.events.append((self.t, severity, code, message))
        self._write(EVENT, (self.t, severity, code, message))
        if echo:
            self._print(f"{severity}: t = {self.t:.3f} s: {message}")

    def _print(self, text: str) -> None:
        if self.status_tty:
            self.out.write("\r\x1b[2K")
        print(text, file=self.out, flush=True)

    # -- sending ----------------------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        seq = self.link.tx_seq
        raw = self.link.send(msg)
        self._write(LINK_TX, (self.t, time.monotonic_ns(), self.link.kind, raw))
        self._log_wire(msg, seq)
        if isinstance(msg, p.Command):
            self.commands_sent += 1

    def disarm(self, repeats: int = 3) -> None:
        """DISARMED Commands (repeated, so one lost frame does not leave the motors on)."""
        cmd = p.Command(0, 0, int(p.Mode.DISARMED), self._last_cmd_seq)
        for _ in range(repeats):
            try:
                self.send(cmd)
            except TwiplabError:
                break
        self.armed = False

    # -- handshake --------------------------------------------------------------------------------------

    def handshake(self) -> p.DeviceInfo:
        timeout = self.exp.transport.handshake_timeout_s
        deadline = self.clock() + timeout
        info: p.DeviceInfo | None = None
        while info is None:
            now = self.clock()
            if now >= deadline:
                raise HandshakeError(
                    f"{self.link.name}: no answer to the handshake within {timeout:g} s "
                    "(is the device powered, the port right, the firmware running?)"
                )
            self.send(p.HostHello(p.PROTOCOL_HASH))
            until = min(deadline, now + 0.1)
            while info is None and self.clock() < until:
                items = self.link.receive(max(0.0, until - self.clock()))
                self._log_rx(items, self.link.last_rx_raw, time.monotonic_ns())
                for i, item in enumerate(items):
                    self._log_wire(item.message, item.seq)
                    if (
                        isinstance(item.message, p.DeviceInfo)
                        and item.message.handshake != p.Handshake.NO_HELLO
                    ):
                        info = item.message
                        # what came after the answer in the same read belongs to the loop
                        self._pending_items = items[i + 1 :]
                        break
        self.device_info = info
        if info.protocol_hash != p.PROTOCOL_HASH or info.handshake != p.Handshake.MATCH:
            self.disarm()
            raise HandshakeError(
                f"{self.link.name}: protocol hash mismatch: host 0x{p.PROTOCOL_HASH:08x}, device "
                f"0x{info.protocol_hash:08x}; refusing to arm (update the firmware or twiplab to the same "
                "protocol)"
            )
        return info

    # -- the loop ---------------------------------------------------------------------------------------

    def _on_telemetry(self, tel: p.Telemetry, seq: int, t_rx: float) -> None:
        prev_t = self.t
        first = self.telemetry_count == 0
        self.t = self.device_clock.seconds(tel.time_us)
        self.telemetry_count += 1
        if not first and self.device_info is not None:
            period = 1.0 / max(1, self.device_info.telemetry_rate_Hz)
            missing = round((self.t - prev_t) / period) - 1
            if missing > 0:
                self.telemetry_lost += missing
        self._log_wire(tel, seq)
        if self.truth is not None:
            x1, x2, x3, x4 = self.truth()
            self._write(SIM_TRUTH, (self.t, x1, x2, x3, x4, self.exp.plant.params.R * x1, False))
        if self.armed and tel.status_flags & _DEVICE_STOP_FLAGS:
            flags = p.StatusFlags(tel.status_flags & _DEVICE_STOP_FLAGS)
            raise _Stop("device_safety", f"the device disarmed itself ({flags!r})")
        step = self.pipeline.step(self.t, tel)
        x = step.x
        x1, x2, x3, x4 = x
        self.last_x = x
        out, u, u_cmd, sat = step.out, step.u, step.u_cmd, step.saturated
        duty_l, duty_r = step.duty_left, step.duty_right
        est = self.pipeline.estimator
        mode = int(self.mode) if self.exp.run.arm else int(p.Mode.DISARMED)
        bp_l, bp_r = step.duty_bp
        cmd = p.Command(bp_l, bp_r, mode, seq & 0xFF)
        cmd_seq = self.link.tx_seq
        raw = self.link.send(cmd)
        latency = (self.clock() - t_rx) * 1e6
        self.commands_sent += 1
        self._last_cmd_seq = seq & 0xFF
        if not self.armed and mode != p.Mode.DISARMED:
            self.armed = True
            self.event("info", "armed", f"armed ({p.Mode(mode).name})", echo=False)
        self.latencies_us.append(latency)
        self._window_latencies.append(latency)
        self._window_ticks += 1
        # log (after the Command is on the wire: the latency covers only what the loop must do)
        self._write(LINK_TX, (self.t, time.monotonic_ns(), self.link.kind, raw))
        self._log_wire(cmd, cmd_seq)
        self._write(PLANT_STATE, (self.t, x1, x2, x3, x4, self.exp.plant.params.R * x1, True))
        q = est.quaternion
        b = est.gyro_bias
        self._write(
            ESTIMATOR_STATE,
            (
                self.t,
                q[0],
                q[1],
                q[2],
                q[3],
                b[0],
                b[1],
                b[2],
                est.encoder_angle,
                est.encoder_rate,
                est.last_dt_s,
            ),
        )
        if out is not None:
            xd = self.exp.reference.x_d
            self._write(
                CONTROLLER_STATE,
                (
                    self.t,
                    CONTROLLER_CODES[self.controller_kind],
                    x1 - xd[0],
                    x2 - xd[1],
                    x3 - xd[2],
                    x4 - xd[3],
                    out.omega1,
                    out.omega2,
                    out.omega3,
                    out.omega4,
                    out.sigma,
                    out.beta,
                    out.gamma,
                    out.switching_gain,
                    out.u_equivalent,
                    out.u_switching,
                    u_cmd,
                    u,
                ),
            )
            self._rows["sigma"].append(out.sigma)
            self._rows["u"].append(u)
            self.last_out = out
        self._write(ACTUATOR, (self.t, u, 0.5 * u, 0.5 * u, duty_l, duty_r, sat, self.armed))
        self._rows["t"].append(self.t)
        self._rows["x"].append(x)
        if abs(x3) > self.exp.safety.tilt_limit_rad and self.armed:
            raise _Stop(
                "tilt_limit",
                f"|θ| = {abs(x3):.3f} rad beyond safety.tilt_limit_rad = "
                f"{self.exp.safety.tilt_limit_rad:g}: disarmed",
            )

    def _on_device_control(self, msg: p.DeviceControl) -> None:
        x1, x2, x3, x4 = self.last_x
        nan = math.nan
        xd = self.exp.reference.x_d
        u = float(msg.u_Nm)
        self._write(
            CONTROLLER_STATE,
            (
                self.t,
                CONTROLLER_CODES["device"],
                x1 - xd[0],
                x2 - xd[1],
                x3 - xd[2],
                x4 - xd[3],
                nan,
                nan,
                nan,
                nan,
                float(msg.sigma),
                nan,
                nan,
                nan,
                nan,
                nan,
                u,
                u,
            ),
        )
        self._rows["sigma"].append(float(msg.sigma))
        self._rows["u"].append(u)

    def _check_rejected(self, now: float) -> None:
        rejected = self.link.rejected()
        new = rejected - self._rejected_seen
        if new > 0:
            self._rejected_seen = rejected
            self._rejected_times.extend([now] * new)
        window = self.exp.safety.crc_burst_window_ms * 1e-3
        while self._rejected_times and now - self._rejected_times[0] > window:
            self._rejected_times.popleft()
        if len(self._rejected_times) >= self.exp.safety.crc_burst_count:
            raise _Stop(
                "crc_burst",
                f"{len(self._rejected_times)} rejected frames within "
                f"{self.exp.safety.crc_burst_window_ms:g} ms "
                f"on {self.link.name}: disarmed",
            )

    def _link_stats(self, now_wall: float) -> None:
        stats = self.link.rx_stats()
        elapsed = now_wall - self._window_start_wall
        if elapsed > 0 and self._window_ticks:
            self.loop_rate_hz = self._window_ticks / elapsed
        lat = self._window_latencies
        self._write(
            LINK_STATS,
            (
                self.t,
                stats.get("frames_ok", 0),
                stats.get("crc_errors", 0),
                stats.get("framing_errors", 0),
                stats.get("unknown_ids", 0),
                stats.get("oversize_frames", 0),
                stats.get("length_errors", 0),
                stats.get("torn_samples", 0),
                stats.get("sequence_gaps", 0),
                stats.get("bytes_discarded", 0),
                self.telemetry_count,
                self.telemetry_lost,
                self.commands_sent,
                self.loop_rate_hz,
                _pct(lat, 50),
                _pct(lat, 99),
                max(lat) if lat else math.nan,
                self.round_trip_us,
            ),
        )
        self._window_latencies = []
        self._window_ticks = 0
        self._window_start_wall = now_wall

    def _status(self, now_wall: float) -> None:
        out = self.last_out
        sigma = out.sigma if out is not None else math.nan
        u = out.u if out is not None else math.nan
        line = (
            f"t={self.t:7.3f} s  θ={self.last_x[2]:+.4f} rad  σ={sigma:+.4f}  u={u:+.3f} N·m  "
            f"loop {self.loop_rate_hz:6.1f} Hz  lost {self.telemetry_lost}"
        )
        if self.status_tty:
            self.out.write("\r\x1b[2K" + line)
            self.out.flush()
        else:
            print(line, file=self.out, flush=True)

    def run(self) -> Outcome:
        """Handshake, arm, loop, and always disarm and summarise. Raises HandshakeError (exit 2)."""
        exp = self.exp
        info = self.handshake()
        self.pipeline = ControlPipeline(exp, info)
        self.event(
            "info",
            "connected",
            f"{self.link.name}: device 0x{info.device_id:08x}, firmware {info.firmware_major}."
            f"{info.firmware_minor}.{info.firmware_patch}, protocol 0x{info.protocol_hash:08x}, "
            f"telemetry {info.telemetry_rate_Hz} Hz, reset cause {p.ResetCause(info.reset_cause).name}",
        )
        outcome = Outcome("end", "", 0)
        silence = exp.safety.silence_timeout_ms * 1e-3
        status_period = 1.0 / exp.run.status_rate_hz if exp.run.status_rate_hz > 0 else math.inf
        previous_sigterm = _install_sigterm()
        # The collector's pauses would land in the loop at random: freeze what exists, collect the young
        # generation ourselves right after a Command went out, and restore the collector at the end.
        gc_was_enabled = gc.isenabled()
        gc.freeze()
        gc.disable()
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(0.0002)  # a sink's thread yields the interpreter lock within 0.2 ms
        try:
            self.send(p.Command(0, 0, int(p.Mode.DISARMED), 0))
            now = self.clock()
            last_rx = now
            last_heard = self.silence_clock()
            self._window_start_wall = now
            self._last_status_wall = now
            while True:
                if self._pending_items:  # read during the handshake (and logged as raw bytes there)
                    items, self._pending_items = self._pending_items, []
                    t_rx = self.clock()
                else:
                    items = self.link.receive(max(0.0, min(silence - (self.clock() - last_rx), 0.05)))
                    t_rx = self.clock()
                    self._log_rx(items, self.link.last_rx_raw, time.monotonic_ns())  # first: nothing is lost
                for item in items:
                    msg = item.message
                    if isinstance(msg, p.Telemetry):
                        last_rx = t_rx
                        last_heard = self.silence_clock()
                        self._on_telemetry(msg, item.seq, t_rx)
                        if self.t >= exp.run.duration_s:
                            raise _Stop("end", f"{exp.run.duration_s:g} s done", 0)
                    elif isinstance(msg, p.DeviceControl):
                        self._log_wire(msg, item.seq)
                        self._on_device_control(msg)
                    elif isinstance(msg, p.Event):
                        self._log_wire(msg, item.seq)
                        self._on_event(msg)
                    elif isinstance(msg, p.DeviceInfo):
                        self._log_wire(msg, item.seq)
                        self._on_device_info(msg)
                    elif isinstance(msg, p.Heartbeat):
                        self._log_wire(msg, item.seq)
                        if msg.round_trip_us != 0xFFFF:
                            self.round_trip_us = float(msg.round_trip_us)
                    else:
                        self._log_wire(msg, item.seq)
                self._check_rejected(self.t)  # device time: the same in lockstep as on hardware
                quiet = self.silence_clock() - last_heard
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
                    self._status(t_rx)
        except _Stop as stop:
            outcome = Outcome(stop.reason, stop.message, stop.exit_code)
        except KeyboardInterrupt:
            outcome = Outcome("interrupted", "interrupted (Ctrl-C): disarmed", 130)
        except Terminated:
            outcome = Outcome("terminated", "terminated (SIGTERM): disarmed", 143)
        except TwiplabError as exc:
            outcome = Outcome("link_error", f"{exc}: disarmed", 1)
        finally:
            self.disarm()
            _restore_sigterm(previous_sigterm)
            gc.unfreeze()
            sys.setswitchinterval(switch_interval)
            if gc_was_enabled:
                gc.enable()
        if outcome.reason != "end":
            self.event("error" if outcome.exit_code else "info", outcome.reason, outcome.message)
        elif self.status_tty:
            self.out.write("\r\x1b[2K")
        self._link_stats(self.clock())
        outcome.summary = self.summary(outcome)
        return outcome

    def _on_event(self, ev: p.Event) -> None:
        code = p.EventCode(ev.code) if ev.code in p.EventCode._value2member_map_ else ev.code
        name = code.name if isinstance(code, p.EventCode) else f"code {ev.code}"
        severity = p.EVENT_CODE_SEVERITY.get(ev.code, "warning")  # a code this host does not know: warn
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

    def _on_device_info(self, info: p.DeviceInfo) -> None:
        cause = (
            p.ResetCause(info.reset_cause).name
            if info.reset_cause in p.ResetCause._value2member_map_
            else "?"
        )
        if info.handshake == p.Handshake.NO_HELLO:
            self.event("error", "device_reset", f"device reset detected (reset cause {cause})")
            if self.exp.safety.on_device_reset == "stop":
                raise _Stop("device_reset", f"the device reset mid-run (reset cause {cause}): stopped")

    def summary(self, outcome: Outcome) -> dict[str, Any]:
        t = np.asarray(self._rows["t"])
        x = np.asarray(self._rows["x"]).reshape(-1, 4)
        sigma = (
            np.asarray(self._rows["sigma"]) if len(self._rows["sigma"]) == len(t) else np.full(len(t), np.nan)
        )
        u = np.asarray(self._rows["u"]) if len(self._rows["u"]) == len(t) else np.zeros(len(t))
        s: dict[str, Any] = {}
        if len(t):
            a = self.exp.analysis
            s = summarise(
                t,
                x,
                u,
                sigma,
                np.asarray(self.exp.reference.x_d),
                sigma_threshold=a.sigma_threshold,
                settle_fraction=a.settle_fraction,
            )
        lat = self.latencies_us
        stats = self.link.rx_stats()
        s.update(
            {
                "controller": self.controller_kind,
                "stop_reason": outcome.reason,
                "stop_message": outcome.message,
                "telemetry_received": self.telemetry_count,
                "frames_lost": self.telemetry_lost,
                "commands_sent": self.commands_sent,
                "rx_stats": stats,
                "latency_p50_us": _pct(lat, 50),
                "latency_p99_us": _pct(lat, 99),
                "latency_max_us": max(lat) if lat else math.nan,
            }
        )
        return s


def _install_sigterm() -> Any:
    def handler(signum: int, frame: Any) -> None:
        raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        return None


def _restore_sigterm(previous: Any) -> None:
    if previous is not None:
        try:
            signal.signal(signal.SIGTERM, previous)
        except ValueError:
            pass
