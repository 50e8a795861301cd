"""Writing and reading twiplab's MCAP logs.

Writing uses the ``mcap`` library (chunked, zstd). Chunks are closed by the writer itself whenever they
span more than ``max_chunk_s`` of log time or ``max_chunk_bytes`` of data, and every closed chunk is flushed
to the file, so a crash loses at most the chunk in progress (see ``twiplab log recover``).

Reading is a small linear scanner of the MCAP records (spec: https://mcap.dev/spec) written for this
project: it needs no summary section, so it reads files cut short by a crash up to their last complete
record, and says where they end. Messages of channels whose schema is one of twiplab's fixed-layout records
are decoded in bulk with numpy; any other protobuf channel through the protobuf runtime, using the schema
stored in the file.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from twiplab import __version__
from twiplab.errors import LogFormatError
from twiplab.log.schema import RecordCodec, RecordSpec, message_class_from_schema, schema_bytes

MCAP_MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log_time, publish_time


class _Writer(Writer):
    """The ``mcap`` library's writer, with :meth:`add_records` adding many messages of a channel at once.

    The library builds each Message record with six small writes and a dataclass; at 1 kHz × a dozen
    topics that would dominate the control loop. ``add_records`` appends the same record bytes in one
    write (built with numpy for fixed-size payloads) and updates the library's statistics and message
    indexes exactly as ``Writer.add_message`` does; chunking, compression, the summary and the footer stay
    the library's. The tests read the files back with the library's reader and ``rerun mcap check``. It relies
    on attributes of the pinned ``mcap`` version and falls back to ``add_message`` where they are absent.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._fast = all(
            hasattr(self, a)
            for a in ("_Writer__statistics", "_Writer__chunk_builder", "_Writer__index_types")
        )

    def add_records(
        self, channel_id: int, log_times: Sequence[int], sequences: Sequence[int], payloads: Sequence[bytes]
    ) -> int:
        """Add messages (publish_time = log_time); returns the bytes added."""
        n = len(log_times)
        if n == 0:
            return 0
        builder = self._Writer__chunk_builder if self._fast else None  # type: ignore[attr-defined]
        if builder is None:
            for t, sq, d in zip(log_times, sequences, payloads, strict=True):
                super().add_message(channel_id, t, d, t, sq)
            return sum(31 + len(d) for d in payloads)
        t_min, t_max = min(log_times), max(log_times)
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or t_min < stats.message_start_time:
            stats.message_start_time = t_min
        if t_max > stats.message_end_time:
            stats.message_end_time = t_max
        stats.channel_message_counts[channel_id] += n
        stats.message_count += n
        if builder.num_messages == 0 or t_min < builder.message_start_time:
            builder.message_start_time = t_min
        if t_max > builder.message_end_time:
            builder.message_end_time = t_max
        builder.num_messages += n
        index = None
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            index = builder.message_indices.get(channel_id)
            if index is None:
                index = builder.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = builder.record_writer._buffer
        base = buf.tell()
        size = len(payloads[0])
        if size and all(len(d) == size for d in payloads):
            rec = 31 + size
            arr = np.empty(
                n,
                dtype=[
                    ("op", "u1"),
                    ("len", "<u8"),
                    ("ch", "<u2"),
                    ("seq", "<u4"),
                    ("lt", "<u8"),
                    ("pt", "<u8"),
                    ("data", f"V{size}"),
                ],
            )
            arr["op"] = 5
            arr["len"] = 22 + size
            arr["ch"] = channel_id
            arr["seq"] = sequences
            arr["lt"] = log_times
            arr["pt"] = log_times
            arr["data"] = np.frombuffer(b"".join(payloads), dtype=f"V{size}")
            blob = arr.tobytes()
            if index is not None:
                index.records.extend(zip(log_times, range(base, base + n * rec, rec), strict=True))
        else:
            parts = []
            offsets = []
            off = base
            pack = _MESSAGE_RECORD.pack
            for t, sq, d in zip(log_times, sequences, payloads, strict=True):
                parts.append(pack(5, 22 + len(d), channel_id, sq, t, t))
                parts.append(d)
                offsets.append(off)
                off += 31 + len(d)
            blob = b"".join(parts)
            if index is not None:
                index.records.extend(zip(log_times, offsets, strict=True))
        buf.write(blob)
        return len(blob)


class _Pending:
    """Rows of one channel waiting to be written."""

    __slots__ = ("cid", "codec", "seqs", "times", "values")

    def __init__(self, cid: int, codec: RecordCodec) -> None:
        self.cid = cid
        self.codec = codec
        self.times: list[int] = []
        self.seqs: list[int] = []
        self.values: list[Sequence[Any]] = []


