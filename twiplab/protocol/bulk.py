"""Bulk decoding of a recorded serial byte stream with numpy: one structured array per message.

A replay or a log reader holds the whole received stream at once (``/link/rx``), so it does not need
one Python object per frame. :func:`decode_stream_bulk` finds every frame between 0x00 delimiters,
COBS-decodes all of them together (following the code-byte chains of every frame at once), checks the
CRC-32 of all frames of one message id together (every message has a fixed length, so the frames of one
id are the rows of a 2-D byte array), and views the payload bytes of the good frames through a
structured dtype (:func:`message_dtype`), one array of raw field values per message.

It accepts and rejects exactly what :class:`~twiplab.protocol.codec.StreamDecoder` does when fed the same
bytes, with the same counters (the tests prove it on random and damaged streams), and
:meth:`BulkDecoded.decoded` gives the same list of :class:`~twiplab.protocol.codec.Decoded`.
"""

from __future__ import annotations

from binascii import crc32
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

from ._generated import MAX_ENCODED_LEN, MESSAGE_INFOS, PROTOCOL_VERSION, Message
from .codec import CRC32_RESIDUE, Decoded, DecoderStats
from .crc import CRC32_TABLE
from .info import MessageInfo
from .sequence import DIRECTIONS as _DIRECTIONS
from .sequence import SequenceTracker

_MIN_FRAME_LEN = 3 + 4  # header + CRC
_NUMPY_TYPES = {
    "u8": "<u1", "u16": "<u2", "u32": "<u4", "i8": "<i1", "i16": "<i2", "i32": "<i4", "f32": "<f4"
}  # fmt: skip
_TABLE = np.array(CRC32_TABLE, dtype=np.uint32)
_INFO_BY_ID: dict[int, MessageInfo] = {info.msg_id: info for info in MESSAGE_INFOS}
_INFO_BY_NAME: dict[str, MessageInfo] = {info.name: info for info in MESSAGE_INFOS}


def message_dtype(info: MessageInfo) -> np.dtype:
    """The packed little-endian structured dtype of a message's payload, one field per wire field."""
    return np.dtype([(f.name, _NUMPY_TYPES[f.type]) for f in info.fields])


def message_array(name: str, messages: Sequence[Message] = ()) -> np.ndarray:
    """Messages ``name`` (message objects holding raw values) as an array of :func:`message_dtype`."""
    dtype = message_dtype(_INFO_BY_NAME[name])
    return np.array([tuple(m) for m in messages], dtype=dtype) if len(messages) else np.zeros(0, dtype)


def as_messages(cls: type[Message], array: np.ndarray) -> list[Message]:
    """The rows of a :func:`message_dtype` array as message objects of class ``cls`` (raw values, as
    Python ints and floats), in order: built column by column (a structured array's own ``tolist`` is
    several times slower)."""
    names = array.dtype.names or ()
    if not names:
        return [cls._make(()) for _ in range(len(array))]
    return list(map(cls._make, zip(*[array[name].tolist() for name in names], strict=True)))


@dataclass
class BulkDecoded:
    """The messages of a byte stream, as arrays.

    ``fields[name]`` holds the raw values of every accepted frame of message ``name`` in stream order (a
    structured array with :func:`message_dtype`), ``seq[name]`` their sequence numbers and
    ``position[name]`` the index of each among all accepted frames (to merge messages back into stream
    order). For all accepted frames in stream order: ``kind`` (an index into ``kinds``, the message
    names) and ``starts``/``ends``, their byte ranges in the input (the delimiter at ``ends``).
    """

    fields: dict[str, np.ndarray]
    seq: dict[str, np.ndarray]
    position: dict[str, np.ndarray]
    kinds: tuple[str, ...]
    kind: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    stats: DecoderStats
    data: bytes

    @property
    def names(self) -> list[str]:
        """The message name of every accepted frame, in stream order."""
        kinds = self.kinds
        return [kinds[k] for k in self.kind.tolist()]

    def messages(self, name: str) -> list[Message]:
        """The accepted frames of message ``name`` as message objects (raw values), in stream order."""
        array = self.fields.get(name)
        if array is None:
            return []
        return as_messages(_INFO_BY_NAME[name].message_class, array)

    def decoded(self) -> list[Decoded]:
        """What ``StreamDecoder().feed(data)`` returns: every accepted frame, in stream order."""
        out: list[Decoded | None] = [None] * len(self.kind)
        new = tuple.__new__
        data = self.data
        starts, ends = self.starts.tolist(), self.ends.tolist()
        for name in self.fields:
            for k, message, seq in zip(
                self.position[name].tolist(), self.messages(name), self.seq[name].tolist(), strict=True
            ):
                out[k] = new(Decoded, (message, seq, data[starts[k] : ends[k] + 1]))
        return [d for d in out if d is not None]


