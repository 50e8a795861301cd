"""One sequence tracker for every link: serial frames, CAN messages and a recorded stream in bulk count
gaps, duplicates and late frames the same way (protocols/README.md)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from twiplab import protocol
from twiplab.protocol.bulk import decode_stream_bulk
from twiplab.protocol.can import CanReassembler, to_can_frames
from twiplab.protocol.codec import DecoderStats, StreamDecoder, encode_frame
from twiplab.protocol.sequence import SequenceTracker

# Telemetry (device → host) and Command (host → device) frames, each direction with its own counter.
DEVICE_SEQS = [0, 1, 2, 5, 5, 3, 6, 7]  # 2 missing (3, 4), 5 again (duplicate), 3 late, then in order
HOST_SEQS = [253, 254, 255, 1]  # across the wrap: 0 missing
EXPECTED = {
    "sequence_gaps": 3,
    "duplicate_frames": 1,
    "late_frames": 1,
    "gaps_by_direction": {protocol.DEVICE_TO_HOST: 2, protocol.HOST_TO_DEVICE: 1},
}


def _frames() -> list[tuple[protocol.Message, int]]:
    tel = protocol.Telemetry(*([0] * len(protocol.Telemetry._fields)))
    cmd = protocol.Command(0, 0, int(protocol.Mode.DISARMED), 0)
    out: list[tuple[protocol.Message, int]] = [(tel, s) for s in DEVICE_SEQS]
    out[4:4] = [(cmd, s) for s in HOST_SEQS]  # the directions interleave
    return out


def _counts(stats: DecoderStats | object) -> dict[str, object]:
    return {name: getattr(stats, name) for name in EXPECTED}


def test_serial_and_can_links_count_sequence_numbers_the_same_way() -> None:
    serial = StreamDecoder()
    can = CanReassembler()
    wire = b""
    for message, seq in _frames():
        frame = encode_frame(message, seq)
        wire += frame
        assert len(serial.feed(frame)) == 1
        for can_id, data in to_can_frames(message, seq):
            can.feed(can_id, data)
    assert _counts(serial.stats) == EXPECTED
    assert _counts(can.stats) == EXPECTED
    assert can.stats.messages_ok == len(_frames())
    assert _counts(decode_stream_bulk(wire).stats) == EXPECTED  # a recorded stream, in bulk


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(0, 255), max_size=40),
    st.lists(st.integers(0, 255), max_size=40),
    st.integers(-1, 255),
)
def test_bulk_tracking_counts_what_frame_by_frame_tracking_counts(
    first: list[int], second: list[int], start: int
) -> None:
    one, many = DecoderStats(), DecoderStats()
    a, b = SequenceTracker(one), SequenceTracker(many)
    a.last[0] = b.last[0] = start
    for seq in first + second:
        a.track(0, seq)
    b.track_many(0, first)
    b.track_many(0, second)
    assert _counts(one) == _counts(many)
    assert a.last == b.last


def test_in_order_forward_steps_and_the_first_frame_count_nothing() -> None:
    stats = DecoderStats()
    tracker = SequenceTracker(stats)
    for seq in [200, *range(201, 256), *range(0, 10)]:
        tracker.track(1, seq)
    assert _counts(stats) == {
        "sequence_gaps": 0,
        "duplicate_frames": 0,
        "late_frames": 0,
        "gaps_by_direction": {protocol.DEVICE_TO_HOST: 0, protocol.HOST_TO_DEVICE: 0},
    }
    assert tracker.last == [-1, 9]
