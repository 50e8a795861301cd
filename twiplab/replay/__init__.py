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

The package by role: :mod:`~twiplab.replay.recording` (reading a log), :mod:`~twiplab.replay.compare`
(differences), one module per mode (:mod:`~twiplab.replay.controller`, :mod:`~twiplab.replay.plant`,
:mod:`~twiplab.replay.closed_loop`), :mod:`~twiplab.replay.expectations` (``replay/*.yaml``) and
:mod:`~twiplab.replay.second_process` (the forked second process that shares controller mode's work).
"""

from __future__ import annotations

from twiplab.replay.closed_loop import ClosedLoopReplay, replay_closed_loop, rerun_experiment
from twiplab.replay.compare import Difference, difference
from twiplab.replay.controller import (
    CONTROLLER_QUANTITIES,
    ControllerReplay,
    replay_controller,
    replay_controller_log,
)
from twiplab.replay.expectations import Expectations, ReplaySpec, check_expectations, load_spec, run_check
from twiplab.replay.plant import DEFAULT_THRESHOLDS, PlantReplay, anchor_states, replay_plant
from twiplab.replay.recording import (
    STATE_NAMES,
    STATE_UNITS,
    Recording,
    ReplayError,
    gc_paused,
    load_recording,
    recording_facts,
)

__all__ = [
    "CONTROLLER_QUANTITIES",
    "DEFAULT_THRESHOLDS",
    "STATE_NAMES",
    "STATE_UNITS",
    "ClosedLoopReplay",
    "ControllerReplay",
    "Difference",
    "Expectations",
    "PlantReplay",
    "Recording",
    "ReplayError",
    "ReplaySpec",
    "anchor_states",
    "check_expectations",
    "difference",
    "gc_paused",
    "load_recording",
    "load_spec",
    "recording_facts",
    "replay_closed_loop",
    "replay_controller",
    "replay_controller_log",
    "replay_plant",
    "rerun_experiment",
    "run_check",
]
