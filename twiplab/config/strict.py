"""Strict loading of nested (frozen) dataclasses from plain data (parsed YAML or JSON).

Unknown keys, missing required keys, wrong types and numbers outside their declared domain
(:mod:`twiplab.config.domain`) are refused with a :class:`ConfigError` that names the source, the dotted key
and what is wrong (echoed input is cut to ~80 characters). Supported field types: ``bool``, ``int``,
``float``, ``str``, ``Literal[...]``, ``X | None``, ``list``/``tuple`` of these, ``dict[str, ...]``
(with ``metadata["overrides"]``: partial overrides of a dataclass's fields) and nested dataclasses.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from twiplab.config.domain import (
    OVERRIDES,
    PROVENANCE,
    SOURCE_UNKNOWN,
    Domain,
    DomainError,
    check_fields,
    check_value,
    field_domain,
    show,
)
from twiplab.errors import ConfigError

T = TypeVar("T")

STRING_MAX_CHARS = 10_000
LIST_MAX_ITEMS = 64
# YAML 1.1 reads these words as booleans; where a setting is a boolean, the word is accepted as such
BOOL_WORDS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False}


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def convert(value: Any, tp: Any, source: str, key: str, domain: Domain | None = None) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return convert(value, a, source, key, domain)
            except ConfigError as exc:
                if isinstance(exc, DomainError) or exc.key != key:
                    raise  # the type matched; the value is out of range (or an item is wrong)
                errors.append(exc.problem)
        raise ConfigError(source, key, errors[0] if len(errors) == 1 else " or ".join(dict.fromkeys(errors)))
    if origin is Literal:
        allowed = get_args(tp)
        if isinstance(value, str) and value in allowed:
            return value
        if isinstance(value, bool):  # from JSON or a YAML 1.1 reader: the word the user meant
            words = [w for w in allowed if BOOL_WORDS.get(str(w).lower()) is value]
            if len(words) == 1:
                return words[0]
        raise ConfigError(source, key, f"must be one of {', '.join(map(str, allowed))}, got {show(value)}")
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in BOOL_WORDS:
            return BOOL_WORDS[value.lower()]
        raise ConfigError(source, key, f"expected true or false, got {show(value)}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {show(value)}")
        if domain is not None:
            check_value(domain, value, key, source)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number, got {show(value)}")
        if domain is not None:
            check_value(domain, value, key, source)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {show(value)}")
        if len(value) > STRING_MAX_CHARS:
            raise ConfigError(source, key, f"longer than {STRING_MAX_CHARS} characters")
        return value
    if origin in (list, tuple):
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(source, key, f"expected a list, got {show(value)}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(source, key, f"expected a list of {len(args)} items, got {len(value)}")
            return tuple(
                convert(v, a, source, f"{key}[{i}]", domain)
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        if len(value) > LIST_MAX_ITEMS:
            raise ConfigError(source, key, f"expected at most {LIST_MAX_ITEMS} items, got {len(value)}")
        item = args[0] if args else Any
        out = [convert(v, item, source, f"{key}[{i}]", domain) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        kt, vt = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a mapping, got {show(value)}")
        return {
            convert(k, kt, source, key): convert(v, vt, source, f"{key}.{k}", domain)
            for k, v in value.items()
        }
    if dataclasses.is_dataclass(tp):
        return load_dataclass(tp, value, source, key)  # type: ignore[arg-type]
    raise TypeError(f"unsupported config type {tp!r} at {key}")


def _overrides(cls: type, value: Any, source: str, key: str) -> dict[str, Any]:
    """Partial overrides of the fields of ``cls`` (e.g. ``device.sim.motor``: some DCMotorParams fields)."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(source, key, f"expected a mapping, got {show(value)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for k, v in value.items():
        if k not in fields:
            raise ConfigError(
                source,
                f"{key}.{show(k, 40).strip(chr(39))}",
                f"unknown key (known: {', '.join(sorted(fields))})",
            )
        out[k] = convert(v, hints[k], source, f"{key}.{k}", field_domain(cls, fields[k]))
    return out


def settings_of(cls: type) -> dict[str, dataclasses.Field]:
    """The fields of ``cls`` an experiment file can set (not the provenance)."""
    return {f.name: f for f in dataclasses.fields(cls) if f.init and not f.metadata.get(PROVENANCE)}


def load_dataclass(cls: type[T], data: Any, source: str, prefix: str = "") -> T:
    """Build ``cls`` from ``data``; unknown or missing keys, wrong types, values out of domain are refused."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, prefix or "(top level)", f"expected a mapping, got {show(data)}")
    hints = get_type_hints(cls)
    fields = settings_of(cls)
    unknown = [k for k in data if k not in fields]
    if unknown:
        k = str(unknown[0])
        moved: dict[str, str] = getattr(cls, "MOVED_KEYS", {})
        if k in moved:
            raise ConfigError(source, _join(prefix, k), f"moved to {moved[k]}")
        near = [n for n in fields if n.lower() == k.lower() or n.startswith(k[:3])]
        hint = f" (did you mean {near[0]!r}?)" if near else f" (known keys: {', '.join(fields)})"
        raise ConfigError(source, _join(prefix, show(k, 40).strip("'")), f"unknown key{hint}")
    kwargs = {}
    for name, f in fields.items():
        key = _join(prefix, name)
        if f.metadata.get(OVERRIDES) is not None:
            kwargs[name] = _overrides(f.metadata[OVERRIDES], data.get(name), source, key)
        elif name in data:
            kwargs[name] = convert(data[name], hints[name], source, key, field_domain(cls, f))
        elif dataclasses.is_dataclass(hints[name]):
            kwargs[name] = load_dataclass(hints[name], {}, source, key)  # defaults, checked too
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(source, key, "required key is missing")
    check_fields(cls, kwargs, prefix, source)
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        if exc.source != SOURCE_UNKNOWN:
            raise
        raise ConfigError(source, exc.key or prefix, exc.problem) from None
    except (ValueError, TypeError) as exc:
        raise ConfigError(source, prefix or "(top level)", str(exc)) from None
    return obj


def dump_dataclass(obj: Any) -> Any:
    """Plain data (for JSON / YAML) from a loaded configuration."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: dump_dataclass(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if f.init and not f.metadata.get(PROVENANCE)
        }
    if isinstance(obj, list | tuple):
        return [dump_dataclass(v) for v in obj]
    if isinstance(obj, dict):
        return {k: dump_dataclass(v) for k, v in obj.items()}
    return obj
