"""The one reader of twiplab's MCAP logs (and of any MCAP with protobuf or JSON channels).

:func:`read_log` returns a :class:`Log`: every topic as numpy columns, the metadata, and what is wrong with
the file. It needs no summary section, so it reads files cut short by a crash up to their last complete
record, and it checks every CRC the file carries (each chunk's, the data section's, the summary's): a
damaged chunk is named in :attr:`Log.damage` and skipped, and reading goes on with the next undamaged
record (found again by its structure and CRC when a length field itself is damaged).

The failure rule is the same for every caller: :class:`~twiplab.errors.LogFormatError` (one line naming the
file) only when the file holds nothing the caller can use (missing, unreadable, not MCAP, no messages of
the wanted topics); otherwise the log is returned with whatever could be read, and
:meth:`Log.what_is_wrong` is the one line a command prints (exit code 2) after showing it.

Speed: the top-level records are walked in Python, but inside a chunk each *run* of back-to-back Message
records of one channel and one size (what :class:`~twiplab.log.writer.LogWriter` writes: a block of a
channel's fixed-layout records) is taken in one step: the run's extent is found by checking every record's
opcode, length and channel id with numpy (exact: record k+1 starts where record k's length says), and its
payloads and log times are gathered as strided numpy views. Other protobuf channels are decoded with the
protobuf runtime from the schema stored in the file, JSON channels as their numeric fields.

Time: MCAP ``log_time`` is wall-clock ns since the Unix epoch from the ``twiplab.clock`` metadata on
(:data:`~twiplab.log.records.META_CLOCK` states the epoch); :attr:`TopicData.log_time_ns` is experiment
time (log_time minus that epoch), so older logs, whose log_time was experiment time, read the same.
"""

from __future__ import annotations

import json
import mmap
import struct
import zlib
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2
from mcap.opcode import Opcode

from twiplab.errors import LogFormatError
from twiplab.log.catalog import decodable_specs
from twiplab.log.foxglove import TOPICS as FOXGLOVE_TOPICS
from twiplab.log.records import META_CLOCK, META_EXPERIMENT, META_SUMMARY
from twiplab.log.schema import (
    _SCALARS,
    RecordCodec,
    RecordSpec,
    message_class_from_schema,
    schema_bytes,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 28  # an uncompressed chunk larger than this is refused as damaged (twiplab's ≤ 1 MiB)
_MESSAGE_HEAD = 31  # opcode(1) + length(8) + channel(2) + sequence(4) + log_time(8) + publish_time(8)
_COMPRESSIONS = ("", "zstd", "lz4")
_TOP_LEVEL = {int(op) for op in Opcode}
_Data = bytes | mmap.mmap  # a whole file: its bytes, or mapped


# =========================================================================================================
# What a reader returns
# =========================================================================================================


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Damage:
    """A damaged part of the file, skipped: where (bytes), and what is wrong."""

    start: int
    end: int
    what: str

    def __str__(self) -> str:
        return f"bytes {self.start}-{self.end}: {self.what}"


@dataclass(frozen=True)
class JoinedBytes:
    """A bytes field of every message of a topic, back to back (``data``), and the length of each
    message's value (``lengths``): what a caller wanting the stream a link carried reads, without an
    object per message (:func:`read_log` ``joined``)."""

    data: bytes
    lengths: np.ndarray

    def __len__(self) -> int:
        return len(self.lengths)

    def split(self) -> list[bytes]:
        """Each message's value, in order."""
        return _split_payloads(self.data, self.lengths)


@dataclass
class TopicData:
    """One topic's messages as columns; ``log_time_ns`` is experiment time (ns), ``t`` the same in s.
    ``joined``: the bytes fields asked for joined (:func:`read_log`), instead of as columns."""

    topic: str
    schema_name: str
    log_time_ns: np.ndarray
    columns: dict[str, np.ndarray]
    joined: dict[str, JoinedBytes] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.log_time_ns)

    @property
    def t(self) -> np.ndarray:
        return self.log_time_ns * 1e-9

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


@dataclass
class Log:
    path: Path
    topics: dict[str, TopicData]
    metadata: dict[str, dict[str, str]]
    complete: bool  # the data section ended (DataEnd reached): not cut short
    problem: str | None  # where and why reading stopped early (cut short), None if it did not
    channels: dict[int, ChannelInfo]
    undecodable: dict[str, str] = field(default_factory=dict)  # topic -> why
    damage: list[Damage] = field(default_factory=list)  # damaged parts skipped (CRC, structure)
    chunks_read: int = 0
    file_size: int = 0
    epoch_ns: int = 0  # MCAP log_time of experiment time t = 0

    def topic(self, name: str) -> TopicData:
        try:
            return self.topics[name]
        except KeyError:
            have = ", ".join(sorted(self.topics)) or "none"
            raise LogFormatError(f"{self.path}: no topic {name} in this log (topics: {have})") from None

    def experiment(self) -> dict[str, Any]:
        """The resolved experiment recorded in the log (``{}`` if none); one line if it is unreadable."""
        meta = self.metadata.get(META_EXPERIMENT, {})
        if "resolved" not in meta:
            return {}
        try:
            value = json.loads(meta["resolved"])
        except ValueError:
            raise LogFormatError(f"{self.path}: the recorded experiment is damaged (not JSON)") from None
        if not isinstance(value, dict):
            raise LogFormatError(f"{self.path}: the recorded experiment is damaged (not a mapping)")
        return value

    @property
    def summary(self) -> dict[str, Any] | None:
        meta = self.metadata.get(META_SUMMARY)
        if not meta or "json" not in meta:
            return None
        try:
            value = json.loads(meta["json"])
        except ValueError:
            return None
        return value if isinstance(value, dict) else None

    def what_is_wrong(self, topics: Iterable[str] | None = None) -> str | None:
        """What is wrong with this log, as one clause; None if nothing is (see the module docstring)."""
        return what_is_wrong(self, topics)


# =========================================================================================================
# Record parsing (spec: https://mcap.dev/spec)
# =========================================================================================================


