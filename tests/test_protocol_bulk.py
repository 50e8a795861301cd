"""The numpy bulk decoder accepts, rejects and counts exactly what the stream decoder does, and its arrays
hold the raw values of the frames."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.test_protocol_fuzz import _frame, sent_frames
from twiplab import protocol
from twiplab.protocol import StreamDecoder, Telemetry, encode_frame
from twiplab.protocol.bulk import as_messages, decode_stream_bulk, message_array, message_dtype

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "protocols/vectors/vectors.json").read_text())
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
COUNTER = {
    "crc": "crc_errors",
    "length": "length_errors",
    "unknown_id": "unknown_ids",
    "version": "version_errors",
    "framing": "framing_errors",
    "oversize": "oversize_frames",
}


def _same_as_the_stream_decoder(data: bytes) -> None:
    reference = StreamDecoder()
    expected = reference.feed(data)
    bulk = decode_stream_bulk(data)
    got = bulk.decoded()
    assert [(d.message, d.seq, d.frame) for d in got] == [(d.message, d.seq, d.frame) for d in expected]
    assert [type(d.message) for d in got] == [type(d.message) for d in expected]
    assert bulk.stats.as_dict() == reference.stats.as_dict()
    assert bulk.stats.gaps_by_direction == reference.stats.gaps_by_direction


def test_the_vector_stream_gives_the_expected_outcome_of_every_candidate() -> None:
    data = bytes.fromhex(VECTORS["stream"]["wire_hex"])
    expect = VECTORS["stream"]["expect"]
    bulk = decode_stream_bulk(data)
    assert bulk.stats.frames_ok == expect.count("ok") == len(bulk.names)
    for kind, counter in COUNTER.items():
        assert getattr(bulk.stats, counter) == expect.count(kind), kind
    _same_as_the_stream_decoder(data)


@FAST
@given(sent_frames, st.binary(max_size=200), st.randoms(use_true_random=False))
def test_any_mix_of_frames_and_damage_decodes_as_the_stream_decoder_does(
    frames: list[tuple[protocol.Message, int]], junk: bytes, rnd: random.Random
) -> None:
    wires = [encode_frame(m, s) for m, s in frames]
    pieces: list[bytes] = []
    for wire in wires:
        roll = rnd.random()
        if roll < 0.15:  # one bit flipped
            k = rnd.randrange(len(wire) - 1)
            wire = wire[:k] + bytes([wire[k] ^ (1 << rnd.randrange(8)) or 1]) + wire[k + 1 :]
        elif roll < 0.25:  # truncated
            wire = wire[: rnd.randrange(1, len(wire))]
        elif roll < 0.3:  # duplicated
            pieces.append(wire)
        pieces.append(wire)
    if junk:
        pieces.insert(rnd.randrange(len(pieces) + 1), junk)
    pieces.append(_frame(0x20, 3, bytes(7), 0x00))  # a Command one byte long, CRC of another definition
    pieces.append(_frame(0x20, 4, bytes(6), 0x00, version=2))
    _same_as_the_stream_decoder(b"".join(pieces))


def test_the_arrays_hold_the_raw_values_in_stream_order() -> None:
    rng = random.Random(5)
    fields = protocol.message_info(Telemetry).fields
    sent = [
        Telemetry(*(rng.randint(-1000, 1000) if f.type[0] == "i" else rng.randint(0, 200) for f in fields))
        for _ in range(300)
    ]
    command = protocol.Command(1000, -256, 1, 0)
    chunks = [encode_frame(m, k & 0xFF) for k, m in enumerate(sent)]
    chunks.insert(100, encode_frame(command, 9))
    bulk = decode_stream_bulk(chunks)  # chunks in order: the same as their concatenation
    telemetry = bulk.fields["Telemetry"]
    assert telemetry.dtype == message_dtype(protocol.message_info(Telemetry))
    assert telemetry.dtype.itemsize == protocol.message_info(Telemetry).payload_len
    assert telemetry["encoder_left"].tolist() == [m.encoder_left for m in sent]
    assert telemetry["battery_voltage_mV"].tolist() == [m.battery_voltage_mV for m in sent]
    assert bulk.seq["Telemetry"].tolist() == [k & 0xFF for k in range(300)]
    assert bulk.messages("Telemetry") == sent
    assert bulk.messages("Command") == [command] and bulk.position["Command"].tolist() == [100]
    assert bulk.names[100] == "Command" and bulk.names.count("Telemetry") == 300
    assert np.array_equal(np.sort(bulk.position["Telemetry"]), np.delete(np.arange(301), 100))
    assert bulk.messages("Heartbeat") == []


def test_an_empty_stream_and_one_without_delimiter() -> None:
    for data in (b"", b"\x00\x00", b"\x05\x01\x02", bytes(range(1, 200))):
        _same_as_the_stream_decoder(data)


@FAST
@given(sent_frames)
def test_arrays_of_raw_values_give_back_the_message_objects(
    frames: list[tuple[protocol.Message, int]],
) -> None:
    """What replay keeps instead of message objects: per message, an array of the raw values
    (``message_array``), and the objects again from it (``as_messages``), equal in value and type."""
    stream = b"".join(encode_frame(m, s) for m, s in frames)
    bulk = decode_stream_bulk(stream)
    for info in protocol.MESSAGE_INFOS:
        sent = [m for m, _ in frames if type(m) is info.message_class]
        array = message_array(info.name, sent)
        assert array.dtype == message_dtype(info) and len(array) == len(sent)
        again = as_messages(info.message_class, array)
        assert again == sent
        assert [type(v) for m in again for v in m] == [type(v) for m in sent for v in m]
        assert as_messages(info.message_class, bulk.fields.get(info.name, array[:0])) == sent
