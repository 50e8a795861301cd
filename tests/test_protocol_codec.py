"""The Python serial codec against the test vectors (the contract), checked independently."""

from __future__ import annotations

import json
import math
import struct
import tomllib
from pathlib import Path

import pytest
from crccheck.crc import Crc32
from hypothesis import given, settings
from hypothesis import strategies as st

from twiplab import protocol
from twiplab.protocol import (
    Command,
    DeviceControl,
    FrameError,
    StreamDecoder,
    Telemetry,
    decode_frame,
    encode_frame,
)

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "protocols/vectors/vectors.json").read_text())
with open(ROOT / "protocols/twip.toml", "rb") as _fh:
    DEFINITION = tomllib.load(_fh)
MESSAGES = {m["name"]: m for m in DEFINITION["message"]}
CLASSES = {info.name: info.message_class for info in protocol.MESSAGE_INFOS}
# Independent of the codec: little-endian layout of each wire type.
PACK = {"u8": "<B", "u16": "<H", "u32": "<I", "i8": "<b", "i16": "<h", "i32": "<i", "f32": "<f"}


def _attr(field: dict) -> str:
    raw_unit = field.get("raw_unit", field.get("unit", ""))
    return f"{field['name']}_{raw_unit}" if raw_unit else field["name"]


def _cobs(data: bytes) -> bytes:
    out = bytearray()
    for piece in data.split(b"\x00"):  # every frame is < 254 bytes: no 0xFF blocks
        out.append(len(piece) + 1)
        out += piece
    return bytes(out)


def _message(vector: dict) -> protocol.Message:
    return CLASSES[vector["message"]](**vector["values"])


def test_vectors_are_consistent_with_the_spec_independently_of_the_codec() -> None:
    """Payload by struct per wire type, CRC by crccheck with CRC_EXTRA, COBS by a local encoder."""
    version = DEFINITION["protocol"]["version"]
    for v in VECTORS["messages"]:
        msg = MESSAGES[v["message"]]
        payload = b"".join(struct.pack(PACK[f["type"]], v["values"][_attr(f)]) for f in msg["fields"])
        assert payload.hex() == v["payload_hex"], v["name"]
        layout = msg["name"] + " " + "".join(f"{f['type']} {_attr(f)} " for f in msg["fields"])
        c = Crc32.calc(layout.encode())
        extra = (c ^ (c >> 8) ^ (c >> 16) ^ (c >> 24)) & 0xFF
        body = bytes([version, msg["id"], v["seq"]]) + payload
        frame = body + Crc32.calc(bytes([extra]) + body).to_bytes(4, "little")
        assert frame.hex() == v["frame_hex"], v["name"]
        assert (_cobs(frame) + b"\x00").hex() == v["wire_hex"], v["name"]
        for f in msg["fields"]:
            raw = v["values"][_attr(f)]
            scale = f.get("scale", 1)
            key = f"{f['name']}_{f['unit']}" if f.get("unit") else f["name"]
            assert v["physical"][key] == (raw * scale if scale != 1 else raw)


@pytest.mark.parametrize("vector", VECTORS["messages"], ids=lambda v: v["name"])
def test_vector_round_trip(vector: dict) -> None:
    message = _message(vector)
    wire = bytes.fromhex(vector["wire_hex"])
    assert encode_frame(message, vector["seq"]) == wire
    decoded = decode_frame(wire)
    assert type(decoded.message) is type(message)
    assert decoded.message == message
    assert decoded.seq == vector["seq"]
    assert decoded.frame == wire
    assert decoded.message.physical() == vector["physical"]
    # Raw values survive bit-exactly, floats included.
    assert encode_frame(decoded.message, decoded.seq) == wire


def test_every_message_has_vectors_with_extremes() -> None:
    names = {v["name"] for v in VECTORS["messages"]}
    for info in protocol.MESSAGE_INFOS:
        assert {f"{info.name}/{case}" for case in ("zero", "min", "max", "random0", "random1")} <= names


@pytest.mark.parametrize("bad", VECTORS["bad_frames"], ids=lambda b: b["name"])
def test_bad_frame_vectors_are_rejected_for_the_stated_reason(bad: dict) -> None:
    counter = {
        "crc": "crc_errors",
        "length": "length_errors",
        "unknown_id": "unknown_ids",
        "version": "version_errors",
        "framing": "framing_errors",
        "oversize": "oversize_frames",
    }[bad["error"]]
    with pytest.raises(FrameError) as info:
        decode_frame(bytes.fromhex(bad["wire_hex"]))
    assert info.value.kind == counter


