"""Bad input, property-based: the stream decoder never raises, never returns a message that was not
sent, counts each fault, and decodes every intact frame that follows."""

from __future__ import annotations

import itertools
import struct
from binascii import crc32

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import INT_RANGES as RANGES
from twiplab import protocol
from twiplab.protocol import Decoded, StreamDecoder, encode_frame

MAX_ENCODED = 72  # the spec's maximum frame after COBS, without the delimiter
KNOWN_IDS = {info.msg_id for info in protocol.MESSAGE_INFOS}
FAST = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _field(ftype: str) -> st.SearchStrategy:
    if ftype == "f32":
        return st.floats(width=32, allow_nan=False)
    lo, hi = RANGES[ftype]
    return st.integers(lo, hi)


def _message_strategy(info: protocol.MessageInfo) -> st.SearchStrategy:
    return st.tuples(*(_field(f.type) for f in info.fields)).map(lambda values: info.message_class(*values))


messages = st.one_of([_message_strategy(info) for info in protocol.MESSAGE_INFOS])
sent_frames = st.lists(st.tuples(messages, st.integers(0, 255)), min_size=1, max_size=12)


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in itertools.pairwise(points)]


def _feed(decoder: StreamDecoder, data: bytes, cuts: list[int]) -> list[Decoded]:
    out: list[Decoded] = []
    for chunk in _chunks(data, cuts):
        out += decoder.feed(chunk)
    return out


def _cobs(data: bytes) -> bytes:
    return b"".join(bytes([len(p) + 1]) + p for p in data.split(b"\x00"))


def _frame(msg_id: int, seq: int, payload: bytes, crc_extra: int, version: int = 1) -> bytes:
    body = bytes([version, msg_id, seq]) + payload
    return _cobs(body + crc32(body, crc32(bytes([crc_extra]))).to_bytes(4, "little")) + b"\x00"


def _idle_delimiters(data: bytes) -> int:
    return sum(1 for i, b in enumerate(data) if b == 0 and (i == 0 or data[i - 1] == 0))


def _check_accounting(decoder: StreamDecoder, data: bytes, out: list[Decoded]) -> None:
    s = decoder.stats
    assert s.bytes_received == len(data)
    assert s.frames_ok == len(out)
    assert s.bytes_received == (
        sum(len(d.frame) for d in out) + s.bytes_discarded + _idle_delimiters(data) + decoder.pending_bytes
    )


@FAST
@given(st.binary(max_size=3000), st.lists(st.integers(0, 10**6), max_size=20))
def test_random_bytes_never_raise_and_never_yield_a_message(data: bytes, cuts: list[int]) -> None:
    decoder = StreamDecoder()
    out = _feed(decoder, data, cuts)
    assert out == []  # nothing was sent (a false accept needs a CRC-32 collision: p ~ 2**-32)
    _check_accounting(decoder, data, out)
    candidates = [c for c in data.split(b"\x00")[:-1] if c]
    oversize_pending = len(data.split(b"\x00")[-1]) > MAX_ENCODED
    assert decoder.stats.errors == len(candidates) + oversize_pending


@FAST
@given(
    sent_frames, st.lists(st.binary(max_size=120), max_size=12), st.lists(st.integers(0, 10**5), max_size=30)
)
def test_intact_frames_after_garbage_are_all_decoded(
    sent: list[tuple[protocol.Message, int]], garbage: list[bytes], cuts: list[int]
) -> None:
    stream = bytearray()
    for k, (msg, seq) in enumerate(sent):
        if k < len(garbage):
            stream += garbage[k] + b"\x00"  # line noise, then the delimiter that resynchronises
        stream += encode_frame(msg, seq)
    decoder = StreamDecoder()
    out = _feed(decoder, bytes(stream), cuts)
    assert [(d.message, d.seq) for d in out] == sent
    assert all(d.frame == encode_frame(d.message, d.seq) for d in out)
    _check_accounting(decoder, bytes(stream), out)


