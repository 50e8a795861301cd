"""One flipped bit in a record's length field loses at most the one damaged chunk, wherever it lands.

A flipped length bit carries the scan 2^k bytes on. Where that lands exactly on the start of a sound record
(a chunk further on), a reader that trusts the length reads on from there and silently drops every chunk
in between. These logs are padded (a metadata record of a chosen size, outside the chunks) so that a chunk
starts exactly 2^k bytes past the end of the record whose length is flipped, for jumps around the reader's
page and window sizes (64 KiB to 512 KiB) and chunk sizes from small to large. Expected counts and values
come from the ``mcap`` library reading the intact file, not from twiplab's reader.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from tests.test_log_damage import (
    MAGIC,
    _b,
    _chunk,
    _header,
    _record,
    _s,
    _with_summary,
    chunk_ends_and_counts,
)
from twiplab.log import LogWriter, read_log
from twiplab.log.records import PLANT_STATE

ROW_BYTES = 40  # a little less than a compressed PLANT_STATE row of random values takes (enough chunks)


def _write(path: Path, rows_per_chunk: int, chunks: int, pad: int, pad_after_chunk: int) -> None:
    """``chunks`` chunks of random rows; a ``pad``-byte metadata value after chunk ``pad_after_chunk``
    (-1: right after the header)."""
    rng = np.random.default_rng(rows_per_chunk)
    with LogWriter(path, epoch_ns=0, foxglove=False) as w:
        if pad_after_chunk < 0:
            w.metadata("pad", {"x": "p" * pad})
        for c in range(chunks):
            t_ns = np.arange(c * rows_per_chunk, (c + 1) * rows_per_chunk, dtype=np.int64) * 1_000_000
            values = [rng.standard_normal(rows_per_chunk) for _ in range(5)]
            w.write_columns(PLANT_STATE, t_ns, [t_ns * 1e-9, *values, np.ones(rows_per_chunk, bool)])
            w.flush_chunk()
            if c == pad_after_chunk:
                w.metadata("pad", {"x": "p" * pad})


def _chunk_starts(data: bytes) -> list[int]:
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    return [ci.chunk_start_offset for ci in summary.chunk_indexes]


def _aligned_log(path: Path, rows_per_chunk: int, jump: int, after_chunk: int) -> tuple[bytes, int]:
    """A log where a chunk starts exactly ``jump`` bytes past the end of the record whose length will be
    flipped (the header if ``after_chunk`` < 0, else the message index after chunk ``after_chunk``); and the
    offset of that length field."""
    chunks = after_chunk + 3 + (2 * jump) // (rows_per_chunk * ROW_BYTES)
    _write(path, rows_per_chunk, chunks, 0, after_chunk)
    data = path.read_bytes()
    if after_chunk < 0:
        field = 9  # the header: magic (8), opcode (1), then its length
    else:
        summary = make_reader(io.BytesIO(data)).get_summary()
        assert summary is not None
        (field,) = summary.chunk_indexes[after_chunk].message_index_offsets.values()
        field += 1
    (length,) = struct.unpack_from("<Q", data, field)
    target = field + 8 + length + jump
    starts = [s for s in _chunk_starts(data)[after_chunk + 1 :] if s <= target]
    _write(path, rows_per_chunk, chunks, target - starts[-1], after_chunk)
    data = path.read_bytes()
    assert target in _chunk_starts(data)
    return data, field


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows_per_chunk=st.integers(300, 8000),
    jump_bit=st.integers(16, 19),
    after_chunk=st.sampled_from([-1, 0, 1]),
)
# Found by this test: the damaged message index holds the 9 bytes of a DataEnd record (0x0f, length 4) in
# its entries, where the search for the next sound record stopped; the scan ended there, two chunks early.
@example(rows_per_chunk=6155, jump_bit=16, after_chunk=1)
def test_a_flipped_length_bit_that_lands_on_a_later_chunk_loses_at_most_one_chunk(
    tmp_path, rows_per_chunk, jump_bit, after_chunk
):
    path = tmp_path / f"aligned_{rows_per_chunk}_{jump_bit}_{after_chunk}.mcap"
    data, field = _aligned_log(path, rows_per_chunk, 1 << jump_bit, after_chunk)
    chunks = chunk_ends_and_counts(data)
    total, most = sum(n for _, n in chunks), max(n for _, n in chunks)
    ref = read_log(path).topic("/twip/state")
    ref_pitch = dict(zip(ref["t_s"].tolist(), ref["pitch_rad"].tolist(), strict=True))
    assert len(ref) == total
    b = bytearray(data)
    b[field + jump_bit // 8] ^= 1 << (jump_bit % 8)
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(b)
    log = read_log(flipped)
    assert log.what_is_wrong() is not None  # detected
    state = log.topic("/twip/state")
    assert len(state) >= total - most, log.what_is_wrong()  # at most the one damaged chunk is lost
    for t, v in zip(state["t_s"].tolist(), state["pitch_rad"].tolist(), strict=True):
        assert ref_pitch.get(t) == v, t  # what is shown is what was written


def test_a_flipped_length_that_lands_on_a_record_the_scan_steps_over_loses_no_sound_chunk(tmp_path):
    """Records a reader steps over unread (here attachments) can carry a damaged length too; where it lands
    on bytes that look like such a record, the look back for the records it covered starts before both."""
    schema = _record(0x03, struct.pack("<H", 1) + _s("counter") + _s("jsonschema") + _b(b"{}"))
    channel = _record(0x04, struct.pack("<HH", 1, 1) + _s("/count") + _s("json") + struct.pack("<I", 0))

    def chunk(first: int) -> bytes:
        records = b"".join(
            _record(0x05, struct.pack("<HIQQ", 1, k, k, k) + b'{"k": %d}' % k)
            for k in range(first, first + 50)
        )
        return _chunk((schema + channel if first == 0 else b"") + records)

    def attachment(data: bytes) -> bytes:
        body = struct.pack("<QQ", 0, 0) + _s("a") + _s("application/octet-stream")
        body += struct.pack("<Q", len(data)) + data
        return _record(0x09, body + struct.pack("<I", zlib.crc32(body)))

    chunks = [chunk(50 * c) for c in range(6)]
    head = MAGIC + _header() + chunks[0]
    a1 = attachment(b"first")
    jump_bit = 13
    jump = 1 << jump_bit
    middle = b"".join(chunks[1:4])
    a2_start = len(head) + len(a1) + len(middle)
    a2_data_at = a2_start + 9 + 16 + len(_s("a")) + len(_s("application/octet-stream")) + 8
    fake_at = len(head) + len(a1) + jump  # where A1's end lands with that bit of its length flipped
    pad = fake_at - a2_data_at
    assert pad >= 0
    c5_start = a2_start + len(attachment(b"\x00" * (pad + 9 + 22)))
    lands = c5_start + len(chunks[4]) // 2 + chunks[4][len(chunks[4]) // 2 :].index(b"{")  # mid chunk 5
    fake = struct.pack("<BQ", 0x05, lands - fake_at - 9) + struct.pack("<HIQQ", 77, 0, 0, 0)
    a2 = attachment(b"\x00" * pad + fake)
    data = _with_summary(head + a1 + middle + a2 + chunks[4] + chunks[5], b"")
    assert data[fake_at : fake_at + len(fake)] == fake and data[lands] == ord("{")
    sound = tmp_path / "sound.mcap"
    sound.write_bytes(data)
    assert sum(1 for _ in make_reader(io.BytesIO(data)).iter_messages()) == 300  # the library reads it all
    assert len(read_log(sound).topic("/count")) == 300
    b = bytearray(data)
    b[len(head) + 1 + jump_bit // 8] ^= 1 << (jump_bit % 8)  # A1's length + jump
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(b)
    log = read_log(flipped)
    assert log.what_is_wrong() is not None
    assert log.topic("/count")["k"].tolist() == list(range(300)), log.what_is_wrong()
