"""Classic CAN mapping: messages to 8-byte frames with 11-bit ids, and reassembly of multi-frame samples.

Every message has a base CAN id; a message whose payload does not fit one frame is split into parts
with consecutive ids (part k on ``base + k``). Byte 0 of every CAN frame is the message's sequence
number; the rest carries the part's fields, whole (a field never straddles two frames, so each part is
a plain DBC message). A multi-part sample is complete only when parts 0..n-1 arrived in order with the
same sequence number; anything else is a torn sample and is dropped (the exact rules are in
protocols/README.md, section 9, and :meth:`CanReassembler.feed` implements them).

No end-to-end CRC is added: each CAN frame is already protected by the controller's CRC-15 (Hamming
distance 6, plus bit stuffing and the ACK/error-frame mechanism), tearing is caught by the sequence byte,
and a peer with another definition is caught by the protocol hash in the handshake.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field, fields
from typing import NamedTuple

from ._generated import MESSAGE_INFOS, Message
from .codec import Decoded
from .info import MessageInfo
from .sequence import DIRECTIONS as _DIRECTIONS
from .sequence import SequenceTracker

CAN_DATA_LEN = 8


class _Part(NamedTuple):
    info: MessageInfo
    message_index: int  # index of the message in MESSAGE_INFOS
    part: int
    parts: int
    dlc: int
    payload_struct: struct.Struct


def _build_tables() -> tuple[dict[int, _Part], dict[type, tuple[MessageInfo, struct.Struct]]]:
    parts: dict[int, _Part] = {}
    by_class: dict[type, tuple[MessageInfo, struct.Struct]] = {}
    for index, info in enumerate(MESSAGE_INFOS):
        payload_struct = struct.Struct(info.payload_format)
        by_class[info.message_class] = (info, payload_struct)
        for k, part in enumerate(info.can_parts):
            parts[part.can_id] = _Part(info, index, k, len(info.can_parts), part.length + 1, payload_struct)
    return parts, by_class


_PARTS, _BY_CLASS = _build_tables()


def can_ids(message_type: type) -> tuple[int, ...]:
    """The CAN ids of a message class, part 0 first."""
    return tuple(p.can_id for p in _BY_CLASS[message_type][0].can_parts)


def to_can_frames(message: Message, seq: int) -> list[tuple[int, bytes]]:
    """``[(arbitration_id, data), ...]`` for one message, part 0 first; send them in this order."""
    try:
        info, payload_struct = _BY_CLASS[type(message)]
    except KeyError:
        raise TypeError(f"not a protocol message: {type(message).__name__}") from None
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"sequence number {seq} outside 0..255")
    try:
        payload = payload_struct.pack(*message)
    except struct.error as exc:
        raise ValueError(f"{info.name}: {exc}") from None
    head = bytes([seq])
    return [(p.can_id, head + payload[p.offset : p.offset + p.length]) for p in info.can_parts]


@dataclass
class CanStats:
    """Counters of a :class:`CanReassembler`."""

    frames_received: int = 0
    messages_ok: int = 0
    torn_samples: int = 0  # multi-part samples dropped incomplete (a part lost, reordered or interleaved)
    parts_discarded: int = 0  # CAN frames dropped as part of torn samples
    unknown_ids: int = 0
    length_errors: int = 0  # DLC is not the part's length
    sequence_gaps: int = 0
    duplicate_frames: int = 0
    late_frames: int = 0
    gaps_by_direction: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_DIRECTIONS, 0))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "gaps_by_direction"}


class _Assembly:
    __slots__ = ("chunks", "discard_seq", "next_part", "seq")

    def __init__(self) -> None:
        self.next_part = 0  # 0: idle
        self.seq = -1
        self.discard_seq = -1  # parts with this seq belong to a sample already counted as torn
        self.chunks: list[bytes] = []


class CanReassembler:
    """Feed it received CAN frames; it returns complete messages and counts what it had to drop."""

    def __init__(self) -> None:
        self.stats = CanStats()
        self._assemblies = [_Assembly() for _ in MESSAGE_INFOS]
        self.sequences = SequenceTracker(self.stats)  # per direction
        self._direction_index = {name: i for i, name in enumerate(_DIRECTIONS)}

    def feed(self, arbitration_id: int, data: bytes | bytearray) -> list[Decoded]:
        """One received CAN frame in; the message it completes (if any) out. Never raises on bad input."""
        stats = self.stats
        stats.frames_received += 1
        part = _PARTS.get(arbitration_id)
        if part is None:
            stats.unknown_ids += 1
            return []
        if len(data) != part.dlc:
            stats.length_errors += 1
            return []
        data = bytes(data)
        seq = data[0]
        a = self._assemblies[part.message_index]
        if a.discard_seq == seq:  # a part of a sample already counted as torn
            stats.parts_discarded += 1
            return []
        if part.part == 0:
            if a.next_part == 1 and a.seq == seq:  # a repeated part 0: keep the first copy
                stats.parts_discarded += 1
                return []
            if a.next_part:
                stats.torn_samples += 1
                stats.parts_discarded += len(a.chunks)
            a.discard_seq = -1
            a.seq = seq
            a.chunks = [data]
        elif a.next_part == part.part and a.seq == seq:
            a.chunks.append(data)
        else:
            same_sample = False
            if a.next_part:  # abandon the sample in progress
                stats.torn_samples += 1
                stats.parts_discarded += len(a.chunks)
                same_sample = a.seq == seq
                a.next_part = 0
                a.chunks = []
            if not same_sample:  # a part whose earlier parts never arrived: another torn sample
                stats.torn_samples += 1
            a.discard_seq = seq
            stats.parts_discarded += 1
            return []
        a.next_part = part.part + 1
        if a.next_part < part.parts:
            return []
        a.next_part = 0
        chunks, a.chunks = a.chunks, []
        payload = b"".join(c[1:] for c in chunks)
        message: Message = tuple.__new__(part.info.message_class, part.payload_struct.unpack(payload))
        self.sequences.track(self._direction_index[part.info.direction], seq)
        stats.messages_ok += 1
        return [Decoded(message, seq, b"".join(chunks))]