def _crc_ok(rows: npt.NDArray[np.uint8], seed: int) -> npt.NDArray[np.bool_]:
    """Per row: CRC-32 continued from ``seed`` over the row (frame + its CRC) equals the residue.

    The table-driven CRC of section 3 of the spec for all rows at once, two bytes a step: the register
    after two bytes is (register >> 16) ^ G[(register ^ the two bytes) & 0xFFFF], G the register after two
    steps of the byte table from each 16-bit value (the CRC is linear); an odd last byte a byte step."""
    n, width = rows.shape
    pairs = np.ascontiguousarray(rows[:, : width - width % 2]).view("<u2")
    columns = np.ascontiguousarray(pairs.T)
    table = _pair_table()
    register = np.full(n, seed ^ 0xFFFFFFFF, dtype=np.uint32)
    index = np.empty_like(register)
    looked_up = np.empty_like(register)
    for column in columns:
        np.bitwise_xor(register, column, out=index)
        np.bitwise_and(index, 0xFFFF, out=index)
        np.right_shift(register, 16, out=register)
        np.take(table, index, out=looked_up)
        np.bitwise_xor(register, looked_up, out=register)
    if width % 2:
        np.bitwise_xor(register, rows[:, -1], out=index)
        np.bitwise_and(index, 0xFF, out=index)
        np.right_shift(register, 8, out=register)
        np.take(_TABLE, index, out=looked_up)
        np.bitwise_xor(register, looked_up, out=register)
    return register == np.uint32(CRC32_RESIDUE ^ 0xFFFFFFFF)


@cache
def _pair_table() -> np.ndarray:
    """G of :func:`_crc_ok`: the CRC-32 register after two zero bytes, from each 16-bit register value."""
    register = np.arange(1 << 16, dtype=np.uint32)
    for _ in range(2):
        register = (register >> 8) ^ _TABLE[register & 0xFF]
    return register


