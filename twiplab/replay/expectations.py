"""Expectations of a reference recording (``replay/NAME.yaml``), loaded strictly and checked.

A file names its recording and what replaying it must show::

    log: sil_nominal.mcap
    made_with: twiplab run experiments/paper_sil.yaml ...
    expect:
      recording: {outcome: end, events: [RESET], rx_errors_at_least: 10, samples_at_least: 900}
      controller: {exact: true, max_abs: {duty_left_bp: 0}}
      plant: {horizon_s: 0.1, thresholds: {pitch_rad: 0.1}, rms_below: {pitch_rad: 0.02},
              diverges_after_s: {pitch_rad: 0.3}}
      closed_loop: {set: [controller.type=lqr], outcome: end, rms_below: {pitch_rad: 0.05}}

Loading is the experiments' strict loader (:mod:`twiplab.schema_load`): an unknown or misspelled key
(``rms_bellow``), a quantity no replay mode reports or a wrong type is refused with one line naming the
file and the dotted key, so a typo can never turn into "all expectations hold".
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from twiplab import protocol as p
from twiplab.config.domain import SOURCE_UNKNOWN
from twiplab.errors import ConfigError, TwiplabError
from twiplab.replay.closed_loop import replay_closed_loop
from twiplab.replay.controller import CONTROLLER_QUANTITIES, replay_controller
from twiplab.replay.plant import DEFAULT_THRESHOLDS, replay_plant
from twiplab.replay.recording import STATE_NAMES, load_recording, recording_facts
from twiplab.schema_load import load_dataclass


def _refuse(field: str, problem: str) -> ConfigError:
    """Raised on construction; the strict loader puts the object's own key in front (``axes[0].normal``)."""
    return ConfigError(SOURCE_UNKNOWN, "", f"{field}: {problem}" if field else problem)


def _known(key: str, names: Any, known: Any) -> None:
    for name in names:
        if name not in known:
            raise _refuse(f"{key}.{name}", f"no such quantity (known: {', '.join(known)})")


@dataclass(frozen=True)
class RecordingExpectation:
    outcome: str | None = None  # how the session ended: "end" or the last error event's code
    events: list[str] = field(default_factory=list)  # device event names that must be in the log
    rx_errors_at_least: int = 0
    samples_at_least: int = 0

    def __post_init__(self) -> None:
        _known("events", self.events, [*p.EventCode.__members__, "RESET"])


@dataclass(frozen=True)
class ControllerExpectation:
    exact: bool | None = None
    max_abs: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _known("max_abs", self.max_abs, CONTROLLER_QUANTITIES)


@dataclass(frozen=True)
class PlantExpectation:
    horizon_s: float | None = None
    thresholds: dict[str, float] = field(default_factory=dict)
    rms_below: dict[str, float] = field(default_factory=dict)
    diverges_after_s: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.horizon_s is not None and not self.horizon_s > 0:
            raise _refuse("horizon_s", f"must be positive, got {self.horizon_s}")
        for name in ("thresholds", "rms_below", "diverges_after_s"):
            _known(name, getattr(self, name), DEFAULT_THRESHOLDS)


@dataclass(frozen=True)
class ClosedLoopExpectation:
    set: list[str] = field(default_factory=list)  # --set overrides of the re-run
    outcome: str | None = None
    rms_below: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _known("rms_below", self.rms_below, STATE_NAMES)


@dataclass(frozen=True)
class Expectations:
    recording: RecordingExpectation | None = None
    controller: ControllerExpectation | None = None
    plant: PlantExpectation | None = None
    closed_loop: ClosedLoopExpectation | None = None


@dataclass(frozen=True)
class ReplaySpec:
    log: str  # the recording, relative to the YAML file
    expect: Expectations
    made_with: str = ""  # the command that made the recording (documentation)


