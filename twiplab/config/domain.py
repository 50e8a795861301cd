"""Declared domains of the experiment's numbers, and the helper that declares a setting.

Every number of the schema has a :class:`Domain` next to its field (``setting(default, domain, doc)``); the
loader enforces it for files and ``--set`` alike and the frozen dataclasses check it again on construction
(so ``dataclasses.replace`` cannot bring a NaN in either). A domain is always a bounded set of finite numbers:
NaN and ±inf are never members, so a comparison with a safety limit always means what it says.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from twiplab.errors import ConfigError

DOC = "doc"
DOMAIN = "domain"
OVERRIDES = "overrides"  # a mapping field whose keys are fields of this dataclass (partial overrides)
PROVENANCE = "provenance"  # not a setting: where the experiment came from (not loaded, not dumped)


@dataclass(frozen=True)
class Domain:
    """A bounded interval of finite numbers (or integers), or a finite set of allowed values."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    choices: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low <= self.high):
            raise ValueError(f"a domain is a bounded interval, got [{self.low}, {self.high}]")

    def contains(self, value: float) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.choices:
            return value in self.choices
        if not math.isfinite(value):
            return False
        if self.integer and (not isinstance(value, int) and not float(value).is_integer()):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(_num(c) for c in self.choices)
        if self.integer:
            return f"an integer in {_num(self.low)}..{_num(self.high)}"
        lo = "(" if self.low_open else "["
        hi = ")" if self.high_open else "]"
        return f"a finite number in {lo}{_num(self.low)}, {_num(self.high)}{hi}"

    def as_json_schema(self) -> dict[str, Any]:
        """The JSON Schema keywords of this domain (for the experiment file's schema)."""
        if self.choices:
            return {"enum": list(self.choices)}
        out: dict[str, Any] = {"type": "integer" if self.integer else "number"}
        out["exclusiveMinimum" if self.low_open else "minimum"] = _json_num(self.low)
        out["exclusiveMaximum" if self.high_open else "maximum"] = _json_num(self.high)
        return out


def _num(v: float) -> str:
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return f"{v:g}"


def _json_num(v: float) -> float | int:
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v)


def between(low: float, high: float) -> Domain:
    """Finite numbers in [low, high]."""
    return Domain(low, high)


def positive(high: float) -> Domain:
    """Finite numbers in (0, high]."""
    return Domain(0.0, high, low_open=True)


def nonnegative(high: float) -> Domain:
    """Finite numbers in [0, high]."""
    return Domain(0.0, high)


def fraction_below_one() -> Domain:
    """Finite numbers in [0, 1)."""
    return Domain(0.0, 1.0, high_open=True)


def unit_interval_open_low() -> Domain:
    """Finite numbers in (0, 1]."""
    return Domain(0.0, 1.0, low_open=True)


def integer(low: int, high: int) -> Domain:
    """Integers in low..high."""
    return Domain(low, high, integer=True)


def one_of(*values: float) -> Domain:
    return Domain(min(values), max(values), choices=tuple(values))


U32 = integer(0, 2**32 - 1)
SEED = integer(0, 2**32 - 1)
DAY_S = 86_400.0
PORT = integer(1, 65535)


REQUIRED: Any = object()  # the default of a setting every experiment file must give


def setting(default: Any, domain: Domain | None = None, doc: str = "") -> Any:
    """A field of the schema with its domain (for numbers) and its documentation (the template's comment)."""
    meta: dict[str, Any] = {DOC: doc}
    if domain is not None:
        meta[DOMAIN] = domain
    if default is REQUIRED:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(cls: Any, doc: str = "") -> Any:
    """A nested section of the schema."""
    return dataclasses.field(default_factory=cls, metadata={DOC: doc or (cls.__doc__ or "").split("\n")[0]})


# Domains of the fields of dataclasses that live in the numeric core (model, motor, sensors) and are used by
# the schema as they are: declared here, beside the schema, as (domain, doc) per field name.
FOREIGN: dict[type, dict[str, tuple[Domain | None, str]]] = {}


def declare_foreign(cls: type, fields: Mapping[str, tuple[Domain | None, str]]) -> None:
    FOREIGN[cls] = dict(fields)


def field_domain(cls: type, f: dataclasses.Field) -> Domain | None:
    """The declared domain of a field (its metadata, or the table of a core dataclass)."""
    d = f.metadata.get(DOMAIN)
    if d is not None:
        return d  # type: ignore[no-any-return]
    entry = FOREIGN.get(cls, {}).get(f.name)
    return entry[0] if entry else None


def field_doc(cls: type, f: dataclasses.Field) -> str:
    doc = f.metadata.get(DOC)
    if doc:
        return str(doc)
    entry = FOREIGN.get(cls, {}).get(f.name)
    return entry[1] if entry else ""


SOURCE_UNKNOWN = "<experiment>"


def show(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (an error line never echoes a huge input)."""
    if isinstance(value, str) and len(value) > 4 * limit:
        value = value[: 4 * limit]
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _leaves(value: Any, key: str) -> list[tuple[str, Any]]:
    if isinstance(value, list | tuple):
        out: list[tuple[str, Any]] = []
        for i, v in enumerate(value):
            out.extend(_leaves(v, f"{key}[{i}]"))
        return out
    return [(key, value)]


class DomainError(ConfigError):
    """A number outside the domain declared for its key."""


def check_value(domain: Domain, value: Any, key: str, source: str = SOURCE_UNKNOWN) -> None:
    """Refuse a number (or a number in a list) outside ``domain``; strings and None pass (typed elsewhere)."""
    for k, v in _leaves(value, key):
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue
        if not domain.contains(v):
            raise DomainError(source, k, f"must be {domain.describe()}, got {show(v)}")


def check_fields(cls: type, values: Mapping[str, Any], prefix: str, source: str = SOURCE_UNKNOWN) -> None:
    """Check every field of ``cls`` present in ``values`` against its declared domain (a field without one:
    finite numbers only, so an undeclared key still never takes NaN or inf)."""
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        domain = field_domain(cls, f)
        check_value(domain if domain is not None else FINITE, values[f.name], key, source)


FINITE = between(-1e300, 1e300)
