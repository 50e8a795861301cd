"""Writing twiplab's MCAP logs: the ``mcap`` library's writer, with bulk appending of records.

Chunks (zstd) hold one channel each, so reading one topic decompresses only its chunks. They are closed by
the writer itself so that no row waits longer than ``flush_interval_s`` of log time before it is in a
closed chunk on the file: a crash (even SIGKILL) loses at most that much. Every chunk
is followed by its message indexes and carries its CRC, as the library's own writer does, so any MCAP reader
(the ``mcap`` library's ``make_reader``, ``rerun mcap info --recover``, ``twiplab log recover``) reads every
complete chunk of a file cut short; the data section and summary carry CRCs too.

``log_time`` is wall-clock time, ns since the Unix epoch: ``epoch_ns`` (the wall clock when the writer was
opened, unless given: deterministic logs pass a fixed one) plus the experiment time each ``write`` gives.
The epoch is the first metadata record, ``twiplab.clock``; the reader subtracts it again.
"""

from __future__ import annotations

import json
import math
import struct
import time
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType, Writer
from numpy.typing import NDArray

from twiplab import __version__
from twiplab.log.foxglove import TOPICS as FOXGLOVE_TOPICS
from twiplab.log.foxglove import FoxgloveMirror
from twiplab.log.foxglove import schema_data as foxglove_schema
from twiplab.log.records import EVENT, META_CLOCK, PLANT_STATE
from twiplab.log.schema import _SCALARS as _PROTO_SCALARS
from twiplab.log.schema import ENUM_MAX, RecordCodec, RecordSpec, schema_bytes
from twiplab.log.schema import _varint as _proto_varint

_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log_time, publish_time
_MIRRORED_TOPICS = frozenset((EVENT.topic, PLANT_STATE.topic))  # FoxgloveMirror makes Foxglove's of these


class _PackedIndex(MessageIndex):
    """A chunk's message index of one channel, kept as numpy arrays and written in one call.

    The library's ``MessageIndex.write`` packs each (log_time, offset) entry with two Python calls, which
    costs half as much again as writing the messages; the record bytes here are the same.
    """

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.parts: list[np.ndarray] = []

    def add(self, log_times: Sequence[int], offsets: np.ndarray) -> None:
        entries = np.empty(len(offsets), dtype=[("t", "<u8"), ("o", "<u8")])
        entries["t"] = log_times
        entries["o"] = offsets
        self.parts.append(entries)

    def write(self, stream: RecordBuilder) -> None:
        blob = b"".join(p.tobytes() for p in self.parts) + b"".join(
            struct.pack("<QQ", t, o) for t, o in self.records
        )
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(blob))
        stream.write(blob)
        stream.finish_record()


