"""The TWIP wire protocol between the host and the STM32 board (serial COBS framing and classic CAN).

Everything here is generated from, or driven by, ``protocols/twip.toml``; the spec is
``protocols/README.md``. Typical use::

    from twiplab import protocol as p

    wire = p.encode_frame(p.Command.from_physical(duty_left_pct=12.5, duty_right_pct=12.5,
                                                  mode=p.Mode.ARMED, telemetry_seq_echo=41), seq=7)
    decoder = p.StreamDecoder()
    for item in decoder.feed(serial_port.read(4096)):
        if isinstance(item.message, p.Telemetry):
            ...
"""

from . import can
from ._generated import (
    CAN_BITRATE,
    CRC_LEN,
    EVENT_CODE_SEVERITY,
    HEADER_LEN,
    MAX_ENCODED_LEN,
    MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN,
    MESSAGE_INFOS,
    PARAM_ALL,
    PARAMS,
    PROTOCOL_HASH,
    PROTOCOL_HASH_STRING,
    PROTOCOL_VERSION,
    Command,
    DeviceControl,
    DeviceInfo,
    Event,
    EventCode,
    Handshake,
    Heartbeat,
    HilActuation,
    HilSensors,
    HostHello,
    Message,
    Mode,
    Param,
    ParamGet,
    ParamSet,
    ParamStatus,
    ParamValue,
    ResetCause,
    StatusFlags,
    Telemetry,
)
from .codec import (
    Decoded,
    DecoderStats,
    FrameError,
    StreamDecoder,
    decode_frame,
    encode_frame,
    frame_crc,
    message_info,
)
from .handshake import device_accepts_arming, hash_mismatch_message, host_hello
from .info import DEVICE_TO_HOST, HOST_TO_DEVICE, CanPartInfo, FieldInfo, MessageInfo, ParamInfo

__all__ = [
    "CAN_BITRATE",
    "CRC_LEN",
    "DEVICE_TO_HOST",
    "EVENT_CODE_SEVERITY",
    "HEADER_LEN",
    "HOST_TO_DEVICE",
    "MAX_ENCODED_LEN",
    "MAX_FRAME_LEN",
    "MAX_PAYLOAD_LEN",
    "MESSAGE_INFOS",
    "PARAMS",
    "PARAM_ALL",
    "PROTOCOL_HASH",
    "PROTOCOL_HASH_STRING",
    "PROTOCOL_VERSION",
    "CanPartInfo",
    "Command",
    "Decoded",
    "DecoderStats",
    "DeviceControl",
    "DeviceInfo",
    "Event",
    "EventCode",
    "FieldInfo",
    "FrameError",
    "Handshake",
    "Heartbeat",
    "HilActuation",
    "HilSensors",
    "HostHello",
    "Message",
    "MessageInfo",
    "Mode",
    "Param",
    "ParamGet",
    "ParamInfo",
    "ParamSet",
    "ParamStatus",
    "ParamValue",
    "ResetCause",
    "StatusFlags",
    "StreamDecoder",
    "Telemetry",
    "can",
    "decode_frame",
    "device_accepts_arming",
    "encode_frame",
    "frame_crc",
    "hash_mismatch_message",
    "host_hello",
    "message_info",
]