def decode_stream_bulk(data: bytes | bytearray | memoryview | Iterable[bytes]) -> BulkDecoded:
    """Decode a whole recorded stream (bytes, or its chunks in order) at once. Never raises on bad input."""
    if not isinstance(data, bytes | bytearray | memoryview):
        data = b"".join(bytes(chunk) for chunk in data)
    data = bytes(data)
    stats = DecoderStats()
    stats.bytes_received = len(data)
    wire = np.frombuffer(data, dtype=np.uint8)
    delimiters = np.flatnonzero(wire == 0)
    starts = np.concatenate(([0], delimiters[:-1] + 1)).astype(np.int64)
    ends = delimiters.astype(np.int64)
    lengths = ends - starts
    pending = len(data) - (int(delimiters[-1]) + 1 if len(delimiters) else 0)
    if pending > MAX_ENCODED_LEN:  # the unfinished rest is already an oversize frame
        stats.oversize_frames += 1
        stats.bytes_discarded += pending

    def reject(counter: str, n: npt.NDArray[np.int64]) -> None:
        setattr(stats, counter, getattr(stats, counter) + len(n))
        stats.bytes_discarded += int(n.sum()) + len(n)

    reject("framing_errors", lengths[(lengths > 0) & (lengths <= _MIN_FRAME_LEN)])
    reject("oversize_frames", lengths[lengths > MAX_ENCODED_LEN])
    candidate = np.flatnonzero((lengths > _MIN_FRAME_LEN) & (lengths <= MAX_ENCODED_LEN))
    start, end = starts[candidate], ends[candidate]

    # COBS: every code byte after the first stands for a zero; follow all chains at once.
    # (the code position, the frame's end and which candidate, for the chains still going)
    frames = wire.copy()
    valid = np.ones(len(candidate), dtype=bool)
    here, stop, which = start, end, np.arange(len(candidate))
    while len(here):
        nxt = here + wire[here]
        over = nxt > stop
        if over.any():
            valid[which[over]] = False
        going = nxt < stop
        here, stop, which = nxt[going], stop[going], which[going]
        frames[here] = 0
    reject("framing_errors", lengths[candidate[~valid]])
    start, end = start[valid], end[valid]
    ids = frames[start + 2]

    known = np.zeros(256, dtype=bool)
    known[list(_INFO_BY_ID)] = True
    reject("unknown_ids", (end - start)[~known[ids]])
    fields: dict[str, np.ndarray] = {}
    seq: dict[str, np.ndarray] = {}
    accepted: dict[str, np.ndarray] = {}  # message name -> start offsets of its accepted frames
    # the ids present, in increasing order (np.unique would import numpy.ma: start-up time of every CLI)
    for msg_id in np.flatnonzero(np.bincount(ids[known[ids]], minlength=256)).tolist():
        info = _INFO_BY_ID[msg_id]
        seed = crc32(bytes([info.crc_extra]))
        mine = ids == msg_id
        s, e = start[mine], end[mine]
        decoded_len = _MIN_FRAME_LEN + info.payload_len
        regular = (e - s - 1) == decoded_len  # the id's fixed length: checked together, as rows
        for a, b in zip(s[~regular].tolist(), e[~regular].tolist(), strict=True):
            frame = frames[a + 1 : b].tobytes()
            if crc32(frame, seed) != CRC32_RESIDUE:
                reject("crc_errors", np.array([b - a]))
            elif frame[0] != PROTOCOL_VERSION:
                reject("version_errors", np.array([b - a]))
            else:
                reject("length_errors", np.array([b - a]))
        s, e = s[regular], e[regular]
        # a copy of each frame's decoded bytes, one row per frame
        if len(s):
            rows = np.lib.stride_tricks.sliding_window_view(frames, decoded_len)[s + 1]
        else:
            rows = np.zeros((0, decoded_len), dtype=np.uint8)
        crc_ok = _crc_ok(rows, seed)
        version_ok = rows[:, 0] == PROTOCOL_VERSION
        reject("crc_errors", (e - s)[~crc_ok])
        reject("version_errors", (e - s)[crc_ok & ~version_ok])
        good = crc_ok & version_ok
        rows = rows[good]
        payload = np.ascontiguousarray(rows[:, 3 : 3 + info.payload_len])
        fields[info.name] = payload.view(message_dtype(info)).reshape(len(rows))
        seq[info.name] = rows[:, 2].copy()
        accepted[info.name] = s[good]

    # Stream order: rank every accepted frame by its start offset.
    names = list(accepted)
    all_starts = np.concatenate([accepted[n] for n in names]) if names else np.zeros(0, dtype=np.int64)
    order = np.argsort(all_starts, kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    positions: dict[str, np.ndarray] = {}
    label = np.empty(len(order), dtype=np.int64)
    seqs_in_order = np.empty(len(order), dtype=np.int64)
    offset = 0
    for index, name in enumerate(names):
        positions[name] = rank[offset : offset + len(accepted[name])]
        label[positions[name]] = index
        seqs_in_order[positions[name]] = seq[name]
        offset += len(accepted[name])
    sorted_starts = all_starts[order]
    stats.frames_ok = len(order)
    direction_of = {info.name: info.direction for info in MESSAGE_INFOS}
    sequences = SequenceTracker(stats)
    for direction_index, direction in enumerate(_DIRECTIONS):
        mask = np.array([direction_of[n] == direction for n in names], dtype=bool)
        in_direction = mask[label] if len(names) else np.zeros(0, dtype=bool)
        sequences.track_many(direction_index, seqs_in_order[in_direction].tolist())
    return BulkDecoded(
        fields,
        seq,
        positions,
        tuple(names),
        label,
        sorted_starts,
        _frame_ends(sorted_starts, ends),
        stats,
        data,
    )


def _frame_ends(frame_starts: npt.NDArray[np.int64], delimiters: npt.NDArray[np.int64]) -> np.ndarray:
    """The delimiter that ends each frame: the first delimiter at or after its start."""
    return delimiters[np.searchsorted(delimiters, frame_starts)]
