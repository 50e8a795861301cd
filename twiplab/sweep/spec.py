"""Sweep files (``experiments/sweep_*.yaml``): a base experiment and axes over its keys.

::

    name: sweep_paper
    base: paper_sim_nominal.yaml        # relative to this file
    axes:
      - key: plant.x0[2]                # any experiment key by its --set path, [i] for a list item
        range: {start: 0.05, stop: 1.4, step: 0.05}
      - key: plant.torque_limit_Nm
        values: [null, 1.0, 0.6, 0.4]   # grid values
      - key: plant.params.M_B           # design model vs plant: the controller keeps the base's model
        latin: {low: 0.7, high: 1.3}    # random draws: uniform {low, high}, normal {mean, std}, latin
        relative: true                  # the value multiplies the base's
        applies_to: plant
      - key: disturbance.tau_B
        values: [0, 1, 2]
        template: "{value}*(abs(x4)/40)"  # an expression key: the value replaces {value}
    draws: 200                          # random draws (each combined with every grid point)
    seed: 1

"Balanced" is the experiment's ``analysis.balanced_pitch_rad`` (as for ``twiplab sim``): set it in the base
experiment, or sweep it as an axis. A top-level ``balanced_pitch_rad:`` (sweep files of an older version)
still works: it sets the base experiment's ``analysis.balanced_pitch_rad``.

Grid axes form a Cartesian product; the random axes' ``draws`` samples (seeded) are combined with every
grid point. Loading is strict, as for experiments: an unknown key (in the file or an axis naming a key
the experiment does not have), a distribution with wrong parameters or a value the experiment refuses is
one line naming the file and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_type_hints

import numpy as np
import yaml

from twiplab.config import Experiment, load_experiment
from twiplab.config.domain import SOURCE_UNKNOWN
from twiplab.errors import ConfigError
from twiplab.schema_load import convert, dump_dataclass, load_dataclass
from twiplab.sweep.batch import OUTCOME_COLUMNS


def _refuse(field: str, problem: str) -> ConfigError:
    """Raised on construction; the strict loader puts the object's own key in front (``axes[0].normal``)."""
    return ConfigError(SOURCE_UNKNOWN, "", f"{field}: {problem}" if field else problem)


@dataclass(frozen=True)
class RangeSpec:
    start: float
    stop: float
    step: float | None = None
    num: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and math.isfinite(self.stop)) or self.stop < self.start:
            raise _refuse("", f"needs finite start <= stop, got {self.start}..{self.stop}")
        if (self.step is None) == (self.num is None):
            raise _refuse("", "give exactly one of step and num")
        if self.step is not None and not (self.step > 0 and math.isfinite(self.step)):
            raise _refuse("step", f"must be positive, got {self.step}")
        if self.num is not None and self.num < 1:
            raise _refuse("num", f"must be at least 1, got {self.num}")

    def values(self) -> list[float]:
        if self.num is not None:
            return [float(v) for v in np.linspace(self.start, self.stop, self.num)]
        assert self.step is not None
        count = int(math.floor((self.stop - self.start) / self.step + 1e-9)) + 1
        return [round(self.start + i * self.step, 12) for i in range(count)]


@dataclass(frozen=True)
class BoundsSpec:
    low: float
    high: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise _refuse("", f"needs finite low < high, got {self.low}, {self.high}")


@dataclass(frozen=True)
class NormalSpec:
    mean: float
    std: float

    def __post_init__(self) -> None:
        if not math.isfinite(self.mean):
            raise _refuse("mean", f"must be finite, got {self.mean}")
        if not (self.std > 0 and math.isfinite(self.std)):
            raise _refuse("std", f"must be positive, got {self.std}")


_DISTRIBUTIONS = ("values", "range", "uniform", "normal", "latin")


