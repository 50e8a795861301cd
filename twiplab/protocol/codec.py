"""Serial framing: encode a message to wire bytes, and a streaming decoder for the byte stream.

Frame before COBS: ``version u8 | msg_id u8 | seq u8 | payload | crc u32 (little-endian)``, where
``crc = CRC-32/ISO-HDLC([CRC_EXTRA(msg_id)] + version..payload)``. On the wire: ``COBS(frame) + b"\\x00"``.
Frames are COBS-encoded and decoded with the ``cobs`` package's C implementation (one call per frame
instead of a Python loop over its zeros); the stream decoder then checks the CRC-32 against the residue
constant.
"""

from __future__ import annotations

import struct
from binascii import crc32
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import NamedTuple

from cobs.cobs import DecodeError
from cobs.cobs import decode as cobs_decode
from cobs.cobs import encode as cobs_encode

from ._generated import MAX_ENCODED_LEN, MESSAGE_INFOS, PROTOCOL_VERSION, Message
from .info import MessageInfo
from .sequence import DIRECTIONS as _DIRECTIONS
from .sequence import SequenceTracker

_MIN_FRAME_LEN = 3 + 4  # header + CRC: a frame with an empty payload
CRC32_RESIDUE = 0x2144DF1C  # CRC-32/ISO-HDLC of any message followed by its own CRC (little-endian)
_CRC_STRUCT = struct.Struct("<I")


class Decoded(NamedTuple):
    """One decoded message: the message object (raw values), its sequence number and its bytes.

    ``frame`` is what it was decoded from: on serial the COBS-encoded frame with its 0x00 delimiter
    (equal to ``encode_frame(message, seq)``); on CAN the data fields of its CAN frames, concatenated.
    """

    message: Message
    seq: int
    frame: bytes


class FrameError(ValueError):
    """Raised by :func:`decode_frame`; ``kind`` is the name of the :class:`DecoderStats` counter."""

    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


@dataclass
class DecoderStats:
    """Counters of a :class:`StreamDecoder`. Every non-empty chunk between delimiters counts exactly once
    in ``frames_ok`` or in one of the error counters."""

    frames_ok: int = 0
    crc_errors: int = 0
    framing_errors: int = 0  # invalid COBS, or shorter than header + CRC
    unknown_ids: int = 0
    oversize_frames: int = 0  # more than MAX_ENCODED_LEN bytes before a delimiter
    version_errors: int = 0  # CRC valid, version byte is not PROTOCOL_VERSION
    length_errors: int = 0  # CRC valid, payload length wrong for the message id
    sequence_gaps: int = 0  # frames missing according to the sequence numbers (all directions)
    duplicate_frames: int = 0  # same sequence number as the previous frame of that direction
    late_frames: int = 0  # sequence number behind the latest one (reordered)
    bytes_received: int = 0
    bytes_discarded: int = 0  # bytes of rejected frames, each with its delimiter
    gaps_by_direction: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_DIRECTIONS, 0))

    @property
    def errors(self) -> int:
        """Rejected frames, all kinds."""
        return (
            self.crc_errors
            + self.framing_errors
            + self.unknown_ids
            + self.oversize_frames
            + self.version_errors
            + self.length_errors
        )

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "gaps_by_direction"}


class _Codec(NamedTuple):
    info: MessageInfo
    cls: type
    frame_struct: struct.Struct  # version, id, seq, payload fields
    payload_struct: struct.Struct
    crc_extra: int
    seed: int  # CRC-32 of the CRC_EXTRA byte: the running value the frame CRC continues from
    direction_index: int


def _build_codecs() -> tuple[list[_Codec | None], dict[type, _Codec]]:
    by_id: list[_Codec | None] = [None] * 256
    by_class: dict[type, _Codec] = {}
    for info in MESSAGE_INFOS:
        codec = _Codec(
            info=info,
            cls=info.message_class,
            frame_struct=struct.Struct("<BBB" + info.payload_format[1:]),
            payload_struct=struct.Struct(info.payload_format),
            crc_extra=info.crc_extra,
            seed=crc32(bytes([info.crc_extra])),
            direction_index=_DIRECTIONS.index(info.direction),
        )
        by_id[info.msg_id] = codec
        by_class[info.message_class] = codec
    return by_id, by_class


