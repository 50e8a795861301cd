"""Log schemas of the wire messages: one :class:`~twiplab.log.schema.RecordSpec` per protocol message.

Built from the protocol definition (``protocols/twip.toml`` through :mod:`twiplab.protocol`); the protocol
package itself knows nothing of logs.

The records hold the RAW wire values (so a log replays bit-exactly); each field is named with its raw
unit (``battery_voltage_mV``) and its doc states the scale to the physical value. The frame's sequence
number belongs in the MCAP message's own ``sequence`` field. Enum fields are protobuf enums (declared in
the message: ``twiplab.wire.Telemetry.Mode``); flag sets stay fixed-width integers with their bit names in
the field comment.
"""

from __future__ import annotations

import re
from enum import IntFlag
from functools import cache

from twiplab import protocol
from twiplab.log.schema import ENUM_MAX, EnumSpec, FieldSpec, RecordSpec
from twiplab.protocol import MESSAGE_INFOS, FieldInfo, Message, MessageInfo

LOG_PACKAGE = "twiplab.wire"
TOPIC_PREFIX = "/wire/"


def enum_names(enum: str) -> str:
    """The values of a protocol enum (``0 DISARMED, 1 ARMED, ...``) or the bits of a flag set
    (``bit 0x0001 ARMED, ...``), as the schema comment states them for viewers that show comments."""
    cls = getattr(protocol, enum)
    if issubclass(cls, IntFlag):
        return ", ".join(f"bit 0x{int(m):04X} {m.name}" for m in cls)
    return ", ".join(f"{int(m)} {m.name}" for m in cls)


def _field_doc(f: FieldInfo) -> str:
    doc = f.doc
    if f.enum:
        doc += f" ({f.enum}: {enum_names(f.enum)})"
    if f.scale != 1:
        doc += f"; raw wire value, {f.physical_name} [{f.unit}] = raw x {f.scale!r}"
    return doc


def _screaming(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).upper()


@cache
def enum_spec(enum: str) -> EnumSpec | None:
    """The protobuf enum of a protocol enum (None for a flag set, or values beyond one varint byte: such a
    field stays a fixed-width integer, its names in the comment). Proto3 wants a zero value: an enum
    without one gets ``<ENUM>_UNSPECIFIED = 0``."""
    cls = getattr(protocol, enum)
    if issubclass(cls, IntFlag):
        return None
    values = tuple((str(m.name), int(m)) for m in cls)
    if any(not 0 <= v <= ENUM_MAX for _, v in values):
        return None
    if all(v != 0 for _, v in values):
        values = ((f"{_screaming(enum)}_UNSPECIFIED", 0), *values)
    return EnumSpec(enum, values)


def record_spec(info: MessageInfo) -> RecordSpec:
    """The record spec of one message: topic ``/wire/<snake_case_name>``, fields in wire order."""
    return RecordSpec(
        name=info.name,
        topic=TOPIC_PREFIX + info.snake_name,
        fields=tuple(
            FieldSpec(f.name, f.type, f.raw_unit, _field_doc(f), enum_spec(f.enum) if f.enum else None)
            for f in info.fields
        ),
        doc=f"{info.doc} Wire message 0x{info.msg_id:02X} ({info.direction}), raw values.",
        package=LOG_PACKAGE,
    )


@cache
def log_record_specs() -> tuple[RecordSpec, ...]:
    """One :class:`RecordSpec` per message, in message-id order."""
    return tuple(record_spec(info) for info in MESSAGE_INFOS)


def to_log_values(message: Message) -> tuple[int | float, ...]:
    """The values of ``message`` in its record spec's field order (the raw wire values)."""
    return tuple(message)
