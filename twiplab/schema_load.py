"""Strict loading of nested dataclasses from YAML mappings.

A small, typed loader in the spirit of rosbags' strictness: unknown keys, missing required keys and
wrong types are refused with a :class:`ConfigError` that names the file and the dotted key. Supported
field types: ``bool``, ``int``, ``float``, ``str``, ``Literal[...]``, ``X | None``, ``list[float]``,
``tuple[float, ...]``, ``dict[str, float]``, ``list[list[float]]`` and nested dataclasses.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from twiplab.errors import ConfigError

T = TypeVar("T")


def _typename(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return str(tp).replace("typing.", "")


def convert(value: Any, tp: Any, source: str, key: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        if len(args) == 2 and type(None) in args:  # X | None: X's own error, with its own key
            return convert(value, next(a for a in args if a is not type(None)), source, key)
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return convert(value, a, source, key)
            except ConfigError as exc:
                errors.append(exc.problem)
        raise ConfigError(source, key, errors[0] if len(errors) == 1 else " or ".join(errors))
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(source, key, f"must be one of {', '.join(map(str, allowed))}, got {value!r}")
        return value
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
        return value
    if origin in (list, tuple):
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(source, key, f"expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(source, key, f"expected a list of {len(args)} items, got {len(value)}")
            return tuple(
                convert(v, a, source, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        item = args[0] if args else Any
        out = [convert(v, item, source, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        kt, vt = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a mapping, got {value!r}")
        return {convert(k, kt, source, key): convert(v, vt, source, f"{key}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return load_dataclass(tp, value, source, key)
    raise TypeError(f"unsupported config type {tp!r} at {key}")


def load_dataclass(cls: type[T], data: Any, source: str, prefix: str = "") -> T:
    """Build ``cls`` from ``data``, refusing unknown keys, missing keys and wrong types."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, prefix or "(top level)", f"expected a mapping, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        k = unknown[0]
        near = [n for n in fields if n.lower() == str(k).lower() or n.startswith(str(k)[:3])]
        hint = f" (did you mean {near[0]!r}?)" if near else f" (known keys: {', '.join(fields)})"
        raise ConfigError(source, f"{prefix}.{k}" if prefix else str(k), f"unknown key{hint}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            kwargs[name] = convert(data[name], hints[name], source, key)
        elif dataclasses.is_dataclass(hints[name]):
            kwargs[name] = load_dataclass(hints[name], {}, source, key)  # defaults, validated too
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(source, key, "required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(source, prefix or "(top level)", str(exc)) from None
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate(source, prefix)
    return obj


def dump_dataclass(obj: Any) -> Any:
    """Plain data (for JSON / YAML) from a loaded configuration."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: dump_dataclass(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, list | tuple):
        return [dump_dataclass(v) for v in obj]
    if isinstance(obj, dict):
        return {k: dump_dataclass(v) for k, v in obj.items()}
    return obj