class LogWriter:
    """An MCAP log of typed twiplab records.

    ``write`` only appends the row to a per-channel buffer (a few hundred nanoseconds, cheap enough for a
    1 kHz loop); every ``block_s`` of log time the buffered rows are encoded in bulk and added to the chunk
    in progress. Chunks are closed when they would span more than ``max_chunk_s`` or ``max_chunk_bytes``,
    and each closed chunk is flushed to the file: a crash loses at most the open chunk and the last block.
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        *,
        max_chunk_s: float = 0.5,
        max_chunk_bytes: int = 1 << 20,
        block_s: float = 0.1,
        compression: CompressionType = CompressionType.ZSTD,
    ) -> None:
        if isinstance(path, str | Path):
            self.path: Path | None = Path(path)
            self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
            self._owns_file = True
        else:
            self.path = None
            self._file = path
            self._owns_file = False
        # The library's own size trigger is set above ours: we close chunks ourselves, so we know when.
        # Chunk, attachment and metadata indexes; no per-message indexes: a chunk spans at most max_chunk_s,
        # so a reader seeking by time decompresses at most that much (the indexes are optional in MCAP).
        self._writer = _Writer(
            self._file,
            chunk_size=max_chunk_bytes * 4,
            compression=compression,
            index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA,
        )
        self._writer.start(profile="", library=f"twiplab {__version__}")
        self._max_chunk_ns = int(max_chunk_s * 1e9)
        self._max_chunk_bytes = max_chunk_bytes
        self._block_ns = int(block_s * 1e9)
        self._chunk_start_ns: int | None = None
        self._chunk_bytes = 0
        self._channels: dict[str, tuple[int, RecordCodec]] = {}
        self._pending: dict[str, _Pending] = {}
        self._pending_start_ns: int | None = None
        self._pending_rows = 0
        self._schemas: dict[str, int] = {}
        self.messages_written = 0
        self.closed = False

    # -- channels ----------------------------------------------------------------------------------------

    def _schema_id(self, spec: RecordSpec) -> int:
        sid = self._schemas.get(spec.full_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=spec.full_name, encoding="protobuf", data=schema_bytes(spec)
            )
            self._schemas[spec.full_name] = sid
        return sid

    def channel(self, spec: RecordSpec) -> tuple[int, RecordCodec]:
        entry = self._channels.get(spec.topic)
        if entry is None:
            cid = self._writer.register_channel(
                topic=spec.topic, message_encoding="protobuf", schema_id=self._schema_id(spec)
            )
            entry = (cid, RecordCodec(spec))
            self._channels[spec.topic] = entry
        return entry

    # -- messages ------------------------------------------------------------------------------------------

    def _room_for(self, t_first: int, t_last: int, size: int) -> None:
        """Close the chunk in progress if a block spanning t_first..t_last would make it too long or large."""
        start = self._chunk_start_ns
        if start is not None and (
            t_last - start >= self._max_chunk_ns
            or start - t_first >= self._max_chunk_ns
            or self._chunk_bytes + size >= self._max_chunk_bytes
        ):
            self.flush_chunk()
            start = None
        if start is None:
            self._chunk_start_ns = t_first

    def write(self, spec: RecordSpec, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        """Log one record (values in the spec's field order) at experiment time ``t_ns``."""
        pending = self._pending.get(spec.topic)
        if pending is None:
            pending = self._pending[spec.topic] = _Pending(*self.channel(spec))
        pending.times.append(t_ns)
        pending.seqs.append(sequence)
        pending.values.append(values)
        self._pending_rows += 1
        start = self._pending_start_ns
        if start is None:
            self._pending_start_ns = t_ns
        elif t_ns - start >= self._block_ns or self._pending_rows >= 20000:
            self.write_pending()

    def write_pending(self) -> None:
        """Encode the buffered rows and add them to the chunk in progress."""
        blocks = []
        t_first, t_last, size = None, None, 0
        for pending in self._pending.values():
            if not pending.times:
                continue
            codec = pending.codec
            if codec.fixed_layout:
                payloads = codec.encode_columns(list(zip(*pending.values, strict=True)))
            else:
                payloads = [codec.encode(v) for v in pending.values]
            size += sum(len(d) + 31 for d in payloads)
            lo, hi = min(pending.times), max(pending.times)
            t_first = lo if t_first is None else min(t_first, lo)
            t_last = hi if t_last is None else max(t_last, hi)
            blocks.append((pending.cid, pending.times, pending.seqs, payloads))
            pending.times, pending.seqs, pending.values = [], [], []
        self._pending_start_ns = None
        self._pending_rows = 0
        if not blocks:
            return
        self._room_for(t_first, t_last, size)  # type: ignore[arg-type]
        for cid, times, seqs, payloads in blocks:
            self._chunk_bytes += self._writer.add_records(cid, times, seqs, payloads)
            self.messages_written += len(times)

    def write_columns(self, spec: RecordSpec, t_ns: Sequence[int], columns: Sequence[Any]) -> None:
        """Log ``len(t_ns)`` records given as per-field columns (spec order); encoded in bulk."""
        if not len(t_ns):
            return
        cid, codec = self.channel(spec)
        times = t_ns.tolist() if hasattr(t_ns, "tolist") else list(t_ns)
        payloads = codec.encode_columns(columns)
        self._room_for(min(times), max(times), sum(len(d) + 31 for d in payloads))
        self._chunk_bytes += self._writer.add_records(cid, times, [0] * len(times), payloads)
        self.messages_written += len(times)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})

    def flush_chunk(self) -> None:
        """Close the chunk in progress and push it to the file."""
        if self._chunk_start_ns is not None:
            self._writer.flush()
        self._chunk_start_ns = None
        self._chunk_bytes = 0

    def flush(self) -> None:
        """Write every buffered row, close the chunk and push everything to the file."""
        self.write_pending()
        self.flush_chunk()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.write_pending()
        self._writer.finish()
        if self._owns_file:
            self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def experiment_metadata(exp: Any) -> dict[str, str]:
    from twiplab.log.inspect import changed_settings

    resolved = exp.resolved()
    return {
        "name": exp.name,
        "source": exp.source,
        "yaml": exp.text,
        "resolved": json.dumps(resolved, sort_keys=True),
        # what `twiplab log info` shows without importing the configuration: [value, default] per key
        "changed": json.dumps(changed_settings(resolved, type(exp)().resolved()), sort_keys=True),
    }


