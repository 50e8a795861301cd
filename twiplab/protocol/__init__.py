"""The TWIP wire protocol between the host and the STM32 board (serial COBS framing and classic CAN).

Everything here is generated from, or driven by, ``protocols/twip.toml``; the spec is
``protocols/README.md``. This package imports nothing else of twiplab. Typical use::

    from twiplab import protocol

    wire = protocol.encode_frame(
        protocol.Command.from_physical(duty_left_pct=12.5, duty_right_pct=12.5,
                                       mode=protocol.Mode.ARMED, telemetry_seq_echo=41), seq=7)
    decoder = protocol.StreamDecoder()
    for item in decoder.feed(serial_port.read(4096)):
        if isinstance(item.message, protocol.Telemetry):
            ...

A whole recorded stream decodes at once into numpy arrays with
:func:`twiplab.protocol.bulk.decode_stream_bulk` (not imported here, so the package stays light).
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
    PARAM_BY_ID,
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
    "PARAM_BY_ID",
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
