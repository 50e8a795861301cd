"""Controller mode: this version's estimator and controller on the recorded Telemetry, against the
recorded Commands (a log of the same version with the same settings differs by exactly zero)."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np

from twiplab import protocol as p
from twiplab.pipeline import ControlPipeline, duty_bp_array
from twiplab.replay.compare import Difference, difference
from twiplab.replay.recording import (
    STATE_NAMES,
    STATE_UNITS,
    Recording,
    experiment_of,
    gc_paused,
    telemetry_seconds,
)

# the quantities controller mode compares (torque only where the log has it and a host controller ran)
CONTROLLER_QUANTITIES = ("duty_left_bp", "duty_right_bp", "mode", *STATE_NAMES, "torque_Nm")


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
    exp = experiment_of(rec.log, rec.path, overrides) if overrides else rec.experiment
    assert rec.info is not None
    n = rec.samples
    pipe = ControlPipeline(exp, rec.info)
    mode = (
        int(p.Mode.DISARMED)
        if not exp.run.arm
        else int(p.Mode.ONBOARD if exp.controller.type == "none" else p.Mode.ARMED)
    )
    tel = rec.telemetry_array[:n]
    t = telemetry_seconds(tel)
    x, u, duty = _run_pipeline(pipe, t, tel)
    modes = np.full(n, mode, dtype=np.int64)
    # the daemon's upright check: DISARMED Commands for the first samples (logs before it had none)
    arm_after = int(rec.log.metadata.get("twiplab.device", {}).get("arm_after_samples", 0))
    duty[:arm_after] = 0
    modes[:arm_after] = int(p.Mode.DISARMED)
    cmds = rec.command_array[:n]
    rec_duty = np.column_stack([cmds["duty_left_bp"], cmds["duty_right_bp"]]).astype(np.int64).reshape(n, 2)
    rec_mode = cmds["mode"].astype(np.int64)
    st = rec.log.topic("/twip/state")
    diffs = [
        difference("duty_left_bp", "bp", duty[:, 0], rec_duty[:, 0], t),
        difference("duty_right_bp", "bp", duty[:, 1], rec_duty[:, 1], t),
        difference("mode", "", modes, rec_mode, t),
    ]
    for i, name in enumerate(STATE_NAMES):
        diffs.append(difference(name, STATE_UNITS[i], x[:, i], st[name][:n], t))
    act = rec.log.topics.get("/twip/actuator")
    if exp.controller.type != "none" and act is not None and len(act) >= n:
        diffs.append(difference("torque_Nm", "N·m", u, act["torque_total_Nm"][:n], t))
    return ControllerReplay(rec, n, t, diffs, duty, rec_duty)


def _run_pipeline(pipe: ControlPipeline, t: np.ndarray, tel: np.ndarray) -> tuple[np.ndarray, ...]:
    """The daemon's loop without its I/O, one pipeline step per recorded Telemetry: of each step, what the
    comparison needs (x (n, 4), u_applied_Nm (n,), the Command's duty fields (n, 2), int64), kept as
    plain floats as the loop goes (no step object outlives its sample), made arrays at the end."""
    n = len(tel)
    xs: list[tuple[float, float, float, float]] = []
    u_applied: list[float] = []
    duty_left: list[float] = []
    duty_right: list[float] = []
    keep_x, keep_u, keep_left, keep_right = xs.append, u_applied.append, duty_left.append, duty_right.append
    for step in pipe.steps(t, tel):
        keep_x(step[0])  # Step.x
        keep_u(step[3])  # Step.u_applied_Nm
        keep_left(step[4])  # Step.duty_left
        keep_right(step[5])
    x = np.fromiter(chain.from_iterable(xs), dtype=float, count=4 * n).reshape(n, 4)
    duty = np.column_stack([duty_bp_array(duty_left), duty_bp_array(duty_right)]).reshape(n, 2)
    return x, np.array(u_applied, dtype=float).reshape(n), duty
