"""Replay a recorded session through this version's code, without hardware.

A log of ``twiplab run`` holds every byte the device sent (``/link/rx``) and every byte the host sent
(``/link/tx``), plus the resolved experiment. From those alone:

* **controller** mode re-decodes the received bytes, feeds the Telemetry the daemon processed to a fresh
  :class:`~twiplab.pipeline.ControlPipeline` (the very code the daemon runs) and compares what it computes
  with the Commands that went out: duty per wheel, the mode, the estimated state and the torque. A log made
  by the same version with the same settings differs by exactly zero, so every recorded session is a
  regression test of the estimator and the controller.
* **plant** mode drives the simulated board (:class:`~twiplab.device.simstm32.SimulatedStm32`: the host's
  motor model, the plant, encoder and IMU models) with the recorded Commands, from the state estimated at
  the first sample, and compares simulated with recorded sensor values and estimated states (RMS per
  quantity, and when each first diverges beyond a threshold). The plant is open-loop unstable, so a free
  run drifts away within a fraction of a second even for a perfect model; ``horizon_s`` re-anchors the
  simulated state on the recorded estimate (:func:`anchor_states`) every so often and measures the model's
  prediction error over that horizon instead.
* **closed-loop** mode re-runs the recorded experiment in simulation from the recorded initial state, with
  overrides (``controller.rho=3.0``, ``controller.type=lqr``), writes a new log and compares the two.

Which Telemetry the daemon processed follows from the protocol (``protocols/README.md``, handshake): the
daemon ignores everything before the first DeviceInfo answering its HostHello with ``handshake = MATCH``
and processes every Telemetry after it, in stream order, answering each with one Command; the first
Command it sends (DISARMED) precedes them and starts a simulated device's lockstep clock. A session's end
is wherever ``/twip/state`` ends (the daemon writes a row per answered Telemetry), so a log cut short by a
crash replays up to its last complete chunk.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from twiplab import protocol as p
from twiplab.config import Experiment, FaultConfig, experiment_from_log_metadata
from twiplab.errors import TwiplabError
from twiplab.link import split_can_raw
from twiplab.log.mcap_log import Log, read_log
from twiplab.pipeline import ControlPipeline, DeviceClock, sensor_scales
from twiplab.view.fastlog import read_log_fast

STATE_NAMES = ("wheel_angle_rad", "wheel_rate_rad_s", "pitch_rad", "pitch_rate_rad_s")

# Plant mode: |simulated − recorded| beyond these counts as diverged (override with thresholds=...).
DEFAULT_THRESHOLDS: dict[str, float] = {
    "wheel_angle_rad": 0.5,
    "wheel_rate_rad_s": 2.0,
    "pitch_rad": 0.05,
    "pitch_rate_rad_s": 0.5,
    "encoder_left_rad": 0.5,
    "encoder_right_rad": 0.5,
    "gyro_x_rad_s": 0.5,
    "gyro_y_rad_s": 0.5,
    "gyro_z_rad_s": 0.5,
    "accel_x_m_s2": 2.0,
    "accel_y_m_s2": 2.0,
    "accel_z_m_s2": 2.0,
    "truth_wheel_angle_rad": 0.5,
    "truth_wheel_rate_rad_s": 2.0,
    "truth_pitch_rad": 0.05,
    "truth_pitch_rate_rad_s": 0.5,
}


# what controller and plant replay read (the other topics of a session are not needed)
_WIRE_TOPICS = (
    "/link/rx",
    "/link/tx",
    "/twip/state",
    "/twip/actuator",
    "/twip/event",
    "/sim/truth",
    "/wire/host_hello",
)


@contextmanager
def gc_paused() -> Iterator[None]:
    """No cyclic garbage collection while hundreds of thousands of small acyclic objects (decoded messages,
    rows) are made: the collector would walk them again and again (about 40 % of a replay's time)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


class ReplayError(TwiplabError):
    """A log that cannot be replayed (one line: the file and what is wrong)."""


# =========================================================================================================
# Reading a recording
# =========================================================================================================


@dataclass
class Recording:
    """What a device log says happened on the wire, re-decoded from its raw bytes."""

    path: Path
    log: Log
    experiment: Experiment
    kind: str  # "device" (twiplab run) or "sim" (twiplab sim)
    link_kind: str = ""  # "serial" or "can"
    info: p.DeviceInfo | None = None  # the handshake's answer
    telemetry: list[p.Telemetry] = field(default_factory=list)  # processed by the daemon, in order
    commands: list[p.Command] = field(default_factory=list)  # the answers, one per processed Telemetry
    start_command: p.Command | None = None
    rx_stats: dict[str, int] = field(default_factory=dict)
    device_resets: int = 0  # DeviceInfo with handshake NO_HELLO after the handshake
    events: list[tuple[int, int, int]] = field(default_factory=list)  # device Events: (time_us, code, detail)

    @property
    def samples(self) -> int:
        """Samples the session holds: Telemetry answered by a Command and logged as a state row."""
        return min(len(self.telemetry), len(self.commands), len(self.log.topic("/twip/state")))

    @property
    def end_note(self) -> str:
        st = self.log.topic("/twip/state")
        end = f"t = {st.t[-1]:.3f} s" if len(st) else "its start"
        if self.log.complete:
            return f"the log is complete; it ends at {end}"
        return f"the log was cut short ({self.log.problem or 'no summary'}); it holds the session up to {end}"


def _experiment_of(log: Log, path: Path, overrides: list[str] | None = None) -> Experiment:
    meta = log.metadata.get("twiplab.experiment", {})
    if not meta.get("resolved"):
        raise ReplayError(f"{path}: no twiplab experiment metadata: not a log written by twiplab run/sim")
    return experiment_from_log_metadata(meta, f"{path} (recorded experiment)", overrides or ())


def _decode(kind: str, chunks: Any) -> tuple[list[p.Decoded], dict[str, int]]:
    items: list[p.Decoded] = []
    if kind == "can":
        reasm = p.can.CanReassembler()
        for data in chunks:
            for can_id, frame in split_can_raw(bytes(data)):
                items.extend(reasm.feed(can_id, frame))
        return items, reasm.stats.as_dict()
    dec = p.StreamDecoder()
    for data in chunks:
        items.extend(dec.feed(bytes(data)))
    return items, dec.stats.as_dict()


def _recorded_hash(log: Log) -> int | None:
    text = log.metadata.get("twiplab.run", {}).get("protocol_hash")
    if text:
        try:
            return int(text, 0)
        except ValueError:
            return None
    hello = log.topics.get("/wire/host_hello")
    if hello is not None and len(hello):
        return int(hello["protocol_hash"][0])
    return None


def load_recording(path: str | Path, *, need_wire: bool = True) -> Recording:
    """Read a log and re-decode its raw frames. Raises :class:`ReplayError` (one line) if it cannot."""
    with gc_paused():
        return _load_recording(Path(path), need_wire)


def _load_recording(path: Path, need_wire: bool) -> Recording:
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
    if path.is_dir():
        raise ReplayError(f"{path}: is a directory, expected an MCAP log")
    log = read_log_fast(path, _WIRE_TOPICS) if need_wire else read_log_fast(path)
    kind = log.metadata.get("twiplab.run", {}).get("kind", "")
    exp = _experiment_of(log, path)
    rec = Recording(path=path, log=log, experiment=exp, kind=kind)
    if not need_wire:
        return rec
    recorded = _recorded_hash(log)
    if recorded is not None and recorded != p.PROTOCOL_HASH:
        raise ReplayError(
            f"{path}: recorded with protocol 0x{recorded:08x}, this twiplab speaks 0x{p.PROTOCOL_HASH:08x}: "
            "its frames do not decode with this version (replay it with the twiplab that recorded it)"
        )
    rx = log.topics.get("/link/rx")
    tx = log.topics.get("/link/tx")
    if rx is None or tx is None or not len(rx):
        raise ReplayError(
            f"{path}: no raw frames (/link/rx, /link/tx): a log of `twiplab {kind or '?'}`, "
            "not of `twiplab run` (controller and plant replay need a device session)"
        )
    link_kind = str(rx["transport"][0])
    rec.link_kind = link_kind
    received, rec.rx_stats = _decode(link_kind, rx["data"])
    sent, _ = _decode(link_kind, tx["data"])
    after_handshake = False
    for item in received:
        msg = item.message
        if isinstance(msg, p.DeviceInfo):
            if not after_handshake and msg.handshake == p.Handshake.MATCH:
                after_handshake = True
                rec.info = msg
            elif after_handshake and msg.handshake == p.Handshake.NO_HELLO:
                rec.device_resets += 1
            continue
        if not after_handshake:
            continue
        if isinstance(msg, p.Telemetry):
            rec.telemetry.append(msg)
        elif isinstance(msg, p.Event):
            rec.events.append((msg.time_us, msg.code, msg.detail))
    if rec.info is None:
        hashes = [it.message.protocol_hash for it in received if isinstance(it.message, p.DeviceInfo)]
        if hashes and hashes[0] != p.PROTOCOL_HASH:
            raise ReplayError(
                f"{path}: the device answered with protocol 0x{hashes[0]:08x}, this twiplab speaks "
                f"0x{p.PROTOCOL_HASH:08x}: the session never armed"
            )
        raise ReplayError(f"{path}: no handshake answer (DeviceInfo with handshake MATCH) in /link/rx")
    commands = [it.message for it in sent if isinstance(it.message, p.Command)]
    if commands:
        rec.start_command = commands[0]
        rec.commands = commands[1:]
    return rec


# =========================================================================================================
# Comparisons
# =========================================================================================================


@dataclass
class Difference:
    """|replayed − recorded| for one quantity over the compared samples."""

    name: str
    unit: str
    max_abs: float
    rms: float
    first_index: int | None  # first sample where it differs (controller: ≠ 0; plant: beyond the threshold)
    first_t: float | None
    threshold: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "unit": self.unit,
            "max_abs": self.max_abs,
            "rms": self.rms,
            "first_index": self.first_index,
            "first_t_s": self.first_t,
            "threshold": self.threshold,
        }


