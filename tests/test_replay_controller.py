"""Controller replay's fast paths give what the plain per-sample loop gives: the controller in a second
process (and when that process fails), the comparison against the recorded Commands made at the end."""

from __future__ import annotations

import os
from collections.abc import Iterator

import numpy as np
import pytest

from tests.conftest import ROOT
from twiplab import protocol as p
from twiplab import replay as r
from twiplab.errors import ExpressionError
from twiplab.pipeline import ControlPipeline, DeviceClock
from twiplab.replay import controller as controller_mode
from twiplab.replay.recording import telemetry_seconds

NOMINAL = ROOT / "replay" / "sil_nominal.mcap"
CORRUPTED = ROOT / "replay" / "sil_corrupted.mcap"

fork_only = pytest.mark.skipif(not hasattr(os, "fork"), reason="the second process is a fork (POSIX only)")


def _plain_loop(rec: r.Recording) -> tuple[np.ndarray, np.ndarray]:
    """The daemon's loop as it runs live: one Telemetry message at a time through ControlPipeline.step."""
    pipe, clock = ControlPipeline(rec.experiment, rec.info), DeviceClock()  # type: ignore[arg-type]
    steps = [pipe.step(clock.seconds(tel.time_us), tel) for tel in rec.telemetry[: rec.samples]]
    return np.array([s.x for s in steps]), np.array([s.duty_bp for s in steps])


@pytest.mark.parametrize("path", [NOMINAL, CORRUPTED])
@pytest.mark.parametrize("split", [False, pytest.param(True, marks=fork_only)])
def test_controller_replay_reproduces_the_plain_loop(path, split):
    rec = r.load_recording(path, need_truth=False)
    res = r.replay_controller(rec, split=split)
    x, duty = _plain_loop(rec)
    arm_after = int(rec.log.metadata["twiplab.device"]["arm_after_samples"])
    duty[:arm_after] = 0  # DISARMED Commands during the daemon's upright check
    assert res.duty_replayed_bp.tolist() == duty.tolist()
    st = rec.log.topic("/twip/state")
    for i, name in enumerate(r.STATE_NAMES):  # the states: bit for bit what the loop estimates
        d = next(d for d in res.differences if d.name == name)
        assert d.max_abs == float(np.max(np.abs(x[:, i] - st[name][: rec.samples])))


@fork_only
@pytest.mark.parametrize("overrides", [[], ["controller.rho=3.0"], ["controller.type=lqr"]])
def test_the_controller_in_a_second_process_gives_the_same_replay(overrides):
    rec = r.load_recording(CORRUPTED, need_truth=False)
    apart = r.replay_controller(rec, overrides, split=True)
    here = r.replay_controller(rec, overrides, split=False)
    assert (apart.processes, here.processes) == (2, 1)
    assert apart.to_json() == here.to_json()
    assert np.array_equal(apart.duty_replayed_bp, here.duty_replayed_bp)


@fork_only
def test_an_error_of_the_controller_in_the_second_process_is_raised_as_in_this_one():
    rec = r.load_recording(NOMINAL, need_truth=False)
    bad = ["controller.beta=log(0.3 - t)"]  # a math domain error from t = 0.3 s on
    with pytest.raises(ExpressionError) as here:
        r.replay_controller(rec, bad, split=False)
    with pytest.raises(ExpressionError) as apart:
        r.replay_controller(rec, bad, split=True)
    assert str(apart.value) == str(here.value) and "controller.beta" in str(here.value)


@fork_only
def test_a_second_process_that_fails_leaves_the_controller_to_this_one(monkeypatch):
    rec = r.load_recording(CORRUPTED, need_truth=False)
    here = r.replay_controller(rec, split=False)

    def dies(*_args: object) -> None:
        raise RuntimeError("the second process fails")

    monkeypatch.setattr(controller_mode, "_controller_process", dies)
    fallen_back = r.replay_controller(rec, split=True)
    assert fallen_back.processes == 1 and fallen_back.to_json() == here.to_json()

    def no_fork() -> int:
        raise BlockingIOError(11, "Resource temporarily unavailable")  # what a limit on processes gives

    monkeypatch.setattr(os, "fork", no_fork)
    not_started = r.replay_controller(rec, split=True)
    assert not_started.processes == 1 and not_started.to_json() == here.to_json()


def test_a_planted_mismatch_is_found_at_its_sample():
    rec = r.load_recording(NOMINAL, need_truth=False)
    assert r.replay_controller(rec).exact
    k = 437
    rec.command_array = rec.command_array.copy()
    rec.command_array["duty_right_bp"][k] += 1
    res = r.replay_controller(rec)
    assert not res.exact
    t_k = (int(rec.telemetry_array["time_us"][k]) - int(rec.telemetry_array["time_us"][0])) * 1e-6
    assert res.first_difference == (k, t_k)
    right = next(d for d in res.differences if d.name == "duty_right_bp")
    assert (right.first_index, right.max_abs) == (k, 1.0)
    assert all(d.max_abs == 0 for d in res.differences if d.name != "duty_right_bp")
    # the mode field too
    rec.command_array["duty_right_bp"][k] -= 1
    rec.command_array["mode"][rec.samples - 1] = int(p.Mode.DISARMED)
    mode = next(d for d in r.replay_controller(rec).differences if d.name == "mode")
    assert mode.first_index == rec.samples - 1


@fork_only
@pytest.mark.timeout(60)  # a process left behind would hang the wait
def test_a_replay_stopped_midway_ends_its_second_process(monkeypatch):
    """Ctrl-C (or any error) in the estimator while the controller's process runs: the error comes
    through, and the second process has ended and been waited for (no process left behind)."""
    rec = r.load_recording(NOMINAL, need_truth=False)
    monkeypatch.setattr(controller_mode, "_BLOCK", 100)  # several blocks sent before the stop
    # more estimates than a pipe holds of the controller's results: a process left writing them would hang
    tel = np.concatenate([rec.telemetry_array[: rec.samples]] * 5)
    t = telemetry_seconds(tel)
    pipe = ControlPipeline(rec.experiment, rec.info)  # type: ignore[arg-type]

    def stopped() -> Iterator[tuple[float, float, float, float]]:
        for k, x in enumerate(pipe.estimates(t, tel)):
            if k == 4500:
                raise KeyboardInterrupt
            yield x

    with pytest.raises(KeyboardInterrupt):
        controller_mode._control_apart(pipe, t, stopped(), [])
    with pytest.raises(ChildProcessError):
        os.waitpid(-1, os.WNOHANG)  # no child of this process is left