def test_stream_vector_fed_byte_by_byte_and_at_once() -> None:
    stream = bytes.fromhex(VECTORS["stream"]["wire_hex"])
    expected_ok = VECTORS["stream"]["expect"].count("ok")
    for chunk_size in (1, 7, len(stream)):
        decoder = StreamDecoder()
        out = []
        for i in range(0, len(stream), chunk_size):
            out += decoder.feed(stream[i : i + chunk_size])
        assert len(out) == decoder.stats.frames_ok == expected_ok
        assert decoder.stats.errors == len(VECTORS["stream"]["expect"]) - expected_ok
        for reason, counter in (
            ("crc", "crc_errors"),
            ("length", "length_errors"),
            ("oversize", "oversize_frames"),
        ):
            assert getattr(decoder.stats, counter) == VECTORS["stream"]["expect"].count(reason)


def test_encode_frame_is_the_documented_byte_layout() -> None:
    """Worked example of the spec, by hand: Command 1000/-256 bp, ARMED, echo 0, seq 7."""
    msg = Command(duty_left_bp=1000, duty_right_bp=-256, mode=protocol.Mode.ARMED, telemetry_seq_echo=0)
    body = bytes([1, 0x20, 7, 0xE8, 0x03, 0x00, 0xFF, 0x01, 0x00])
    crc = Crc32.calc(bytes([protocol.message_info(Command).crc_extra]) + body)
    frame = body + crc.to_bytes(4, "little")
    assert encode_frame(msg, 7) == _cobs(frame) + b"\x00"
    readme = (ROOT / "protocols/README.md").read_text()
    assert " ".join(f"{b:02x}" for b in _cobs(frame) + b"\x00") in readme


def test_physical_and_from_physical() -> None:
    cmd = Command.from_physical(duty_left_pct=12.345, duty_right_pct=-150.0, mode=1, telemetry_seq_echo=300)
    assert cmd == Command(duty_left_bp=1234, duty_right_bp=-15000, mode=1, telemetry_seq_echo=255)
    assert cmd.physical() == {
        "duty_left_pct": 12.34,
        "duty_right_pct": -150.0,
        "mode": 1,
        "telemetry_seq_echo": 255,
    }
    # clamped to the i16 range, rounded to nearest
    huge = Command.from_physical(duty_left_pct=1e9, duty_right_pct=-1e9, mode=0, telemetry_seq_echo=-5)
    assert (huge.duty_left_bp, huge.duty_right_bp, huge.telemetry_seq_echo) == (32767, -32768, 0)
    tiny = Command.from_physical(duty_left_pct=0.016, duty_right_pct=-0.016, mode=0, telemetry_seq_echo=0)
    assert (tiny.duty_left_bp, tiny.duty_right_bp) == (2, -2)
    with pytest.raises(ValueError):
        Command.from_physical(duty_left_pct=math.nan, duty_right_pct=0, mode=0, telemetry_seq_echo=0)
    dc = DeviceControl.from_physical(telemetry_seq=3, sigma=0.1, u_Nm=1e40)
    assert dc.sigma == struct.unpack("<f", struct.pack("<f", 0.1))[0]  # held as the float32 it will be
    assert dc.u_Nm == 3.4028234663852886e38  # clamped to FLT_MAX
    t = Telemetry.from_physical(
        **{k: 0 for k in Telemetry(*[0] * len(Telemetry._fields)).physical()}
        | {"battery_voltage_V": 11.8456, "imu_temperature_degC": -12.345}
    )
    assert (t.battery_voltage_mV, t.imu_temperature_cdegC) == (11846, -1234)


@settings(max_examples=200)
@given(st.integers(-32768, 32767), st.integers(0, 65535))
def test_raw_to_physical_to_raw_is_identity(duty_bp: int, battery_mV: int) -> None:
    cmd = Command(
        duty_left_bp=duty_bp, duty_right_bp=-duty_bp if duty_bp > -32768 else 0, mode=0, telemetry_seq_echo=0
    )
    assert Command.from_physical(**cmd.physical()) == cmd
    t = Telemetry(*[0] * len(Telemetry._fields))._replace(battery_voltage_mV=battery_mV)
    assert Telemetry.from_physical(**t.physical()) == t


def test_encode_refuses_values_outside_the_wire_type() -> None:
    cmd = Command(duty_left_bp=40000, duty_right_bp=0, mode=0, telemetry_seq_echo=0)
    with pytest.raises(ValueError):
        encode_frame(cmd, 0)
    with pytest.raises(ValueError):
        encode_frame(cmd._replace(duty_left_bp=0), 256)
    with pytest.raises(TypeError):
        encode_frame((1, 2, 3, 4), 0)  # type: ignore[arg-type]


def test_nan_payloads_survive_bit_exactly() -> None:
    wire = encode_frame(DeviceControl(telemetry_seq=1, sigma=math.nan, u_Nm=-math.inf), 3)
    decoded = decode_frame(wire)
    assert math.isnan(decoded.message.sigma) and decoded.message.u_Nm == -math.inf
    assert encode_frame(decoded.message, decoded.seq) == wire


