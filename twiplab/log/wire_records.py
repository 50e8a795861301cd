"""Log schemas of the wire messages: one :class:`~twiplab.log.schema.RecordSpec` per protocol message.

Built from the protocol definition (``protocols/twip.toml`` through :mod:`twiplab.protocol`); the protocol
package itself knows nothing of logs.

The records hold the RAW wire values (so a log replays bit-exactly); each field is named with its raw
unit (``battery_voltage_mV``) and its doc states the scale to the physical value. The frame's sequence
number belongs in the MCAP message's own ``sequence`` field.
"""

from __future__ import annotations

from enum import IntFlag
from functools import cache

from twiplab import protocol
from twiplab.log.schema import FieldSpec, RecordSpec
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


def record_spec(info: MessageInfo) -> RecordSpec:
    """The record spec of one message: topic ``/wire/<snake_case_name>``, fields in wire order."""
    return RecordSpec(
        name=info.name,
        topic=TOPIC_PREFIX + info.snake_name,
        fields=tuple(FieldSpec(f.name, f.type, f.raw_unit, _field_doc(f)) for f in info.fields),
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