def difference(
    name: str, unit: str, a: np.ndarray, b: np.ndarray, t: np.ndarray, threshold: float = 0.0
) -> Difference:
    d = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    if not len(d):
        return Difference(name, unit, 0.0, 0.0, None, None, threshold)
    bad = np.flatnonzero(~(d <= threshold))  # NaN counts as differing
    first = int(bad[0]) if len(bad) else None
    finite = d[np.isfinite(d)]
    return Difference(
        name,
        unit,
        float(np.max(d)) if np.all(np.isfinite(d)) else math.inf,
        float(np.sqrt(np.mean(finite**2))) if len(finite) else math.nan,
        first,
        float(t[first]) if first is not None else None,
        threshold,
    )


# =========================================================================================================
# Controller mode
# =========================================================================================================


@dataclass
class ControllerReplay:
    recording: Recording
    samples: int
    t: np.ndarray
    differences: list[Difference]
    duty_replayed_bp: np.ndarray  # (n, 2)
    duty_recorded_bp: np.ndarray

    @property
    def exact(self) -> bool:
        return all(d.max_abs == 0.0 for d in self.differences)

    @property
    def first_difference(self) -> tuple[int, float] | None:
        firsts = [(d.first_index, d.first_t) for d in self.differences if d.first_index is not None]
        return min(firsts) if firsts else None  # type: ignore[return-value]

    def to_json(self) -> dict[str, Any]:
        first = self.first_difference
        return {
            "mode": "controller",
            "log": str(self.recording.path),
            "samples": self.samples,
            "exact": self.exact,
            "first_differing_sample": None if first is None else {"index": first[0], "t_s": first[1]},
            "differences": {d.name: d.to_json() for d in self.differences},
            "end": self.recording.end_note,
        }