@dataclass(frozen=True)
class AxisSpec:
    key: str  # the experiment key, by its --set path; [i] selects a list item
    values: list[Any] | None = None
    range: RangeSpec | None = None
    uniform: BoundsSpec | None = None
    normal: NormalSpec | None = None
    latin: BoundsSpec | None = None  # Latin hypercube: one draw in each of ``draws`` equal strata
    relative: bool = False  # the value multiplies the base experiment's value
    applies_to: Literal["both", "plant"] = "both"  # plant: the controller is designed on the base's model
    template: str | None = None  # expression keys: the value replaces {value}
    name: str | None = None  # the column's name (default: the key)

    def __post_init__(self) -> None:
        given = [d for d in _DISTRIBUTIONS if getattr(self, d) is not None]
        if len(given) != 1:
            raise _refuse("", f"give exactly one of {', '.join(_DISTRIBUTIONS)} (got {given or 'none'})")
        if self.values is not None and not self.values:
            raise _refuse("values", "is empty")
        if self.template is not None and "{value}" not in self.template:
            raise _refuse("template", "must contain {value}")

    @property
    def random(self) -> bool:
        return self.uniform is not None or self.normal is not None or self.latin is not None

    @property
    def column(self) -> str:
        return self.name or self.key

    def grid(self) -> list[Any]:
        if self.values is not None:
            return list(self.values)
        assert self.range is not None
        return list(self.range.values())

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.uniform is not None:
            return rng.uniform(self.uniform.low, self.uniform.high, n)
        if self.normal is not None:
            return rng.normal(self.normal.mean, self.normal.std, n)
        assert self.latin is not None
        strata = (rng.permutation(n) + rng.uniform(size=n)) / n
        return self.latin.low + strata * (self.latin.high - self.latin.low)


@dataclass(frozen=True)
class SweepSpec:
    base: str  # the base experiment, relative to the sweep file
    axes: list[AxisSpec]
    name: str = ""
    description: str = ""
    draws: int = 0  # samples of the random axes
    seed: int = 0
    chunk_runs: int = 200  # runs per task (a worker's unit of work)

    def __post_init__(self) -> None:
        if not self.axes:
            raise _refuse("axes", "no axes: a sweep needs at least one")
        names = [a.column for a in self.axes]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise _refuse(f"axes[{i}].key", f"{n!r} is swept twice")
            if n in OUTCOME_COLUMNS or n in ("run", "seed", "draw"):
                raise _refuse(f"axes[{i}].name", f"{n!r} is an outcome column's name")
        random_axes = any(a.random for a in self.axes)
        if random_axes and self.draws < 1:
            raise _refuse("draws", "random axes need draws >= 1")
        if not random_axes and self.draws:
            raise _refuse("draws", "draws without a random axis (uniform, normal, latin)")
        if self.chunk_runs < 1:
            raise _refuse("chunk_runs", "must be at least 1")


MOVED_KEY = "balanced_pitch_rad"  # now the experiment's analysis.balanced_pitch_rad

_PATH_ITEM = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def _parse_path(key: str) -> list[str | int]:
    path: list[str | int] = []
    for part in key.split("."):
        m = _PATH_ITEM.match(part)
        if not m:
            raise ValueError(f"{key!r} is not a key path (e.g. plant.x0[2])")
        path.append(m.group(1))
        path.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return path


def _get(data: Any, path: list[str | int]) -> Any:
    node = data
    for p in path:
        if isinstance(p, int):
            if not isinstance(node, list | tuple) or p >= len(node):
                raise KeyError(p)
            node = node[p]
        else:
            if not isinstance(node, dict) or p not in node:
                raise KeyError(p)
            node = node[p]
    return node


def _set(data: Any, path: list[str | int], value: Any) -> None:
    node = _get(data, path[:-1])
    last = path[-1]
    if isinstance(node, tuple):
        raise KeyError(last)
    node[last] = value  # type: ignore[index]


