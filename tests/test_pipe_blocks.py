"""The framing of every pipe twiplab opens to a process of its own (the log's writer, the Rerun worker, the
replay's second process): whatever the pipe's reads cut, the blocks come out whole and in order, and a
stream cut inside a block is not taken for a block."""

from __future__ import annotations

import io
import itertools
import os
import pickle

from hypothesis import given
from hypothesis import strategies as st

from twiplab import pipe_blocks


def test_a_block_is_its_length_in_eight_little_endian_bytes_then_itself() -> None:
    assert pipe_blocks.framed(b"abc") == b"\x03\x00\x00\x00\x00\x00\x00\x00abc"
    assert pipe_blocks.framed(b"") == bytes(8)
    out = io.BytesIO()
    pipe_blocks.write_block(out, b"\x01" * 300)
    assert out.getvalue() == b"\x2c\x01" + bytes(6) + b"\x01" * 300


@given(
    blocks=st.lists(st.binary(max_size=300), max_size=12),
    cuts=st.lists(st.integers(min_value=0, max_value=5000), max_size=20),
)
def test_blocks_split_from_reads_cut_anywhere_come_out_whole_and_in_order(
    blocks: list[bytes], cuts: list[int]
) -> None:
    stream = b"".join(pipe_blocks.framed(b) for b in blocks)
    edges = sorted({0, len(stream), *(c for c in cuts if c < len(stream))})
    buf = bytearray()
    got: list[bytes] = []
    for a, b in itertools.pairwise(edges):
        buf += stream[a:b]
        got += [bytes(x) for x in pipe_blocks.take_blocks(buf)]
    assert got == blocks
    assert buf == b""


def test_an_incomplete_block_stays_in_the_buffer_until_its_bytes_come() -> None:
    whole = pipe_blocks.framed(b"hello") + pipe_blocks.framed(b"world")
    buf = bytearray(whole[:-2])
    assert pipe_blocks.take_blocks(buf) == [b"hello"]
    assert bytes(buf) == whole[13:-2]
    buf += whole[-2:]
    assert pipe_blocks.take_blocks(buf) == [b"world"]


def test_read_block_through_a_real_pipe_and_a_stream_cut_inside_a_block() -> None:
    r, w = os.pipe()
    with os.fdopen(r, "rb") as src, os.fdopen(w, "wb") as out:
        item = ("cols", "/twip/state", ("pitch_rad",), [1, 2])
        pipe_blocks.write_block(out, pickle.dumps(item))
        pipe_blocks.write_block(out, b"")
        out.write(pipe_blocks.framed(b"cut short")[:-3])
        out.close()
        data = pipe_blocks.read_block(src)
        assert data is not None and pickle.loads(data) == item
        assert pipe_blocks.read_block(src) == b""  # an empty block (the replay's end of a stream)
        assert pipe_blocks.read_block(src) is None  # cut inside a block: not a block
        assert pipe_blocks.read_block(src) is None  # the end