def replay_controller(rec: Recording, overrides: list[str] | None = None) -> ControllerReplay:
    """This version's estimator and controller on the recorded Telemetry, against the recorded Commands."""
    with gc_paused():
        return _replay_controller(rec, overrides)


def _replay_controller(rec: Recording, overrides: list[str] | None) -> ControllerReplay:
    exp = _experiment_of(rec.log, rec.path, overrides) if overrides else rec.experiment
    assert rec.info is not None
    n = rec.samples
    pipe = ControlPipeline(exp, rec.info)
    clock = DeviceClock()
    mode = (
        int(p.Mode.DISARMED)
        if not exp.run.arm
        else int(p.Mode.ONBOARD if exp.controller.type == "none" else p.Mode.ARMED)
    )
    t = np.empty(n)
    x = np.empty((n, 4))
    u = np.empty(n)
    duty = np.empty((n, 2), dtype=np.int64)
    modes = np.empty(n, dtype=np.int64)
    step = pipe.step
    # the daemon's upright check: DISARMED Commands for the first samples (logs before it: none)
    arm_after = int(rec.log.metadata.get("twiplab.device", {}).get("arm_after_samples", 0))
    for k, tel in enumerate(rec.telemetry[:n]):
        tk = clock.seconds(tel.time_us)
        s = step(tk, tel)
        t[k] = tk
        x[k] = s.x
        u[k] = s.u_applied_Nm
        duty[k] = s.duty_bp if k >= arm_after else (0, 0)
        modes[k] = mode if k >= arm_after else int(p.Mode.DISARMED)
    cmds = rec.commands[:n]
    rec_duty = np.array([(c.duty_left_bp, c.duty_right_bp) for c in cmds], dtype=np.int64).reshape(n, 2)
    rec_mode = np.array([c.mode for c in cmds], dtype=np.int64)
    st = rec.log.topic("/twip/state")
    diffs = [
        difference("duty_left_bp", "bp", duty[:, 0], rec_duty[:, 0], t),
        difference("duty_right_bp", "bp", duty[:, 1], rec_duty[:, 1], t),
        difference("mode", "", modes, rec_mode, t),
    ]
    units = ("rad", "rad/s", "rad", "rad/s")
    for i, name in enumerate(STATE_NAMES):
        diffs.append(difference(name, units[i], x[:, i], st[name][:n], t))
    act = rec.log.topics.get("/twip/actuator")
    if exp.controller.type != "none" and act is not None and len(act) >= n:
        diffs.append(difference("torque_Nm", "N·m", u, act["torque_total_Nm"][:n], t))
    return ControllerReplay(rec, n, t, diffs, duty, rec_duty)


