"""Runtime description of the protocol's messages, fields and parameters (filled in by ``_generated.py``)."""

from __future__ import annotations

from typing import NamedTuple

from .quantize import quantize_f32

DEVICE_TO_HOST = "device_to_host"
HOST_TO_DEVICE = "host_to_device"


class FieldInfo(NamedTuple):
    """One payload field."""

    name: str  # attribute, C member and log field name: base name + raw unit
    physical_name: str  # key in ``physical()``: base name + physical unit
    type: str  # u8 u16 u32 i8 i16 i32 f32
    raw_unit: str
    unit: str
    scale: float  # physical = raw * scale
    enum: str | None  # name of the IntEnum/IntFlag the raw value belongs to
    offset: int  # byte offset in the payload
    doc: str


class CanPartInfo(NamedTuple):
    """One CAN frame of a message: data = [seq] + payload[offset : offset + length]."""

    can_id: int
    offset: int
    length: int


class MessageInfo(NamedTuple):
    """Everything the codecs need to know about one message."""

    name: str
    snake_name: str
    message_class: type
    msg_id: int
    direction: str  # DEVICE_TO_HOST or HOST_TO_DEVICE
    payload_format: str  # struct format of the payload, little-endian
    payload_len: int
    crc_extra: int
    can_parts: tuple[CanPartInfo, ...]
    fields: tuple[FieldInfo, ...]
    doc: str


class ParamInfo(NamedTuple):
    """One device parameter (read with ParamGet, written with ParamSet; values travel as f32).

    :meth:`accepts` and :meth:`writable_now` are the rule every device applies to a ParamSet (the C
    firmware's ``twip_param_value_allowed``, generated from the same table)."""

    id: int
    name: str  # base name + unit, e.g. watchdog_timeout_ms
    unit: str
    default: float
    minimum: float
    maximum: float
    allowed: tuple[float, ...]  # empty: any value in minimum..maximum
    integer: bool
    writable: str  # "always", "disarmed" or "never"
    doc: str

    def accepts(self, value: float) -> bool:
        """Whether ``value`` (a wire f32) lies in the domain: finite, within minimum..maximum compared in
        f32 as the firmware compares, whole for an integer parameter, one of ``allowed`` when listed."""
        value = float(value)
        if not quantize_f32(self.minimum) <= value <= quantize_f32(self.maximum):  # also refuses NaN
            return False
        if self.integer and not value.is_integer():
            return False
        return not self.allowed or any(quantize_f32(a) == value for a in self.allowed)

    def writable_now(self, armed: bool) -> bool:
        """Whether a ParamSet may change the parameter now (``disarmed``: refused while armed)."""
        return self.writable == "always" or (self.writable == "disarmed" and not armed)