def run_metadata(kind: str, **extra: Any) -> dict[str, str]:
    meta = {
        "kind": kind,
        "twiplab_version": __version__,
        "start_unix_ns": str(time.time_ns()),
        "epoch": "log_time = ns of experiment time; t = 0 at the first controller sample",
    }
    meta.update({k: str(v) for k, v in extra.items()})
    return meta


# =========================================================================================================
# Reading
# =========================================================================================================


@dataclass
class RawMessage:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass
class ScanResult:
    """Everything read from an MCAP file, in file order."""

    channels: dict[int, ChannelInfo]
    messages: list[RawMessage]
    metadata: dict[str, dict[str, str]]
    complete: bool  # a footer was reached
    end_offset: int  # bytes read up to the last complete record
    file_size: int
    problem: str | None = None  # why reading stopped early
    library: str = ""


class _Buf:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data = data
        self.pos = pos

    def u16(self) -> int:
        (v,) = struct.unpack_from("<H", self.data, self.pos)
        self.pos += 2
        return v

    def u32(self) -> int:
        (v,) = struct.unpack_from("<I", self.data, self.pos)
        self.pos += 4
        return v

    def u64(self) -> int:
        (v,) = struct.unpack_from("<Q", self.data, self.pos)
        self.pos += 8
        return v

    def string(self) -> str:
        n = self.u32()
        s = self.data[self.pos : self.pos + n]
        if len(s) != n:
            raise struct.error("string runs past the record")
        self.pos += n
        return s.decode("utf-8")

    def bytes32(self) -> bytes:
        n = self.u32()
        b = self.data[self.pos : self.pos + n]
        if len(b) != n:
            raise struct.error("bytes run past the record")
        self.pos += n
        return bytes(b)

    def strmap(self) -> dict[str, str]:
        n = self.u32()
        end = self.pos + n
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


_MESSAGE_HEADER = struct.Struct("<HIQQ")


