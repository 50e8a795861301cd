"""Loading an experiment: YAML files, ``--set`` overrides, and the experiment recorded in a log.

Loading is strict (:mod:`twiplab.config.strict`): an unknown or mistyped key, a missing required key, a wrong
type, a number outside its domain, an unknown controller type or an expression that does not parse is refused
with one :class:`ConfigError` line naming the file (or ``--set``) and the dotted key.

The YAML reader is hardened for input nobody checked: only regular files up to 256 kB are read; aliases are
refused (no expansion bombs, no recursive structures); nesting deeper than 20 levels, more than 20,000 nodes
and duplicate keys are refused (naming both lines). Scalars follow YAML 1.2's core schema: only
``true``/``false`` are booleans (``off``, ``no``, ``on``, ``yes`` stay the words the user wrote, and a boolean
setting accepts them), ``1e3`` is a number, ``0755`` is not an octal number, ``1:30`` is not 90.
"""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Iterable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

from twiplab.config.domain import show
from twiplab.config.schema import DeviceConfig, Experiment
from twiplab.config.strict import load_dataclass
from twiplab.errors import ConfigError

FILE_MAX_BYTES = 256 * 1024
YAML_MAX_DEPTH = 20
YAML_MAX_NODES = 20_000
OVERRIDE_SOURCE = "--set"

_BOOL = "tag:yaml.org,2002:bool"
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"


class _Refused(yaml.YAMLError):
    """A YAML document refused before it is built (aliases, depth, size, duplicate keys)."""