# =========================================================================================================
# Plant mode
# =========================================================================================================


@dataclass
class PlantReplay:
    recording: Recording
    samples: int
    t: np.ndarray
    horizon_s: float | None
    x0: tuple[float, float, float, float]
    differences: list[Difference]
    simulated: dict[str, np.ndarray]
    recorded: dict[str, np.ndarray]
    notes: list[str]

    def get(self, name: str) -> Difference:
        return next(d for d in self.differences if d.name == name)

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": "plant",
            "log": str(self.recording.path),
            "samples": self.samples,
            "horizon_s": self.horizon_s,
            "initial_state": list(self.x0),
            "quantities": {d.name: d.to_json() for d in self.differences},
            "notes": self.notes,
            "end": self.recording.end_note,
        }


def _sensor_columns(tels: list[p.Telemetry], info: p.DeviceInfo) -> dict[str, np.ndarray]:
    sc = sensor_scales(info)
    a = np.array(
        [
            (
                t.encoder_left,
                t.encoder_right,
                t.gyro_x,
                t.gyro_y,
                t.gyro_z,
                t.accel_x,
                t.accel_y,
                t.accel_z,
            )
            for t in tels
        ],
        dtype=float,
    ).reshape(len(tels), 8)
    return {
        "encoder_left_rad": a[:, 0] * sc.rad_per_count,
        "encoder_right_rad": a[:, 1] * sc.rad_per_count,
        "gyro_x_rad_s": a[:, 2] * sc.gyro_rad_s_per_count,
        "gyro_y_rad_s": a[:, 3] * sc.gyro_rad_s_per_count,
        "gyro_z_rad_s": a[:, 4] * sc.gyro_rad_s_per_count,
        "accel_x_m_s2": a[:, 5] * sc.accel_m_s2_per_count,
        "accel_y_m_s2": a[:, 6] * sc.accel_m_s2_per_count,
        "accel_z_m_s2": a[:, 7] * sc.accel_m_s2_per_count,
    }


