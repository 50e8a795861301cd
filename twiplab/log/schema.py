"""Typed log records and their protobuf schemas, built from one declarative table.

Every typed MCAP channel twiplab writes is described by a :class:`RecordSpec`: a name, the topic it is
logged on, and its fields with type, unit and meaning. From that one description this module builds

* the protobuf ``FileDescriptorSet`` stored as the channel's MCAP schema (encoding ``protobuf``), so the
  Rerun viewer, Foxglove and PlotJuggler show every field by name;
* a fast encoder: records whose fields are all fixed-size scalars are encoded with one ``struct.pack``
  into valid protobuf wire format (fixed-width wire types, every field present), bit-compatible with
  what the protobuf runtime parses;
* a decoder that turns a message back into a ``dict`` (fast path for our own fixed-layout records,
  the protobuf runtime for anything else).

The wire-protocol messages (``twiplab.protocol``) are described by the same kind of table, generated
from ``protocols/twip.toml``, so their log schemas come from that definition too.

Scalar type names follow the wire protocol: ``f64 f32 i64 i32 i16 i8 u64 u32 u16 u8 bool``, plus the
variable-length ``string`` and ``bytes``. Integers narrower than 32 bits are logged as (s)fixed32; the
field comment keeps the original type and unit.

An unsigned integer field can name an :class:`EnumSpec`: it is then a real protobuf ``enum`` (declared inside
the record's message, so viewers show value names). Every declared value is in 0..127, so a value is one
varint byte and the record keeps its fixed layout; a value the enum does not declare is still logged as it
is (proto3 enums are open): one of 128 or more takes a longer varint, and that message is encoded in the
general protobuf layout, which every reader decodes (twiplab's own in the slower general path).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from google.protobuf import descriptor_pb2
    from google.protobuf.message import Message

# FieldDescriptorProto.Type and .Label numbers (descriptor.proto; stable): the protobuf runtime is imported
# only where a descriptor is built or parsed, so the field tables cost no start-up time
_T_DOUBLE, _T_FLOAT, _T_FIXED64, _T_FIXED32, _T_BOOL, _T_STRING, _T_BYTES = 1, 2, 6, 7, 8, 9, 12
_T_ENUM, _T_SFIXED32, _T_SFIXED64 = 14, 15, 16
_LABEL_OPTIONAL = 1

# name -> (protobuf type, struct code, wire type); struct code None = variable length
_SCALARS: dict[str, tuple[int, str | None, int]] = {
    "f64": (_T_DOUBLE, "d", 1),
    "f32": (_T_FLOAT, "f", 5),
    "i64": (_T_SFIXED64, "q", 1),
    "u64": (_T_FIXED64, "Q", 1),
    "i32": (_T_SFIXED32, "i", 5),
    "i16": (_T_SFIXED32, "i", 5),
    "i8": (_T_SFIXED32, "i", 5),
    "u32": (_T_FIXED32, "I", 5),
    "u16": (_T_FIXED32, "I", 5),
    "u8": (_T_FIXED32, "I", 5),
    "bool": (_T_BOOL, "?", 0),  # varint; 0/1 is one byte
    "string": (_T_STRING, None, 2),
    "bytes": (_T_BYTES, None, 2),
}

_NUMPY_CODES = {"d": "<f8", "f": "<f4", "q": "<i8", "Q": "<u8", "i": "<i4", "I": "<u4", "?": "?"}


_ENUM_TYPES = ("u8", "u16", "u32")  # unsigned, so a value is never a 10-byte negative varint
ENUM_MAX = 127  # the largest value of one varint byte


@dataclass(frozen=True)
class EnumSpec:
    """A protobuf enum: its name (CamelCase) and its values as (NAME, number) pairs, 0 among them (proto3
    wants a zero value first) and every number in 0..127 (one varint byte)."""

    name: str
    values: tuple[tuple[str, int], ...]

    def __post_init__(self) -> None:
        numbers = [v for _, v in self.values]
        names = [n for n, _ in self.values]
        if 0 not in numbers:
            raise ValueError(f"enum {self.name}: proto3 needs a value 0")
        if len(set(numbers)) != len(numbers) or len(set(names)) != len(names):
            raise ValueError(f"enum {self.name}: a value or a name is declared twice")
        bad = [f"{n} = {v}" for n, v in self.values if not 0 <= v <= ENUM_MAX]
        if bad:
            raise ValueError(f"enum {self.name}: {', '.join(bad)} outside 0..{ENUM_MAX} (one varint byte)")

    def names(self) -> dict[int, str]:
        return {v: n for n, v in self.values}


@dataclass(frozen=True)
class FieldSpec:
    """One field of a record: ``name`` (snake_case with the unit as suffix where it has one)."""

    name: str
    type: str
    unit: str = ""
    doc: str = ""
    enum: EnumSpec | None = None  # a protobuf enum (unsigned integers only)

    def __post_init__(self) -> None:
        if self.type not in _SCALARS:
            raise ValueError(f"field {self.name!r}: unknown type {self.type!r}")
        if self.enum is not None and self.type not in _ENUM_TYPES:
            raise ValueError(f"field {self.name!r}: an enum must be one of {', '.join(_ENUM_TYPES)}")


@dataclass(frozen=True)
class RecordSpec:
    """A record type logged on one topic."""

    name: str  # protobuf message name, CamelCase
    topic: str  # MCAP topic, e.g. "/twip/state"
    fields: tuple[FieldSpec, ...]
    doc: str = ""
    package: str = "twiplab"

    @property
    def full_name(self) -> str:
        return f"{self.package}.{self.name}"

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def field(self, name: str) -> FieldSpec:
        """The field called ``name`` (its type, unit and meaning); KeyError naming the record if none."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.name} has no field {name!r}")

    def unit(self, name: str) -> str:
        """The unit of field ``name`` ("" when it has none)."""
        return self.field(name).unit

    @property
    def enums(self) -> tuple[EnumSpec, ...]:
        """The enums its fields use, each once (declared inside the message)."""
        out: dict[str, EnumSpec] = {}
        for f in self.fields:
            if f.enum is not None and out.setdefault(f.enum.name, f.enum) != f.enum:
                raise ValueError(f"{self.name}: two different enums named {f.enum.name}")
        return tuple(out.values())

    def without_enums(self) -> RecordSpec:
        """The record as logs before enums were declared wrote it: every enum field a plain fixed integer
        (its value names stay in the comment). Logs of either layout decode."""
        if not self.enums:
            return self
        return replace(self, fields=tuple(replace(f, enum=None) for f in self.fields))


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def file_descriptor_proto(spec: RecordSpec) -> descriptor_pb2.FileDescriptorProto:
    """The ``.proto`` file for one record, as a descriptor (proto3, one message, its enums inside it)."""
    from google.protobuf import descriptor_pb2

    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{spec.package.replace('.', '/')}/{spec.name}.proto",
        package=spec.package,
        syntax="proto3",
    )
    msg = fdp.message_type.add(name=spec.name)
    value_names: dict[str, str] = {}  # enum value names share the message's scope (C++ rules)
    for e in spec.enums:
        enum = msg.enum_type.add(name=e.name)
        for vname, number in sorted(e.values, key=lambda nv: nv[1]):  # the zero value first
            if value_names.setdefault(vname, e.name) != e.name:
                raise ValueError(f"{spec.name}: value {vname} in both {value_names[vname]} and {e.name}")
            enum.value.add(name=vname, number=number)
    for number, f in enumerate(spec.fields, start=1):
        if f.enum is not None:
            msg.field.add(
                name=f.name,
                number=number,
                type=_T_ENUM,
                type_name=f".{spec.full_name}.{f.enum.name}",
                label=_LABEL_OPTIONAL,
            )
        else:
            msg.field.add(name=f.name, number=number, type=_SCALARS[f.type][0], label=_LABEL_OPTIONAL)
    # Field documentation (type, unit, meaning) as source-code comments, which viewers can show.
    info = fdp.source_code_info
    for number, f in enumerate(spec.fields):
        loc = info.location.add(path=[4, 0, 2, number])
        unit = f" [{f.unit}]" if f.unit else ""
        loc.leading_comments = f" {f.type}{unit}: {f.doc}".rstrip(": ")
    if spec.doc:
        info.location.add(path=[4, 0]).leading_comments = f" {spec.doc}"
    return fdp