class _Buf:
    """A cursor over one record's body; every read is bounds-checked against ``end``."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: _Data | memoryview, pos: int, end: int) -> None:
        self.data = data
        self.pos = pos
        self.end = end

    def _take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise ValueError("field runs past the record")
        self.pos = p + n
        return p

    def u16(self) -> int:
        return int(struct.unpack_from("<H", self.data, self._take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack_from("<I", self.data, self._take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack_from("<Q", self.data, self._take(8))[0])

    def raw(self, n: int) -> bytes:
        p = self._take(n)
        return bytes(self.data[p : p + n])

    def string(self) -> str:
        return self.raw(self.u32()).decode("utf-8")

    def bytes32(self) -> bytes:
        return self.raw(self.u32())

    def strmap(self) -> dict[str, str]:
        n = self.u32()
        end = self.pos + n
        if end > self.end:
            raise ValueError("map runs past the record")
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        if self.pos != end:
            raise ValueError("map length does not match its entries")
        return out

    def done(self) -> None:
        if self.pos != self.end:
            raise ValueError("record length does not match its fields")


def _metadata(data: _Data, s: int, e: int) -> tuple[str, dict[str, str]]:
    b = _Buf(data, s, e)
    name = b.string()
    values = b.strmap()
    b.done()
    return name, values


def _schema(data: _Data, s: int, e: int) -> tuple[int, tuple[str, str, bytes]]:
    b = _Buf(data, s, e)
    sid = b.u16()
    name, encoding, body = b.string(), b.string(), b.bytes32()
    b.done()
    return sid, (name, encoding, body)


def _channel(data: _Data, s: int, e: int) -> tuple[int, int, str, str, dict[str, str]]:
    b = _Buf(data, s, e)
    cid, sid = b.u16(), b.u16()
    topic, encoding, meta = b.string(), b.string(), b.strmap()
    b.done()
    return cid, sid, topic, encoding, meta


@dataclass
class _ChunkHeader:
    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data_start: int
    data_end: int


_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, CRC, compression name's length
_RECORD_HEAD = struct.Struct("<BQ")  # a record's opcode and length
_INDEX_HEAD = struct.Struct("<BQHI")  # a MessageIndex record's opcode, length, channel, entries' length
_U64 = struct.Struct("<Q")


def _chunk_header(data: _Data, s: int, e: int) -> _ChunkHeader:
    """A Chunk record's fields (its records' bytes at ``data_start:data_end``); ValueError if malformed."""
    head = s + _CHUNK_HEAD.size
    if head > e:
        raise ValueError("field runs past the record")
    t0, t1, usize, crc, clen = _CHUNK_HEAD.unpack_from(data, s)
    if clen > 8:
        raise ValueError("compression name too long")
    if head + clen + 8 > e:
        raise ValueError("field runs past the record")
    compression = bytes(data[head : head + clen]).decode("utf-8")
    (rlen,) = _U64.unpack_from(data, head + clen)
    start = head + clen + 8
    if start + rlen > e:
        raise ValueError("field runs past the record")
    if start + rlen != e:
        raise ValueError("record length does not match its fields")
    if compression not in _COMPRESSIONS:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if usize > MAX_CHUNK_BYTES:
        raise ValueError(f"claims {usize} bytes uncompressed (more than {MAX_CHUNK_BYTES})")
    return _ChunkHeader(t0, t1, usize, crc, compression, start, start + rlen)


def _decompress(data: _Data, h: _ChunkHeader, dctx: zstandard.ZstdDecompressor) -> bytes:
    raw = data[h.data_start : h.data_end]
    if h.compression == "zstd":
        size = zstandard.frame_content_size(raw)
        if size not in (-1, h.uncompressed_size):
            raise ValueError(f"zstd frame holds {size} bytes, the chunk says {h.uncompressed_size}")
        out = dctx.decompress(raw, max_output_size=h.uncompressed_size)
    elif h.compression == "lz4":
        import lz4.frame

        out = lz4.frame.LZ4FrameDecompressor().decompress(raw, max_length=h.uncompressed_size)
    else:
        out = bytes(raw)
    if len(out) != h.uncompressed_size:
        raise ValueError(f"decompresses to {len(out)} bytes, the chunk says {h.uncompressed_size}")
    if h.crc and zlib.crc32(out) != h.crc:
        raise ValueError("CRC mismatch (the chunk's data is altered)")
    return out


# =========================================================================================================
# The scan
# =========================================================================================================


class _Block:
    """Back-to-back Message records of one channel, copied out of their chunks: either whole
    (``records``: one row of ``record size`` bytes per message: opcode, length, channel, sequence, times,
    payload) or, for a fixed-layout twiplab record, split into per-field ``columns`` with the log times and
    sequence numbers beside them (arrays with room to grow: the first ``n`` rows hold messages)."""

    def __init__(
        self, records: np.ndarray | None = None, codec: RecordCodec | None = None, room: int = 0
    ) -> None:
        self.records = records
        self.columns: dict[str, np.ndarray] | None = None
        self.log_times = np.empty(room, dtype="<u8")
        self.sequences = np.empty(room, dtype="<u4")
        self.n = len(records) if records is not None else 0
        if codec is not None:
            dtype = codec.numpy_dtype
            self.columns = {f.name: np.empty(room, dtype=dtype[f.name]) for f in codec.spec.fields}

    def __len__(self) -> int:
        return self.n

    def times(self) -> np.ndarray:
        if self.records is None:
            return self.log_times[: self.n]
        return np.ascontiguousarray(self.records[:, 15:23]).view("<u8").reshape(-1)

    def seqs(self) -> np.ndarray:
        if self.records is None:
            return self.sequences[: self.n]
        return np.ascontiguousarray(self.records[:, 11:15]).view("<u4").reshape(-1)

    def column(self, name: str) -> np.ndarray:
        assert self.columns is not None
        return self.columns[name][: self.n]

    def append(self, values: np.ndarray, records: np.ndarray) -> None:
        """Add fixed-layout messages: ``values`` (structured, the record's dtype) of ``records``."""
        assert self.columns is not None
        m, end = len(values), self.n + len(values)
        if end > len(self.log_times):  # grow by 4x: arrays are touched only where written
            room = max(4 * len(self.log_times), end, _SPLIT_ROWS)
            self.columns = {k: _grown(v, self.n, room) for k, v in self.columns.items()}
            self.log_times = _grown(self.log_times, self.n, room)
            self.sequences = _grown(self.sequences, self.n, room)
        for name, col in self.columns.items():
            col[self.n : end] = values[name]
        self.log_times[self.n : end] = records[:, 15:23].view("<u8").reshape(m)
        self.sequences[self.n : end] = records[:, 11:15].view("<u4").reshape(m)
        self.n = end


def _grown(a: np.ndarray, n: int, size: int) -> np.ndarray:
    out = np.empty(size, dtype=a.dtype)
    out[:n] = a[:n]
    return out


@dataclass
class _Parts:
    """Where one channel's messages are, in file order: blocks copied out of chunks, and single records."""

    blocks: list[_Block] = field(default_factory=list)
    raw: list[tuple[int, int, bytes]] = field(default_factory=list)  # (sequence, log_time, payload)
    order: list[tuple[bool, int]] = field(default_factory=list)  # (True, block i) / (False, raw i)
    codec: RecordCodec | None = None  # fixed-layout record: split into columns as read, via ``pending``
    pending: np.ndarray | None = None  # (rows, record size): whole records waiting to be split
    pending_rows: int = 0

    def count(self) -> int:
        return len(self.raw) + sum(len(b) for b in self.blocks) + self.pending_rows


_HEAD = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2")])  # a Message record's first 11 bytes
_HEAD_VOID = np.dtype("V11")
_OP_MESSAGE = int(Opcode.MESSAGE)
_SPLIT_ROWS = 1 << 14  # records of a fixed-layout channel are split into columns this many at a time


def _run_length(buf: bytes, pos: int, rs: int, length: int, cid: int) -> int:
    """How many back-to-back Message records of content ``length`` on channel ``cid`` start at ``pos``.

    Exact, not a guess: record k starts at pos + k·rs because every record before it has length ``length``,
    and each one's opcode, length and channel id (its first 11 bytes, compared whole) are checked. Checked
    in growing windows, so records of varying size (one-record runs) cost O(1) each.
    """
    total = (len(buf) - pos) // rs
    if total <= 1:
        return 1
    head = np.ndarray((1,), _HEAD_VOID, buf, pos)[0]  # the first record's head: what every one must match
    done = 1
    window = 128
    while done < total:
        k = min(window, total - done)
        ok = np.ndarray((k,), _HEAD_VOID, buf, pos + done * rs, (rs,)) == head
        if not ok.all():
            return done + int(np.argmin(ok))
        done += k
        window *= 8
    return done


_ChannelRecord = tuple[int, str, str, dict[str, str]]  # (schema id, topic, message encoding, metadata)
# a chunk's records: runs of Message records (channel id, offset, count, record size); Schema and Channel
# records by id
_SchemaRecord = tuple[str, str, bytes]  # (name, encoding, data)
_ChunkRecords = tuple[list[tuple[int, int, int, int]], dict[int, _SchemaRecord], dict[int, _ChannelRecord]]


def _walk_chunk(inner: bytes) -> _ChunkRecords:
    """The records of a decompressed chunk: the runs of Message records (channel id, offset, count, record
    size), and the Schema and Channel records (a later one of the same id replaces an earlier one). Raises
    ValueError if a record is malformed."""
    size = len(inner)
    pos = 0
    unpack = struct.unpack_from
    runs: list[tuple[int, int, int, int]] = []
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, _ChannelRecord] = {}
    while pos < size:
        if pos + 9 > size:
            raise ValueError("a record inside the chunk is cut")
        op, length = unpack("<BQ", inner, pos)
        rs = 9 + length
        if pos + rs > size:
            raise ValueError("a record inside the chunk runs past it")
        if op == Opcode.MESSAGE:
            if length < 22:
                raise ValueError("message record too short")
            (cid,) = unpack("<H", inner, pos + 9)
            m = _run_length(inner, pos, rs, length, cid)
            runs.append((cid, pos, m, rs))
            pos += m * rs
            continue
        if op == Opcode.SCHEMA:
            sid, schema = _schema(inner, pos + 9, pos + rs)
            schemas[sid] = schema
        elif op == Opcode.CHANNEL:
            cid, sid, topic, enc, meta = _channel(inner, pos + 9, pos + rs)
            channels[cid] = (sid, topic, enc, meta)
        elif op not in _TOP_LEVEL:
            raise ValueError(f"unknown record opcode 0x{op:02x} inside the chunk")
        pos += rs
    return runs, schemas, channels