@FAST
@given(sent_frames, st.data())
def test_bit_flips_lose_only_the_frames_they_hit(
    sent: list[tuple[protocol.Message, int]], data: st.DataObject
) -> None:
    frames = [encode_frame(m, s) for m, s in sent]
    stream = bytearray(b"".join(frames))
    hit = data.draw(st.integers(0, len(frames) - 1), label="frame hit")
    start = sum(len(f) for f in frames[:hit])
    flips = data.draw(st.lists(st.integers(0, len(frames[hit]) * 8 - 1), min_size=1, max_size=6, unique=True))
    for bit in flips:
        stream[start + bit // 8] ^= 1 << (bit % 8)
    delimiter_hit = stream[start + len(frames[hit]) - 1] != 0
    lost = {hit, hit + 1} if delimiter_hit else {hit}
    decoder = StreamDecoder()
    out = _feed(decoder, bytes(stream), data.draw(st.lists(st.integers(0, 10**4), max_size=8)))
    expected = [sent[k] for k in range(len(sent)) if k not in lost]
    assert [(d.message, d.seq) for d in out] == expected
    if not (delimiter_hit and hit == len(frames) - 1):  # else the damaged frame is still pending
        assert decoder.stats.errors >= 1


@FAST
@given(sent_frames, st.data())
def test_truncated_frames_are_counted_and_the_next_frames_decode(
    sent: list[tuple[protocol.Message, int]], data: st.DataObject
) -> None:
    frames = [encode_frame(m, s) for m, s in sent]
    cut = data.draw(st.integers(0, len(frames) - 1))
    keep = data.draw(st.integers(1, len(frames[cut]) - 2))  # at least one byte, never the whole frame
    stream = b"".join(frames[:cut]) + frames[cut][:keep] + b"\x00" + b"".join(frames[cut + 1 :])
    decoder = StreamDecoder()
    out = decoder.feed(stream)
    assert [(d.message, d.seq) for d in out] == sent[:cut] + sent[cut + 1 :]
    assert decoder.stats.errors == 1


@FAST
@given(sent_frames, st.data())
def test_duplicated_and_reordered_frames(
    sent: list[tuple[protocol.Message, int]], data: st.DataObject
) -> None:
    order = data.draw(st.lists(st.integers(0, len(sent) - 1), min_size=1, max_size=25))
    stream = b"".join(encode_frame(*sent[k]) for k in order)
    decoder = StreamDecoder()
    out = _feed(decoder, stream, data.draw(st.lists(st.integers(0, 10**4), max_size=8)))
    assert [(d.message, d.seq) for d in out] == [sent[k] for k in order]
    # The sequence bookkeeping of the spec, per direction.
    last: dict[str, int] = {}
    gaps = dups = late = 0
    for k in order:
        msg, seq = sent[k]
        direction = protocol.message_info(msg).direction
        if direction in last:
            delta = (seq - last[direction]) % 256
            if delta == 0:
                dups += 1
                continue
            if delta >= 128:
                late += 1
                continue
            gaps += delta - 1
        last[direction] = seq
    s = decoder.stats
    assert (s.sequence_gaps, s.duplicate_frames, s.late_frames) == (gaps, dups, late)


@FAST
@given(
    st.binary(min_size=MAX_ENCODED + 1, max_size=600).map(lambda b: b.replace(b"\x00", b"\x55")),
    sent_frames,
    st.lists(st.integers(0, 10**4), max_size=40),
)
def test_oversize_frames_are_counted_once_and_skipped(
    junk: bytes, sent: list[tuple[protocol.Message, int]], cuts: list[int]
) -> None:
    frames = b"".join(encode_frame(m, s) for m, s in sent)
    stream = junk + b"\x00" + frames + junk + b"\x00" + frames
    decoder = StreamDecoder()
    out = _feed(decoder, stream, cuts)
    assert [(d.message, d.seq) for d in out] == sent + sent
    assert decoder.stats.oversize_frames == 2
    assert decoder.stats.errors == 2
    assert decoder.stats.bytes_discarded == 2 * (len(junk) + 1)
    byte_by_byte = StreamDecoder()
    for i in range(len(stream)):
        byte_by_byte.feed(stream[i : i + 1])
    assert byte_by_byte.stats.as_dict() == decoder.stats.as_dict()


@FAST
@given(
    st.integers(0, 255).filter(lambda i: i not in KNOWN_IDS),
    st.binary(max_size=64),
    st.integers(0, 255),
    sent_frames,
)
def test_unknown_ids_are_counted_and_skipped(
    msg_id: int, payload: bytes, crc_extra: int, sent: list[tuple[protocol.Message, int]]
) -> None:
    stream = _frame(msg_id, 0, payload, crc_extra) + b"".join(encode_frame(m, s) for m, s in sent)
    decoder = StreamDecoder()
    out = decoder.feed(stream)
    assert [(d.message, d.seq) for d in out] == sent
    assert decoder.stats.unknown_ids == 1 and decoder.stats.errors == 1


@FAST
@given(st.sampled_from(protocol.MESSAGE_INFOS), st.data(), sent_frames)
def test_valid_crc_with_wrong_length_is_a_length_error(
    info: protocol.MessageInfo, data: st.DataObject, sent: list[tuple[protocol.Message, int]]
) -> None:
    length = data.draw(st.integers(0, 64).filter(lambda n: n != info.payload_len), label="payload length")
    payload = data.draw(st.binary(min_size=length, max_size=length))
    stream = _frame(info.msg_id, 9, payload, info.crc_extra) + b"".join(encode_frame(m, s) for m, s in sent)
    decoder = StreamDecoder()
    out = decoder.feed(stream)
    assert [(d.message, d.seq) for d in out] == sent
    assert decoder.stats.length_errors == 1 and decoder.stats.errors == 1


@FAST
@given(messages, st.integers(0, 255), st.integers(0, 255).filter(lambda v: v != 1))
def test_wrong_version_or_wrong_crc_extra_is_refused(msg: protocol.Message, seq: int, version: int) -> None:
    info = protocol.message_info(msg)
    payload = struct.pack(info.payload_format, *msg)
    decoder = StreamDecoder()
    out = decoder.feed(_frame(info.msg_id, seq, payload, info.crc_extra, version=version))
    # a peer whose definition of this message differs: another CRC_EXTRA
    out += decoder.feed(_frame(info.msg_id, seq, payload, info.crc_extra ^ 0x01))
    out += decoder.feed(_frame(info.msg_id, seq, payload, info.crc_extra))
    s = decoder.stats
    assert (s.version_errors, s.crc_errors, s.frames_ok) == (1, 1, 1)
    assert [(d.message, d.seq) for d in out] == [(msg, seq)]
