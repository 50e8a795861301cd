"""Emitter: the test vectors ``protocols/vectors/vectors.json``.

Frames as hex with their decoded values, bad frames, a byte stream and a CAN sequence with the expected
outcome of each item. They are computed here with a deliberately plain encoder (``struct`` + CRC + COBS
straight from the definition), not with the runtime codec, so the tests that compare the runtime codec
and the C codec against them are not comparing a codec with itself.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path
from typing import Any

from ..cobs import cobs_encode
from ..crc import crc32
from ..definition import CRC_LEN, FLT_MAX, Definition, FieldDef, MessageDef
from .common import GENERATED_NOTE

PATH = Path("protocols/vectors/vectors.json")


def emit(d: Definition) -> dict[Path, str]:
    return {PATH: render(d)}


def _digest_int(*key: object) -> int:
    return int.from_bytes(hashlib.sha256(repr(key).encode()).digest()[:8], "little")


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _pseudo_random_value(f: FieldDef, *key: object) -> float:
    r = _digest_int(*key, f.name)
    if f.is_float:
        bits = r & 0xFFFFFFFF
        if (bits >> 23) & 0xFF == 0xFF:  # inf/NaN are not representable in JSON
            bits &= ~(1 << 30)
        return struct.unpack("<f", bits.to_bytes(4, "little"))[0]
    lo, hi = int(f.minimum), int(f.maximum)
    return lo + r % (hi - lo + 1)


def _reference_frame(
    m: MessageDef, version: int, seq: int, payload: bytes, msg_id: int | None = None
) -> bytes:
    """Frame before COBS, built straight from the definition: header, payload, seeded CRC-32."""
    body = bytes([version, m.id if msg_id is None else msg_id, seq]) + payload
    return body + struct.pack("<I", crc32(body, crc32(bytes([m.crc_extra]))))


def _wire(frame: bytes) -> bytes:
    return cobs_encode(frame) + b"\x00"


def _message_vector(
    d: Definition, m: MessageDef, label: str, seq: int, values: list[float]
) -> dict[str, Any]:
    payload = struct.pack(m.struct_format, *values)
    frame = _reference_frame(m, d.version, seq, payload)
    can = []
    for part in m.can_parts:
        data = bytes([seq]) + payload[part.offset : part.offset + part.length]
        can.append({"id": part.can_id, "data_hex": data.hex()})
    return {
        "name": f"{m.name}/{label}",
        "message": m.name,
        "msg_id": m.id,
        "seq": seq,
        "values": {f.name: v for f, v in zip(m.fields, values, strict=True)},
        "physical": {
            f.physical_name: (v * f.scale if f.scale != 1 else v)
            for f, v in zip(m.fields, values, strict=True)
        },
        "payload_hex": payload.hex(),
        "frame_hex": frame.hex(),
        "wire_hex": _wire(frame).hex(),
        "can": can,
    }


def build_vectors(d: Definition) -> dict[str, Any]:
    messages: list[dict[str, Any]] = []
    for m in d.messages:
        fields = m.fields
        cases: list[tuple[str, int, list[float]]] = [
            ("zero", 0, [0.0 if f.is_float else 0 for f in fields]),
            ("min", 1, [-FLT_MAX if f.is_float else int(f.minimum) for f in fields]),
            ("max", 255, [FLT_MAX if f.is_float else int(f.maximum) for f in fields]),
        ]
        for k in range(2):
            seq = _digest_int(m.name, "seq", k) & 0xFF
            cases.append((f"random{k}", seq, [_pseudo_random_value(f, m.name, k) for f in fields]))
        for label, seq, values in cases:
            values = [_f32(v) if f.is_float else v for f, v in zip(fields, values, strict=True)]
            messages.append(_message_vector(d, m, label, seq, values))

    command = d.message("Command")
    telemetry = d.message("Telemetry")
    good_command = bytes.fromhex(next(v for v in messages if v["name"] == "Command/random0")["frame_hex"])
    good_telemetry = bytes.fromhex(next(v for v in messages if v["name"] == "Telemetry/random0")["frame_hex"])
    flipped = bytearray(good_telemetry)
    flipped[10] ^= 0x04
    body = good_command[:-CRC_LEN]
    unknown_id = max(set(range(256)) - {m.id for m in d.messages})
    bad_frames = [
        {
            "name": "payload bit flipped",
            "wire_hex": _wire(bytes(flipped)).hex(),
            "error": "crc",
        },
        {
            "name": "Command CRC computed without CRC_EXTRA (a peer with another definition)",
            "wire_hex": _wire(body + struct.pack("<I", crc32(body))).hex(),
            "error": "crc",
        },
        {
            "name": "Command with one extra payload byte, CRC valid",
            "wire_hex": _wire(_reference_frame(command, d.version, 9, bytes(command.payload_len + 1))).hex(),
            "error": "length",
        },
        {
            "name": "Telemetry one byte short, CRC valid",
            "wire_hex": _wire(
                _reference_frame(telemetry, d.version, 9, bytes(telemetry.payload_len - 1))
            ).hex(),
            "error": "length",
        },
        {
            "name": f"unknown message id 0x{unknown_id:02X}",
            "wire_hex": _wire(_reference_frame(command, d.version, 3, bytes(6), msg_id=unknown_id)).hex(),
            "error": "unknown_id",
        },
        {
            "name": "version byte 2, CRC valid",
            "wire_hex": _wire(_reference_frame(command, d.version + 1, 3, bytes(command.payload_len))).hex(),
            "error": "version",
        },
        {
            "name": "COBS code byte points past the end",
            "wire_hex": (b"\x09\x01\x20\x03" + b"\x00").hex(),
            "error": "framing",
        },
        {
            "name": "shorter than header + CRC",
            "wire_hex": _wire(b"\x01\x20\x05").hex(),
            "error": "framing",
        },
        {
            "name": f"{d.max_encoded_len + 1} non-zero bytes before the delimiter",
            "wire_hex": (b"\x7f" * (d.max_encoded_len + 1) + b"\x00").hex(),
            "error": "oversize",
        },
    ]
    # A stream for receivers: frames and faults back to back, fed byte by byte.
    stream_parts: list[tuple[bytes, str | None]] = [(b"\x00", None)]
    picks = ["Telemetry/random0", "Command/random1", "Heartbeat/random0"]
    for name in picks:
        stream_parts.append((bytes.fromhex(next(v for v in messages if v["name"] == name)["wire_hex"]), "ok"))
    for bad in bad_frames:
        stream_parts.append((bytes.fromhex(bad["wire_hex"]), bad["error"]))
        stream_parts.append(
            (bytes.fromhex(next(v for v in messages if v["name"] == "Event/random0")["wire_hex"]), "ok")
        )
    stream = b"".join(p for p, _ in stream_parts)
    stream_expect = [e for _, e in stream_parts if e is not None]

    # A CAN sequence for reassemblers: a good sample, a torn one (part lost), an interleaved one.
    tel0 = next(v for v in messages if v["name"] == "Telemetry/random0")
    tel1 = next(v for v in messages if v["name"] == "Telemetry/random1")
    cmd = next(v for v in messages if v["name"] == "Command/random0")
    can_stream: list[dict[str, Any]] = []
    for frame in tel0["can"]:
        can_stream.append({**frame, "expect": "pending"})
    can_stream[-1]["expect"] = "ok"
    parts1 = tel1["can"]
    can_stream.append({**parts1[0], "expect": "pending"})
    can_stream.append({**parts1[1], "expect": "pending"})
    can_stream.append({**parts1[3], "expect": "torn"})  # part 2 lost
    can_stream.append({**parts1[4], "expect": "pending"})  # rest of the torn sample: dropped silently
    can_stream.append({**cmd["can"][0], "expect": "ok"})
    for k, frame in enumerate(tel0["can"]):
        can_stream.append({**frame, "expect": "ok" if k == len(tel0["can"]) - 1 else "pending"})
        if k == 2:
            can_stream.append({**cmd["can"][0], "expect": "ok"})  # another message between parts is fine
    can_stream.append({"id": 0x7FF, "data_hex": "00", "expect": "unknown_id"})
    can_stream.append(
        {"id": cmd["can"][0]["id"], "data_hex": cmd["can"][0]["data_hex"][:-2], "expect": "length"}
    )
    can_stream.append({**tel0["can"][0], "expect": "pending"})
    can_stream.append({**tel1["can"][0], "expect": "torn"})  # a new part 0 before the sample finished
    for frame in tel1["can"][1:]:
        can_stream.append({**frame, "expect": "pending"})
    can_stream[-1]["expect"] = "ok"

    return {
        "description": (
            "TWIP wire protocol test vectors. "
            + GENERATED_NOTE
            + " Hex strings are lowercase; 'frame_hex' is "
            "the frame before COBS (header, payload, CRC), 'wire_hex' is what goes on the serial line "
            "(COBS + "
            "0x00). 'values' are the raw wire values, 'physical' = raw * scale. CAN data byte 0 is the "
            "sequence number. Float values are exactly representable as float32."
        ),
        "protocol": {
            "name": d.name,
            "version": d.version,
            "hash": f"0x{d.protocol_hash:08X}",
            "hash_string": d.hash_string,
            "max_payload_len": d.max_payload_len,
            "max_encoded_len": d.max_encoded_len,
        },
        "crc": {
            "name": "CRC-32/ISO-HDLC",
            "poly": "0x04C11DB7",
            "init": "0xFFFFFFFF",
            "refin": True,
            "refout": True,
            "xorout": "0xFFFFFFFF",
            "check": "0xCBF43926",
            "cases": [
                {"data_hex": data.hex(), "crc": f"0x{crc32(data):08X}"}
                for data in (b"123456789", b"", b"\x00", b"\xff" * 4, bytes(range(64)))
            ],
        },
        "crc_extra": [
            {"message": m.name, "layout": m.layout_string, "crc_extra": m.crc_extra} for m in d.messages
        ],
        "cobs": [
            {"decoded_hex": data.hex(), "encoded_hex": cobs_encode(data).hex()}
            for data in (
                b"",
                b"\x00",
                b"\x00\x00",
                b"\x11\x22\x00\x33",
                b"\x11\x22\x33\x44",
                b"\x11\x00\x00\x00",
                bytes(range(1, 255)),
                bytes(range(0, 255)),
                bytes(range(1, 256)),
                bytes(range(2, 256)) + b"\x00",
                bytes(range(3, 256)) + b"\x00\x01",
            )
        ],
        "messages": messages,
        "bad_frames": bad_frames,
        "stream": {"wire_hex": stream.hex(), "expect": stream_expect},
        "can_stream": can_stream,
    }


def render(d: Definition) -> str:
    """The text of ``protocols/vectors/vectors.json``."""
    return json.dumps(build_vectors(d), indent=1) + "\n"