def load_spec(path: str | Path) -> ReplaySpec:
    """A ``replay/*.yaml``, strictly: :class:`~twiplab.errors.ConfigError` (one line) if it is wrong."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TwiplabError(f"{path}: no such file") from None
    except yaml.YAMLError as exc:
        raise TwiplabError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
    return load_dataclass(ReplaySpec, data, str(path))


def check_expectations(expect: Expectations | dict[str, Any], results: dict[str, Any]) -> list[str]:
    """Compare replay results (``to_json()`` of each mode, keyed by mode) with a recording's expectations
    (a mapping is loaded strictly first). Returns one line per unmet expectation (empty: all hold)."""
    if not isinstance(expect, Expectations):
        expect = load_dataclass(Expectations, expect, "<expectations>", "expect")
    failures: list[str] = []

    def result(mode: str) -> dict[str, Any] | None:
        res = results.get(mode)
        if res is None:
            failures.append(f"{mode}: no result")
        return res

    if expect.recording is not None and (res := result("recording")) is not None:
        spec_r = expect.recording
        if spec_r.outcome is not None and spec_r.outcome != res.get("outcome"):
            failures.append(f"recording: outcome {res.get('outcome')!r}, expected {spec_r.outcome!r}")
        missing = set(spec_r.events) - set(res.get("events", []))
        if missing:
            failures.append(f"recording: events {sorted(missing)} not in the log")
        if res.get("rx_errors", 0) < spec_r.rx_errors_at_least:
            failures.append(f"recording: {res.get('rx_errors')} rejected frames, expected at least "
                            f"{spec_r.rx_errors_at_least}")  # fmt: skip
        if res.get("samples", 0) < spec_r.samples_at_least:
            failures.append(f"recording: {res.get('samples')} samples, expected at least "
                            f"{spec_r.samples_at_least}")  # fmt: skip
    if expect.controller is not None and (res := result("controller")) is not None:
        spec_c = expect.controller
        if spec_c.exact is not None and spec_c.exact != bool(res["exact"]):
            first = res["first_differing_sample"]
            failures.append(f"controller: exact is {res['exact']} (first differing sample {first})")
        for name, bound in spec_c.max_abs.items():
            got = res["differences"].get(name, {}).get("max_abs")
            if got is None:
                failures.append(f"controller: {name} was not compared (not in this recording)")
            elif not got <= bound:
                failures.append(f"controller: max |Δ {name}| = {got:g} > {bound:g}")
    if expect.plant is not None and (res := result("plant")) is not None:
        q = res["quantities"]
        for name, bound in expect.plant.rms_below.items():
            if name not in q:
                failures.append(f"plant: {name} was not compared (not in this recording)")
            elif not q[name]["rms"] < bound:
                failures.append(f"plant: RMS {name} = {q[name]['rms']:.4g} not below {bound:g}")
        for name, after in expect.plant.diverges_after_s.items():
            got = q.get(name, {}).get("first_t_s")
            if got is not None and not got > after:
                failures.append(f"plant: {name} diverges at {got:.3f} s, not after {after:g} s")
    if expect.closed_loop is not None and (res := result("closed_loop")) is not None:
        spec_l = expect.closed_loop
        if spec_l.outcome is not None and spec_l.outcome != res["replayed_outcome"]:
            failures.append(
                f"closed_loop: the re-run ended with {res['replayed_outcome']!r}, expected {spec_l.outcome!r}"
            )
        for name, bound in spec_l.rms_below.items():
            got = res["state_differences"][name]["rms"]
            if not got < bound:
                failures.append(f"closed_loop: RMS Δ {name} = {got:.4g} not below {bound:g}")
    return failures


def run_check(spec_path: str | Path) -> tuple[list[str], dict[str, Any]]:
    """Run the modes a ``replay/*.yaml`` names and check its expectations: (failures, results)."""
    spec_path = Path(spec_path)
    spec = load_spec(spec_path)
    log = spec_path.parent / spec.log
    rec = load_recording(log)
    expect = spec.expect
    results: dict[str, Any] = {"recording": recording_facts(rec)}
    if expect.controller is not None:
        results["controller"] = replay_controller(rec).to_json()
    if expect.plant is not None:
        plant = expect.plant
        res = replay_plant(rec, horizon_s=plant.horizon_s, thresholds=dict(plant.thresholds))
        results["plant"] = res.to_json()
    if expect.closed_loop is not None:
        with tempfile.TemporaryDirectory() as d:
            out_log = Path(d) / "closed_loop.mcap"
            cl = replay_closed_loop(log, list(expect.closed_loop.set), out_log)
            again = recording_facts(load_recording(out_log))
        results["closed_loop"] = {**cl.to_json(), "replayed_outcome": again["outcome"]}
    return check_expectations(expect, results), results