_BY_ID, _BY_CLASS = _build_codecs()
# Per message id, what the decoder's inner loop needs: class, payload unpacker, encoded frame length
# without delimiter (decoded length + 1 COBS code byte), CRC seed (CRC-32 of CRC_EXTRA), direction index.
_DECODE_TABLE: list[tuple[type, Callable[..., tuple], int, int, int] | None] = [
    None
    if c is None
    else (c.cls, c.payload_struct.unpack_from, c.payload_struct.size + 8, c.seed, c.direction_index)
    for c in _BY_ID
]


# Per message class, what encode_frame needs: the frame packer, the message id, the CRC seed.
_ENCODE_TABLE: dict[type, tuple[Callable[..., bytes], int, int]] = {
    cls: (c.frame_struct.pack, c.info.msg_id, c.seed) for cls, c in _BY_CLASS.items()
}
_pack_crc = _CRC_STRUCT.pack
_new_tuple = tuple.__new__  # a message or Decoded from its values, without NamedTuple's Python-level __new__


def message_info(message_type: type | Message) -> MessageInfo:
    """The :class:`MessageInfo` of a message class or instance."""
    cls = message_type if isinstance(message_type, type) else type(message_type)
    return _BY_CLASS[cls].info


def frame_crc(crc_extra: int, frame: bytes) -> int:
    """The CRC of a frame (everything before the CRC field), seeded with the message's CRC_EXTRA."""
    return crc32(frame, crc32(bytes([crc_extra])))


def encode_frame(message: Message, seq: int) -> bytes:
    """The complete wire frame of ``message`` with sequence number ``seq`` (0..255), ending in 0x00.

    Raises ``ValueError`` when a raw value does not fit its wire type or ``seq`` is out of range.
    """
    try:
        pack, msg_id, seed = _ENCODE_TABLE[type(message)]
    except KeyError:
        raise TypeError(f"not a protocol message: {type(message).__name__}") from None
    try:
        body = pack(PROTOCOL_VERSION, msg_id, seq, *message)
    except struct.error as exc:
        raise ValueError(f"{_BY_CLASS[type(message)].info.name} (seq {seq}): {exc}") from None
    return cobs_encode(body + _pack_crc(crc32(body, seed))) + b"\x00"


def decode_frame(wire: bytes) -> Decoded:
    """Decode exactly one frame (with or without its trailing 0x00); raises :class:`FrameError`."""
    if not wire.endswith(b"\x00"):
        wire += b"\x00"
    if b"\x00" in wire[:-1]:
        raise FrameError("framing_errors")
    decoder = StreamDecoder()
    decoded = decoder.feed(wire)
    if decoded:
        return decoded[0]
    for name in (
        "oversize_frames",
        "framing_errors",
        "unknown_ids",
        "crc_errors",
        "version_errors",
        "length_errors",
    ):
        if getattr(decoder.stats, name):
            raise FrameError(name)
    raise FrameError("framing_errors")  # an empty frame


