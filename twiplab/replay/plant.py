"""Plant mode: the simulated board driven by the recorded Commands, its sensors against the recording."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from twiplab import protocol as p
from twiplab.config import FaultConfig
from twiplab.pipeline import ControlPipeline, sensor_scales
from twiplab.replay.compare import Difference, difference
from twiplab.replay.recording import STATE_NAMES, Recording, ReplayError, gc_paused, telemetry_seconds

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
    names = ("encoder_left", "encoder_right", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
    columns = [p.Telemetry._fields.index(name) for name in names]
    a = np.array(tels, dtype=float).reshape(len(tels), len(p.Telemetry._fields))[:, columns]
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
    x0 = (float(est[0, 0]), float(est[0, 1]), float(est[0, 2]), float(est[0, 3]))
    # The model is the host's: its motor section (a simulated board's ``device.sim.motor`` stands for a robot
    # unlike the model, which is what this mode is for finding); no injected faults (replay what was sent).
    sim = replace(exp.device.sim, motor={}, faults=FaultConfig(seed=exp.device.sim.faults.seed))
    board_exp = replace(exp, plant=replace(exp.plant, x0=x0), device=replace(exp.device, sim=sim))
    board = SimulatedStm32(board_exp)
    board.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    if rec.start_command is not None:
        board.handle(rec.start_command, 0)
    board.take_outbox()
    period = 1.0 / rec.info.telemetry_rate_Hz
    t_rec = telemetry_seconds(rec.telemetry_array[:n])
    index = np.rint(t_rec / period).astype(np.int64)  # the period each recorded sample belongs to
    total = int(index[-1]) + 1
    anchor_every = None if not horizon_s else max(1, round(horizon_s / period))
    anchors = (anchor_states(est, t_rec) if anchor_every is not None else est).tolist()
    truth = rec.log.topics.get("/sim/truth")
    sim_tel: list[p.Telemetry] = []
    sim_x: list[list[float]] = []
    sim_events: list[tuple[float, int]] = []
    at = [*index.tolist(), total]  # (a sentinel past the last period)
    commands = rec.commands
    handle, advance, take_outbox = board.handle, board.advance, board.take_outbox
    k = 0  # next recorded sample
    cmd_k = 0  # next recorded Command to apply
    for j in range(total):
        while cmd_k < n and at[cmd_k] < j:
            handle(commands[cmd_k], 0)
            cmd_k += 1
        if anchor_every is not None and j > 0 and j % anchor_every == 0 and k < n and at[k] == j:
            board.x = [float(v) for v in anchors[k - 1]] if k > 0 else list(board.x)
        advance()
        for msg in take_outbox():
            if type(msg) is p.Telemetry and at[k] == j:
                sim_tel.append(msg)
                sim_x.append(list(board.x))
                k += 1
            elif isinstance(msg, p.Event):
                sim_events.append((j * period, msg.code))
    n = min(n, len(sim_tel))
    t = t_rec[:n]
    # the simulated board's sensors through the same estimator the host ran
    est_exp = replace(exp, controller=replace(exp.controller, type="none"))
    pipe = ControlPipeline(est_exp, rec.info)
    sim_t = telemetry_seconds(sim_tel[:n]).tolist()
    sim_est = np.array([s.x for s in map(pipe.step, sim_t, sim_tel[:n])], dtype=float).reshape(n, 4)
    simulated = _sensor_columns(sim_tel[:n], rec.info)
    recorded = _sensor_columns(rec.telemetry[:n], rec.info)
    for i, name in enumerate(STATE_NAMES):
        simulated[name] = sim_est[:, i]
        recorded[name] = est[:n, i]
    if truth is not None and len(truth) >= n:
        true_x = np.array(sim_x[:n], dtype=float).reshape(n, 4)
        for i, name in enumerate(STATE_NAMES):
            simulated[f"truth_{name}"] = true_x[:, i]
            recorded[f"truth_{name}"] = truth[name][:n]
    diffs = [
        difference(name, _unit(name), simulated[name], recorded[name], t, limits.get(name, math.inf))
        for name in simulated
    ]
    notes: list[str] = []
    # where the recorded board did not apply what it was sent (watchdog, tilt cut-off, lost Commands)
    applied = rec.telemetry_array["applied_duty_left_bp"][1:n].astype(np.int64)
    sent = rec.command_array["duty_left_bp"][: n - 1].astype(np.int64)
    armed = rec.command_array["mode"][: n - 1] == int(p.Mode.ARMED)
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
    return PlantReplay(rec, n, t, horizon_s, x0, diffs, simulated, recorded, notes)
