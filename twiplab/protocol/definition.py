"""Load and validate ``protocols/twip.toml``, the one definition of the wire protocol.

This module is used at generation time (``python -m twiplab.protocol.generate``) and by the tests; the
runtime codec only needs the generated ``_generated.py``. Everything that is *derived* from the
definition (attribute names, struct formats, payload offsets, CRC_EXTRA, the protocol hash, the CAN
part layout) is computed here, once, so every generated artefact agrees.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .crc import crc32

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFINITION_PATH = REPO_ROOT / "protocols" / "twip.toml"

HEADER_LEN = 3  # version, message id, sequence number
CRC_LEN = 4  # CRC-32, little-endian
CAN_DATA_LEN = 8  # classic CAN
CAN_PART_PAYLOAD_LEN = CAN_DATA_LEN - 1  # byte 0 of every CAN frame is the sequence number

# type name -> (struct code, size, minimum, maximum); f32 range is +-FLT_MAX
FLT_MAX = 3.4028234663852886e38
WIRE_TYPES: dict[str, tuple[str, int, float, float]] = {
    "u8": ("B", 1, 0, 0xFF),
    "u16": ("H", 2, 0, 0xFFFF),
    "u32": ("I", 4, 0, 0xFFFFFFFF),
    "i8": ("b", 1, -0x80, 0x7F),
    "i16": ("h", 2, -0x8000, 0x7FFF),
    "i32": ("i", 4, -0x80000000, 0x7FFFFFFF),
    "f32": ("f", 4, -FLT_MAX, FLT_MAX),
}
C_TYPES = {
    "u8": "uint8_t",
    "u16": "uint16_t",
    "u32": "uint32_t",
    "i8": "int8_t",
    "i16": "int16_t",
    "i32": "int32_t",
    "f32": "float",
}
DIRECTIONS = ("device_to_host", "host_to_device")

_CAMEL = re.compile(r"^[A-Z][A-Za-z0-9]*$")
_SNAKE = re.compile(r"^[a-z][a-z0-9_]*$")
_UNIT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_CONST = re.compile(r"^[A-Z][A-Z0-9_]*$")


class DefinitionError(ValueError):
    """The definition file is inconsistent; the message says where."""


def snake_case(name: str) -> str:
    """``DeviceInfo`` -> ``device_info``."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def unit_suffixed(base: str, unit: str) -> str:
    return f"{base}_{unit}" if unit else base


SEVERITIES = ("info", "warning", "error")


@dataclass(frozen=True)
class EnumValue:
    name: str
    value: int
    doc: str
    severity: str | None = None  # one of SEVERITIES, for enums whose values carry one (EventCode)


@dataclass(frozen=True)
class EnumDef:
    name: str
    kind: str  # "enum" or "flags"
    doc: str
    values: tuple[EnumValue, ...]

    @property
    def has_severity(self) -> bool:
        return any(v.severity is not None for v in self.values)


WRITABLE = ("never", "disarmed", "always")  # ParamDef.writable; the C table's TWIP_PARAM_WRITABLE_* (0, 1, 2)


@dataclass(frozen=True)
class ParamDef:
    """One device parameter. Only ``id`` and ``name`` enter the protocol hash: the domain (default,
    min..max, allowed values, integer) and when it is writable are the device's policy, stated in the
    definition so the firmware's table, the Python table and the spec agree, but changing them does not
    make old and new peers refuse each other."""

    id: int
    base_name: str
    unit: str
    default: float
    minimum: float  # every parameter has a domain: min..max, or the range of its allowed values
    maximum: float
    allowed: tuple[float, ...]  # empty: any value in minimum..maximum
    integer: bool
    writable: str  # one of WRITABLE
    doc: str

    @property
    def name(self) -> str:
        return unit_suffixed(self.base_name, self.unit)


