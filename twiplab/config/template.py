"""Experiment files written from the schema: the commented template of ``twiplab init``, the resolved or
differing settings of ``twiplab config show``, and the JSON Schema of the experiment file (editors complete
and check keys with it).

``python -m twiplab.config.template`` rewrites ``experiments/experiment.schema.json``; ``--check`` only
compares (CI).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from twiplab.config.domain import OVERRIDES, PROVENANCE, Domain, field_doc, field_domain
from twiplab.config.schema import NAME_MAX_CHARS, TEXT_MAX_CHARS, Experiment
from twiplab.config.strict import LIST_MAX_ITEMS, STRING_MAX_CHARS, dump_dataclass
from twiplab.expr import MAX_CHARS as EXPRESSION_MAX_CHARS

SCHEMA_PATH = Path(__file__).resolve().parents[2] / "experiments" / "experiment.schema.json"
SCHEMA_ID = "https://twiplab.invalid/experiment.schema.json"
COMMENT_COLUMN = 40


def _settings(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init and not f.metadata.get(PROVENANCE)]


# -- YAML text from plain data ------------------------------------------------------------------------


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if "e" in text and "." not in text.split("e")[0]:
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"  # a float to every YAML reader (1e-05 is a string in YAML 1.1)
        return text
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_scalar(v)}" for k, v in value.items()) + "}"
    return json.dumps(str(value), ensure_ascii=False)


def _line(indent: int, key: str, value: str | None, comment: str) -> str:
    text = "  " * indent + f"{key}:" + (f" {value}" if value is not None else "")
    if comment:
        text = text.ljust(COMMENT_COLUMN) + "  # " + comment
    return text


def _describe(cls: type, f: dataclasses.Field, tp: Any) -> str:
    parts = [field_doc(cls, f)]
    domain = field_domain(cls, f)
    choices = _literal_choices(tp)
    if choices:
        parts.append("one of " + " | ".join(choices))
    elif str in get_args(tp):
        parts.append("an expression or a number")
    elif domain is not None:
        parts.append(domain.describe())
    return "; ".join(p for p in parts if p)


def _literal_choices(tp: Any) -> list[str]:
    if get_origin(tp) is Literal:
        return [str(a) for a in get_args(tp)]
    return []


def _emit(cls: type, data: dict[str, Any], indent: int, comments: bool, out: list[str]) -> None:
    hints = get_type_hints(cls)
    for f in _settings(cls):
        if f.name not in data:
            continue
        value, tp = data[f.name], hints[f.name]
        comment = _describe(cls, f, tp) if comments else ""
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            out.append(_line(indent, f.name, None, comment))
            _emit(tp, value, indent + 1, comments, out)  # type: ignore[arg-type]
        elif f.metadata.get(OVERRIDES) is not None and comments:
            target = f.metadata[OVERRIDES]
            known = ", ".join(g.name for g in dataclasses.fields(target))
            out.append(_line(indent, f.name, _scalar(value), f"{comment}; keys: {known}"))
        else:
            out.append(_line(indent, f.name, _scalar(value), comment))


def experiment_text(data: dict[str, Any], comments: bool = True, header: str = "") -> str:
    """YAML text of an experiment's plain data (``Experiment.resolved()`` or a part of it), in schema order,
    each key commented with its documentation and domain (``comments``)."""
    out = [f"# {line}" if line else "#" for line in header.splitlines()]
    _emit(Experiment, data, 0, comments, out)
    return "\n".join(out) + "\n"


def differences(exp: Experiment, base: Experiment | None = None) -> dict[str, Any]:
    """The settings of ``exp`` that differ from ``base`` (default: the defaults), as nested plain data."""
    return _diff(exp.resolved(), (base if base is not None else Experiment()).resolved())


def _diff(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in a.items():
        other = b.get(key)
        if isinstance(value, dict) and isinstance(other, dict) and value and other:
            sub = _diff(value, other)
            if sub:
                out[key] = sub
        elif value != other:
            out[key] = value
    return out


def template(exp: Experiment, origin: str) -> str:
    """``twiplab init``'s commented template: every key of ``exp`` with its value."""
    header = (
        f"twiplab experiment, from {origin}: every key with its value, documentation and domain.\n"
        "Delete what you do not change (a missing key takes its default); `twiplab config show FILE --diff`\n"
        "prints what differs from the defaults. Editors check it with experiments/experiment.schema.json."
    )
    return experiment_text(exp.resolved(), comments=True, header=header)


