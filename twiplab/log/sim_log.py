"""Write a simulation result to an MCAP log in the common schema (:mod:`twiplab.log.records`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import cast

import numpy as np

from twiplab.analysis import json_safe
from twiplab.config import Experiment
from twiplab.log.records import (
    ACTUATOR,
    CONTROLLER_CODES,
    CONTROLLER_STATE,
    DISTURBANCE,
    EVENT,
    META_EXPERIMENT,
    META_RUN,
    META_SUMMARY,
    PLANT_STATE,
)
from twiplab.log.sink import Sink
from twiplab.log.writer import LogWriter, experiment_metadata, run_metadata
from twiplab.motor import duty_for_torque_array
from twiplab.recorder import actuator_row, controller_state_row, plant_state_row
from twiplab.sim import SimResult


def write_sim_log(
    result: SimResult,
    exp: Experiment,
    path: str | Path,
    extra_sinks: Sequence[Sink] = (),
) -> Path:
    """Log every controller sample of ``result`` to ``path`` (and to ``extra_sinks``, e.g. a live view)."""
    path = Path(path)
    with LogWriter(path) as log:
        emit_sim_result(result, exp, [log, *extra_sinks])
    return path


def emit_sim_result(result: SimResult, exp: Experiment, sinks: Sequence[Sink]) -> None:
    """Send a simulation's records to every sink. The PWM duty is the experiment's motor model's
    (:func:`twiplab.motor.duty_for_torque_array`): the duty each motor needs for its half of the applied
    torque at the wheels' speed relative to the body."""
    n = len(result.t)
    t_ns = np.round(result.t * 1e9).astype(np.int64)
    t = result.t
    x = result.x
    R = exp.plant.params.R
    c = result.control
    code = CONTROLLER_CODES[result.controller_kind]
    per_motor = result.u_applied / 2.0
    duty, _ = duty_for_torque_array(per_motor, x[:, 1] - x[:, 3], exp.motor_params())
    ones = np.ones(n, dtype=bool)
    columns = [x[:, 0], x[:, 1], x[:, 2], x[:, 3]]
    topics = [
        (PLANT_STATE, plant_state_row(t, columns, R, ~ones)),
        (
            CONTROLLER_STATE,
            controller_state_row(
                t,
                result.controller_kind,
                columns,
                exp.reference.x_d,
                c,
                c["u"],
                result.u_applied,
                controller=np.full(n, code),
            ),
        ),
        (ACTUATOR, actuator_row(t, result.u_applied, duty, duty, result.saturated, ones)),
        (
            DISTURBANCE,
            [
                t,
                result.tau_B,
                result.tau_W,
                np.abs(result.tau_B),
                result.f_u2_norm_per_tau * np.abs(result.tau_W),
                result.beta_bound,
                result.gamma_bound,
                result.matched_within,
                result.unmatched_within,
            ],
        ),
    ]
    # Interleave topics in blocks of at most half a second, so the file is in time order chunk by chunk.
    block = max(1, int(round(0.2 * exp.controller.rate_hz)))
    for sink in sinks:
        sink.metadata(META_EXPERIMENT, experiment_metadata(exp))
        sink.metadata(META_RUN, run_metadata("sim", controller=result.controller_kind))
    for start in range(0, n, block):
        sl = slice(start, start + block)
        for spec, cols in topics:
            block_cols = [col[sl] for col in cols]
            for sink in sinks:
                sink.write_columns(spec, cast(Sequence[int], t_ns[sl]), block_cols)
    for te, severity, ecode, text in result.events:
        for sink in sinks:
            sink.write(EVENT, int(round(te * 1e9)), (te, severity, ecode, text))
    summary = json.dumps(json_safe(result.summary))
    for sink in sinks:
        sink.metadata(META_SUMMARY, {"json": summary})
