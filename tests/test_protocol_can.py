"""CAN mapping: frames, reassembly and torn samples, and the generated DBC read by cantools."""

from __future__ import annotations

import json
from pathlib import Path

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import INT_RANGES as RANGES
from twiplab import protocol
from twiplab.protocol.can import CanReassembler, can_ids, to_can_frames

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "protocols/vectors/vectors.json").read_text())
CLASSES = {info.name: info.message_class for info in protocol.MESSAGE_INFOS}


DBC = cantools.database.load_file(str(ROOT / "protocols" / "twip.dbc"))


def _field(ftype: str) -> st.SearchStrategy:
    if ftype == "f32":
        return st.floats(width=32, allow_nan=False)
    return st.integers(*RANGES[ftype])


messages = st.one_of(
    [
        st.tuples(*(_field(f.type) for f in info.fields)).map(lambda v, cls=info.message_class: cls(*v))
        for info in protocol.MESSAGE_INFOS
    ]
)


def test_every_message_maps_to_classic_can_frames_with_11_bit_ids() -> None:
    seen: set[int] = set()
    for info in protocol.MESSAGE_INFOS:
        ids = can_ids(info.message_class)
        assert ids == tuple(range(ids[0], ids[0] + len(ids)))  # part k on base + k
        assert all(0 <= i <= 0x7FF for i in ids) and not seen & set(ids)
        seen |= set(ids)
        frames = to_can_frames(info.message_class(*[0] * len(info.fields)), 0)
        assert [i for i, _ in frames] == list(ids)
        assert all(1 <= len(d) <= 8 for _, d in frames)
    assert len(can_ids(protocol.Telemetry)) > 1


@pytest.mark.parametrize("vector", VECTORS["messages"], ids=lambda v: v["name"])
def test_can_vectors(vector: dict) -> None:
    message = CLASSES[vector["message"]](**vector["values"])
    expected = [(c["id"], bytes.fromhex(c["data_hex"])) for c in vector["can"]]
    assert to_can_frames(message, vector["seq"]) == expected
    reassembler = CanReassembler()
    out = [d for i, data in expected for d in reassembler.feed(i, data)]
    assert [(d.message, d.seq) for d in out] == [(message, vector["seq"])]
    # cantools, from the generated DBC, decodes the same frames to the same physical values.
    decoded: dict[str, float] = {}
    for arbitration_id, data in expected:
        signals = DBC.decode_message(arbitration_id, data, decode_choices=False)
        assert signals.pop("seq") == vector["seq"]
        decoded.update(signals)
    assert decoded == vector["physical"]


@settings(max_examples=150, deadline=None)
@given(messages, st.integers(0, 255))
def test_cantools_decodes_python_frames_to_the_same_physical_values(
    message: protocol.Message, seq: int
) -> None:
    decoded: dict[str, float] = {}
    for arbitration_id, data in to_can_frames(message, seq):
        db_message = DBC.get_message_by_frame_id(arbitration_id)
        assert db_message.length == len(data)
        signals = DBC.decode_message(arbitration_id, data, decode_choices=False)
        assert signals.pop("seq") == seq
        decoded.update(signals)
    assert decoded == message.physical()


@settings(max_examples=60, deadline=None)
@given(messages, st.integers(0, 255))
def test_frames_encoded_by_cantools_reassemble_to_the_message(message: protocol.Message, seq: int) -> None:
    physical = message.physical()
    reassembler = CanReassembler()
    out = []
    for arbitration_id, _ in to_can_frames(message, seq):
        db_message = DBC.get_message_by_frame_id(arbitration_id)
        values = {s.name: physical[s.name] for s in db_message.signals if s.name != "seq"} | {"seq": seq}
        data = db_message.encode(values, strict=False)
        out += reassembler.feed(arbitration_id, data)
    assert [(d.message, d.seq) for d in out] == [(message, seq)]