class StreamDecoder:
    """Turns a serial byte stream, fed in chunks of any size, into :class:`Decoded` messages.

    Never raises on bad input: every rejected frame is counted in :attr:`stats` and skipped, and the
    decoder resynchronises at the next 0x00. Sequence numbers are tracked per direction (the device's
    frames and the host's frames each carry their own counter) by
    :class:`~twiplab.protocol.sequence.SequenceTracker`.
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._pending = b""  # bytes after the last delimiter
        self._overflow = False  # discarding an oversize frame until the next delimiter
        self.sequences = SequenceTracker(self.stats)  # per direction

    def _reject(self, counter: str, length: int) -> None:
        stats = self.stats
        setattr(stats, counter, getattr(stats, counter) + 1)
        stats.bytes_discarded += length + 1

    @property
    def pending_bytes(self) -> int:
        """Bytes received after the last delimiter, not yet decoded."""
        return len(self._pending)

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Decoded]:
        """Decode every frame completed by ``chunk`` (any size, even empty); keeps the unfinished rest."""
        if type(chunk) is not bytes:
            chunk = bytes(chunk)
        size = len(chunk)
        self.stats.bytes_received += size
        one_frame = chunk.find(0) == size - 1 and size > _MIN_FRAME_LEN + 1
        if one_frame and not self._pending and not self._overflow:
            # One whole frame, as one write of a link puts it on the wire (the usual case): the chunk is the
            # frame. Accepted here only when it is valid and in sequence; anything else, the stream's way.
            try:
                buf = cobs_decode(chunk[:-1])
            except DecodeError:
                return self._feed(chunk)
            entry = _DECODE_TABLE[buf[1]]
            if entry is not None:
                cls, unpack_from, expected_len, seed, direction = entry
                seq = buf[2]
                last_seq = self.sequences.last
                last = last_seq[direction]
                if (
                    size == expected_len + 1
                    and crc32(buf, seed) == CRC32_RESIDUE
                    and buf[0] == PROTOCOL_VERSION
                    and ((seq - last) & 0xFF) == 1
                    and last >= 0
                ):
                    last_seq[direction] = seq
                    self.stats.frames_ok += 1
                    return [_new_tuple(Decoded, (_new_tuple(cls, unpack_from(buf, 3)), seq, chunk))]
        return self._feed(chunk)

    def _feed(self, chunk: bytes) -> list[Decoded]:
        """:meth:`feed` of any chunk (its bytes already counted)."""
        stats = self.stats
        data = self._pending + chunk if self._pending else chunk
        candidates = data.split(b"\x00")
        pending = candidates.pop()
        if self._overflow:
            if not candidates:  # still inside the oversize frame
                stats.bytes_discarded += len(pending)
                self._pending = b""
                return []
            first = candidates[0]
            stats.bytes_discarded += len(first) + 1
            candidates[0] = b""
            self._overflow = False
        if len(pending) > MAX_ENCODED_LEN:
            self._reject("oversize_frames", len(pending) - 1)  # its delimiter has not arrived yet
            self._overflow = True
            pending = b""
        self._pending = pending
        if not candidates:
            return []

        out: list[Decoded] = []
        append = out.append
        table = _DECODE_TABLE
        sequences = self.sequences
        last_seq = sequences.last
        max_len = MAX_ENCODED_LEN
        min_len = _MIN_FRAME_LEN
        version = PROTOCOL_VERSION
        residue = CRC32_RESIDUE
        new = tuple.__new__
        decoded_type = Decoded
        for enc in candidates:
            n = len(enc)
            if n <= min_len or n > max_len:
                if n:  # n == 0: an idle delimiter, not an error
                    self._reject("framing_errors" if n <= min_len else "oversize_frames", n)
                continue
            try:
                buf = cobs_decode(enc)
            except DecodeError:
                self._reject("framing_errors", n)
                continue
            entry = table[buf[1]]
            if entry is None:
                self._reject("unknown_ids", n)
                continue
            cls, unpack_from, expected_len, seed, direction = entry
            # CRC-32 continued from CRC_EXTRA over the frame and its own CRC: the constant residue.
            if crc32(buf, seed) != residue:
                self._reject("crc_errors", n)
                continue
            if buf[0] != version:
                self._reject("version_errors", n)
                continue
            if n != expected_len:
                self._reject("length_errors", n)
                continue
            seq = buf[2]
            if ((seq - last_seq[direction]) & 0xFF) == 1 and last_seq[direction] >= 0:
                last_seq[direction] = seq  # in order (SequenceTracker.track's usual case, inline)
            else:
                sequences.track(direction, seq)
            append(new(decoded_type, (new(cls, unpack_from(buf, 3)), seq, enc + b"\x00")))
        stats.frames_ok += len(out)
        return out