def _fixed_values(codec: RecordCodec, records: np.ndarray) -> np.ndarray | None:
    """The field values of fixed-layout records (rows of whole Message records) as a structured view of
    them, or None if any row is not in the codec's layout (its size, or a tag byte, differs)."""
    dtype = _record_dtype(codec.spec)
    n, rs = records.shape
    if rs - _MESSAGE_HEAD != dtype.itemsize:
        return None
    tag_at, tag_bytes = _tag_positions(codec)
    if n and not np.array_equal(records[:, tag_at], np.broadcast_to(tag_bytes, (n, len(tag_bytes)))):
        return None
    return np.ndarray((n,), dtype, records, _MESSAGE_HEAD, (rs,))


@cache
def _codec_tags(spec: RecordSpec) -> tuple[np.ndarray, np.ndarray]:
    codec = RecordCodec(spec)
    at: list[int] = []
    pos = _MESSAGE_HEAD
    for tag, f in zip(codec.tags, spec.fields, strict=True):
        at.extend(range(pos, pos + len(tag)))
        pos += len(tag) + _record_dtype(spec)[f.name].itemsize
    return np.array(at, dtype=np.intp), np.frombuffer(b"".join(codec.tags), dtype=np.uint8)


def _tag_positions(codec: RecordCodec) -> tuple[np.ndarray, np.ndarray]:
    """Where the tag bytes of a fixed-layout record are within a whole Message record, and their values."""
    return _codec_tags(codec.spec)