def _unit(name: str) -> str:
    for suffix, unit in (("_rad_s", "rad/s"), ("_m_s2", "m/s²"), ("_rad", "rad")):
        if name.endswith(suffix):
            return unit
    return ""


def anchor_states(est: np.ndarray, t: np.ndarray, window_s: float = 0.02) -> np.ndarray:
    """States to re-anchor the simulated plant on: the recorded estimates, with the wheel rate taken
    offline as the centred Savitzky-Golay derivative of the wheel angle (the live tracking observer lags
    in fast motion; offline, the samples after an instant are known too). Pitch and pitch rate (Mahony
    filter and gyro) are used as they are."""
    from scipy.signal import savgol_filter

    out = np.array(est, dtype=float, copy=True)
    n = len(t)
    if n < 7:
        return out
    dt = float(np.median(np.diff(t)))
    window = min(n if n % 2 else n - 1, max(5, 2 * round(window_s / dt / 2) + 1))
    out[:, 1] = savgol_filter(out[:, 0], window, 2, deriv=1, delta=dt)
    return out


def replay_plant(
    rec: Recording,
    *,
    horizon_s: float | None = None,
    thresholds: dict[str, float] | None = None,
) -> PlantReplay:
    """Drive the simulated board with the recorded Commands; compare what it senses with the recording.

    Timing: the Command answering the recorded Telemetry of period *k* is applied from the start of period
    *k* + 1's integration (lockstep semantics; on hardware it lands within the loop's latency, well inside
    one period). Periods whose Telemetry the host never processed (dropped or corrupted frames) keep the
    previous Command, as the board does.
    """
    with gc_paused():
        return _replay_plant(rec, horizon_s, thresholds)