@dataclass(frozen=True)
class FieldDef:
    base_name: str
    type: str
    unit: str  # physical unit
    raw_unit: str
    scale: float
    enum: str | None
    doc: str
    offset: int  # byte offset in the payload

    @property
    def name(self) -> str:
        """Attribute / C member / log field name: base name with the raw unit."""
        return unit_suffixed(self.base_name, self.raw_unit)

    @property
    def physical_name(self) -> str:
        """Key in ``physical()``: base name with the physical unit."""
        return unit_suffixed(self.base_name, self.unit)

    @property
    def struct_code(self) -> str:
        return WIRE_TYPES[self.type][0]

    @property
    def size(self) -> int:
        return WIRE_TYPES[self.type][1]

    @property
    def minimum(self) -> float:
        return WIRE_TYPES[self.type][2]

    @property
    def maximum(self) -> float:
        return WIRE_TYPES[self.type][3]

    @property
    def is_float(self) -> bool:
        return self.type == "f32"

    @property
    def is_signed(self) -> bool:
        return self.type.startswith("i") or self.type == "f32"

    @property
    def c_type(self) -> str:
        return C_TYPES[self.type]


@dataclass(frozen=True)
class CanPart:
    index: int
    can_id: int
    offset: int  # payload byte offset of the part's first field
    length: int  # payload bytes carried (CAN DLC = length + 1)
    fields: tuple[FieldDef, ...]