class _Scan:
    """Everything read from one file; records of a chunk are committed only when the whole chunk is sound."""

    def __init__(self, want: set[str] | None, to_columns: bool = False, defer: bool = False) -> None:
        self.to_columns = to_columns  # split fixed-layout records into columns as chunks are read
        # chunks holding only channels not asked for, not decompressed (see :meth:`deferred_sound`):
        # (chunk header, messages per channel as its message indexes list them)
        self.defer = defer and want is not None
        self.deferred: list[tuple[_ChunkHeader, dict[int, int]]] = []
        self.doubt = False  # something a deferred chunk might have defined was missing when needed
        self.data_sound = False  # the data section's CRC is present and matches
        self.summary_added = False  # the summary names a schema or channel the data section did not
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channel_records: dict[int, tuple[int, str, str, dict[str, str]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.parts: dict[int, _Parts] = {}
        self.want = want
        self.damage: list[Damage] = []
        self.chunks = 0  # sound chunks read
        self.seen = 0  # chunk records met
        self.complete = False
        self.problem: str | None = None
        self.library = ""
        self.claimed_messages: int | None = None  # the summary's Statistics.message_count
        self.skipped = 0  # messages of topics not asked for (not kept)
        self.expected: dict[int, int] = {}  # channel -> messages, as the summary claims (room to allocate)

    def messages_read(self) -> int:
        return self.skipped + sum(p.count() for p in self.parts.values())

    def message(self, data: _Data, s: int, e: int) -> None:
        if e - s < 22:
            raise ValueError("message record too short")
        cid, seq, lt = struct.unpack_from("<HIQ", data, s)
        if self.deferred and cid not in self.channel_records:
            self.doubt = True
        p = self.parts.setdefault(cid, _Parts())
        self.flush(p, cid)
        p.order.append((False, len(p.raw)))
        p.raw.append((seq, lt, bytes(data[s + 22 : e])))

    def chunk(self, inner: bytes) -> None:
        """Walk one decompressed chunk (raises ValueError if any record is malformed: nothing committed)."""
        runs, schemas, channels = _walk_chunk(inner)
        self.schemas.update(schemas)
        for cid, ch in channels.items():
            self.channel_records.setdefault(cid, ch)
        for cid, off, n, rs in runs:
            known = self.channel_records.get(cid)
            if known is None and self.deferred:
                self.doubt = True
            if self.want is not None and known is not None and known[1] not in self.want:
                self.skipped += n  # a topic not asked for: counted only
                continue
            p = self.parts.get(cid)
            if p is None:
                p = self.parts[cid] = _Parts(codec=self._codec(cid))
            run = np.ndarray((n, rs), np.uint8, inner, off, (rs, 1))
            if p.codec is not None and rs - _MESSAGE_HEAD == _record_dtype(p.codec.spec).itemsize:
                self.pend(p, cid, run)
            else:
                self.flush(p, cid)
                p.order.append((True, len(p.blocks)))
                p.blocks.append(_Block(records=run.copy()))
        self.chunks += 1

    def deferrable(self, index: dict[int, int]) -> bool:
        """Whether a chunk can be left compressed: its message indexes name only known channels, none of a
        topic asked for (counted from the index; checked at the end, :meth:`deferred_sound`)."""
        if not self.defer or not index:
            return False
        want, known = self.want, self.channel_records
        assert want is not None
        return all(cid in known and known[cid][1] not in want for cid in index)

    def deferred_sound(self, data: _Data, dctx: zstandard.ZstdDecompressor) -> bool:
        """Whether the chunks left compressed hold what their indexes say and nothing else a reader keeps
        (no Schema or Channel record, no damage): then the scan is what reading every chunk gives. Taken as
        proven when the file is complete, its data section's CRC matches, nothing was damaged or missing
        and the summary names no schema or channel the data section did not (MCAP identifies a schema and
        a channel by its id: a chunk cannot redefine one); else each is decompressed and checked."""
        if self.complete and self.data_sound and not (self.damage or self.doubt or self.summary_added):
            return True
        for h, listed in self.deferred:
            try:
                runs, schemas, channels = _walk_chunk(_decompress(data, h, dctx))
            except (ValueError, zstandard.ZstdError, RuntimeError, MemoryError):
                return False
            held: dict[int, int] = {}
            for cid, _, n, _ in runs:
                held[cid] = held.get(cid, 0) + n
            if schemas or channels or held != {cid: n for cid, n in listed.items() if n}:
                return False
        return True

    def _codec(self, cid: int) -> RecordCodec | None:
        """The fixed-layout record channel ``cid`` holds, when its records are split into columns as read."""
        if not self.to_columns or cid not in self.channel_records:
            return None
        sid, _topic, enc, _ = self.channel_records[cid]
        sname, senc, sdata = self.schemas.get(sid, ("", "", b""))
        if enc != "protobuf" or senc != "protobuf":
            return None
        spec = _known_spec(sname, sdata)
        if spec is None:
            return None
        codec = _record_codec(spec)
        return codec if codec.fixed_layout else None

    def pend(self, p: _Parts, cid: int, run: np.ndarray) -> None:
        """Copy fixed-layout records into the channel's buffer (one buffer per channel, reused), splitting
        it into columns whenever it is full."""
        while len(run):
            if p.pending is None:
                p.pending = np.empty((_SPLIT_ROWS, run.shape[1]), dtype=np.uint8)
            k = min(len(run), _SPLIT_ROWS - p.pending_rows)
            p.pending[p.pending_rows : p.pending_rows + k] = run[:k]
            p.pending_rows += k
            run = run[k:]
            if p.pending_rows == _SPLIT_ROWS:
                self.flush(p, cid)

    def flush(self, p: _Parts, cid: int) -> None:
        """Split the records waiting on channel ``cid`` (``p``) into columns (kept whole if they are not in
        the record's layout)."""
        if not p.pending_rows:
            return
        assert p.codec is not None and p.pending is not None
        records = p.pending[: p.pending_rows]
        p.pending_rows = 0
        values = _fixed_values(p.codec, records)
        if values is None:
            p.order.append((True, len(p.blocks)))
            p.blocks.append(_Block(records=records.copy()))
            return
        last = p.blocks[p.order[-1][1]] if p.order and p.order[-1][0] else None
        if last is None or last.columns is None:  # room for what the summary says the channel holds
            last = _Block(codec=p.codec, room=max(self.expected.get(cid, 0) - p.count(), 0))
            p.order.append((True, len(p.blocks)))
            p.blocks.append(last)
        last.append(values, records)

    def finish(self) -> None:
        for cid, p in self.parts.items():
            self.flush(p, cid)
            p.pending = None

    def channels(self) -> dict[int, ChannelInfo]:
        out = {}
        for cid, (sid, topic, enc, meta) in self.channel_records.items():
            sname, senc, sdata = self.schemas.get(sid, ("", "", b""))
            out[cid] = ChannelInfo(cid, topic, enc, sname, senc, sdata, meta)
        return out


def _plausible(data: _Data, pos: int, dctx: zstandard.ZstdDecompressor) -> bool:
    """Whether a sound record starts at ``pos`` (used to find the next record after damage)."""
    n = len(data)
    if pos + 9 > n:
        return False
    op, length = struct.unpack_from("<BQ", data, pos)
    s, e = pos + 9, pos + 9 + length
    if e > n:
        return False
    try:
        if op == Opcode.CHUNK:
            _decompress(data, _chunk_header(data, s, e), dctx)
        elif op == Opcode.METADATA:
            _metadata(data, s, e)
        elif op == Opcode.DATA_END:  # (9 bytes 0x0f 04 00.. occur in data: the footer must confirm it)
            expected = _data_end_end(data)
            return length == 4 and (expected is None or e == expected)
        elif op == Opcode.MESSAGE_INDEX:
            b = _Buf(data, s, e)
            b.u16()
            k = b.u32()
            return k % 16 == 0 and length == 6 + k
        else:
            return False
    except (ValueError, zstandard.ZstdError, RuntimeError, UnicodeDecodeError, MemoryError):
        return False
    return True


_FOOTER_HEAD = struct.Struct("<BQQQI")  # the footer: opcode, length (20), summary start, offsets' start, CRC
_FOOTER_FROM_END = _FOOTER_HEAD.size + len(MCAP_MAGIC)  # where the footer starts, counted from the file's end


def _footer(data: _Data) -> tuple[int, int, int, int] | None:
    """The file's footer: (where it starts, the summary's start, the summary offsets' start, the summary's
    CRC); None if the file does not end in the magic after a Footer record of 20 bytes."""
    n = len(data)
    fpos = n - _FOOTER_FROM_END
    if fpos < len(MCAP_MAGIC) or data[n - len(MCAP_MAGIC) :] != MCAP_MAGIC:
        return None
    op, length, summary_start, offsets_start, crc = _FOOTER_HEAD.unpack_from(data, fpos)
    if op != Opcode.FOOTER or length != 20:
        return None
    return fpos, summary_start, offsets_start, crc


def _summary_crc_matches(data: _Data, footer: tuple[int, int, int, int]) -> bool:
    """Whether the summary section (from its start through the footer's offsets) has the footer's CRC; a
    CRC of 0 is none (the writer did not compute it)."""
    fpos, summary_start, _, crc = footer
    return not crc or zlib.crc32(memoryview(data)[summary_start : fpos + 9 + 16]) == crc


def _data_end_end(data: _Data) -> int | None:
    """Where the file's DataEnd record ends, as its footer says (the summary's start, else the summary
    offsets', else the footer's own); None if the file has no sound footer (cut short, or damaged there)."""
    footer = _footer(data)
    if footer is None:
        return None
    fpos, summary_start, offsets_start, _ = footer
    end = summary_start or offsets_start or fpos
    return end if end <= fpos else None


def _message_indexes(data: _Data, pos: int) -> tuple[dict[int, int], int, int]:
    """Messages per channel as the MessageIndex records that follow a chunk (from ``pos``) list them, read
    up to the first record that is not a sound MessageIndex: only a claim (see :meth:`_Scan.deferrable`);
    and where those records end and the last of them starts (−1: none), for the scan to step over them
    (each is sound as the scan reads a MessageIndex)."""
    n = len(data)
    out: dict[int, int] = {}
    unpack = _INDEX_HEAD.unpack_from
    last = -1
    while pos + 15 <= n:
        op, length, cid, size = unpack(data, pos)
        if op != Opcode.MESSAGE_INDEX or size % 16 or length != 6 + size or pos + 9 + length > n:
            break
        out[cid] = out.get(cid, 0) + size // 16
        last = pos
        pos += 9 + length
    return out, pos, last


def _resync(data: _Data, start: int, dctx: zstandard.ZstdDecompressor) -> int | None:
    """The offset of the next sound chunk, metadata or DataEnd record after ``start`` (None: none)."""
    find = data.find
    candidates = [find(bytes([op]), start) for op in (Opcode.CHUNK, Opcode.METADATA, Opcode.DATA_END)]
    while True:
        live = [c for c in candidates if c >= 0]
        if not live:
            return None
        pos = min(live)
        if _plausible(data, pos, dctx):
            return pos
        candidates = [find(bytes([data[c]]), c + 1) if c == pos else c for c in candidates]


# Records whose fields account for their whole length (a flipped length bit makes them unreadable).
_LENGTH_CONFIRMED = frozenset(
    {Opcode.CHUNK, Opcode.METADATA, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.HEADER, Opcode.MESSAGE_INDEX}
)
_RELEASE_BYTES = 1 << 25  # a mapped file's pages are given back every 32 MiB the scan passes


class _DataCrc:
    """The CRC-32 of the data section, computed as the scan passes (so a mapped file's pages can be given
    back behind it)."""

    def __init__(self, data: _Data) -> None:
        self.data = data
        self.pos = 0
        self.crc = 0
        self.released = 0
        self.can_release = isinstance(data, mmap.mmap) and hasattr(data, "madvise")

    def to(self, pos: int) -> int:
        if pos > self.pos:
            with memoryview(self.data)[self.pos : pos] as view:
                self.crc = zlib.crc32(view, self.crc)
            self.pos = pos
        return self.crc

    def release(self, pos: int) -> None:
        """Give back the mapped pages before ``pos`` (they are read again from the page cache if needed)."""
        if not self.can_release or pos - self.released < _RELEASE_BYTES:
            return
        self.to(pos)
        end = pos - pos % mmap.PAGESIZE
        assert isinstance(self.data, mmap.mmap)
        self.data.madvise(mmap.MADV_DONTNEED, self.released, end - self.released)
        self.released = end


# The most rows the summary's claim may make room for in one channel: the file's bytes over this (a
# message takes more, compressed: some 70 bytes in a twiplab log), and at most _MAX_CLAIMED_ROWS (4.6 h at
# 1 kHz). More rows than that are still read, into further blocks.
_CLAIMED_BYTES_PER_ROW = 8
_MAX_CLAIMED_ROWS = 1 << 24


def _claimed_counts(data: _Data) -> dict[int, int]:
    """Messages per channel as the summary's Statistics record claims them ({} if there is none, or if
    the summary's CRC or the Statistics' own total disagrees): only a hint of how much room to allocate,
    read before the scan, and never more than the file could hold (whatever the file holds is what
    counts: a damaged or crafted claim costs at most a copy, never memory it names)."""
    footer = _footer(data)
    if footer is None or not 0 < footer[1] < footer[0]:
        return {}
    if not _summary_crc_matches(data, footer):
        return {}
    fpos, pos = footer[:2]
    most = min(len(data) // _CLAIMED_BYTES_PER_ROW, _MAX_CLAIMED_ROWS)
    try:
        while pos + 9 <= fpos:
            op, length = struct.unpack_from("<BQ", data, pos)
            if op == Opcode.STATISTICS:
                (total,) = struct.unpack_from("<Q", data, pos + 9)
                body = pos + 9 + 46  # the map after the counts (42 bytes) and its byte length
                (size,) = struct.unpack_from("<I", data, body - 4)
                if body + size > fpos:
                    return {}
                pairs = list(struct.iter_unpack("<HQ", data[body : body + size - size % 10]))
                if sum(count for _, count in pairs) != total:
                    return {}
                return {cid: min(count, most) for cid, count in pairs}
            pos += 9 + length
    except struct.error:
        pass
    return {}


def _scan(data: _Data, want: set[str] | None, *, to_columns: bool = False, defer: bool = True) -> _Scan:
    """Walk the file. ``to_columns``: split fixed-layout records into columns as each chunk is read (what
    :func:`read_log` wants: the decompressed chunks are not kept), else keep every record whole.

    ``defer``: a chunk whose message indexes name only channels not in ``want`` is not decompressed (a
    log that puts topics into chunks of their own is read at the cost of the topics asked for); if the
    file does not prove that such chunks hold nothing else (:meth:`_Scan.deferred_sound`), it is read
    again with every chunk decompressed, so the result is the same either way."""
    sc = _Scan(want, to_columns, defer)
    if to_columns:
        sc.expected = _claimed_counts(data)
    dctx = zstandard.ZstdDecompressor()
    data_crc = _DataCrc(data)
    n = len(data)
    pos = len(MCAP_MAGIC)
    end_read = pos  # end of the last record read
    # Where to look back from when a record is unreadable (a damaged length may have carried the scan past
    # sound records): the start of the first record read since the last one whose fields account for its
    # whole length (_LENGTH_CONFIRMED). A record the scan only steps over (a message outside a chunk, an
    # attachment...) may be where a damaged length landed, and its own length then means nothing.
    last = pos - 1
    confirmed = True  # whether the last record read had its length confirmed
    indexes_end = last_index = -1  # after a chunk: where its MessageIndex records end, the last's start
    while pos < n:
        data_crc.release(pos)
        bad: str | None = None
        if pos + 9 > n:
            sc.problem = f"file ends inside a record at byte {pos} of {n}"
            break
        op, length = _RECORD_HEAD.unpack_from(data, pos)
        s, e = pos + 9, pos + 9 + length
        if op not in _TOP_LEVEL or op == Opcode.FOOTER:
            bad = f"no record can start here (opcode 0x{op:02x})"
        elif e > n:
            bad = f"a record claims {length} bytes, past the end of the file"
        else:
            try:
                if op == Opcode.CHUNK:
                    h = _chunk_header(data, s, e)
                    sc.seen += 1
                    index, indexes_end, last_index = _message_indexes(data, e)
                    if sc.deferrable(index):
                        sc.deferred.append((h, index))
                        sc.skipped += sum(index.values())
                        sc.chunks += 1
                    else:
                        try:
                            sc.chunk(_decompress(data, h, dctx))
                        except (ValueError, zstandard.ZstdError, RuntimeError, MemoryError) as exc:
                            sc.damage.append(Damage(pos, e, f"chunk {sc.seen} damaged, skipped: {exc}"))
                elif op == Opcode.MESSAGE:
                    sc.message(data, s, e)
                elif op == Opcode.METADATA:
                    name, values = _metadata(data, s, e)
                    sc.metadata[name] = values
                elif op == Opcode.SCHEMA:
                    sid, schema = _schema(data, s, e)
                    sc.schemas[sid] = schema
                elif op == Opcode.CHANNEL:
                    cid, sid, topic, enc, meta = _channel(data, s, e)
                    sc.channel_records.setdefault(cid, (sid, topic, enc, meta))
                elif op == Opcode.HEADER:
                    b = _Buf(data, s, e)
                    b.string()
                    library = b.string()
                    b.done()
                    sc.library = library
                elif op == Opcode.MESSAGE_INDEX:
                    b = _Buf(data, s, e)
                    b.u16()
                    entries = b.u32()
                    if entries % 16 or length != 6 + entries:
                        raise ValueError("message index length does not match its entries")
                elif op == Opcode.DATA_END:
                    if length != 4:  # its one field (a damaged length here would end the scan early)
                        raise ValueError(f"a DataEnd record of {length} bytes (4 expected)")
                    (crc,) = struct.unpack_from("<I", data, s)
                    sc.data_sound = bool(crc) and data_crc.to(pos) == crc
                    if crc and data_crc.to(pos) != crc and not sc.damage:
                        what = "data section CRC mismatch: altered outside the chunks (metadata?)"
                        sc.damage.append(Damage(0, pos, what))
                    sc.complete = True
                    end_read = e
                    _read_summary(data, e, sc)
                    break
            except (ValueError, UnicodeDecodeError) as exc:
                bad = f"damaged record: {exc}"
        if bad is None:
            if confirmed or op in _LENGTH_CONFIRMED:
                last = pos
            confirmed = op in _LENGTH_CONFIRMED
            pos = end_read = e
            if op == Opcode.CHUNK and last_index >= 0:  # its MessageIndex records: read already, sound
                last = last_index
                pos = end_read = indexes_end
            continue
        nxt = _resync(data, last + 1, dctx)  # from the last record read: its length may be the damage
        if nxt is not None and nxt < pos:  # it was: read on from the first sound record it covered
            sc.damage.append(Damage(last, nxt, f"record length damaged (then {bad} at byte {pos})"))
            last = pos = nxt
            confirmed = True
            continue
        if nxt == pos:
            nxt = _resync(data, pos + 1, dctx)
        if nxt is None:
            if e > n and op in _TOP_LEVEL:  # most likely cut short by a crash inside this record
                sc.problem = f"file ends inside a record at byte {pos} of {n}"
            else:
                sc.problem = f"unreadable from byte {pos} of {n} ({bad})"
            break
        sc.damage.append(Damage(pos, nxt, f"unreadable, skipped ({bad})"))
        pos = nxt
    else:
        sc.problem = f"no footer: the file ends at byte {n} without a summary (cut short?)"
    del end_read
    if sc.deferred and not sc.deferred_sound(data, dctx):
        return _scan(data, want, to_columns=to_columns, defer=False)
    sc.finish()
    return sc


def _read_summary(data: _Data, start: int, sc: _Scan) -> None:
    """Schemas and channels repeated in the summary section (they name channels of damaged chunks)."""
    n = len(data)
    fpos = n - _FOOTER_FROM_END
    if fpos < start or data[n - len(MCAP_MAGIC) :] != MCAP_MAGIC:
        sc.damage.append(Damage(start, n, "footer damaged or missing after the data section"))
        return
    footer = _footer(data)
    if footer is None or not (footer[1] == 0 or start <= footer[1] <= fpos):
        sc.damage.append(Damage(fpos, n, "footer damaged"))
        return
    summary_start = footer[1]
    if summary_start == 0:
        return
    if not _summary_crc_matches(data, footer):
        sc.damage.append(Damage(summary_start, n, "summary section CRC mismatch: summary ignored"))
        return
    pos = summary_start
    while pos + 9 <= fpos:
        op, length = struct.unpack_from("<BQ", data, pos)
        s, e = pos + 9, pos + 9 + length
        if e > fpos:
            sc.damage.append(Damage(pos, fpos, "summary section damaged: a record runs into the footer"))
            return
        try:
            if op == Opcode.SCHEMA:
                sid, schema = _schema(data, s, e)
                sc.summary_added |= sid not in sc.schemas
                sc.schemas.setdefault(sid, schema)
            elif op == Opcode.CHANNEL:
                cid, sid, topic, enc, meta = _channel(data, s, e)
                sc.summary_added |= cid not in sc.channel_records
                sc.channel_records.setdefault(cid, (sid, topic, enc, meta))
            elif op == Opcode.STATISTICS and length >= 8:
                (sc.claimed_messages,) = struct.unpack_from("<Q", data, s)
        except (ValueError, UnicodeDecodeError):
            sc.damage.append(Damage(pos, fpos, "summary section damaged: summary ignored"))
            return
        pos = e
    if sc.claimed_messages is not None and not sc.damage and sc.claimed_messages != sc.messages_read():
        what = f"the summary claims {sc.claimed_messages} messages, the file holds {sc.messages_read()}"
        sc.damage.append(Damage(summary_start, fpos, what))


# =========================================================================================================
# Decoding to columns
# =========================================================================================================


@cache
def _record_codec(spec: RecordSpec) -> RecordCodec:
    return RecordCodec(spec)


@cache
def _record_dtype(spec: RecordSpec) -> np.dtype:
    """The packed dtype of a fixed-layout record's payload (tags and values)."""
    return np.dtype(_record_codec(spec).numpy_dtype)


def _times(parts: _Parts) -> np.ndarray:
    out: list[np.ndarray] = []
    for vec, i in parts.order:
        if vec:
            out.append(parts.blocks[i].times())
        else:
            out.append(np.array([parts.raw[i][1]], dtype=np.uint64))
    if len(out) == 1:
        return out[0]
    return np.concatenate(out) if out else np.zeros(0, dtype=np.uint64)


def _sequences(parts: _Parts) -> list[int]:
    out: list[int] = []
    for vec, i in parts.order:
        if vec:
            out.extend(parts.blocks[i].seqs().tolist())
        else:
            out.append(parts.raw[i][0])
    return out


def _block_payloads(block: _Block, codec: RecordCodec | None) -> list[bytes]:
    """The payload of every message of a block, as it was in the file (re-encoded exactly from the
    columns of a block that was split: every tag was checked when it was)."""
    if block.records is not None:
        rows = np.ascontiguousarray(block.records[:, _MESSAGE_HEAD:])
    else:
        assert codec is not None and block.columns is not None
        values = np.empty(len(block), dtype=codec.numpy_dtype)
        for i, tag in enumerate(codec.tags):
            values[f"_tag{i}"] = np.void(tag)
        for name in block.columns:
            values[name] = block.column(name)
        rows = values.view(np.uint8).reshape(len(block), -1)
    width = rows.shape[1]
    if not width:  # messages whose fields all hold their defaults: protobuf writes nothing
        return [b""] * len(block)
    data = rows.tobytes()
    return [data[k : k + width] for k in range(0, len(data), width)]


def _payloads(parts: _Parts) -> list[bytes]:
    out: list[bytes] = []
    for vec, i in parts.order:
        if vec:
            out.extend(_block_payloads(parts.blocks[i], parts.codec))
        else:
            out.append(parts.raw[i][2])
    return out


def _fixed_columns(codec: RecordCodec, parts: _Parts) -> dict[str, np.ndarray] | None:
    """The columns of a fixed-layout record, gathered in bulk; None if any message is in another layout.

    Columns split as the file was read are returned as they are (no copy)."""
    dtype = codec.numpy_dtype
    pieces: list[dict[str, np.ndarray]] = []
    for vec, i in parts.order:
        if vec:
            block = parts.blocks[i]
            if block.columns is not None:  # split as it was read, with the channel's record
                if parts.codec is not codec:
                    return None
                pieces.append({name: block.column(name) for name in block.columns})
                continue
            assert block.records is not None
            values = _fixed_values(codec, block.records)
        else:
            payload = parts.raw[i][2]
            record = np.zeros((1, _MESSAGE_HEAD + len(payload)), dtype=np.uint8)
            record[0, _MESSAGE_HEAD:] = np.frombuffer(payload, dtype=np.uint8)
            values = _fixed_values(codec, record)
        if values is None:
            return None
        pieces.append({f.name: values[f.name] for f in codec.spec.fields})
    out: dict[str, np.ndarray] = {}
    for f in codec.spec.fields:  # given up field by field: one column's copy at a time
        if len(pieces) == 1:
            out[f.name] = np.ascontiguousarray(pieces[0].pop(f.name))
        elif pieces:
            out[f.name] = np.concatenate([piece.pop(f.name) for piece in pieces])
        else:
            out[f.name] = np.zeros(0, dtype=dtype[f.name])
    return out


def _column(values: list[Any]) -> np.ndarray:
    if values and not isinstance(values[0], str | bytes):
        try:
            return np.asarray(values)
        except (ValueError, TypeError):
            pass
    return np.array(values, dtype=object)


def _protobuf_columns(
    ch: ChannelInfo, payloads: list[bytes]
) -> tuple[dict[str, np.ndarray], np.ndarray, str | None]:
    """Columns of the messages that decode, their indexes, and why some or all did not."""
    cls = message_class_from_schema(ch.schema_name, ch.schema_data)
    names = [f.name for f in cls.DESCRIPTOR.fields]
    values: dict[str, list[Any]] = {n: [] for n in names}
    keep: list[int] = []
    for k, b in enumerate(payloads):
        try:
            msg = cls.FromString(b)
        except Exception:
            continue
        keep.append(k)
        for n in names:
            values[n].append(getattr(msg, n))
    bad = len(payloads) - len(keep)
    why = f"{bad} of {len(payloads)} messages did not decode" if bad else None
    return {n: _column(v) for n, v in values.items()}, np.asarray(keep, dtype=np.int64), why


def _varints(buf: np.ndarray, pos: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The base-128 varint at each ``pos`` (all at once): (values, positions after them); None if one
    runs past its message's ``end`` or is longer than 10 bytes."""
    value = np.zeros(len(pos), dtype=np.uint64)
    at = pos.copy()
    going = np.arange(len(pos))
    for shift in range(0, 70, 7):
        if not len(going):
            return value, at
        if np.any(at[going] >= end[going]):
            return None
        byte = buf[at[going]].astype(np.uint64)
        value[going] |= (byte & np.uint64(0x7F)) << np.uint64(shift)
        at[going] += 1
        going = going[(byte & np.uint64(0x80)) != 0]
    return None if len(going) else (value, at)


def _joined_payloads(parts: _Parts) -> tuple[bytes, np.ndarray]:
    """Every payload of a channel, back to back, and the length of each (no object per message where
    they are rows of a block)."""
    pieces: list[bytes] = []
    lengths: list[np.ndarray] = []
    for vec, i in parts.order:
        block = parts.blocks[i] if vec else None
        if block is not None and block.records is not None:
            pieces.append(np.ascontiguousarray(block.records[:, _MESSAGE_HEAD:]).tobytes())
            lengths.append(np.full(len(block), block.records.shape[1] - _MESSAGE_HEAD, dtype=np.int64))
            continue
        some = _block_payloads(block, parts.codec) if block is not None else [parts.raw[i][2]]
        pieces.extend(some)
        lengths.append(np.fromiter(map(len, some), dtype=np.int64, count=len(some)))
    return b"".join(pieces), np.concatenate(lengths) if lengths else np.zeros(0, dtype=np.int64)


def _split_payloads(data: bytes, lengths: np.ndarray) -> list[bytes]:
    ends = np.cumsum(lengths).tolist()
    return [data[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]


def _known_protobuf_columns(
    spec: RecordSpec, data: bytes, lengths: np.ndarray, joined: Collection[str] = ()
) -> tuple[dict[str, Any], np.ndarray, str | None] | None:
    """What :func:`_protobuf_columns` returns for messages of a twiplab record with variable-length fields
    (``/link/rx``: bytes), parsed field by field for all messages at once with numpy; None (use the
    protobuf runtime) unless every message is exactly fields in number order, each at most once, with
    their declared wire types: what the runtime writes (anything else is left to it). A bytes field named
    in ``joined`` is returned as :class:`JoinedBytes` (no object per message)."""
    m = len(lengths)
    if not m or len(spec.fields) > 15:  # one-byte tags only
        return None
    buf = np.frombuffer(data, dtype=np.uint8)
    end = np.cumsum(lengths)
    pos = end - lengths
    cols: dict[str, Any] = {}
    for number, f in enumerate(spec.fields, start=1):
        _, code, wire = _SCALARS[f.type]
        live = np.flatnonzero(pos < end)
        here = live[buf[pos[live]] == (number << 3) | wire]
        p = pos[here] + 1
        if wire in (1, 5):  # fixed 8 or 4 bytes
            width = 8 if wire == 1 else 4
            if np.any(p + width > end[here]):
                return None
            raw = np.ascontiguousarray(buf[p[:, None] + np.arange(width)])
            kind = {"d": "<f8", "f": "<f4", "q": "<i8", "Q": "<u8", "i": "<i4", "I": "<u4"}[code or ""]
            col = np.zeros(m, dtype=kind)
            col[here] = raw.view(kind).reshape(-1)
            pos[here] = p + width
            if kind == "<f4":
                col = col.astype(np.float64)  # as Python floats would be
            elif kind == "<u8":
                col = col if len(col) and col.max() >= 1 << 63 else col.astype(np.int64)
            elif kind != "<f8":
                col = col.astype(np.int64)
        elif wire == 0:  # bool
            got = _varints(buf, p, end[here])
            if got is None:
                return None
            col = np.zeros(m, dtype=bool)
            col[here] = got[0] != 0
            pos[here] = got[1]
        else:  # string, bytes: a length, then that many bytes
            got = _varints(buf, p, end[here])
            if got is None or np.any(got[1] + got[0].astype(np.int64) > end[here]):
                return None
            sizes = got[0].astype(np.int64)
            stop_at = got[1] + sizes
            if f.type == "bytes" and f.name in joined:
                every = np.zeros(m, dtype=np.int64)
                every[here] = sizes
                cols[f.name] = JoinedBytes(_gathered(buf, got[1], sizes), every)
                pos[here] = stop_at
                continue
            items: list[Any] | None = None
            if f.type == "string" and len(here) and _all_equal(buf, got[1], sizes):
                # one text in every message (e.g. the transport): decoded once
                try:
                    text = data[int(got[1][0]) : int(stop_at[0])].decode("utf-8")
                except UnicodeDecodeError:
                    return None
                items = [text] * len(here)
            if items is None:
                starts, stops = got[1].tolist(), stop_at.tolist()
                items = [data[a:b] for a, b in zip(starts, stops, strict=True)]
            if f.type == "string" and (not len(items) or not isinstance(items[0], str)):
                try:  # the same few texts again and again: each decoded once
                    texts = {raw: raw.decode("utf-8") for raw in set(items)}
                except UnicodeDecodeError:
                    return None
                items = [texts[raw] for raw in items]
            if len(here) < m:  # absent: the default
                full: list[Any] = ["" if f.type == "string" else b""] * m
                for k, item in zip(here.tolist(), items, strict=True):
                    full[k] = item
                items = full
            col = np.empty(m, dtype=object)
            col[:] = items
            pos[here] = stop_at
        cols[f.name] = col
    if not np.array_equal(pos, end):  # a field out of order, repeated or unknown: the runtime decides
        return None
    return cols, np.arange(m, dtype=np.int64), None


def _gathered(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray) -> bytes:
    """The byte ranges ``buf[starts[k] : starts[k] + sizes[k]]`` (in increasing order, apart), joined:
    ``buf`` masked by runs of False (the gap before each range) and True (the range)."""
    if not len(starts):
        return b""
    stops = starts + sizes
    runs = np.empty(2 * len(starts) + 1, dtype=np.int64)
    runs[0:-1:2] = starts - np.concatenate(([0], stops[:-1]))
    runs[1::2] = sizes
    runs[-1] = len(buf) - stops[-1]
    inside = np.zeros(len(runs), dtype=bool)
    inside[1::2] = True
    return buf[np.repeat(inside, runs)].tobytes()


def _all_equal(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray) -> bool:
    """Whether the byte strings at ``starts`` (of ``sizes``) in ``buf`` are all the same (short) string."""
    size = int(sizes[0])
    if size > 64 or np.any(sizes != size):
        return False
    rows = buf[starts.astype(np.int64)[:, None] + np.arange(size)]
    return bool(np.all(rows == rows[:1]))


def _flatten(obj: object, prefix: str, out: dict[str, object]) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, bool | int | float) and prefix:
        out[prefix] = obj


def _json_columns(payloads: list[bytes]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Numeric and boolean fields of JSON messages (nested objects flattened as ``a.b``), NaN where absent."""
    rows: list[dict[str, object]] = []
    keep: list[int] = []
    for k, b in enumerate(payloads):
        try:
            obj = json.loads(b)
        except (ValueError, UnicodeDecodeError, RecursionError):
            continue
        flat: dict[str, object] = {}
        _flatten(obj, "", flat)
        rows.append(flat)
        keep.append(k)
    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(r))
    cols = {n: np.array([float(r.get(n, np.nan)) for r in rows]) for n in names}  # type: ignore[arg-type]
    return cols, np.asarray(keep, dtype=np.int64)


_Layout = tuple[tuple[str, int, int], ...]  # (field name, number, protobuf type) of a message


def _layout(full_name: str, data: bytes) -> _Layout | None:
    """The field layout of message ``full_name`` in a serialized FileDescriptorSet (None: not in it)."""
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    except Exception:
        return None
    for f in fds.file:
        for m in f.message_type:
            if f"{f.package}.{m.name}" == full_name:
                return tuple((fld.name, fld.number, fld.type) for fld in m.field)
    return None


@cache
def _known_layouts() -> dict[tuple[str, _Layout | None], RecordSpec]:
    return {(s.full_name, _layout(s.full_name, schema_bytes(s))): s for s in decodable_specs()}


def _mirror_channel(ch: ChannelInfo) -> bool:
    """A Foxglove channel twiplab writes beside its records (:mod:`twiplab.log.foxglove`): not shown here."""
    return FOXGLOVE_TOPICS.get(ch.topic) == ch.schema_name and ch.schema_encoding == "protobuf"


@cache
def _known_spec(schema_name: str, schema_data: bytes) -> RecordSpec | None:
    """twiplab's record for a channel's schema: same message name and field layout (comments may differ,
    so logs written before a field's documentation changed still decode in bulk)."""
    return _known_layouts().get((schema_name, _layout(schema_name, schema_data)))


def _decode(
    sc: _Scan, channels: dict[int, ChannelInfo], epoch_ns: int, joined: Collection[str] = ()
) -> tuple[dict[str, TopicData], dict[str, str]]:
    topics: dict[str, TopicData] = {}
    undecodable: dict[str, str] = {}
    for cid, parts in sc.parts.items():
        ch = channels.get(cid)
        if ch is None:
            continue
        if (sc.want is not None and ch.topic not in sc.want) or _mirror_channel(ch):
            continue
        raw_times = _times(parts)
        if raw_times.size and int(raw_times.max()) >= 1 << 63:
            undecodable[ch.topic] = "log times beyond 2^63 ns (corrupt records)"
            continue
        times = raw_times.astype(np.int64)
        times -= epoch_ns
        spec = _known_spec(ch.schema_name, ch.schema_data) if ch.schema_encoding == "protobuf" else None
        cols: dict[str, np.ndarray] | None = None
        if spec is not None and _record_codec(spec).fixed_layout:
            cols = _fixed_columns(_record_codec(spec), parts)
        if cols is None:
            why: str | None = None
            bulk = None
            if spec is not None and ch.message_encoding == "protobuf":  # twiplab's, variable fields
                data, lengths = _joined_payloads(parts)
                bulk = _known_protobuf_columns(spec, data, lengths, joined)
                payloads = _split_payloads(data, lengths) if bulk is None else []
                del data
            else:
                payloads = _payloads(parts)
            if ch.message_encoding == "protobuf" and ch.schema_encoding == "protobuf":
                try:
                    cols, keep, why = bulk if bulk is not None else _protobuf_columns(ch, payloads)
                except Exception as exc:
                    undecodable[ch.topic] = f"schema {ch.schema_name!r} unusable: {str(exc)[:80]}"
                    continue
            elif ch.message_encoding == "json":
                cols, keep = _json_columns(payloads)
                if not cols:
                    undecodable[ch.topic] = "JSON messages without numeric fields"
                    continue
                if len(keep) < len(payloads):
                    why = f"{len(payloads) - len(keep)} of {len(payloads)} messages are not JSON"
            else:
                undecodable[ch.topic] = (
                    f"message encoding {ch.message_encoding!r} / schema {ch.schema_encoding!r} not supported"
                )
                continue
            if why:
                undecodable[ch.topic] = why
            if len(keep) < len(times):
                times = times[keep]
            if not len(keep):
                continue
        together = _joined_columns(cols, joined)
        topics[ch.topic] = TopicData(ch.topic, ch.schema_name, times, cols, together)
    return topics, undecodable


def _joined_columns(cols: dict[str, Any], joined: Collection[str]) -> dict[str, JoinedBytes]:
    """The bytes fields named in ``joined``, taken out of ``cols`` as :class:`JoinedBytes` (joined here
    where the protobuf runtime decoded them one by one)."""
    out: dict[str, JoinedBytes] = {}
    for name in joined:
        col = cols.get(name)
        if isinstance(col, JoinedBytes):
            out[name] = cols.pop(name)
        elif col is not None and col.dtype == object and all(isinstance(v, bytes) for v in col):
            values = cols.pop(name).tolist()
            out[name] = JoinedBytes(b"".join(values), np.fromiter(map(len, values), np.int64, len(values)))
    return out


def _epoch(metadata: dict[str, dict[str, str]]) -> int:
    value = metadata.get(META_CLOCK, {}).get("log_time_epoch_ns", "0")
    try:
        return max(0, min(int(value), (1 << 63) - 1))
    except ValueError:
        return 0


# =========================================================================================================
# The entry points
# =========================================================================================================


def _checked(p: Path, read: Callable[[Any], Any]) -> Any:
    """``read(file)`` of the opened log, or one line (LogFormatError) saying why it cannot be read."""
    try:
        if not p.exists():
            raise LogFormatError(f"{p}: no such file")
        if p.is_dir():
            raise LogFormatError(f"{p}: is a directory, expected an .mcap log")
        if not p.is_file():
            raise LogFormatError(f"{p}: not a regular file, expected an .mcap log")
        with p.open("rb") as fh:
            data = read(fh)
    except PermissionError:
        raise LogFormatError(f"{p}: permission denied") from None
    except OSError as exc:
        raise LogFormatError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    if data[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        kind = "empty" if not len(data) else "not an MCAP file (no MCAP magic at the start)"
        raise LogFormatError(f"{p}: {kind}")
    return data


def read_bytes(path: str | Path) -> bytes:
    """The file's bytes, or one line (LogFormatError) saying why they cannot be read as a log."""
    return _checked(Path(path), lambda fh: fh.read())  # type: ignore[no-any-return]


def _mapped(fh: Any) -> mmap.mmap | bytes:
    """The file mapped read-only (its pages are given back as the scan passes them), or its bytes when it
    cannot be mapped (empty, or a file system without mmap)."""
    try:
        return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (ValueError, OSError):
        return fh.read()  # type: ignore[no-any-return]


def read_log(
    path: str | Path,
    topics: Iterable[str] | None = None,
    *,
    need_messages: bool = True,
    joined: Collection[str] = (),
) -> Log:
    """Read a log (or the ``topics`` of it) into columns; see the module docstring for the failure rule.

    ``need_messages=False`` returns a log without messages (metadata only, say) instead of refusing it.
    ``joined``: bytes fields (by name, e.g. ``data`` of ``/link/rx``) returned in :attr:`TopicData.joined`,
    every message's value back to back, instead of as a column of one object per message.
    """
    p = Path(path)
    data = _checked(p, _mapped)
    want = set(topics) if topics is not None else None
    size = len(data)
    try:
        sc = _scan(data, want, to_columns=True)
    finally:
        if isinstance(data, mmap.mmap):
            try:
                data.close()
            except BufferError:  # a view of it still exists somewhere: the collector closes it
                pass
    channels = sc.channels()
    epoch = _epoch(sc.metadata)
    decoded, undecodable = _decode(sc, channels, epoch, joined)
    log = Log(
        path=p,
        topics=decoded,
        metadata=sc.metadata,
        complete=sc.complete,
        problem=sc.problem,
        channels=channels,
        undecodable=undecodable,
        damage=sc.damage,
        chunks_read=sc.chunks,
        file_size=size,
        epoch_ns=epoch,
    )
    orphans = sum(len(_times(pt)) for c, pt in sc.parts.items() if c not in channels)
    if orphans:
        log.undecodable["(unknown channel)"] = f"{orphans} messages of channels defined in a damaged part"
    if need_messages and not log.topics:
        if want is not None and channels:
            have = sorted({c.topic for c in channels.values()})
            what = f"no messages on {', '.join(sorted(want))} (its topics: {', '.join(have)})"
        else:
            what = "no messages twiplab can show"
        why = what_is_wrong(log, topics)
        if channels and not _is_twiplab_log(log) and "not a twiplab log" not in (why or ""):
            what = f"not a twiplab log: {what}"
        raise LogFormatError(f"{p}: {what}" + (f": {why}" if why else ""))
    return log


# =========================================================================================================
# What is wrong, in one line
# =========================================================================================================


def foreign_channels(log: Log, topics: Iterable[str] | None = None) -> list[ChannelInfo]:
    """Channels (of ``topics``, or all) whose schema is none of twiplab's records: written by another tool."""
    want = set(topics) if topics is not None else None
    seen: set[str] = set()
    out = []
    for ch in log.channels.values():
        if (want is None or ch.topic in want) and ch.topic not in seen and not _mirror_channel(ch):
            seen.add(ch.topic)
            if ch.schema_encoding != "protobuf" or _known_spec(ch.schema_name, ch.schema_data) is None:
                out.append(ch)
    return out


def _is_twiplab_log(log: Log) -> bool:
    return any(name.startswith("twiplab.") for name in log.metadata) or len(foreign_channels(log)) < len(
        {c.topic for c in log.channels.values()}
    )


def _list(items: list[str], most: int = 3) -> str:
    return ", ".join(items[:most]) + (f" and {len(items) - most} more" if len(items) > most else "")


def _last_time_s(log: Log) -> float | None:
    ends = [int(td.log_time_ns.max()) for td in log.topics.values() if len(td)]
    return max(ends) * 1e-9 if ends else None


def what_is_wrong(log: Log, topics: Iterable[str] | None = None) -> str | None:
    """What is wrong with a log that could be read (in part), as one clause; None if nothing is.

    * damaged parts skipped: which (bytes, chunk) and why;
    * cut short or unreadable from some byte on: where it ends (the byte, and the last record's time);
    * channels (of ``topics``, or all) that are not twiplab records, and how they are shown;
    * topics that do not decode.
    """
    parts: list[str] = []
    if log.damage:
        parts.append(f"{len(log.damage)} damaged part(s) skipped: {_list([str(d) for d in log.damage], 2)}")
    if not log.complete:
        t_end = _last_time_s(log)
        where = (
            f"the last message read is at t = {t_end:.3f} s" if t_end is not None else "no message before it"
        )
        parts.append(f"{log.problem or 'no footer (cut short?)'}; {where}")
    foreign = foreign_channels(log, topics)
    if foreign:
        desc = []
        for ch in foreign:
            kind = f"{ch.message_encoding or '?'} schema {ch.schema_name or '(none)'!r}"
            td = log.topics.get(ch.topic)
            shown = f"shown: its {len(td.columns)} fields" if td is not None else "not shown"
            desc.append(f"{ch.topic} ({kind}, {shown})")
        lead = "not a twiplab log" if not _is_twiplab_log(log) else "channels twiplab does not know"
        parts.append(f"{lead}: {_list(desc)}")
    foreign_topics = {c.topic for c in foreign}
    bad = [f"{t}: {why}" for t, why in sorted(log.undecodable.items()) if t not in foreign_topics]
    if bad:
        parts.append(f"not decodable: {_list(bad)}")
    return "; ".join(parts) or None
