"""Controller mode: this version's estimator and controller on the recorded Telemetry, against the
recorded Commands (a log of the same version with the same settings differs by exactly zero)."""

from __future__ import annotations

import os
import pickle
from collections.abc import Iterator
from dataclasses import dataclass
from functools import partial
from itertools import chain, islice
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.estimation import State
from twiplab.pipe_blocks import read_block, write_block
from twiplab.pipeline import ControlPipeline, duty_bp_array
from twiplab.replay.compare import Difference, difference
from twiplab.replay.recording import (
    STATE_NAMES,
    STATE_UNITS,
    Recording,
    experiment_of,
    gc_paused,
    load_received,
    load_recording,
    read_sent,
    telemetry_seconds,
    with_sent,
)
from twiplab.replay.second_process import SecondProcess, can_fork, write_object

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


def replay_controller_log(
    path: str | Path, overrides: list[str] | None = None, *, split: bool | None = None
) -> ControllerReplay:
    """:func:`replay_controller` of ``load_recording(path, need_truth=False)``: the same replay bit for bit,
    and the same errors.

    ``split`` (default: a log of :data:`SPLIT_BYTES` or more, on a machine with an idle second core): a
    second process forked before the log is read reads what the host sent (the Commands and the rows to
    compare with) and runs the controller, while this one reads what the device sent and estimates, so
    the reading overlaps the estimator (:func:`_replay_apart`). Wherever that does not give the replay
    (no second process, an error in either, a file that is not sound), the log is read and replayed as
    :func:`replay_controller` does it, which raises any error as it would."""
    path = Path(path)
    with gc_paused():
        apart = _file_bytes(path) >= SPLIT_BYTES and can_fork() if split is None else split
        if apart and hasattr(os, "fork"):
            res = _replay_apart(path, overrides)
            if res is not None:
                return res
        # (split=False: one process; else as replay_controller decides)
        return _replay_controller(load_recording(path, need_truth=False), overrides, None if split else split)


def _mode(exp: Experiment) -> int:
    """The mode of the Commands the daemon sends in a session of ``exp`` once armed."""
    if not exp.run.arm:
        return int(p.Mode.DISARMED)
    return int(p.Mode.ONBOARD if exp.controller.type == "none" else p.Mode.ARMED)


def _replay_controller(rec: Recording, overrides: list[str] | None, split: bool | None) -> ControllerReplay:
    exp = experiment_of(rec.log, rec.path, overrides) if overrides else rec.experiment
    assert rec.info is not None
    n = rec.samples
    tel = rec.telemetry_array[:n]
    t = telemetry_seconds(tel)
    x, u, duty, processes = _run_pipeline(ControlPipeline(exp, rec.info), t, tel, split)
    return _compared(rec, exp, t, x, u, duty, processes)


def _compared(
    rec: Recording,
    exp: Experiment,
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    duty: np.ndarray,
    processes: int,
) -> ControllerReplay:
    """The replay of ``rec``'s first :attr:`Recording.samples` samples at times ``t``: the estimates ``x``
    (n, 4), the applied torques ``u`` (n,) and the Commands' duties ``duty`` (n, 2), against the log."""
    n = rec.samples
    modes = np.full(n, _mode(exp), dtype=np.int64)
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
# A log file this big is replayed by two processes from its reading on (see _replay_apart): about 20,000
# samples of a `twiplab run` log at 1 kHz (a device session's log holds about 630 bytes per sample).
SPLIT_BYTES = 12_000_000
_BLOCK = 4096  # estimates sent to the controller's process at a time (fewer towards the end: _blocks)
_LAST_BLOCK = 64