@dataclass(frozen=True)
class MessageDef:
    name: str
    id: int
    direction: str
    can_id: int
    doc: str
    fields: tuple[FieldDef, ...]
    frozen: bool
    pinned_crc_extra: int | None

    @property
    def snake_name(self) -> str:
        return snake_case(self.name)

    @property
    def payload_len(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def struct_format(self) -> str:
        return "<" + "".join(f.struct_code for f in self.fields)

    @property
    def layout_string(self) -> str:
        """The ASCII string CRC_EXTRA is computed from: ``"Name type field type field ..."``."""
        return "".join([f"{self.name} ", *(f"{f.type} {f.name} " for f in self.fields)])

    @property
    def crc_extra(self) -> int:
        return crc_extra_of(self.layout_string)

    @property
    def can_parts(self) -> tuple[CanPart, ...]:
        parts: list[CanPart] = []
        current: list[FieldDef] = []
        used = 0
        start = 0
        for f in self.fields:
            if used + f.size > CAN_PART_PAYLOAD_LEN:
                parts.append(CanPart(len(parts), self.can_id + len(parts), start, used, tuple(current)))
                start += used
                current, used = [], 0
            current.append(f)
            used += f.size
        parts.append(CanPart(len(parts), self.can_id + len(parts), start, used, tuple(current)))
        return tuple(parts)


def crc_extra_of(layout: str) -> int:
    """CRC_EXTRA: CRC-32 of the layout string, its four bytes XOR-folded into one."""
    c = crc32(layout.encode("ascii"))
    return (c ^ (c >> 8) ^ (c >> 16) ^ (c >> 24)) & 0xFF


@dataclass(frozen=True)
class Definition:
    name: str
    version: int
    max_payload_len: int
    can_bitrate: int
    enums: tuple[EnumDef, ...]
    params: tuple[ParamDef, ...]
    messages: tuple[MessageDef, ...]  # sorted by id

    @property
    def max_frame_len(self) -> int:
        """Longest frame before COBS: header + payload + CRC."""
        return HEADER_LEN + self.max_payload_len + CRC_LEN

    @property
    def max_encoded_len(self) -> int:
        """Longest COBS-encoded frame, without the 0x00 delimiter (one code byte per 254 bytes)."""
        return self.max_frame_len + 1 + self.max_frame_len // 254

    def enum(self, name: str) -> EnumDef:
        for e in self.enums:
            if e.name == name:
                return e
        raise KeyError(name)

    def message(self, name: str) -> MessageDef:
        for m in self.messages:
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def hash_string(self) -> str:
        """The canonical text the protocol hash is taken over (see protocols/README.md)."""
        lines = [f"{self.name} {self.version}"]
        for m in self.messages:
            fields = ", ".join(f"{f.type} {f.name}" for f in m.fields)
            lines.append(f"message {m.id} {m.name}: {fields}")
        for p in sorted(self.params, key=lambda p: p.id):
            lines.append(f"param {p.id} {p.name}")
        return "\n".join(lines) + "\n"

    @property
    def protocol_hash(self) -> int:
        """First four bytes of SHA-256 of :attr:`hash_string`, read as a big-endian u32."""
        return int.from_bytes(hashlib.sha256(self.hash_string.encode("ascii")).digest()[:4], "big")


def _require(table: dict[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise DefinitionError(f"{where}: missing key {key!r}")
    return table[key]


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise DefinitionError(f"{where}: unknown keys {sorted(unknown)}")


def _load_enum(raw: dict[str, Any]) -> EnumDef:
    name = _require(raw, "name", "enum")
    where = f"enum {name}"
    _check_keys(raw, {"name", "kind", "doc", "values"}, where)
    if not _CAMEL.match(name):
        raise DefinitionError(f"{where}: name must be CamelCase")
    kind = raw.get("kind", "enum")
    if kind not in ("enum", "flags"):
        raise DefinitionError(f"{where}: kind must be 'enum' or 'flags'")
    values = []
    seen: set[int] = set()
    for v in _require(raw, "values", where):
        _check_keys(v, {"name", "value", "doc", "severity"}, where)
        vname, value = _require(v, "name", where), _require(v, "value", where)
        severity = v.get("severity")
        if severity is not None and severity not in SEVERITIES:
            raise DefinitionError(f"{where}: severity of {vname} must be one of {', '.join(SEVERITIES)}")
        if not _CONST.match(vname):
            raise DefinitionError(f"{where}: value name {vname!r} must be UPPER_CASE")
        if value in seen:
            raise DefinitionError(f"{where}: duplicate value {value}")
        if kind == "flags" and (value <= 0 or value & (value - 1)):
            raise DefinitionError(f"{where}: flag {vname} must be a single bit")
        seen.add(value)
        values.append(EnumValue(vname, int(value), v.get("doc", ""), severity))
    if any(v.severity is None for v in values) and any(v.severity is not None for v in values):
        raise DefinitionError(f"{where}: give every value a severity, or none")
    return EnumDef(name, kind, raw.get("doc", ""), tuple(values))


def _load_param(raw: dict[str, Any]) -> ParamDef:
    pid = _require(raw, "id", "param")
    where = f"param {pid}"
    _check_keys(
        raw, {"id", "name", "unit", "default", "min", "max", "allowed", "integer", "writable", "doc"}, where
    )
    base = _require(raw, "name", where)
    if not _SNAKE.match(base):
        raise DefinitionError(f"{where}: name must be snake_case")
    unit = raw.get("unit", "")
    if unit and not _UNIT.match(unit):
        raise DefinitionError(f"{where}: unit {unit!r} is not an identifier-safe token")
    if not 0 < pid < 0xFFFF:
        raise DefinitionError(f"{where}: id must be 1..65534 (65535 means 'all')")
    writable = _require(raw, "writable", where)
    if writable not in WRITABLE:
        raise DefinitionError(f"{where}: writable must be one of {', '.join(WRITABLE)}")
    numbers = [raw[k] for k in ("default", "min", "max") if k in raw] + list(raw.get("allowed", ()))
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in numbers):
        raise DefinitionError(f"{where}: default, min, max and allowed must be finite numbers")
    allowed = tuple(float(a) for a in raw.get("allowed", ()))
    if not allowed and not ("min" in raw and "max" in raw):
        raise DefinitionError(f"{where}: every parameter needs a domain: min and max, or allowed values")
    if len(set(allowed)) != len(allowed):
        raise DefinitionError(f"{where}: duplicate allowed value")
    minimum = float(raw.get("min", min(allowed, default=0.0)))
    maximum = float(raw.get("max", max(allowed, default=0.0)))
    default = float(_require(raw, "default", where))
    integer = raw.get("integer", False)
    if not isinstance(integer, bool):
        raise DefinitionError(f"{where}: integer must be true or false")
    if not minimum <= default <= maximum:
        raise DefinitionError(f"{where}: default outside min..max")
    if any(not minimum <= a <= maximum for a in allowed):
        raise DefinitionError(f"{where}: an allowed value lies outside min..max")
    if allowed and default not in allowed:
        raise DefinitionError(f"{where}: default not in allowed")
    if integer:
        if any(not v.is_integer() for v in (minimum, maximum, default, *allowed)):
            raise DefinitionError(f"{where}: an integer parameter's default, min, max and allowed are whole")
        if not (minimum >= -(2**24) and maximum <= 2**24):
            # the firmware's whole-number test casts to int32, and every integer up to 2**24 is an exact f32
            raise DefinitionError(f"{where}: an integer parameter's range must lie within +-2**24")
    return ParamDef(
        id=int(pid),
        base_name=base,
        unit=unit,
        default=default,
        minimum=minimum,
        maximum=maximum,
        allowed=allowed,
        integer=integer,
        writable=writable,
        doc=_require(raw, "doc", where),
    )


def _load_field(raw: dict[str, Any], offset: int, where: str, enums: dict[str, EnumDef]) -> FieldDef:
    _check_keys(raw, {"name", "type", "unit", "raw_unit", "scale", "enum", "doc"}, where)
    base = _require(raw, "name", where)
    where = f"{where}.{base}"
    if not _SNAKE.match(base):
        raise DefinitionError(f"{where}: name must be snake_case")
    ftype = _require(raw, "type", where)
    if ftype not in WIRE_TYPES:
        raise DefinitionError(f"{where}: unknown type {ftype!r}; use one of {sorted(WIRE_TYPES)}")
    scale = float(raw.get("scale", 1))
    if not (math.isfinite(scale) and scale > 0):
        raise DefinitionError(f"{where}: scale must be a positive number")
    unit = raw.get("unit", "")
    if scale != 1 and "raw_unit" not in raw:
        raise DefinitionError(f"{where}: a scaled field needs raw_unit (the unit of the wire integer)")
    raw_unit = raw.get("raw_unit", unit)
    for u in (unit, raw_unit):
        if u and not _UNIT.match(u):
            raise DefinitionError(f"{where}: unit {u!r} is not an identifier-safe token")
    if scale != 1 and ftype == "f32":
        raise DefinitionError(f"{where}: f32 fields are not scaled")
    enum = raw.get("enum")
    if enum is not None:
        if enum not in enums:
            raise DefinitionError(f"{where}: unknown enum {enum!r}")
        if ftype.startswith("f") or scale != 1:
            raise DefinitionError(f"{where}: an enum field must be an unscaled integer")
        lo, hi = WIRE_TYPES[ftype][2], WIRE_TYPES[ftype][3]
        for v in enums[enum].values:
            if not lo <= v.value <= hi:
                raise DefinitionError(f"{where}: enum value {v.name} does not fit {ftype}")
    doc = raw.get("doc", "")
    if not doc:
        raise DefinitionError(f"{where}: every field needs a one-line doc")
    return FieldDef(base, ftype, unit, raw_unit, scale, enum, doc, offset)


def _load_message(raw: dict[str, Any], enums: dict[str, EnumDef]) -> MessageDef:
    name = _require(raw, "name", "message")
    where = f"message {name}"
    _check_keys(raw, {"name", "id", "direction", "can_id", "doc", "fields", "frozen", "crc_extra"}, where)
    if not _CAMEL.match(name):
        raise DefinitionError(f"{where}: name must be CamelCase")
    mid = int(_require(raw, "id", where))
    if not 0 <= mid <= 0xFF:
        raise DefinitionError(f"{where}: id must fit a u8")
    direction = _require(raw, "direction", where)
    if direction not in DIRECTIONS:
        raise DefinitionError(f"{where}: direction must be one of {DIRECTIONS}")
    fields: list[FieldDef] = []
    offset = 0
    for f in _require(raw, "fields", where):
        fd = _load_field(f, offset, where, enums)
        if any(o.name == fd.name or o.base_name == fd.base_name for o in fields):
            raise DefinitionError(f"{where}: duplicate field {fd.base_name}")
        fields.append(fd)
        offset += fd.size
    if not fields:
        raise DefinitionError(f"{where}: a message needs at least one field")
    frozen = bool(raw.get("frozen", False))
    pinned = raw.get("crc_extra")
    if frozen and pinned is None:
        raise DefinitionError(f"{where}: a frozen message pins its crc_extra")
    msg = MessageDef(
        name=name,
        id=mid,
        direction=direction,
        can_id=int(_require(raw, "can_id", where)),
        doc=_require(raw, "doc", where),
        fields=tuple(fields),
        frozen=frozen,
        pinned_crc_extra=None if pinned is None else int(pinned),
    )
    if pinned is not None and msg.crc_extra != pinned:
        raise DefinitionError(
            f"{where}: layout changed (CRC_EXTRA 0x{msg.crc_extra:02X}, pinned 0x{pinned:02X}). "
            + ("Frozen messages must never change: add a new message instead." if frozen else "")
        )
    return msg


def load_definition(path: Path = DEFINITION_PATH) -> Definition:
    """Parse and validate the definition; raises :class:`DefinitionError` on any inconsistency."""
    with open(path, "rb") as fh:
        raw = tomllib.load(fh)
    _check_keys(raw, {"protocol", "enum", "param", "message"}, str(path))
    proto = _require(raw, "protocol", str(path))
    _check_keys(proto, {"name", "version", "max_payload_len", "can_bitrate"}, "protocol")
    enums = tuple(_load_enum(e) for e in raw.get("enum", ()))
    enum_map = {e.name: e for e in enums}
    if len(enum_map) != len(enums):
        raise DefinitionError("duplicate enum name")
    params = tuple(_load_param(p) for p in raw.get("param", ()))
    if len({p.id for p in params}) != len(params) or len({p.name for p in params}) != len(params):
        raise DefinitionError("duplicate parameter id or name")
    messages = tuple(sorted((_load_message(m, enum_map) for m in raw.get("message", ())), key=lambda m: m.id))
    definition = Definition(
        name=_require(proto, "name", "protocol"),
        version=int(_require(proto, "version", "protocol")),
        max_payload_len=int(_require(proto, "max_payload_len", "protocol")),
        can_bitrate=int(proto.get("can_bitrate", 1_000_000)),
        enums=enums,
        params=params,
        messages=messages,
    )
    _validate(definition)
    return definition


def _validate(d: Definition) -> None:
    if not 0 < d.version <= 0xFF:
        raise DefinitionError("protocol.version must fit a u8")
    if d.max_frame_len >= 254:
        # The fast Python COBS decoder and the spec rely on a frame fitting in one COBS block.
        raise DefinitionError("max_payload_len too large: a frame must fit one COBS block (< 254 bytes)")
    names, ids = set(), set()
    can_ids: dict[int, str] = {}
    for m in d.messages:
        if m.name in names or m.id in ids:
            raise DefinitionError(f"message {m.name}: duplicate name or id")
        names.add(m.name)
        ids.add(m.id)
        if m.payload_len > d.max_payload_len:
            raise DefinitionError(f"message {m.name}: payload {m.payload_len} > max_payload_len")
        for part in m.can_parts:
            if not 0 <= part.can_id <= 0x7FF:
                raise DefinitionError(f"message {m.name}: CAN id 0x{part.can_id:X} is not 11-bit")
            if part.can_id in can_ids:
                raise DefinitionError(
                    f"message {m.name}: CAN id 0x{part.can_id:X} already used by {can_ids[part.can_id]}"
                )
            can_ids[part.can_id] = m.name