class _SafeLoader(yaml.SafeLoader):
    """PyYAML's pure-Python safe loader with YAML 1.2 core scalars and limits on what a document may do."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        line = event.start_mark.line + 1 if event.start_mark else 0
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(f"line {line}: aliases (*{show(event.anchor, 40)[1:-1]}) are not accepted")
        self._nodes += 1
        if self._nodes > YAML_MAX_NODES:
            raise _Refused(f"more than {YAML_MAX_NODES} values (line {line})")
        self._depth += 1
        if self._depth > YAML_MAX_DEPTH:
            raise _Refused(f"line {line}: nested deeper than {YAML_MAX_DEPTH} levels")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise _Refused(f"line {key_node.start_mark.line + 1}: merge keys (<<) are not accepted")
                key = self.construct_object(key_node, deep=True)
                try:
                    seen = first.get(key)
                except TypeError:
                    raise _Refused(
                        f"line {key_node.start_mark.line + 1}: a key must be a plain value"
                    ) from None
                line = key_node.start_mark.line + 1
                if seen is not None:
                    raise _Refused(f"duplicate key {show(key, 40)} on lines {seen} and {line}")
                first[key] = line
        return super().construct_mapping(node, deep=deep)


_SafeLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (_BOOL, _INT, _FLOAT)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_SafeLoader.add_implicit_resolver(_BOOL, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
_SafeLoader.add_implicit_resolver(
    _INT,
    re.compile(r"^(?:[-+]?(?:0|[1-9][0-9_]*)|[-+]?0x[0-9a-fA-F_]+|[-+]?0o[0-7_]+)$"),
    list("-+0123456789"),
)
_SafeLoader.add_implicit_resolver(
    _FLOAT,
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)?\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str, source: str) -> Any:
    """One YAML document as plain data; anything wrong is one :class:`ConfigError` naming ``source``."""
    try:
        return yaml.load(text, Loader=_SafeLoader)
    except _Refused as exc:
        raise ConfigError(source, "", f"not accepted: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(source, "", f"not valid YAML{where}: {show(problem, 80)[1:-1]}") from None
    except (RecursionError, MemoryError, ValueError, OverflowError) as exc:
        raise ConfigError(source, "", f"not accepted: {type(exc).__name__}") from None


# -- --set KEY=VALUE ----------------------------------------------------------------------------------------

_KEY_PART = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")


def parse_override(item: str) -> tuple[list[str], Any]:
    """``KEY=VALUE`` as (key path, value); the value is read as YAML (not YAML: the word itself)."""
    if "=" not in item:
        raise ConfigError(
            OVERRIDE_SOURCE, show(item, 60)[1:-1], "expected KEY=VALUE, e.g. controller.rho=3.0"
        )
    key, _, raw = item.partition("=")
    path = key.strip().split(".")
    if not key.strip():
        raise ConfigError(OVERRIDE_SOURCE, show(item, 60)[1:-1], "empty key")
    if len(path) > 8 or not all(_KEY_PART.match(p) for p in path):
        raise ConfigError(
            OVERRIDE_SOURCE, show(key, 60)[1:-1], "not a key (dotted names, e.g. controller.rho)"
        )
    if not raw.strip():
        return path, ""
    try:
        value = parse_yaml(raw, OVERRIDE_SOURCE)
    except ConfigError as exc:
        if "not accepted" in exc.problem:
            raise ConfigError(OVERRIDE_SOURCE, ".".join(path), exc.problem) from None
        value = raw
    return path, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """``data`` with each ``KEY=VALUE`` set (sections created as needed)."""
    for item in overrides:
        path, value = parse_override(item)
        node = data
        for p in path[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(OVERRIDE_SOURCE, ".".join(path), f"{p!r} is not a section")
            node = nxt
        node[path[-1]] = value
    return data


def _override_keys(overrides: Iterable[str]) -> list[str]:
    keys = []
    for item in overrides:
        keys.append(item.partition("=")[0].strip())
    return keys


def _from_set(key: str, set_keys: list[str]) -> bool:
    """Whether an error at ``key`` concerns a key set with --set (the key, an item of it, or its section)."""
    if not key or key.startswith("("):
        return False
    return any(key == k or key.startswith((f"{k}.", f"{k}[")) or k.startswith(f"{key}.") for k in set_keys)


def experiment_from_data(data: Any, source: str, overrides: Iterable[str] = ()) -> Experiment:
    """An experiment from plain data (a parsed file or a recorded resolved experiment) and ``--set`` items;
    an error caused by an override names ``--set``, any other names ``source``."""
    overrides = list(overrides)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, "(top level)", "expected a mapping of sections")
    apply_overrides(data, overrides)
    set_keys = _override_keys(overrides)
    try:
        return load_dataclass(Experiment, data, source)
    except ConfigError as exc:
        if set_keys and _from_set(exc.key, set_keys):
            raise ConfigError(OVERRIDE_SOURCE, exc.key, exc.problem) from None
        raise


def load_experiment_text(text: str, source: str, overrides: Iterable[str] | None = None) -> Experiment:
    """An experiment from the text of a YAML file (``source`` names it in errors and in logs)."""
    data = parse_yaml(text, source)
    exp = experiment_from_data(data, source, overrides or ())
    return replace(exp, source=source, text=text)


def read_experiment_file(path: str | Path) -> str:
    """The text of an experiment file: a regular UTF-8 file of at most 256 kB (a FIFO or a device is refused
    before it is opened)."""
    p = Path(path)
    name = show(str(p), 200)[1:-1]
    try:
        st = os.stat(p)
        if stat.S_ISDIR(st.st_mode):
            raise ConfigError(name, "", "is a directory, expected an experiment YAML file")
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(name, "", "not a regular file (a FIFO, device or socket), expected a YAML file")
        if st.st_size > FILE_MAX_BYTES:
            raise ConfigError(name, "", f"larger than {FILE_MAX_BYTES // 1024} kB: not an experiment file")
        with open(p, "rb") as f:
            raw = f.read(FILE_MAX_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(name, "", "no such file") from None
    except PermissionError:
        raise ConfigError(name, "", "permission denied") from None
    except ValueError:
        raise ConfigError(name, "", "not a valid file name") from None
    except OSError as exc:
        raise ConfigError(name, "", f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > FILE_MAX_BYTES:
        raise ConfigError(name, "", f"larger than {FILE_MAX_BYTES // 1024} kB: not an experiment file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(name, "", "not a text file (UTF-8 YAML expected)") from None


def load_experiment(path: str | Path, overrides: Iterable[str] | None = None) -> Experiment:
    """An experiment file with ``--set`` overrides."""
    text = read_experiment_file(path)
    return load_experiment_text(text, show(str(path), 200)[1:-1], overrides)


def migrate_recorded(data: Any) -> Any:
    """The experiment recorded by an older twiplab in today's keys: the simulated board's settings that sat
    in ``device`` (``device.clock``, ``device.faults``, ...) move to ``device.sim`` (a file written by hand
    with the old keys is refused instead, naming the new place)."""
    device = data.get("device") if isinstance(data, dict) else None
    if not isinstance(device, dict):
        return data
    moved = [name for name in DeviceConfig.MOVED_KEYS if name in device]
    if moved:
        sim = device.setdefault("sim", {})
        if not isinstance(sim, dict):
            return data  # not a recording of any twiplab: the loader names what is wrong
        for name in moved:
            sim.setdefault(name, device.pop(name))
    return data


def experiment_from_log_metadata(
    metadata: Mapping[str, str], source: str, overrides: Iterable[str] = ()
) -> Experiment:
    """The experiment recorded in a log (its ``twiplab.experiment`` metadata record) with ``--set`` overrides.

    The record's ``resolved`` (every setting as JSON) is used when present, else its ``yaml`` (the text as
    written), with the keys of older versions migrated (:func:`migrate_recorded`). ``source`` names the log
    in errors, e.g. ``"run.mcap (recorded experiment)"``; the experiment keeps the provenance the record
    states (``source`` and ``yaml``)."""
    resolved = metadata.get("resolved")
    written = metadata.get("yaml") or ""
    if resolved:
        if len(resolved) > 4 * FILE_MAX_BYTES:
            raise ConfigError(source, "", "the recorded experiment is too large")
        try:
            data = json.loads(resolved)
        except (ValueError, RecursionError):
            raise ConfigError(source, "", "the recorded experiment is not valid JSON") from None
    elif written:
        data = parse_yaml(written, source)
    else:
        raise ConfigError(source, "", "no experiment recorded (metadata twiplab.experiment)")
    exp = experiment_from_data(migrate_recorded(data), source, overrides)
    return replace(exp, source=str(metadata.get("source") or source), text=str(written))