def _file_bytes(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:  # (reading it says what is wrong)
        return 0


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
    if split is None:
        split = n >= SPLIT_SAMPLES and can_fork()
    split = split and hasattr(os, "fork")
    xs: list[State] = []
    got = _control_apart(pipe, t, pipe.estimates(t, tel), xs) if split else None
    processes = 1 if got is None else 2
    if got is None:  # in this process (also where the second one failed: it reproduces any error)
        if not xs:  # (else every estimate is made already)
            xs.extend(pipe.estimates(t, tel))
        got = _control_here(pipe, t.tolist(), xs)
    u_applied, duty_left, duty_right = got
    x = np.fromiter(chain.from_iterable(xs), dtype=float, count=4 * n).reshape(n, 4)
    return x, np.asarray(u_applied, dtype=float).reshape(n), _duty_bp(duty_left, duty_right), processes


def _duty_bp(duty_left: np.ndarray, duty_right: np.ndarray) -> np.ndarray:
    """The Commands' duty fields (n, 2) of the duties per wheel (−1..1)."""
    return np.column_stack([duty_bp_array(duty_left), duty_bp_array(duty_right)]).reshape(len(duty_left), 2)


def _blocks(estimates: Iterator[State], n: int) -> Iterator[list[State]]:
    """The ``n`` estimates in blocks for the controller's process: of :data:`_BLOCK`, then ever fewer
    (a quarter of what is left), so that when the estimates end, little is left for it to control."""
    left = n
    while block := list(islice(estimates, min(_BLOCK, max(_LAST_BLOCK, left // 4)))):
        yield block
        left -= len(block)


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


def _estimates_block(t: np.ndarray, values: np.ndarray) -> bytes:
    """A block of estimates for the controller's process: their times, then their values (float64: exact)."""
    return t.tobytes() + values.tobytes()


def _controlled(pipe: ControlPipeline, src: BinaryIO) -> tuple[np.ndarray, ...]:
    """In the second process: :func:`_control_here` on every block of estimates until their end (EOFError
    if the stream ends inside one, or without its end: the parent stopped)."""
    outputs: list[tuple[np.ndarray, ...]] = []
    while block := read_block(src):
        values = np.frombuffer(block, dtype=float)
        m = len(values) // 5
        estimates = list(zip(*values[m:].reshape(m, 4).T.tolist(), strict=True))
        outputs.append(_control_here(pipe, values[:m].tolist(), estimates))
    if block is None:
        raise EOFError("the estimates ended early")
    return tuple(np.concatenate([o[i] for o in outputs]) if outputs else np.zeros(0) for i in range(3))


def _control_apart(
    pipe: ControlPipeline, t: np.ndarray, estimates: Iterator[State], xs: list[State]
) -> tuple[np.ndarray, ...] | None:
    """The estimator here (every estimate appended to ``xs``), the controller in a forked copy of this
    process, fed blocks of estimates through a pipe (float64: exact); what :func:`_control_here` returns,
    or None if the second process could not give it (the caller then runs the controller here, so an
    error it raises is raised as it would be)."""
    try:
        second = SecondProcess(partial(_controller_process, pipe))
    except OSError:  # no second process to be had (a limit on processes, memory): none estimated yet
        return None
    with second:
        for block in _blocks(estimates, len(t)):
            done = len(xs)
            xs.extend(block)
            if second.ok:
                values = np.fromiter(chain.from_iterable(block), float, 4 * len(block))
                second.send(_estimates_block(t[done : len(xs)], values))
        columns = _outputs(second, len(xs))
    return columns if second.close() else None


def _outputs(second: SecondProcess, n: int) -> tuple[np.ndarray, ...] | None:
    """The end of the estimates, then the controller's outputs for them (:func:`_controlled`) from the
    second process: (u, duty left, duty right), each of ``n`` values; None if it did not give them."""
    columns = [second.receive() for _ in range(3)] if second.end() else []
    if len(columns) != 3 or any(c is None or len(c) != 8 * n for c in columns):
        return None
    return tuple(np.frombuffer(c or b"", dtype=float) for c in columns)


def _controller_process(pipe: ControlPipeline, src: BinaryIO, out: BinaryIO, side: BinaryIO) -> None:
    """The second process of :func:`_control_apart`: blocks of estimates in, (u, duty left, duty right) of
    all of them out when the estimates end."""
    for column in _controlled(pipe, src):
        write_block(out, column.tobytes())


def _replay_apart(path: Path, overrides: list[str] | None) -> ControllerReplay | None:
    """:func:`replay_controller_log` in two processes, or None where they do not give it.

    This one reads what the device sent (:func:`~twiplab.replay.recording.load_received`), tells the
    second process the handshake's DeviceInfo and estimates, sending it each block of estimates; the
    second one, forked before the reading, reads the rest of the log meanwhile
    (:func:`~twiplab.replay.recording.read_sent`), runs the controller on the estimates as they come and
    answers with its part of the log, the Commands sent and the controller's outputs, joined here into
    the recording :func:`load_recording` gives (:func:`~twiplab.replay.recording.with_sent`). Every sample
    of the Telemetry is estimated and controlled, then the first :attr:`Recording.samples` of them
    compared: the same numbers as one process computes (estimator and controller go step by step, so what
    comes after a sample does not change it; float64 through the pipes: exact)."""
    try:
        second = SecondProcess(partial(_sent_part_process, path, overrides))
    except OSError:
        return None
    with second:
        try:
            rec = load_received(path)
            exp = experiment_of(rec.log, rec.path, overrides) if overrides else rec.experiment
            assert rec.info is not None
            pipe = ControlPipeline(exp, rec.info)
            if not second.send(pickle.dumps(rec.info)):
                return None
            tel = rec.telemetry_array
            t = telemetry_seconds(tel)
            estimates = pipe.estimates(t, tel)
            x_blocks: list[np.ndarray] = []
            done = 0
            for block in _blocks(estimates, len(tel)):
                values = np.fromiter(chain.from_iterable(block), float, 4 * len(block))
                x_blocks.append(values)
                if not second.send(_estimates_block(t[done : done + len(block)], values)):
                    return None
                done += len(block)
        except Exception:  # read and replayed in one process: there it is raised as it would be
            return None
        columns = _outputs(second, len(tel))
        part = second.side_object() if columns is not None else None  # (written before the columns)
        if columns is None or part is None:
            return None
        sent, commands = part[0]
        whole = with_sent(rec, sent, commands)
        if whole is None:
            return None
        n = whole.samples
        x = np.concatenate(x_blocks).reshape(len(tel), 4)[:n] if x_blocks else np.zeros((0, 4))
        u, duty_left, duty_right = (c[:n] for c in columns)
        res = _compared(whole, exp, t[:n], x, u, _duty_bp(duty_left, duty_right), 2)
    return res if second.close() else None  # (waited for while the comparison was made)


def _sent_part_process(
    path: Path, overrides: list[str] | None, src: BinaryIO, out: BinaryIO, side: BinaryIO
) -> None:
    """The second process of :func:`_replay_apart`: reads its part of the log and writes it with the
    Commands sent to its side file, then runs the controller (with the DeviceInfo the parent sends first)
    on the blocks of estimates, and answers with (u, duty left, duty right) of every estimate."""
    sent, commands = read_sent(path)
    write_object(side, (sent, commands))  # while the parent still reads and estimates
    info = read_block(src)
    if not info:
        raise EOFError("the parent stopped")
    exp = experiment_of(sent, path, overrides)
    for column in _controlled(ControlPipeline(exp, pickle.loads(info)), src):
        write_block(out, column.tobytes())