def _replay_plant(
    rec: Recording, horizon_s: float | None, thresholds: dict[str, float] | None
) -> PlantReplay:
    from twiplab.device.simstm32 import SimulatedStm32

    assert rec.info is not None
    exp = rec.experiment
    n = rec.samples
    if n < 2:
        raise ReplayError(f"{rec.path}: {n} sample(s): too short to replay the plant")
    limits = dict(DEFAULT_THRESHOLDS)
    limits.update(thresholds or {})
    st = rec.log.topic("/twip/state")
    est = np.column_stack([st[name][:n] for name in STATE_NAMES])
    x0 = tuple(float(v) for v in est[0])
    # The model is the host's: its motor section (a simulated board's ``device.motor`` stands for a robot
    # unlike the model, which is what this mode is for finding); no injected faults (replay what was sent).
    dev = replace(exp.device, motor={}, faults=FaultConfig(seed=exp.device.faults.seed))
    board_exp = replace(exp, plant=replace(exp.plant, x0=x0), device=dev)
    board = SimulatedStm32(board_exp)
    board.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    if rec.start_command is not None:
        board.handle(rec.start_command, 0)
    board.take_outbox()
    period = 1.0 / rec.info.telemetry_rate_Hz
    clock = DeviceClock()
    t_rec = np.array([clock.seconds(tel.time_us) for tel in rec.telemetry[:n]])
    index = np.rint(t_rec / period).astype(np.int64)  # the period each recorded sample belongs to
    total = int(index[-1]) + 1
    anchor_every = None if not horizon_s else max(1, round(horizon_s / period))
    anchors = anchor_states(est, t_rec) if anchor_every is not None else est
    truth = rec.log.topics.get("/sim/truth")
    sim_tel: list[p.Telemetry] = []
    sim_x = np.empty((n, 4))
    sim_events: list[tuple[float, int]] = []
    k = 0  # next recorded sample
    cmd_k = 0  # next recorded Command to apply
    for j in range(total):
        while cmd_k < n and index[cmd_k] < j:
            board.handle(rec.commands[cmd_k], 0)
            cmd_k += 1
        if anchor_every is not None and j > 0 and j % anchor_every == 0 and k < n and index[k] == j:
            board.x = [float(v) for v in anchors[k - 1]] if k > 0 else list(board.x)
        board.advance()
        for msg in board.take_outbox():
            if isinstance(msg, p.Telemetry) and k < n and index[k] == j:
                sim_tel.append(msg)
                sim_x[k] = board.x
                k += 1
            elif isinstance(msg, p.Event):
                sim_events.append((j * period, msg.code))
    n = min(n, len(sim_tel))
    t = t_rec[:n]
    # the simulated board's sensors through the same estimator the host ran
    est_exp = replace(exp, controller=replace(exp.controller, type="none"))
    pipe = ControlPipeline(est_exp, rec.info)
    sim_clock = DeviceClock()
    sim_est = np.array([pipe.step(sim_clock.seconds(tel.time_us), tel).x for tel in sim_tel[:n]]).reshape(
        n, 4
    )
    simulated = _sensor_columns(sim_tel[:n], rec.info)
    recorded = _sensor_columns(rec.telemetry[:n], rec.info)
    for i, name in enumerate(STATE_NAMES):
        simulated[name] = sim_est[:, i]
        recorded[name] = est[:n, i]
    if truth is not None and len(truth) >= n:
        for i, name in enumerate(STATE_NAMES):
            simulated[f"truth_{name}"] = sim_x[:n, i]
            recorded[f"truth_{name}"] = truth[name][:n]
    diffs = [
        difference(name, _unit(name), simulated[name], recorded[name], t, limits.get(name, math.inf))
        for name in simulated
    ]
    notes: list[str] = []
    # where the recorded board did not apply what it was sent (watchdog, tilt cut-off, lost Commands)
    applied = np.array([tel.applied_duty_left_bp for tel in rec.telemetry[1:n]], dtype=np.int64)
    sent = np.array([c.duty_left_bp for c in rec.commands[: n - 1]], dtype=np.int64)
    armed = np.array([c.mode == p.Mode.ARMED for c in rec.commands[: n - 1]], dtype=bool)
    if armed.any():
        limit = board.params[p.Param.DUTY_LIMIT_PCT] * 100.0
        mismatch = np.flatnonzero(armed & (applied != np.clip(sent, -limit, limit)))
        if len(mismatch):
            i = int(mismatch[0]) + 1
            notes.append(
                f"from t = {t_rec[i]:.3f} s the recorded board did not apply the duty it was sent "
                f"({len(mismatch)} samples): the replayed board did"
            )
    rec_codes = {code for _, code, _ in rec.events}
    sim_codes = {code for _, code in sim_events}
    for code in sorted(rec_codes ^ sim_codes):
        name = p.EventCode(code).name if code in p.EventCode._value2member_map_ else str(code)
        who = "recorded" if code in rec_codes else "replayed"
        notes.append(f"event {name} only on the {who} board")
    return PlantReplay(rec, n, t, horizon_s, x0, diffs, simulated, recorded, notes)  # type: ignore[arg-type]


# =========================================================================================================
# Closed-loop mode
# =========================================================================================================