def test_can_stream_vector() -> None:
    reassembler = CanReassembler()
    for step in VECTORS["can_stream"]:
        before = reassembler.stats.as_dict()
        out = reassembler.feed(step["id"], bytes.fromhex(step["data_hex"]))
        after = reassembler.stats.as_dict()
        changed = {k for k in after if after[k] != before[k]} - {"frames_received", "parts_discarded"}
        expect = step["expect"]
        if expect == "ok":
            assert len(out) == 1 and changed <= {
                "messages_ok",
                "sequence_gaps",
                "late_frames",
                "duplicate_frames",
            }
        elif expect == "pending":
            assert out == [] and not changed
        else:
            counter = {"torn": "torn_samples", "unknown_id": "unknown_ids", "length": "length_errors"}[expect]
            assert out == [] and counter in changed, step


def _telemetry(seq_hint: int) -> protocol.Telemetry:
    return protocol.Telemetry(*[(seq_hint * 7 + k) % 100 for k in range(len(protocol.Telemetry._fields))])


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 255), min_size=1, max_size=6, unique=True), st.data())
def test_a_torn_sample_is_never_delivered(seqs: list[int], data: st.DataObject) -> None:
    """Drop, duplicate, swap or cut parts of some samples: only samples whose parts all arrived in order
    come out, and each damaged sample counts once as torn."""
    samples = [(_telemetry(k), seq) for k, seq in enumerate(seqs)]
    stream: list[tuple[int, bytes]] = []
    intact: list[tuple[protocol.Telemetry, int]] = []
    torn = 0
    for message, seq in samples:
        parts = to_can_frames(message, seq)
        damage = data.draw(st.sampled_from(["none", "drop", "duplicate", "swap", "truncate"]))
        k = data.draw(st.integers(0, len(parts) - 2))
        if damage == "drop":
            parts = parts[:k] + parts[k + 1 :]
        elif damage == "duplicate":
            parts.insert(k + 1, parts[k])
        elif damage == "swap":
            parts[k], parts[k + 1] = parts[k + 1], parts[k]
        elif damage == "truncate":
            parts = parts[: k + 1]
        if damage == "none" or (damage == "duplicate" and k == 0):  # a repeated part 0 is harmless
            intact.append((message, seq))
        else:
            torn += 1
        stream += parts
    reassembler = CanReassembler()
    out = [d for i, frame in stream for d in reassembler.feed(i, frame)]
    assert [(d.message, d.seq) for d in out] == intact
    pending_at_end = damage == "truncate"  # an unfinished last sample is not known to be torn yet
    assert reassembler.stats.torn_samples == torn - pending_at_end


def test_other_messages_may_interleave_between_parts() -> None:
    telemetry = _telemetry(3)
    command = protocol.Command(duty_left_bp=100, duty_right_bp=-100, mode=1, telemetry_seq_echo=4)
    parts = to_can_frames(telemetry, 5)
    reassembler = CanReassembler()
    out = []
    for arbitration_id, data in parts:
        out += reassembler.feed(arbitration_id, data)
        out += reassembler.feed(*to_can_frames(command, 6)[0])
    assert [d.message for d in out] == [command] * 6 + [telemetry, command]
    assert reassembler.stats.torn_samples == 0


def test_unknown_ids_and_wrong_dlc_are_counted() -> None:
    reassembler = CanReassembler()
    assert reassembler.feed(0x7FF, b"\x00") == []
    (arbitration_id, data) = to_can_frames(protocol.ParamGet(param_id=3), 1)[0]
    assert reassembler.feed(arbitration_id, data + b"\x00") == []
    assert reassembler.feed(arbitration_id, data[:-1]) == []
    assert (reassembler.stats.unknown_ids, reassembler.stats.length_errors) == (1, 2)
    assert [d.message for d in reassembler.feed(arbitration_id, data)] == [protocol.ParamGet(param_id=3)]