@dataclass
class ResolvedSweep:
    """A loaded sweep: its spec, the base experiment (resolved data) and every run's axis values."""

    spec: SweepSpec
    source: str
    base_data: dict[str, Any]
    base_yaml: str
    points: list[tuple[Any, ...]]  # one tuple of axis values per run
    draws: list[int]  # the random draw of each run (0 without random axes)
    paths: list[list[str | int]] = field(default_factory=list)
    # the base's sections no axis touches, built once per process (not pickled: rebuilt by a worker)
    _untouched: dict[str, Any] | None = field(default=None, repr=False, compare=False)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_untouched": None}

    @property
    def columns(self) -> list[str]:
        return [a.column for a in self.spec.axes]

    @property
    def mismatched(self) -> bool:
        """Whether some axis applies to the plant only (the controller is then designed on another model)."""
        return any(a.applies_to == "plant" for a in self.spec.axes)

    @property
    def touched(self) -> set[str]:
        """The experiment's sections some axis sets."""
        return {str(p[0]) for p in self.paths}

    def experiment_data(self, run: int, *, design: bool = False) -> dict[str, Any]:
        """The resolved data of one run's experiment (``design``: without the ``applies_to: plant`` axes).
        Sections no axis touches are the base's own objects (not copies): do not modify them."""
        data = dict(self.base_data)
        for name in self.touched:
            data[name] = copy.deepcopy(self.base_data[name])
        for axis, path, value in zip(self.spec.axes, self.paths, self.points[run], strict=True):
            if design and axis.applies_to == "plant":
                continue
            _set(data, path, _axis_value(axis, _get(self.base_data, path), value))
        return data

    def experiments(self, run: int) -> tuple[Experiment, Experiment]:
        """(plant, design) experiments of one run: the plant runs with every axis applied; the controller
        is designed on ``design``'s model (without the ``applies_to: plant`` axes)."""
        plant = self.plant_experiment(run)
        if not self.mismatched:
            return plant, plant
        return plant, self._build(self.experiment_data(run, design=True), run)

    def plant_experiment(self, run: int) -> Experiment:
        """The experiment one run simulates (every axis applied)."""
        return self._build(self.experiment_data(run), run)

    def _build(self, data: dict[str, Any], run: int) -> Experiment:
        where = f"{self.source} (run {run})"
        if self._untouched is None:
            base = build_experiment(self.base_data, self.source)
            self._untouched = {k: getattr(base, k) for k in self.base_data if k not in self.touched}
        return build_experiment(data, where, self._untouched)

    def design_key(self, run: int) -> str:
        """What the controller of a run is made from (:func:`twiplab.control.factory.make_controller`
        reads the model's parameters, the controller section and the reference, nothing else of the
        experiment): runs with equal keys share one design (a design solves Riccati/Lyapunov)."""
        data = self.experiment_data(run, design=True)
        return json.dumps([data["plant"]["params"], data["controller"], data["reference"]], sort_keys=True)

    def to_json(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "sweep": dump_dataclass(self.spec),
            "base_experiment": self.base_data,
            "runs": len(self.points),
            "columns": self.columns,
        }

    @property
    def fingerprint(self) -> str:
        """Identifies the sweep (spec and base experiment): a directory of another sweep is refused."""
        text = json.dumps({"sweep": dump_dataclass(self.spec), "base": self.base_data}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


_SECTIONS: dict[tuple[str, str], Any] = {}


@functools.cache
def _experiment_hints() -> dict[str, Any]:
    return get_type_hints(Experiment)


def build_experiment(data: dict[str, Any], source: str, built: dict[str, Any] | None = None) -> Experiment:
    """An experiment from resolved data, as the strict loader builds it, with each section built once per
    distinct content (a sweep's runs share most sections; building one costs a millisecond). ``built``:
    sections already built from ``data`` (by name), taken as they are."""
    hints = _experiment_hints()
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(Experiment):
        if not f.init or f.name not in data or f.name in ("source", "text"):
            continue
        if built is not None and f.name in built:
            kwargs[f.name] = built[f.name]
        elif dataclasses.is_dataclass(hints[f.name]):
            key = (f.name, json.dumps(data[f.name], sort_keys=True))
            section = _SECTIONS.get(key)
            if section is None:
                if len(_SECTIONS) > 4096:
                    _SECTIONS.clear()
                section = _SECTIONS[key] = load_dataclass(hints[f.name], data[f.name], source, f.name)
            kwargs[f.name] = section
        else:
            kwargs[f.name] = convert(data[f.name], hints[f.name], source, f.name)
    try:
        return Experiment(**kwargs, source=source)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(source, "", str(exc)) from None


def _axis_value(axis: AxisSpec, base: Any, value: Any) -> Any:
    if axis.template is not None:
        return axis.template.replace("{value}", repr(value))
    if axis.relative:
        return float(base) * float(value)
    return value


def load_sweep(path: str | Path) -> ResolvedSweep:
    """Load and resolve a sweep file; a bad one raises :class:`ConfigError` (one line)."""
    p = Path(path)
    source = str(p)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(source, "", "no such file") from None
    except (IsADirectoryError, UnicodeDecodeError):
        raise ConfigError(source, "", "not a sweep YAML file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, "", f"not valid YAML: {str(exc).splitlines()[0]}") from None
    moved = data.pop(MOVED_KEY, None) if isinstance(data, dict) else None
    spec = load_dataclass(SweepSpec, data, source)
    base_path = p.parent / spec.base
    try:
        base = load_experiment(base_path)
    except ConfigError as exc:
        raise ConfigError(source, "base", f"{exc}") from None
    base_data = base.resolved()
    if moved is not None:  # the older spelling of the experiment's analysis.balanced_pitch_rad
        base_data["analysis"]["balanced_pitch_rad"] = moved
        try:
            load_dataclass(Experiment, base_data, source)
        except ConfigError as exc:
            raise ConfigError(source, exc.key, f"{exc.problem} (given as {MOVED_KEY})") from None
    paths: list[list[str | int]] = []
    for i, axis in enumerate(spec.axes):
        try:
            key_path = _parse_path(axis.key)
            current = _get(base_data, key_path)
        except (ValueError, KeyError):
            raise ConfigError(source, f"axes[{i}].key", f"unknown experiment key {axis.key!r}") from None
        if isinstance(current, dict):
            raise ConfigError(source, f"axes[{i}].key", f"{axis.key!r} is a section, not a value")
        if axis.relative and not isinstance(current, int | float):
            raise ConfigError(source, f"axes[{i}].relative", f"the base's {axis.key} is not a number")
        paths.append(key_path)
    rng = np.random.default_rng(spec.seed)
    grid_axes = [i for i, a in enumerate(spec.axes) if not a.random]
    random_axes = [i for i, a in enumerate(spec.axes) if a.random]
    drawn = {i: spec.axes[i].draw(rng, spec.draws) for i in random_axes}
    n_draws = spec.draws if random_axes else 1
    points: list[tuple[Any, ...]] = []
    draws: list[int] = []
    for combo in itertools.product(*(spec.axes[i].grid() for i in grid_axes)):
        for j in range(n_draws):
            values: list[Any] = [None] * len(spec.axes)
            for i, v in zip(grid_axes, combo, strict=True):
                values[i] = v
            for i in random_axes:
                values[i] = float(drawn[i][j])
            points.append(tuple(values))
            draws.append(j)
    sweep = ResolvedSweep(spec, source, base_data, base.text, points, draws, paths)
    # every axis value the experiment refuses is found now, before anything is written
    for i, axis in enumerate(spec.axes):
        for value in {repr(v): v for v in (axis.grid() if not axis.random else drawn[i].tolist())}.values():
            data = copy.deepcopy(base_data)
            _set(data, paths[i], _axis_value(axis, _get(base_data, paths[i]), value))
            try:
                load_dataclass(Experiment, data, source)
            except ConfigError as exc:
                raise ConfigError(source, f"axes[{i}] ({axis.key} = {value!r})", exc.problem) from None
    return sweep
