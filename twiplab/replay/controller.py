"""Controller mode: this version's estimator and controller on the recorded Telemetry, against the
recorded Commands (a log of the same version with the same settings differs by exactly zero)."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import chain, islice
from typing import Any

import numpy as np

from twiplab import protocol as p
from twiplab.estimation import State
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
    processes: int = 1  # 2: the controller ran in a second process beside the estimator (same results)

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


def replay_controller(
    rec: Recording, overrides: list[str] | None = None, *, split: bool | None = None
) -> ControllerReplay:
    """This version's estimator and controller on the recorded Telemetry, against the recorded Commands.

    ``split``: the controller in a second process beside the estimator (the same results; default: for a
    session of :data:`SPLIT_SAMPLES` or more on a machine with an idle second core)."""
    with gc_paused():
        return _replay_controller(rec, overrides, split)


def _replay_controller(rec: Recording, overrides: list[str] | None, split: bool | None) -> ControllerReplay:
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
    x, u, duty, processes = _run_pipeline(pipe, t, tel, split)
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
    return ControllerReplay(rec, n, t, diffs, duty, rec_duty, processes)


# A session this long runs its controller in a second process beside the estimator (see _control_apart)
SPLIT_SAMPLES = 20_000
_BLOCK = 4096  # estimates sent to the controller's process at a time


def _run_pipeline(
    pipe: ControlPipeline, t: np.ndarray, tel: np.ndarray, split: bool | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The daemon's loop without its I/O, one pipeline step per recorded Telemetry: of each step, what the
    comparison needs (x (n, 4), u_applied_Nm (n,), the Command's duty fields (n, 2), int64), and how many
    processes computed it.

    The estimator's input is the recorded Telemetry, not the controller's output, so the two halves of a
    step (``ControlPipeline.estimate``, ``ControlPipeline.control``) can run one after the other over all
    samples; with ``split`` (default: a long session on a machine with an idle second core) the controller's
    half runs in a second process as the estimates come: the same code on the same numbers, so the results
    are the same bit for bit (:func:`_control_apart`)."""
    n = len(tel)
    t_list = t.tolist()
    if split is None:
        split = n >= SPLIT_SAMPLES and _can_split()
    split = split and hasattr(os, "fork")
    xs: list[State] = []
    got = _control_apart(pipe, t_list, pipe.estimates(t, tel), xs) if split else None
    processes = 1 if got is None else 2
    if got is None:  # in this process (also where the second one failed: it reproduces any error)
        if not xs:  # (else every estimate is made already)
            xs.extend(pipe.estimates(t, tel))
        got = _control_here(pipe, t_list, xs)
    u_applied, duty_left, duty_right = got
    x = np.fromiter(chain.from_iterable(xs), dtype=float, count=4 * n).reshape(n, 4)
    duty = np.column_stack([duty_bp_array(duty_left), duty_bp_array(duty_right)]).reshape(n, 2)
    return x, np.asarray(u_applied, dtype=float).reshape(n), duty, processes


def _can_split() -> bool:
    """An idle second core to use (the 1-minute load average below the cores − 1: on a busy machine a
    second process only waits), and no other thread (a fork copies only the calling thread)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        cores = os.cpu_count() or 1
    try:
        idle = os.getloadavg()[0] < cores - 1
    except (AttributeError, OSError):
        idle = False
    return cores >= 2 and idle and threading.active_count() == 1 and hasattr(os, "fork")


def _control_here(pipe: ControlPipeline, t: list[float], xs: list[State]) -> tuple[np.ndarray, ...]:
    """``ControlPipeline.control`` on each estimate, in order: (u_applied_Nm, duty left, duty right) as
    float64 arrays; no step object kept past its sample."""
    u_applied: list[float] = []
    duty_left: list[float] = []
    duty_right: list[float] = []
    keep_u, keep_left, keep_right = u_applied.append, duty_left.append, duty_right.append
    for step in map(pipe.control, t, xs):
        keep_u(step[3])  # Step.u_applied_Nm
        keep_left(step[4])  # Step.duty_left
        keep_right(step[5])
    return tuple(np.array(column, dtype=float) for column in (u_applied, duty_left, duty_right))


def _control_apart(
    pipe: ControlPipeline, t: list[float], estimates: Iterator[State], xs: list[State]
) -> tuple[np.ndarray, ...] | None:
    """The estimator here (every estimate appended to ``xs``), the controller in a forked copy of this
    process, fed blocks of estimates through a pipe (float64: exact); what :func:`_control_here` returns,
    or None if the second process could not give it (the caller then runs the controller here, so an
    error it raises is raised as it would be)."""
    child_reads, parent_writes = os.pipe()
    parent_reads, child_writes = os.pipe()
    try:
        pid = os.fork()
    except OSError:  # no second process to be had (a limit on processes, memory): none estimated yet
        for fd in (child_reads, parent_writes, parent_reads, child_writes):
            os.close(fd)
        return None
    if pid == 0:  # the controller's process: never returns
        status = 1
        try:
            os.close(parent_writes)
            os.close(parent_reads)
            _controller_process(pipe, t, child_reads, child_writes)
            status = 0
        finally:
            os._exit(status)
    os.close(child_reads)
    os.close(child_writes)
    apart = True
    columns: list[bytes | None] = []
    out, back = os.fdopen(parent_writes, "wb"), os.fdopen(parent_reads, "rb")
    try:
        try:
            while block := list(islice(estimates, _BLOCK)):
                xs.extend(block)
                if apart:
                    values = np.fromiter(chain.from_iterable(block), float, 4 * len(block))
                    apart = _send(out, values.tobytes())
            apart = apart and _send(out, b"")
        finally:
            try:
                out.close()  # the end of the estimates (also if this process stops early)
            except OSError:  # what a failed write left in the buffer: the second process is gone
                apart = False
        columns = [_read_block(back) for _ in range(3)] if apart else []
    finally:
        back.close()  # before the wait: a second process still writing gets EPIPE and ends
        _, status = os.waitpid(pid, 0)
    if not apart or status != 0 or any(c is None or len(c) != 8 * len(xs) for c in columns):
        return None
    return tuple(np.frombuffer(c or b"", dtype=float) for c in columns)


def _controller_process(pipe: ControlPipeline, t: list[float], from_parent: int, to_parent: int) -> None:
    """The second process of :func:`_control_apart`: blocks of estimates in, (u, duty left, duty right) of
    all of them out when the estimates end."""
    with os.fdopen(from_parent, "rb") as src, os.fdopen(to_parent, "wb") as out:
        done = 0
        outputs: list[tuple[np.ndarray, ...]] = []
        while block := _read_block(src):
            x = np.frombuffer(block, dtype=float).reshape(-1, 4)
            estimates = list(zip(*x.T.tolist(), strict=True))
            outputs.append(_control_here(pipe, t[done : done + len(x)], estimates))
            done += len(x)
        for i in range(3):
            column = np.concatenate([o[i] for o in outputs]) if outputs else np.zeros(0)
            _write_block(out, column.tobytes())


def _send(out: Any, data: bytes) -> bool:
    """Write a block to the second process; False if it is gone."""
    try:
        _write_block(out, data)
    except OSError:
        return False
    return True


def _write_block(out: Any, data: bytes) -> None:
    out.write(len(data).to_bytes(8, "little"))
    out.write(data)
    out.flush()


def _read_block(src: Any) -> bytes | None:
    """The next block (b"" marks the end), None if the stream ends inside one."""
    head = src.read(8)
    if len(head) < 8:
        return None
    size = int.from_bytes(head, "little")
    data = src.read(size)
    return data if len(data) == size else None