@dataclass
class ClosedLoopReplay:
    recording_path: Path
    output: Path
    overrides: list[str]
    recorded_metrics: dict[str, Any]
    replayed_metrics: dict[str, Any]
    differences: list[Difference]
    message: str
    report: dict[str, Path] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": "closed-loop",
            "log": str(self.recording_path),
            "output": str(self.output),
            "overrides": self.overrides,
            "recorded": self.recorded_metrics,
            "replayed": self.replayed_metrics,
            "state_differences": {d.name: d.to_json() for d in self.differences},
            "outcome": self.message,
            "report": {k: str(v) for k, v in (self.report or {}).items()},
        }


def _initial_state(log: Log) -> tuple[float, float, float, float] | None:
    st = log.topics.get("/twip/state")
    if st is None or not len(st):
        return None
    return tuple(float(st[name][0]) for name in STATE_NAMES)  # type: ignore[return-value]


def rerun_experiment(exp: Experiment, out: Path, kind: str) -> str:
    """Run ``exp`` in simulation, writing a log to ``out``: the whole device stack in-process for a device
    session (``transport: sim``, lockstep), else the simulator. Returns the outcome's message."""
    import io
    import json

    from twiplab.analysis import json_safe
    from twiplab.log.mcap_log import LogWriter
    from twiplab.log.records import META_SUMMARY

    if kind != "device":
        from twiplab.control import make_controller
        from twiplab.log.sim_log import write_sim_log
        from twiplab.sim import simulate

        result = simulate(exp, make_controller(exp))
        write_sim_log(result, exp, out)
        return "simulation done"
    from twiplab.daemon import Daemon
    from twiplab.session import open_link, write_run_header

    link, truth, _server = open_link(exp)
    try:
        with LogWriter(out) as log:
            write_run_header(log, exp, link, replay_of=exp.source)
            outcome = Daemon(exp, link, [log], truth=truth, out=io.StringIO()).run()
            log.metadata(META_SUMMARY, {"json": json.dumps(json_safe(outcome.summary))})
    finally:
        link.close()
    return outcome.message or outcome.reason


def replay_closed_loop(
    path: str | Path,
    overrides: list[str],
    output: str | Path,
    *,
    report_dir: str | Path | None = None,
) -> ClosedLoopReplay:
    from twiplab.report import run_from_log, write_report

    rec = load_recording(path, need_wire=False)
    exp = _experiment_of(rec.log, rec.path, overrides)
    x0 = _initial_state(rec.log)
    if x0 is None:
        raise ReplayError(f"{rec.path}: no /twip/state samples: nothing to start from")
    exp = replace(exp, plant=replace(exp.plant, x0=x0))
    if rec.kind == "device":
        exp = replace(
            exp, transport=replace(exp.transport, kind="sim"), device=replace(exp.device, clock="lockstep")
        )
    exp = replace(exp, source=str(rec.path))
    out = Path(output)
    message = rerun_experiment(exp, out, rec.kind)
    new = read_log(out)
    a, b = rec.log.topic("/twip/state"), new.topic("/twip/state")
    n = min(len(a), len(b))
    diffs = []
    units = ("rad", "rad/s", "rad", "rad/s")
    for i, name in enumerate(STATE_NAMES):
        diffs.append(difference(name, units[i], b[name][:n], a[name][:n], a.t[:n], math.inf))
    run_a, run_b = run_from_log(rec.log), run_from_log(new)
    run_a.label = f"recorded: {run_a.label}"
    run_b.label = f"replayed: {run_b.label}" + (f" [{', '.join(overrides)}]" if overrides else "")
    report = write_report([run_a, run_b], report_dir) if report_dir is not None else None
    return ClosedLoopReplay(
        rec.path, out, list(overrides), run_a.metrics, run_b.metrics, diffs, message, report
    )


# =========================================================================================================
# Expectations (replay/*.yaml)
# =========================================================================================================