def schema_bytes(spec: RecordSpec) -> bytes:
    """The serialized ``FileDescriptorSet`` MCAP stores as the schema of a ``protobuf`` channel."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(file_descriptor_proto(spec))
    return fds.SerializeToString()


def message_class_from_schema(full_name: str, data: bytes) -> type[Message]:
    """A protobuf message class for ``full_name`` from a serialized ``FileDescriptorSet``."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fdp in fds.file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


_INT_MAX = {"u8": 0xFF, "u16": 0xFFFF, "u32": 0xFFFF_FFFF}


@dataclass
class RecordCodec:
    """Encoder and decoder of one record type."""

    spec: RecordSpec
    _struct: struct.Struct | None = field(init=False, default=None)
    _template: list[Any] = field(init=False, default_factory=list)
    _message_class: type[Message] | None = field(init=False, default=None)
    _enum_at: tuple[int, ...] = field(init=False, default=())  # positions of the enum fields

    def __post_init__(self) -> None:
        codes = []
        template: list[Any] = []
        self._enum_at = tuple(i for i, f in enumerate(self.spec.fields) if f.enum is not None)
        for number, f in enumerate(self.spec.fields, start=1):
            _, code, wire = _SCALARS[f.type]
            if code is None:
                break
            if f.enum is not None:  # a varint of one byte: values 0..127
                code, wire = "B", 0
            tag = _varint((number << 3) | wire)
            codes.append(f"{len(tag)}s{code}")
            template.extend((tag, None))
        else:
            self._struct = struct.Struct("<" + "".join(codes))
            self._template = template

    @property
    def fixed_layout(self) -> bool:
        return self._struct is not None

    @property
    def tags(self) -> list[bytes]:
        """The protobuf tag bytes in front of each field of a fixed-layout message, in field order."""
        return list(self._template[0::2])

    @property
    def message_class(self) -> type[Message]:
        if self._message_class is None:
            self._message_class = message_class_from_schema(self.spec.full_name, schema_bytes(self.spec))
        return self._message_class

    @property
    def numpy_dtype(self) -> Any:
        """A packed numpy structured dtype with the exact byte layout of a fixed-layout message."""
        import numpy as np

        if self._struct is None:
            raise ValueError(f"{self.spec.name} has variable-length fields")
        parts: list[tuple[str, str]] = []
        for i, f in enumerate(self.spec.fields):
            parts.append((f"_tag{i}", f"V{len(self._template[2 * i])}"))
            code = "u1" if f.enum is not None else _NUMPY_CODES[_SCALARS[f.type][1] or ""]
            parts.append((f.name, code))
        return np.dtype(parts)

    def _enum_value(self, i: int, v: Any) -> int:
        """Value ``v`` of enum field ``i``, checked against the field's integer type."""
        f = self.spec.fields[i]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _INT_MAX[f.type]:
            raise ValueError(f"{self.spec.name}.{f.name}: {v!r} is not a {f.type} value")
        return int(v)

    def _encode_general(self, values: Sequence[Any]) -> bytes:
        """A fixed-layout record with an enum value of 128 or more: that value as a longer varint, every
        other field as in the fixed layout (valid protobuf; readers take their general path for it)."""
        assert self._struct is not None
        parts = []
        for i, (f, v) in enumerate(zip(self.spec.fields, values, strict=True)):
            tag = self._template[2 * i]
            if f.enum is not None:
                parts.append(tag + _varint(self._enum_value(i, v)))
            else:
                parts.append(tag + struct.pack("<" + (_SCALARS[f.type][1] or ""), v))
        return b"".join(parts)

    def encode_columns(self, columns: Sequence[Any]) -> list[bytes]:
        """Encode many messages at once from per-field columns (arrays or lists, spec order)."""
        import numpy as np

        if self._struct is None:
            return [self.encode(row) for row in zip(*columns, strict=True)]
        n = len(columns[0])
        wide: Any = None  # rows with an enum value outside one varint byte
        given, columns = columns, list(columns)
        for i in self._enum_at:
            col = np.asarray(columns[i])
            if col.dtype.kind not in "iu":
                raise ValueError(f"{self.spec.name}.{self.spec.fields[i].name}: not integers ({col.dtype})")
            out = (col < 0) | (col > ENUM_MAX)
            if out.any():
                wide = out if wide is None else wide | out
                columns[i] = np.where(out, 0, col)
        arr = np.empty(n, dtype=self.numpy_dtype)
        for i, (f, col) in enumerate(zip(self.spec.fields, columns, strict=True)):
            arr[f"_tag{i}"] = np.void(self._template[2 * i])
            arr[f.name] = col
        raw = arr.tobytes()
        size = self._struct.size
        payloads = [raw[i : i + size] for i in range(0, n * size, size)]
        if wide is not None:
            for k in np.flatnonzero(wide).tolist():
                row = [c[k].item() if hasattr(c[k], "item") else c[k] for c in given]
                payloads[k] = self._encode_general(row)
        return payloads

    def decode_columns(self, payloads: Sequence[bytes]) -> dict[str, Any] | None:
        """Decode many fixed-layout messages at once; None if any is not in the exact layout."""
        import numpy as np

        if self._struct is None:
            return None
        size = self._struct.size
        if any(len(b) != size for b in payloads):
            return None
        arr = np.frombuffer(b"".join(payloads), dtype=self.numpy_dtype)
        for i in range(len(self.spec.fields)):
            if arr.size and not np.all(arr[f"_tag{i}"] == np.void(self._template[2 * i])):
                return None
        return {f.name: np.ascontiguousarray(arr[f.name]) for f in self.spec.fields}

    def encode(self, values: Sequence[Any]) -> bytes:
        """Encode field values given in the spec's order."""
        if self._struct is not None:
            for i in self._enum_at:
                v = values[i]
                if not (isinstance(v, int) and 0 <= v <= ENUM_MAX) or isinstance(v, bool):
                    return self._encode_general(values)
            buf = self._template[:]
            buf[1::2] = values
            return self._struct.pack(*buf)
        for i in self._enum_at:
            self._enum_value(i, values[i])
        return self.message_class(**dict(zip(self.spec.field_names, values, strict=True))).SerializeToString()

    def decode(self, data: bytes) -> dict[str, Any]:
        """Decode one message to ``{field: value}``; absent fields take their protobuf default."""
        if self._struct is not None and len(data) == self._struct.size:
            try:
                raw = self._struct.unpack(data)
            except struct.error:
                raw = None
            if raw is not None and list(raw[0::2]) == self._template[0::2]:
                return dict(zip(self.spec.field_names, raw[1::2], strict=True))
        msg = self.message_class.FromString(data)
        return {name: getattr(msg, name) for name in self.spec.field_names}