# -- JSON Schema --------------------------------------------------------------------------------------------


def _number_schema(tp: Any, domain: Domain | None) -> dict[str, Any]:
    if domain is not None:
        out = domain.as_json_schema()
        if tp is int and "type" in out:
            out["type"] = "integer"
        return out
    return {"type": "integer" if tp is int else "number"}


def _type_schema(tp: Any, domain: Domain | None, key: str) -> dict[str, Any]:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [_type_schema(a, domain, key) for a in get_args(tp)]
        return {"anyOf": options}
    if tp is type(None):
        return {"type": "null"}
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if tp is bool:
        return {"type": "boolean"}
    if tp in (int, float):
        return _number_schema(tp, domain)
    if tp is str:
        if key in ("controller.beta", "controller.gamma", "disturbance.tau_B", "disturbance.tau_W"):
            return {"type": "string", "maxLength": EXPRESSION_MAX_CHARS}
        return {"type": "string", "maxLength": STRING_MAX_CHARS}
    if origin is tuple:
        args = get_args(tp)
        if args and args[-1] is Ellipsis:
            return {"type": "array", "items": _type_schema(args[0], domain, key), "maxItems": LIST_MAX_ITEMS}
        items = [_type_schema(a, domain, key) for a in args]
        out: dict[str, Any] = {"type": "array", "minItems": len(args), "maxItems": len(args)}
        if all(i == items[0] for i in items):
            out["items"] = items[0]
        else:
            out["prefixItems"] = items
        return out
    if origin is dict:
        return {"type": "object"}
    if dataclasses.is_dataclass(tp):
        return _object_schema(tp, key)  # type: ignore[arg-type]
    raise TypeError(f"no JSON Schema for {tp!r} at {key}")


def _object_schema(cls: type, prefix: str) -> dict[str, Any]:
    hints = get_type_hints(cls)
    props: dict[str, Any] = {}
    required = []
    for f in _settings(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        target = f.metadata.get(OVERRIDES)
        if target is not None:
            prop = _object_schema(target, key)
        else:
            prop = _type_schema(hints[f.name], field_domain(cls, f), key)
        doc = _describe(cls, f, hints[f.name])
        if doc:
            prop = {"description": doc, **prop}
        if f.default is not dataclasses.MISSING:
            prop["default"] = dump_dataclass(f.default)
        elif f.default_factory is dataclasses.MISSING:
            required.append(f.name)
        if key == "name":
            prop.update(
                {
                    "maxLength": NAME_MAX_CHARS,
                    "minLength": 1,
                    "pattern": r"^[^./\\\u0000-\u001f][^/\\\u0000-\u001f]*$",
                }
            )
            prop["not"] = {"pattern": r"\.\."}
        if key == "description":
            prop["maxLength"] = TEXT_MAX_CHARS
        props[f.name] = prop
    out: dict[str, Any] = {"type": "object", "additionalProperties": False, "properties": props}
    if required:
        out["required"] = required
    doc = (cls.__doc__ or "").strip().split("\n")[0]
    if doc:
        out = {"description": doc, **out}
    return out


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of an experiment file, generated from the schema."""
    body = _object_schema(Experiment, "")
    body["required"] = ["controller"]
    body["properties"]["controller"]["required"] = ["type"]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "twiplab experiment",
        **body,
    }


def json_schema_text() -> str:
    return json.dumps(json_schema(), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write (or --check) experiments/experiment.schema.json.")
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if the file is out of date")
    args = ap.parse_args(argv)
    text = json_schema_text()
    current = SCHEMA_PATH.read_text(encoding="utf-8") if SCHEMA_PATH.exists() else ""
    if args.check:
        if current != text:
            print(
                f"{SCHEMA_PATH.name} is out of date: run python -m twiplab.config.template", file=sys.stderr
            )
            return 1
        return 0
    if current != text:
        SCHEMA_PATH.write_text(text, encoding="utf-8")
        print(f"wrote {SCHEMA_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