def check_expectations(expect: dict[str, Any], results: dict[str, Any]) -> list[str]:
    """Compare replay results (``to_json()`` of each mode, keyed by mode) with a recording's expectations.

    ``expect`` keys (all optional)::

        controller: {exact: true, max_abs: {duty_left_bp: 0, ...}}
        plant: {rms_below: {pitch_rad: 0.02, ...}, diverges_after_s: {pitch_rad: 0.3, ...}}
        recording: {outcome: device_reset, events: [RESET], rx_errors_at_least: 10, samples_at_least: 900}
        closed_loop: {set: [controller.type=lqr], outcome: end, rms_below: {pitch_rad: 0.05}}

    Returns one line per unmet expectation (empty: all hold).
    """
    failures: list[str] = []
    for mode, spec in expect.items():
        res = results.get(mode)
        if res is None:
            failures.append(f"{mode}: no result")
            continue
        if mode == "controller":
            if "exact" in spec and bool(spec["exact"]) != bool(res["exact"]):
                first = res["first_differing_sample"]
                failures.append(f"controller: exact is {res['exact']} (first differing sample {first})")
            for name, bound in spec.get("max_abs", {}).items():
                got = res["differences"][name]["max_abs"]
                if not got <= bound:
                    failures.append(f"controller: max |Δ {name}| = {got:g} > {bound:g}")
        elif mode == "plant":
            q = res["quantities"]
            for name, bound in spec.get("rms_below", {}).items():
                got = q[name]["rms"]
                if not got < bound:
                    failures.append(f"plant: RMS {name} = {got:.4g} not below {bound:g}")
            for name, after in spec.get("diverges_after_s", {}).items():
                got = q[name]["first_t_s"]
                if got is not None and not got > after:
                    failures.append(f"plant: {name} diverges at {got:.3f} s, not after {after:g} s")
        elif mode == "closed_loop":
            if "outcome" in spec and spec["outcome"] != res["replayed_outcome"]:
                failures.append(
                    f"closed_loop: the re-run ended with {res['replayed_outcome']!r}, "
                    f"expected {spec['outcome']!r}"
                )
            for name, bound in spec.get("rms_below", {}).items():
                got = res["state_differences"][name]["rms"]
                if not got < bound:
                    failures.append(f"closed_loop: RMS Δ {name} = {got:.4g} not below {bound:g}")
        elif mode == "recording":
            if "outcome" in spec and spec["outcome"] != res.get("outcome"):
                failures.append(f"recording: outcome {res.get('outcome')!r}, expected {spec['outcome']!r}")
            missing = set(spec.get("events", [])) - set(res.get("events", []))
            if missing:
                failures.append(f"recording: events {sorted(missing)} not in the log")
            if res.get("rx_errors", 0) < spec.get("rx_errors_at_least", 0):
                failures.append(f"recording: {res.get('rx_errors')} rejected frames, expected at least "
                                f"{spec['rx_errors_at_least']}")  # fmt: skip
            if res.get("samples", 0) < spec.get("samples_at_least", 0):
                failures.append(f"recording: {res.get('samples')} samples, expected at least "
                                f"{spec['samples_at_least']}")  # fmt: skip
        else:
            failures.append(f"unknown expectation section {mode!r}")
    return failures


def recording_facts(rec: Recording) -> dict[str, Any]:
    """What a recording holds, for ``recording:`` expectations: how it ended, device events, errors."""
    ev = rec.log.topics.get("/twip/event")
    outcome = "end"
    if ev is not None and len(ev):
        errors = [str(c) for c, s in zip(ev["code"], ev["severity"], strict=True) if str(s) == "error"]
        if errors:
            outcome = errors[-1]
    names = sorted(
        {p.EventCode(code).name for _, code, _ in rec.events if code in p.EventCode._value2member_map_}
        | ({"RESET"} if rec.device_resets else set())
    )
    s = rec.rx_stats
    errors = sum(
        s.get(k, 0)
        for k in (
            "crc_errors",
            "framing_errors",
            "unknown_ids",
            "oversize_frames",
            "length_errors",
            "torn_samples",
        )
    )
    return {"outcome": outcome, "events": names, "rx_errors": errors, "samples": rec.samples}
