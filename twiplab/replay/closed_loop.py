"""Closed-loop mode: the recorded experiment re-run in simulation from its recorded initial state."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from twiplab.config import Experiment
from twiplab.log import Log, read_log
from twiplab.replay.compare import Difference, difference
from twiplab.replay.recording import STATE_NAMES, STATE_UNITS, ReplayError, experiment_of, load_recording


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
    from twiplab.log.records import META_SUMMARY
    from twiplab.log.writer import LogWriter

    if kind != "device":
        from twiplab.control.factory import make_controller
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
    exp = experiment_of(rec.log, rec.path, overrides)
    x0 = _initial_state(rec.log)
    if x0 is None:
        raise ReplayError(f"{rec.path}: no /twip/state samples: nothing to start from")
    exp = replace(exp, plant=replace(exp.plant, x0=x0))
    if rec.kind == "device":
        exp = replace(
            exp,
            transport=replace(exp.transport, kind="sim"),
            device=replace(exp.device, sim=replace(exp.device.sim, clock="lockstep")),
        )
    exp = replace(exp, source=str(rec.path))
    out = Path(output)
    message = rerun_experiment(exp, out, rec.kind)
    new = read_log(out)
    a, b = rec.log.topic("/twip/state"), new.topic("/twip/state")
    n = min(len(a), len(b))
    diffs = []
    for i, name in enumerate(STATE_NAMES):
        diffs.append(difference(name, STATE_UNITS[i], b[name][:n], a[name][:n], a.t[:n], math.inf))
    run_a, run_b = run_from_log(rec.log), run_from_log(new)
    run_a.label = f"recorded: {run_a.label}"
    run_b.label = f"replayed: {run_b.label}" + (f" [{', '.join(overrides)}]" if overrides else "")
    report = write_report([run_a, run_b], report_dir) if report_dir is not None else None
    return ClosedLoopReplay(
        rec.path, out, list(overrides), run_a.metrics, run_b.metrics, diffs, message, report
    )