def _iter_records(data: bytes, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """Yield (opcode, content_start, content_end); stops (raising EOFError) at a cut record."""
    pos = start
    unpack = struct.unpack_from
    while pos < end:
        if pos + 9 > end:
            raise EOFError(pos)
        op, length = unpack("<BQ", data, pos)
        cstart = pos + 9
        cend = cstart + length
        if cend > end:
            raise EOFError(pos)
        yield op, cstart, cend
        pos = cend


def parse_schema(buf: bytes, start: int) -> tuple[int, tuple[str, str, bytes]]:
    """A Schema record's body: (id, (name, encoding, data))."""
    b = _Buf(buf, start)
    sid = b.u16()
    name = b.string()
    enc = b.string()
    return sid, (name, enc, b.bytes32())


def parse_channel(buf: bytes, start: int, schemas: dict[int, tuple[str, str, bytes]]) -> ChannelInfo:
    """A Channel record's body, with its schema (empty if the schema is unknown)."""
    b = _Buf(buf, start)
    cid = b.u16()
    sid = b.u16()
    topic = b.string()
    menc = b.string()
    meta = b.strmap()
    sname, senc, sdata = schemas.get(sid, ("", "", b""))
    return ChannelInfo(cid, topic, menc, sname, senc, sdata, meta)


def chunk_records(data: bytes, start: int, dctx: Any, path: Any) -> bytes:
    """The decompressed records of the Chunk record whose body starts at ``start``."""
    b = _Buf(data, start)
    b.u64()  # message start time
    b.u64()  # message end time
    usize = b.u64()
    b.u32()  # uncompressed CRC
    compression = b.string()
    rlen = b.u64()
    raw = data[b.pos : b.pos + rlen]
    if compression == "zstd":
        return dctx.decompress(raw, max_output_size=usize)
    if compression == "":
        return bytes(raw)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(raw)
    raise LogFormatError(f"{path}: unsupported chunk compression {compression!r}")


def scan_mcap(path: str | Path, *, want_topics: set[str] | None = None) -> ScanResult:
    """Read all records of an MCAP file, tolerating a file cut short anywhere."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{p}: is a directory, expected an .mcap log") from None
    if not data.startswith(MCAP_MAGIC):
        kind = "empty" if not data else "not an MCAP file (no MCAP magic at the start)"
        raise LogFormatError(f"{p}: {kind}")
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, ChannelInfo] = {}
    messages: list[RawMessage] = []
    metadata: dict[str, dict[str, str]] = {}
    result = ScanResult(channels, messages, metadata, False, len(MCAP_MAGIC), len(data))
    wanted: set[int] | None = None if want_topics is None else set()
    dctx = zstandard.ZstdDecompressor()
    header_unpack = _MESSAGE_HEADER.unpack_from

    def handle(op: int, buf: bytes, s: int, e: int) -> None:
        if op == 0x05:  # Message
            cid, seq, lt, pt = header_unpack(buf, s)
            if wanted is None or cid in wanted:
                messages.append(RawMessage(cid, seq, lt, pt, buf[s + 22 : e]))
        elif op == 0x03:  # Schema
            sid, schema = parse_schema(buf, s)
            schemas[sid] = schema
        elif op == 0x04:  # Channel
            ch = parse_channel(buf, s, schemas)
            cid, topic = ch.id, ch.topic
            if cid not in channels:
                channels[cid] = ch
                if wanted is not None and topic in want_topics:  # type: ignore[operator]
                    wanted.add(cid)

    pos = len(MCAP_MAGIC)
    try:
        for op, s, e in _iter_records(data, pos, len(data)):
            if op == 0x06:  # Chunk
                inner = chunk_records(data, s, dctx, p)
                for iop, is_, ie in _iter_records(inner, 0, len(inner)):
                    handle(iop, inner, is_, ie)
            elif op == 0x0C:  # Metadata
                b = _Buf(data, s)
                name = b.string()
                metadata[name] = b.strmap()
            elif op == 0x01:  # Header
                b = _Buf(data, s)
                b.string()
                result.library = b.string()
            elif op == 0x0F or op == 0x02:  # DataEnd: the summary section follows, nothing more to read
                result.end_offset = e
                result.complete = True
                break
            else:
                handle(op, data, s, e)
            result.end_offset = e
    except EOFError:
        result.problem = f"file ends inside a record at byte {result.end_offset} of {len(data)}"
    except (struct.error, zstandard.ZstdError, UnicodeDecodeError) as exc:
        result.problem = f"unreadable record after byte {result.end_offset}: {exc}"
    if not result.complete and result.problem is None:
        result.problem = f"no footer: the file ends at byte {len(data)} without a summary (cut short?)"
    return result


# -- decoding to columns ------------------------------------------------------------------------------------


@dataclass
class TopicData:
    topic: str
    schema_name: str
    log_time_ns: np.ndarray
    columns: dict[str, np.ndarray]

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
    complete: bool
    problem: str | None
    channels: dict[int, ChannelInfo]
    undecodable: dict[str, str] = field(default_factory=dict)  # topic -> why

    def topic(self, name: str) -> TopicData:
        try:
            return self.topics[name]
        except KeyError:
            have = ", ".join(sorted(self.topics)) or "none"
            raise LogFormatError(f"{self.path}: no topic {name} in this log (topics: {have})") from None

    def experiment(self) -> dict[str, Any]:
        meta = self.metadata.get("twiplab.experiment", {})
        return json.loads(meta["resolved"]) if "resolved" in meta else {}

    @property
    def summary(self) -> dict[str, Any] | None:
        meta = self.metadata.get("twiplab.summary")
        return json.loads(meta["json"]) if meta and "json" in meta else None


def _spec_from_class(msg_class: type, topic: str) -> list[str]:
    return [f.name for f in msg_class.DESCRIPTOR.fields]


def decode_messages(
    channels: dict[int, ChannelInfo],
    messages: Sequence[RawMessage],
    known_specs: Iterable[RecordSpec] = (),
) -> tuple[dict[str, TopicData], dict[str, str]]:
    by_schema = {(s.full_name, schema_bytes(s)): s for s in known_specs}
    grouped: dict[int, list[RawMessage]] = {}
    for m in messages:
        grouped.setdefault(m.channel_id, []).append(m)
    topics: dict[str, TopicData] = {}
    undecodable: dict[str, str] = {}
    for cid, msgs in grouped.items():
        ch = channels.get(cid)
        if ch is None:
            continue
        if any(m.log_time >= 1 << 63 for m in msgs):  # a corrupt time (twiplab's are ns since t = 0)
            undecodable[ch.topic] = "log times beyond 2^63 ns: not a twiplab record stream (corrupt?)"
            continue
        times = np.fromiter((m.log_time for m in msgs), dtype=np.int64, count=len(msgs))
        payloads = [m.data for m in msgs]
        cols: dict[str, np.ndarray] | None = None
        spec = by_schema.get((ch.schema_name, ch.schema_data))
        if spec is not None:
            codec = RecordCodec(spec)
            cols = codec.decode_columns(payloads)
        if cols is None:
            if ch.schema_encoding != "protobuf" or ch.message_encoding != "protobuf":
                undecodable[ch.topic] = (
                    f"message encoding {ch.message_encoding!r} / schema {ch.schema_encoding!r} not supported"
                )
                continue
            try:
                cls = message_class_from_schema(ch.schema_name, ch.schema_data)
            except Exception as exc:  # a foreign or broken schema: report, keep going
                undecodable[ch.topic] = f"schema {ch.schema_name!r} unusable: {exc}"
                continue
            names = _spec_from_class(cls, ch.topic)
            values: dict[str, list[Any]] = {n: [] for n in names}
            bad = 0
            for b in payloads:
                try:
                    msg = cls.FromString(b)
                except Exception:
                    bad += 1
                    continue
                for n in names:
                    values[n].append(getattr(msg, n))
            if bad:
                undecodable[ch.topic] = f"{bad} of {len(payloads)} messages did not decode"
                keep = [i for i, b in enumerate(payloads) if _decodes(cls, b)]
                times = times[keep]
            cols = {}
            for n, v in values.items():
                try:
                    cols[n] = (
                        np.asarray(v)
                        if v and not isinstance(v[0], str | bytes)
                        else np.array(v, dtype=object)
                    )
                except (ValueError, TypeError):
                    cols[n] = np.array(v, dtype=object)
        topics[ch.topic] = TopicData(ch.topic, ch.schema_name, times, cols)
    return topics, undecodable


def _decodes(cls: type, b: bytes) -> bool:
    try:
        cls.FromString(b)
    except Exception:
        return False
    return True


def default_specs() -> list[RecordSpec]:
    from twiplab.log.records import CORE_RECORDS

    specs = list(CORE_RECORDS)
    try:
        from twiplab.protocol import log_record_specs

        specs.extend(log_record_specs())
    except ImportError:
        pass
    try:
        from twiplab.log.device_records import DEVICE_RECORDS

        specs.extend(DEVICE_RECORDS)
    except ImportError:
        pass
    return specs


def read_log(path: str | Path, topics: Iterable[str] | None = None) -> Log:
    """Read a log into per-topic columns; a file cut short is read up to its last complete record."""
    want = set(topics) if topics is not None else None
    scan = scan_mcap(path, want_topics=want)
    decoded, undecodable = decode_messages(scan.channels, scan.messages, default_specs())
    return Log(
        path=Path(path),
        topics=decoded,
        metadata=scan.metadata,
        complete=scan.complete,
        problem=scan.problem,
        channels=scan.channels,
        undecodable=undecodable,
    )