class _FixedRecords:
    """MCAP Message records of one channel whose payload has a fixed layout, built in bulk with numpy.

    One structured dtype covers the whole record: the Message header (opcode, length, channel, sequence,
    log and publish time) and the payload's protobuf tags and values (:attr:`RecordCodec.numpy_dtype`,
    the same bytes as :meth:`RecordCodec.encode`). A block of rows becomes one array, filled column by
    column, and its bytes are the records: no payload per message is ever made.
    """

    def __init__(self, channel_id: int, codec: RecordCodec) -> None:
        payload = codec.numpy_dtype
        header = [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"), ("pt", "<u8")]
        self.dtype = np.dtype(header + [(name, payload.fields[name][0]) for name in payload.names])
        self.size = self.dtype.itemsize
        template = np.zeros(1, dtype=self.dtype)
        template["op"] = Opcode.MESSAGE
        template["len"] = self.size - 9  # everything after the opcode and the length itself
        template["ch"] = channel_id
        for i, tag in enumerate(codec.tags):
            template[f"_tag{i}"] = np.void(tag)
        self._constant = template.tobytes()  # one record with the constant parts (numpy copies a dtype
        self.names = codec.spec.field_names  # with void fields field by field: bytes * n is one memcpy)
        # enum fields are one varint byte in this layout: values 0..ENUM_MAX (others: the codec's general one)
        self.enum_at = tuple(i for i, f in enumerate(codec.spec.fields) if f.enum is not None)

    def fits(self, columns: Sequence[Any]) -> bool:
        """Every enum value of these rows fits the fixed layout (an integer in 0..ENUM_MAX)."""
        for i in self.enum_at:
            column = np.asarray(columns[i])
            if column.dtype.kind not in "iu" or (
                column.size and (column.min() < 0 or column.max() > ENUM_MAX)
            ):
                return False
        return True

    def records(self, log_times: Any, sequences: Any, columns: Sequence[Any]) -> bytes:
        arr = np.frombuffer(bytearray(self._constant * len(log_times)), dtype=self.dtype)
        arr["seq"] = sequences
        arr["lt"] = log_times
        arr["pt"] = log_times
        for name, column in zip(self.names, columns, strict=True):
            arr[name] = column
        return arr.tobytes()


class _VariableRecords:
    """Payloads of one channel with string or bytes fields, as protobuf's ``SerializeToString`` makes them
    (proto3: fields in number order, a field holding its default — zero bits, False, empty — left out),
    without a protobuf message object per row (the 1 kHz raw-bytes records of the daemon)."""

    def __init__(self, spec: RecordSpec) -> None:
        self._fields: list[tuple[bytes, Any, bytes, str]] = []
        for number, f in enumerate(spec.fields, start=1):
            _, code, wire = _PROTO_SCALARS[f.type]
            if f.enum is not None:  # a varint
                code, wire = None, 0
            tag = _proto_varint((number << 3) | wire)
            if code is None or code == "?":
                self._fields.append((tag, None, b"", "enum" if f.enum is not None else f.type))
            else:
                packer = struct.Struct("<" + code)
                self._fields.append((tag, packer.pack, bytes(packer.size), f.type))

    def encode(self, values: Sequence[Any]) -> bytes:
        out: list[bytes] = []
        for (tag, pack, zero, kind), value in zip(self._fields, values, strict=True):
            if pack is not None:
                data = pack(value)
                if data != zero:
                    out.append(tag)
                    out.append(data)
            elif kind == "bool":
                if value:
                    out.append(tag + b"\x01")
            elif kind == "enum":
                if value:
                    out.append(tag + _proto_varint(int(value)))
            else:
                if type(value) is str:
                    data = value.encode()
                elif isinstance(value, bytes | bytearray | memoryview):
                    data = bytes(value)
                else:  # (bytes(n) would be n zero bytes)
                    raise TypeError(f"a {kind} field takes text or bytes, not {type(value).__name__}")
                if data:
                    out.append(tag)
                    n = len(data)
                    out.append(_LENGTH[n] if n < 128 else _proto_varint(n))
                    out.append(data)
        return b"".join(out)


_LENGTH = [bytes([n]) for n in range(128)]
_Block = tuple[Any, Sequence[int], Sequence[int], Sequence[Any]]  # (channel, log times, sequences, data)


class _Writer(Writer):
    """The ``mcap`` library's writer, with :meth:`add_records` adding many messages of a channel at once.

    The library builds each Message record with six small writes and a dataclass; at 1 kHz × a dozen
    topics that would dominate the control loop. ``add_records`` appends the same record bytes in one
    write (built with numpy for fixed-size payloads, :class:`_FixedRecords`) and updates the library's
    statistics and message indexes exactly as ``Writer.add_message`` does; chunking, compression, the
    summary and the footer stay the library's. The tests read the files back with the library's reader and
    ``rerun mcap check``. It relies on private attributes of the ``mcap`` version pinned in pyproject.toml
    (tests/test_log.py checks the writer against it) and falls back to ``add_message`` where they are
    absent.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._fast = all(
            hasattr(self, a)
            for a in (
                "_Writer__statistics",
                "_Writer__chunk_builder",
                "_Writer__index_types",
                "_Writer__finalize_chunk",
                "_Writer__channels",
                "_Writer__schemas",
            )
        )
        # One chunk in progress per group of channels (here: per channel), so a reader of one topic
        # decompresses only that topic's chunks; the library's own builder is the current group's.
        self._builders: dict[int, ChunkBuilder] = {}
        self._group: int | None = None

    @property
    def fast(self) -> bool:
        return self._fast and self._Writer__chunk_builder is not None  # type: ignore[attr-defined]

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema, written (see :meth:`register_channel`) into the chunk of each group that uses it."""
        if not self._fast:
            return super().register_schema(name, encoding, data)  # type: ignore[no-any-return]
        builder = self._Writer__chunk_builder  # type: ignore[has-type]
        self._Writer__chunk_builder = scratch = ChunkBuilder()  # (the library writes it there: dropped)
        try:
            return super().register_schema(name, encoding, data)  # type: ignore[no-any-return]
        finally:
            self._Writer__chunk_builder = builder
            scratch.reset()

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        """A channel of its own group: its Schema and Channel records open the group's chunk in progress
        (inside a chunk, so its CRC covers them, and before any message of the channel), as the library
        puts them in the chunk in progress."""
        if not self._fast:
            return super().register_channel(topic, message_encoding, schema_id, metadata or {})  # type: ignore[no-any-return]
        cid = len(self._Writer__channels) + 1  # type: ignore[attr-defined]  # the id the library gives
        self.group(cid)
        schema = self._Writer__schemas.get(schema_id)  # type: ignore[attr-defined]
        if schema is not None:
            schema.write(self._Writer__chunk_builder.record_writer)
        got = super().register_channel(topic, message_encoding, schema_id, metadata or {})
        assert got == cid
        return got  # type: ignore[no-any-return]

    def group(self, group: int) -> int:
        """Make ``group``'s chunk in progress the one messages are added to; the bytes it holds."""
        if not self._fast:
            return 0
        if group != self._group:
            builder = self._builders.get(group)
            if builder is None:
                builder = self._builders[group] = ChunkBuilder()
            self._Writer__chunk_builder = builder
            self._group = group
        return self._Writer__chunk_builder.count  # type: ignore[no-any-return]

    def close_group(self, group: int) -> None:
        """Write ``group``'s chunk in progress (with its message indexes) to the file (none if empty)."""
        if not self._fast:
            super().flush()
            return
        self.group(group)
        self._Writer__finalize_chunk()  # type: ignore[attr-defined]

    def close_groups(self) -> None:
        """Write every group's chunk in progress, in group order, and flush the file."""
        for group in sorted(self._builders):
            self.close_group(group)
        super().flush()

    def finish(self) -> None:
        if self._fast:
            for group in sorted(self._builders):
                self.close_group(group)
        super().finish()

    def _account(self, channel_id: int, t_min: int, t_max: int, n: int) -> _PackedIndex | None:
        """The library's statistics and chunk bookkeeping for ``n`` messages; the chunk's index of the
        channel (None without message indexes)."""
        builder: Any = self._Writer__chunk_builder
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
        if not self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            return None
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = _PackedIndex(channel_id)
        return index

    def add_fixed(
        self,
        channel_id: int,
        layout: _FixedRecords,
        codec: RecordCodec,
        log_times: Any,
        sequences: Any,
        columns: Sequence[Any],
    ) -> int:
        """Add ``len(log_times)`` messages of a fixed-layout channel from per-field columns (log times a
        list of ints); returns the bytes added."""
        n = len(log_times)
        if n == 0:
            return 0
        if not self.fast or not layout.fits(columns):  # (an enum value beyond one byte: the codec's layout)
            payloads = codec.encode_columns(columns)
            return self.add_records(channel_id, log_times, sequences, payloads)
        blob = layout.records(log_times, sequences, columns)
        index = self._account(channel_id, min(log_times), max(log_times), n)
        buf = self._Writer__chunk_builder.record_writer._buffer  # type: ignore[attr-defined]
        base = buf.tell()
        if index is not None:
            size = layout.size
            index.add(log_times, np.arange(base, base + n * size, size, dtype=np.uint64))
        buf.write(blob)
        return len(blob)

    def add_records(
        self, channel_id: int, log_times: Sequence[int], sequences: Sequence[int], payloads: Sequence[bytes]
    ) -> int:
        """Add messages with payloads of any size (publish_time = log_time); returns the bytes added."""
        n = len(log_times)
        if n == 0:
            return 0
        if not self.fast:
            for t, sq, d in zip(log_times, sequences, payloads, strict=True):
                super().add_message(channel_id, t, d, t, sq)
            return sum(31 + len(d) for d in payloads)
        index = self._account(channel_id, min(log_times), max(log_times), n)
        buf = self._Writer__chunk_builder.record_writer._buffer  # type: ignore[attr-defined]
        base = buf.tell()
        parts = []
        offsets = []
        off = base
        pack = _MESSAGE_RECORD.pack
        for t, sq, d in zip(log_times, sequences, payloads, strict=True):
            parts.append(pack(Opcode.MESSAGE, 22 + len(d), channel_id, sq, t, t))
            parts.append(d)
            offsets.append(off)
            off += 31 + len(d)
        blob = b"".join(parts)
        if index is not None:
            index.add(log_times, np.asarray(offsets, dtype=np.uint64))
        buf.write(blob)
        return len(blob)


class _Pending:
    """Rows of one channel waiting to be written, and how the channel's records are made."""

    __slots__ = ("cid", "codec", "encode", "fixed", "rows")

    def __init__(self, cid: int, codec: RecordCodec) -> None:
        self.cid = cid
        self.codec = codec
        self.fixed = _FixedRecords(cid, codec) if codec.fixed_layout else None
        self.encode = _VariableRecords(codec.spec).encode if self.fixed is None else _no_encoder
        self.rows: list[tuple[int, int, Sequence[Any]]] = []  # (log time, sequence, values); cleared in place


def _no_encoder(values: Sequence[Any]) -> bytes:
    raise AssertionError("a fixed-layout channel is encoded in bulk (_FixedRecords)")


class LogWriter:
    """An MCAP log of typed twiplab records.

    ``write`` only appends the row to a per-channel buffer (a few hundred nanoseconds, cheap enough for a
    1 kHz loop); every ``block_s`` of log time the buffered rows are encoded in bulk and added to their
    channel's chunk in progress. Each channel has chunks of its own (a reader of one topic decompresses
    only its chunks; the chunk index names the one channel each chunk holds). A channel's chunk is closed
    (and written with its message index) before it would exceed ``max_chunk_bytes``, and every channel's
    chunk in progress is closed and written before the rows in open chunks would span
    ``flush_interval_s − block_s``: the rows not yet on the file (the open chunks and the pending block)
    never span more than ``flush_interval_s`` of log time, for any topic, and the memory held is at most
    ``max_chunk_bytes`` a channel.
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        *,
        flush_interval_s: float = 0.5,
        max_chunk_bytes: int = 1 << 20,
        compression: CompressionType = CompressionType.ZSTD,
        epoch_ns: int | None = None,
        indexes: bool = True,
        foxglove: bool = True,
    ) -> None:
        """``indexes=False`` leaves out the message indexes and the data CRC (only to measure their cost);
        ``foxglove=False`` the Foxglove channels (:mod:`twiplab.log.foxglove`)."""
        if not (math.isfinite(flush_interval_s) and 0 < flush_interval_s <= 3600):
            raise ValueError(f"flush_interval_s must be > 0 and ≤ 3600 s, not {flush_interval_s!r}")
        if isinstance(path, str | Path):
            self.path: Path | None = Path(path)
            self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
            self._owns_file = True
        else:
            self.path = None
            self._file = path
            self._owns_file = False
        # The library's own size trigger is set above ours: we close chunks ourselves, so we know when.
        # All indexes (message indexes after each chunk: what lets any reader recover a cut file) and CRCs.
        self._writer = _Writer(
            self._file,
            chunk_size=max_chunk_bytes * 4,
            compression=compression,
            index_types=IndexType.ALL if indexes else IndexType.ALL & ~IndexType.MESSAGE,
            enable_crcs=True,
            enable_data_crcs=indexes,
        )
        self._writer.start(profile="", library=f"twiplab {__version__}")
        block_s = min(0.1, flush_interval_s / 5)
        self._max_chunk_ns = int((flush_interval_s - block_s) * 1e9)
        self._max_chunk_bytes = max_chunk_bytes
        self._block_ns = int(block_s * 1e9)
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        if not 0 <= self.epoch_ns < 1 << 62:
            raise ValueError(f"epoch_ns out of range: {epoch_ns}")
        self._chunk_start_ns: int | None = None  # the first log time of the rows in open chunks
        self._channels: dict[str, tuple[int, RecordCodec]] = {}
        self._pending: dict[str, _Pending] = {}
        self._rows: dict[str, list[tuple[int, int, Sequence[Any]]]] = {}  # topic -> its _Pending.rows
        self._pending_start_ns: int | None = None
        self._schemas: dict[str, int] = {}
        self.messages_written = 0
        self.closed = False
        self._mirror = FoxgloveMirror() if foxglove else None
        self._raw_channels: dict[str, int] = {}
        self.metadata(
            META_CLOCK,
            {
                "log_time_epoch_ns": str(self.epoch_ns),
                "clock": "wall" if epoch_ns is None else "fixed",
                "meaning": "MCAP log_time = log_time_epoch_ns + experiment time (ns); t_s: experiment time",
            },
        )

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

    def _room_for(self, t_first: int, t_last: int) -> None:
        """Close every group's chunk in progress if a block spanning t_first..t_last would make the rows
        not yet on the file span too long."""
        start = self._chunk_start_ns
        if start is not None and (
            t_last - start >= self._max_chunk_ns or start - t_first >= self._max_chunk_ns
        ):
            self.flush_chunk()
            start = None
        if start is None:
            self._chunk_start_ns = t_first

    def write(self, spec: RecordSpec, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        """Log one record (values in the spec's field order) at experiment time ``t_ns``."""
        try:  # (the 1 kHz loop's path: one dict look-up, one append)
            rows = self._rows[spec.topic]
        except KeyError:
            rows = self._pending_of(spec).rows
        t_ns += self.epoch_ns
        rows.append((t_ns, sequence, values))
        start = self._pending_start_ns
        if start is None:
            self._pending_start_ns = t_ns
        elif t_ns - start >= self._block_ns or len(rows) >= 20000:
            self.write_pending()

    def _pending_of(self, spec: RecordSpec) -> _Pending:
        pending = self._pending.get(spec.topic)
        if pending is None:
            pending = self._pending[spec.topic] = _Pending(*self.channel(spec))
            self._rows[spec.topic] = pending.rows
        return pending

    def write_pending(self) -> None:
        """Encode the buffered rows and add them to the chunk in progress."""
        blocks: list[_Block] = []
        t_first, t_last = None, None
        for pending in self._pending.values():
            if not pending.rows:
                continue
            times, seqs, rows = zip(*pending.rows, strict=True)
            pending.rows.clear()
            lo, hi = min(times), max(times)
            t_first = lo if t_first is None or lo < t_first else t_first
            t_last = hi if t_last is None or hi > t_last else t_last
            columns = None
            if pending.fixed is not None:
                columns = list(zip(*rows, strict=True))
                blocks.append((pending, times, seqs, columns))
            else:
                blocks.append((pending, times, seqs, list(map(pending.encode, rows))))
            if pending.codec.spec.topic in _MIRRORED_TOPICS:
                blocks.extend(self._mirrored(pending.codec.spec, times, rows, columns))
        self._pending_start_ns = None
        if not blocks:
            return
        self._room_for(t_first, t_last)  # type: ignore[arg-type]
        self._add_blocks(blocks)

    def _add_blocks(self, blocks: list[_Block]) -> None:
        """Blocks of (pending channel or raw channel id, log times, sequences, columns or payloads), each
        added to its channel's chunk in progress (closed first when the block would make it too large)."""
        writer = self._writer
        for target, times, seqs, data in blocks:
            cid = target if isinstance(target, int) else target.cid
            fixed = None if isinstance(target, int) else target.fixed
            size = len(times) * fixed.size if fixed is not None else sum(map(len, data)) + 31 * len(data)
            held = writer.group(cid)
            if held and held + size > self._max_chunk_bytes:
                writer.close_group(cid)
            if fixed is not None:
                assert not isinstance(target, int)
                writer.add_fixed(cid, fixed, target.codec, times, seqs, data)
            else:
                writer.add_records(cid, times, seqs, data)
            self.messages_written += len(times)

    def write_columns(
        self, spec: RecordSpec, t_ns: Sequence[int] | NDArray[Any], columns: Sequence[Any]
    ) -> None:
        """Log ``len(t_ns)`` records given as per-field columns (spec order); encoded in bulk."""
        n = len(t_ns)
        if not n:
            return
        pending = self._pending_of(spec)
        times = (np.asarray(t_ns, dtype=np.int64) + self.epoch_ns).tolist()
        seqs = [0] * n
        blocks: list[_Block]
        if pending.fixed is not None:
            blocks = [(pending, times, seqs, columns)]
        else:
            blocks = [(pending, times, seqs, list(map(pending.encode, zip(*columns, strict=True))))]
        self._room_for(min(times), max(times))
        if spec.topic in _MIRRORED_TOPICS:
            blocks.extend(self._mirrored(spec, times, None, columns))
        self._add_blocks(blocks)

    def _mirrored(
        self,
        spec: RecordSpec,
        times: Sequence[int],
        rows: Sequence[Sequence[Any]] | None,
        columns: Any = None,
    ) -> list[_Block]:
        """The Foxglove messages of some rows of ``spec`` (events, the pose; given as rows, or as
        per-field columns), as blocks per channel."""
        if self._mirror is None:
            return []
        if columns is not None and spec.topic == PLANT_STATE.topic:
            messages = self._mirror.poses(times, columns)
        else:
            if rows is None:
                rows = list(zip(*columns, strict=True))
            messages = self._mirror.rows(spec.topic, times, rows)
        by_topic: dict[str, tuple[list[int], list[bytes]]] = {}
        for topic, t, payload in messages:
            ts, ps = by_topic.setdefault(topic, ([], []))
            ts.append(t)
            ps.append(payload)
        return [(self._raw_channel(topic), ts, [0] * len(ts), ps) for topic, (ts, ps) in by_topic.items()]

    def _raw_channel(self, topic: str) -> int:
        cid = self._raw_channels.get(topic)
        if cid is None:
            name = FOXGLOVE_TOPICS[topic]
            sid = self._writer.register_schema(name=name, encoding="protobuf", data=foxglove_schema(name))
            cid = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            self._raw_channels[topic] = cid
        return cid

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record, on the file at once (a crash in the first chunk keeps it)."""
        if self._mirror is not None:
            self._mirror.metadata(name, values)
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})
        self._file.flush()

    def flush_chunk(self) -> None:
        """Close every group's chunk in progress and push them to the file."""
        if self._chunk_start_ns is not None:
            self._writer.close_groups()
        self._chunk_start_ns = None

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


@cache
def _default_settings(experiment_type: Any) -> dict[str, Any]:
    """The resolved settings of a default experiment (parsing its expressions costs milliseconds: once)."""
    resolved: dict[str, Any] = experiment_type().resolved()
    return resolved


def experiment_metadata(exp: Any) -> dict[str, str]:
    from twiplab.log.inspect import changed_settings

    resolved = exp.resolved()
    return {
        "name": exp.name,
        "source": exp.source,
        "yaml": exp.text,
        "resolved": json.dumps(resolved, sort_keys=True),
        # what `twiplab log info` shows without importing the configuration: [value, default] per key
        "changed": json.dumps(changed_settings(resolved, _default_settings(exp.__class__)), sort_keys=True),
    }


def run_metadata(kind: str, **extra: Any) -> dict[str, str]:
    meta = {
        "kind": kind,
        "twiplab_version": __version__,
        "start_unix_ns": str(time.time_ns()),
        "epoch": "t = 0 at the first controller sample",
    }
    meta.update({k: str(v) for k, v in extra.items()})
    return meta