def test_decoded_carries_message_seq_and_frame() -> None:
    msg = protocol.Heartbeat(
        uptime_ms=5,
        device_mode=0,
        status_flags=0x20,
        round_trip_us=900,
        rx_frames_ok=4,
        rx_frames_rejected=0,
        cpu_load_pct=37,
    )
    wire = encode_frame(msg, 200)
    (item,) = StreamDecoder().feed(wire)
    assert (item.message, item.seq, item.frame) == (msg, 200, wire)
    assert protocol.message_info(item.message).msg_id == 0x03


def test_messages_of_different_types_with_equal_values_are_told_apart() -> None:
    get = protocol.ParamGet(param_id=5)
    assert decode_frame(encode_frame(get, 1)).message == get
    assert type(decode_frame(encode_frame(get, 1)).message) is protocol.ParamGet


def test_sequence_gaps_duplicates_and_late_frames_per_direction() -> None:
    cmd = Command(duty_left_bp=0, duty_right_bp=0, mode=0, telemetry_seq_echo=0)
    hb = protocol.Heartbeat(*[0] * 7)
    decoder = StreamDecoder()
    order = [(cmd, 10), (hb, 250), (cmd, 11), (hb, 251), (cmd, 14), (hb, 0), (cmd, 14), (cmd, 12), (hb, 4)]
    out = decoder.feed(b"".join(encode_frame(m, s) for m, s in order))
    assert [(d.message, d.seq) for d in out] == order  # everything intact is delivered
    s = decoder.stats
    # host->device: 10, 11, 14 (2 missing), 14 (duplicate), 12 (late)
    # device->host: 250, 251, 0 (4 missing), 4 (3 missing)
    assert s.gaps_by_direction == {"host_to_device": 2, "device_to_host": 4 + 3}
    assert (s.sequence_gaps, s.duplicate_frames, s.late_frames) == (9, 1, 1)


def test_handshake_judges_the_device_info() -> None:
    hello = decode_frame(encode_frame(protocol.host_hello(), 0)).message
    assert hello == protocol.HostHello(protocol_hash=protocol.PROTOCOL_HASH)
    zero = next(v for v in VECTORS["messages"] if v["name"] == "DeviceInfo/zero")
    info = protocol.DeviceInfo(**zero["values"])
    same = info._replace(protocol_hash=protocol.PROTOCOL_HASH, handshake=protocol.Handshake.MATCH)
    assert protocol.hash_mismatch_message(same) is None
    assert protocol.device_accepts_arming(same)
    assert not protocol.device_accepts_arming(same._replace(handshake=protocol.Handshake.NO_HELLO))
    other = same._replace(protocol_hash=0x12345678, handshake=protocol.Handshake.MISMATCH)
    text = protocol.hash_mismatch_message(other)
    assert text is not None and f"host 0x{protocol.PROTOCOL_HASH:08x}, device 0x12345678;" in text
    assert not protocol.device_accepts_arming(other)


def test_a_frame_per_chunk_decodes_and_counts_as_the_whole_stream_does() -> None:
    """A chunk that is exactly one frame (what one write of a link puts on the wire: the decoder's fast
    path) gives the messages, sequence numbers, frames and every counter the same stream gives fed at once
    or byte by byte: valid frames, each bad-frame vector, a duplicate, a late frame and gaps, both
    directions."""
    cmd = Command(duty_left_bp=-120, duty_right_bp=120, mode=1, telemetry_seq_echo=9)
    tel = Telemetry(*range(1, 20))
    frames = [encode_frame(cmd, 10), encode_frame(tel, 250), encode_frame(cmd, 11), encode_frame(tel, 251)]
    frames += [bytes.fromhex(bad["wire_hex"]).rstrip(b"\x00") + b"\x00" for bad in VECTORS["bad_frames"]]
    frames += [encode_frame(cmd, 11), encode_frame(tel, 0), encode_frame(cmd, 15), encode_frame(cmd, 13)]
    frames += [encode_frame(tel, 1), encode_frame(tel, 2), b"\x00", encode_frame(cmd, 16)]
    stream = b"".join(frames)

    def fed(chunks: list[bytes]) -> tuple[list[tuple[object, int, bytes]], dict[str, int], dict[str, int]]:
        decoder = StreamDecoder()
        out = [(d.message, d.seq, d.frame) for chunk in chunks for d in decoder.feed(chunk)]
        return out, decoder.stats.as_dict(), decoder.stats.gaps_by_direction

    per_frame = fed(frames)
    assert per_frame == fed([stream]) == fed([stream[i : i + 1] for i in range(len(stream))])
    messages, stats, _ = per_frame
    assert [seq for _, seq, _ in messages] == [10, 250, 11, 251, 11, 0, 15, 13, 1, 2, 16]
    assert stats["frames_ok"] == 11 and stats["duplicate_frames"] == 1 and stats["late_frames"] == 1
    assert stats["crc_errors"] >= 1 and stats["bytes_received"] == len(stream)
