"""Blocks of bytes through a pipe between twiplab's own processes: a block is its length (8 bytes,
little-endian) and then its bytes.

One framing for every pipe the package opens to a process of its own: the log's writer process
(:mod:`twiplab.log.process`), the live view's Rerun worker (:mod:`twiplab.view.live`,
:mod:`twiplab.view.worker`) and the replay's second process (:mod:`twiplab.replay.second_process`). What a
block carries (a pickle, a column's bytes, an empty block marking an end) is its user's business. The I/O
is too: a blocking file, a non-blocking descriptor with a backlog, or a ``select`` loop; this module only
frames and splits.
"""

from __future__ import annotations

import struct
from typing import IO

HEAD = struct.Struct("<Q")  # a block's length, in bytes


def framed(data: bytes | bytearray | memoryview) -> bytes:
    """``data`` framed as one block: its length, then itself."""
    return HEAD.pack(len(data)) + data


def write_block(out: IO[bytes], data: bytes | bytearray | memoryview) -> None:
    """Write one block to a blocking binary file and flush it."""
    out.write(HEAD.pack(len(data)))
    out.write(data)
    out.flush()


def read_block(src: IO[bytes]) -> bytes | None:
    """The next block of a blocking binary file; None if the file ends before a whole one."""
    head = src.read(HEAD.size)
    if len(head) < HEAD.size:
        return None
    (size,) = HEAD.unpack(head)
    data = src.read(size)
    return data if len(data) == size else None


def take_blocks(buf: bytearray) -> list[bytearray]:
    """The whole blocks at the start of ``buf``, removed from it; an incomplete last block stays for the
    bytes still to come."""
    blocks = []
    pos = 0
    while len(buf) - pos >= HEAD.size:
        (size,) = HEAD.unpack_from(buf, pos)
        end = pos + HEAD.size + size
        if end > len(buf):
            break
        blocks.append(buf[pos + HEAD.size : end])
        pos = end
    del buf[:pos]
    return blocks
