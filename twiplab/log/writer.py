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
import zlib
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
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
from twiplab.log.sink import write_each

ZSTD_LEVEL = 1  # the chunks' compression level (see _Writer)
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log_time, publish_time
_MIRRORED_TOPICS = frozenset((EVENT.topic, PLANT_STATE.topic))  # FoxgloveMirror makes Foxglove's of these


_INDEX_ENTRY = np.dtype([("t", "<u8"), ("o", "<u8")])  # a message index entry: log time, offset


class _PackedIndex(MessageIndex):
    """A chunk's message index of one channel, kept as its entries' bytes and written in one call.

    The library's ``MessageIndex.write`` packs each (log_time, offset) entry with two Python calls, which
    costs half as much again as writing the messages; the record bytes here are the same.
    """

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.parts: list[bytes] = []  # the entries' bytes, a block at a time (numpy's concatenate of a
        # structured dtype promotes its fields in Python: bytes join in C)

    def add(self, log_times: Sequence[int], offsets: np.ndarray) -> None:
        entries = np.empty(len(offsets), dtype=_INDEX_ENTRY)
        entries["t"] = log_times
        entries["o"] = offsets
        self.parts.append(entries.tobytes())

    def write(self, stream: RecordBuilder) -> None:
        blob = b"".join(self.parts)
        if self.records:  # (entries the library's own add_message made)
            blob += b"".join(struct.pack("<QQ", t, o) for t, o in self.records)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(blob))
        stream.write(blob)
        stream.finish_record()


class _FixedRecords:
    """MCAP Message records of one channel whose payload has a fixed layout.

    One structured dtype covers the whole record: the Message header (opcode, length, channel, sequence,
    log and publish time) and the payload's protobuf tags and values (:attr:`RecordCodec.numpy_dtype`,
    the same bytes as :meth:`RecordCodec.encode`). A row is packed when it is written, with one
    ``struct.pack`` of its sequence number, log time (twice) and values — the parts of the record that
    vary, without the tags (:attr:`row`); a block of such rows becomes records in one numpy assignment
    into copies of the constant record (:meth:`records_of_rows`). Rows given as per-field columns
    (``write_columns``, and rows the packed layout does not take) are filled column by column
    (:meth:`records`). No payload per message is ever made.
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
        # a row as packed: (sequence, log time, publish time, *values), each as in the record; an enum as a
        # signed byte, so that 128 and more do not pack (they take the general layout) and a negative value
        # is found in the block (the codec's error)
        varying = ("seq", "lt", "pt", *self.names)
        where: Any = self.dtype.fields  # name -> (dtype, offset)
        formats = _row_formats(codec)
        self.row = packed_row(codec)
        self.row_dtype = np.dtype(list(zip(varying, formats, strict=True)))
        assert self.row_dtype.itemsize == self.row.size
        # the same fields where the record has them (the tags and the constant header around them)
        in_record: Any = {
            "names": varying,
            "formats": formats,
            "offsets": [where[n][1] for n in varying],
            "itemsize": self.size,
        }
        self._in_record = np.dtype(in_record)
        self._enum_names = tuple(self.names[i] for i in self.enum_at)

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

    def unpack_rows(self, packed: bytes | bytearray) -> Any:
        """Rows packed with :attr:`row`, as a structured array (fields seq, lt, pt and the record's)."""
        return np.frombuffer(packed, dtype=self.row_dtype)

    def enums_fit(self, rows: Any) -> bool:
        """No enum value of these packed rows is negative (128 and more never pack)."""
        return all(_MIN(rows[name]) >= 0 for name in self._enum_names)

    def records_of_rows(self, rows: Any) -> bytearray:
        """The records of rows packed with :attr:`row` (:meth:`unpack_rows`; every enum fits)."""
        out = bytearray(self._constant * len(rows))
        np.frombuffer(out, dtype=self._in_record)[...] = rows
        return out


def _row_formats(codec: RecordCodec) -> list[Any]:
    """The fields of a packed row of a fixed-layout codec: sequence, log time, publish time, then the
    values as the record holds them; an enum as a signed byte (see :class:`_FixedRecords`)."""
    payload: Any = codec.numpy_dtype.fields
    formats: list[Any] = [np.dtype("<u4"), np.dtype("<u8"), np.dtype("<u8")]
    formats += [payload[name][0] for name in codec.spec.field_names]
    for i, f in enumerate(codec.spec.fields):
        if f.enum is not None:
            formats[3 + i] = np.dtype("i1")
    return formats


def packed_row(codec: RecordCodec) -> struct.Struct:
    """How a row of a fixed-layout channel is packed as it is written (:attr:`_FixedRecords.row`):
    ``pack(sequence, log_time, log_time, *values)``. A writer's channel takes rows packed elsewhere with
    it (:meth:`LogWriter.pending_rows`); a value it does not take raises one of :data:`PACK_ERRORS`."""
    return struct.Struct("<" + "".join(_STRUCT_CODES[f.str] for f in _row_formats(codec)))


_MIN, _MAX = np.minimum.reduce, np.maximum.reduce  # (array.min() goes through a Python-level wrapper)
_STRUCT_CODES = {
    "<f8": "d",
    "<f4": "f",
    "<i8": "q",
    "<u8": "Q",
    "<i4": "i",
    "<u4": "I",
    "|b1": "?",
    "|i1": "b",
}
# what struct.pack raises for a value the packed layout does not take (such a row takes the columns' way)
PACK_ERRORS = (struct.error, OverflowError, TypeError, ValueError)


class _VariableRecords:
    """Payloads of one channel with string or bytes fields, as protobuf's ``SerializeToString`` makes them
    (proto3: fields in number order, a field holding its default — zero bits, False, empty — left out),
    without a protobuf message object per row (the 1 kHz raw-bytes records of the daemon).

    :meth:`record` makes the whole MCAP Message record. When the fields are fixed-size numbers followed
    by two text or bytes fields (LinkBytes), every number is set (not zero: the usual row) and both texts
    are 1-127 bytes, the header and the numbers with their tags are one ``struct.pack``; any other row is
    encoded field by field (:meth:`encode`). Both give the same bytes.
    """

    def __init__(self, spec: RecordSpec, channel_id: int = 0) -> None:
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
        # The shape of LinkBytes: leading numbers (not bool, not enum), then two text or bytes fields.
        lead = 0
        while lead < len(spec.fields) and self._fields[lead][1] is not None:
            lead += 1
        tail = self._fields[lead:]
        self._lead = lead if lead and len(tail) == 2 and all(k in _TEXT for *_, k in tail) else 0
        tags = [tag for tag, *_ in self._fields[: self._lead]]
        codes = [_PROTO_SCALARS[f.type][1] for f in spec.fields[: self._lead]]
        self._head = struct.Struct(
            "<BQHIQQ" + "".join(f"{len(t)}s{c}" for t, c in zip(tags, codes, strict=True))
        )
        self._args: list[Any] = [int(Opcode.MESSAGE), 0, channel_id, 0, 0, 0]
        for t in tags:
            self._args += (t, None)
        self._numbers = slice(7, None, 2)  # where the numbers go in _args
        # each text/bytes field: its tag and one-byte length, by length (< 128); its tag
        self._short = tuple(tuple(tag + bytes([n]) for n in range(128)) for tag, *_ in tail)
        self._tags = tuple(tag for tag, *_ in tail)
        # the record's length field without the text and bytes (with their tags and one-byte lengths)
        self._length = self._head.size - 9 + sum(len(t) + 1 for t in self._tags) if self._lead else 0
        self._channel_id = channel_id

    def record(self, sequence: int, log_time: int, values: Sequence[Any]) -> bytes:
        """The Message record of one row (publish time = log time)."""
        lead = self._lead
        if lead:  # (written out: a loop or a call per field costs more than the rest)
            try:
                head = values[:lead]
                a, b = values[lead:]
                if a.__class__ is str:
                    a = a.encode()
                if b.__class__ is str:
                    b = b.encode()
                na, nb = len(a), len(b)
                # every number set (so in the payload), two non-empty bytes of one-byte lengths
                if (
                    all(head)
                    and a.__class__ is bytes
                    and b.__class__ is bytes
                    and 0 < na < 128
                    and 0 < nb < 128
                ):
                    args = self._args
                    args[1] = self._length + na + nb
                    args[3] = sequence
                    args[4] = args[5] = log_time
                    args[self._numbers] = head
                    short_a, short_b = self._short
                    return b"".join((self._head.pack(*args), short_a[na], a, short_b[nb], b))
            except PACK_ERRORS:
                pass  # (encode raises what this row is refused for)
        payload = self.encode(values)
        return (
            _MESSAGE_RECORD.pack(
                Opcode.MESSAGE, 22 + len(payload), self._channel_id, sequence, log_time, log_time
            )
            + payload
        )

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
_TEXT = ("string", "bytes")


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
                "_Writer__statistics",
                "_Writer__compression",
                "_Writer__enable_crcs",
                "_Writer__record_builder",
                "_Writer__stream",
                "_Writer__flush",
                "_Writer__chunk_indices",
            )
        )
        # One chunk in progress per group of channels (here: per channel), so a reader of one topic
        # decompresses only that topic's chunks; the library's own builder is the current group's.
        self._builders: dict[int, ChunkBuilder] = {}
        self._group: int | None = None
        # Level 1, not the library's 3: a twiplab log's chunks compress to 51 % of their size rather than
        # 50 %, in 70 % of the time (zstandard, the chunks of a 300 s lockstep log: 0.84 s against 1.20 s).
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)

    def _Writer__finalize_chunk(self) -> None:
        """The library's ``Writer.__finalize_chunk`` (the same records), with one zstd compressor for
        every chunk: the library's ``zstandard.compress`` makes a new one (a new context) per chunk."""
        builder = self._Writer__chunk_builder  # type: ignore[has-type]
        if not builder or builder.num_messages == 0:
            return
        if self._Writer__compression != CompressionType.ZSTD:  # type: ignore[attr-defined]
            super()._Writer__finalize_chunk()  # type: ignore[misc]
            return
        self._Writer__statistics.chunk_count += 1  # type: ignore[attr-defined]
        chunk_data = builder.end()
        compressed = self._zstd.compress(chunk_data)
        chunk = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=builder.message_start_time,
            message_end_time=builder.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,  # type: ignore[attr-defined]
            uncompressed_size=len(chunk_data),
        )
        records = self._Writer__record_builder  # type: ignore[attr-defined]
        # What the record builder holds, the chunk and its message indexes go to the file in one write (the
        # library writes three times; the same bytes, the same data CRC): offsets from what is buffered.
        file_at = self._Writer__stream.tell()  # type: ignore[attr-defined]  # where the buffered bytes go
        chunk_start_offset = file_at + records.count
        chunk.write(records)
        chunk_index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start_offset,
            chunk_length=file_at + records.count - chunk_start_offset,
            message_index_offsets={},
            message_index_length=0,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        message_index_start_offset = file_at + records.count
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for channel_id, index in builder.message_indices.items():
                chunk_index.message_index_offsets[channel_id] = file_at + records.count
                index.write(records)
        chunk_index.message_index_length = file_at + records.count - message_index_start_offset
        self._Writer__flush()  # type: ignore[attr-defined]
        self._Writer__chunk_indices.append(chunk_index)  # type: ignore[attr-defined]
        builder.reset()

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

    def add_block(self, block: _Block) -> None:
        """Add a block of one channel's Message records (:data:`_Block`) to the chunk in progress."""
        channel_id, log_times, t_min, t_max, records, offsets = block
        if not self.fast:
            view = memoryview(records)
            for start, end in zip(offsets.tolist(), [*offsets[1:].tolist(), len(records)], strict=True):
                _, _, ch, seq, lt, pt = _MESSAGE_RECORD.unpack_from(view, start)
                super().add_message(ch, lt, bytes(view[start + _MESSAGE_RECORD.size : end]), pt, seq)
            return
        index = self._account(channel_id, t_min, t_max, len(log_times))
        buf = self._Writer__chunk_builder.record_writer._buffer  # type: ignore[attr-defined]
        if index is not None:
            index.add(log_times, offsets + np.uint64(buf.tell()))
        buf.write(records)


# One channel's records ready for its chunk: (channel id, log times, the earliest and the latest of them,
# the Message records one after another, the offset of each record in them as np.uint64)
_Block = tuple[int, Any, int, int, Any, Any]


def _payload_block(
    channel_id: int, log_times: Sequence[int], sequences: Sequence[int], payloads: Sequence[bytes]
) -> _Block:
    """The records of messages with these payloads (publish time = log time)."""
    parts = []
    offsets = []
    off = 0
    pack = _MESSAGE_RECORD.pack
    for t, sq, d in zip(log_times, sequences, payloads, strict=True):
        parts.append(pack(Opcode.MESSAGE, 22 + len(d), channel_id, sq, t, t))
        parts.append(d)
        offsets.append(off)
        off += 31 + len(d)
    return (
        channel_id,
        log_times,
        min(log_times),
        max(log_times),
        b"".join(parts),
        np.asarray(offsets, dtype=np.uint64),
    )


class _FixedChannel:
    """The rows of a fixed-layout channel not yet in its chunk: packed as they are written
    (:attr:`_FixedRecords.row`); a row that does not pack (a value of another type, an enum value
    beyond one byte) and the channel's rows after it wait as values, for the columns' way."""

    __slots__ = ("_full", "_pack", "cid", "codec", "layout", "mirrored", "packed", "rows")

    def __init__(self, cid: int, codec: RecordCodec, mirrored: bool = False) -> None:
        self.cid = cid
        self.mirrored = mirrored
        self.codec = codec
        self.layout = _FixedRecords(cid, codec)
        self.packed = bytearray()
        self.rows: list[tuple[int, int, Sequence[Any]]] | None = None  # (log time, sequence, values)
        self._pack = self.layout.row.pack
        self._full = MAX_PENDING_ROWS * self.layout.row.size

    def entry(self) -> _TopicEntry:
        """How LogWriter.write adds a row: packed onto :attr:`packed` (while no row waits as values)."""
        if self.rows is None:
            return (self._pack, self.packed, self._full, self)
        return (None, None, 0, self)

    def add(self, log_time: int, sequence: int, values: Sequence[Any]) -> bool:
        """Hold one row; whether the channel holds MAX_PENDING_ROWS."""
        rows = self.rows
        if rows is None:
            try:
                self.packed += self._pack(sequence, log_time, log_time, *values)
            except PACK_ERRORS:
                rows = self.rows = []
            else:
                return len(self.packed) >= self._full
        rows.append((log_time, sequence, values))
        return len(self.packed) // self.layout.row.size + len(rows) >= MAX_PENDING_ROWS

    def take(self) -> tuple[list[_Block], list[int], list[Sequence[Any]]]:
        """The held rows as blocks (in the order written) and, for a mirrored channel, their log times and
        per-field columns (for the Foxglove mirror); none held after."""
        blocks: list[_Block] = []
        times: list[int] = []
        columns: list[Any] = []
        layout = self.layout
        if self.packed:
            rows = layout.unpack_rows(self.packed)
            self.packed = bytearray()  # (write() gets it with entry())
            lt = rows["lt"]
            if self.mirrored or self.rows is not None:
                times = lt.tolist()
                columns = [rows[name] for name in layout.names]
            if layout.enums_fit(rows):
                n = len(rows)
                records = layout.records_of_rows(rows)
                offsets = np.arange(0, n * layout.size, layout.size, dtype=np.uint64)
                blocks.append((self.cid, lt, int(_MIN(lt)), int(_MAX(lt)), records, offsets))
            else:  # (a negative enum value: the codec's error)
                columns = [rows[name] for name in layout.names]
                blocks.append(self._column_block(lt.tolist(), rows["seq"].tolist(), columns))
        if self.rows is not None:
            odd, self.rows = self.rows, None
            odd_times, seqs, values = zip(*odd, strict=True)
            odd_columns = list(zip(*values, strict=True))
            blocks.append(self._column_block(odd_times, seqs, odd_columns))
            times = [*times, *odd_times]
            columns = (
                [[*a, *b] for a, b in zip(columns, odd_columns, strict=True)] if columns else odd_columns
            )
        return blocks, times, columns

    def _column_block(
        self, log_times: Sequence[int], sequences: Sequence[int], columns: Sequence[Any]
    ) -> _Block:
        """Rows given as per-field columns: the fixed layout, or the codec's general one where an enum value
        does not fit it."""
        layout = self.layout
        if not layout.fits(columns):
            return _payload_block(self.cid, log_times, sequences, self.codec.encode_columns(columns))
        n = len(log_times)
        records = layout.records(log_times, sequences, columns)
        offsets = np.arange(0, n * layout.size, layout.size, dtype=np.uint64)
        return (self.cid, log_times, min(log_times), max(log_times), records, offsets)


class _VariableChannel:
    """The rows of a channel with text or bytes fields not yet in its chunk: each row's Message record
    made as it is written (:meth:`_VariableRecords.record`)."""

    __slots__ = ("_record", "cid", "codec", "data", "records", "rows", "starts", "times")

    def __init__(self, cid: int, codec: RecordCodec, keep_rows: bool = False) -> None:
        self.cid = cid
        self.codec = codec
        self.records = _VariableRecords(codec.spec, cid)
        self._record = self.records.record
        self.data = bytearray()
        self.starts: list[int] = []  # each record's offset in data
        self.times: list[int] = []
        self.rows: list[Sequence[Any]] | None = [] if keep_rows else None  # (the Foxglove mirror's)

    def entry(self) -> _TopicEntry:
        """How LogWriter.write adds a row: by :meth:`add`."""
        return (None, None, 0, self)

    def add(self, log_time: int, sequence: int, values: Sequence[Any]) -> bool:
        record = self._record(sequence, log_time, values)
        data = self.data
        self.starts.append(len(data))
        data += record
        self.times.append(log_time)
        if self.rows is not None:
            self.rows.append(values)
        return len(self.times) >= MAX_PENDING_ROWS

    def take(self) -> tuple[list[_Block], list[int], list[Sequence[Any]]]:
        """The held rows as one block, their log times and the rows themselves (if kept); none held after."""
        if not self.times:
            return [], [], []
        times, self.times = self.times, []
        starts, self.starts = self.starts, []
        records = bytes(self.data)
        self.data.clear()
        rows: list[Sequence[Any]] = []
        if self.rows is not None:
            rows, self.rows = self.rows, []
        block = (self.cid, times, min(times), max(times), records, np.asarray(starts, dtype=np.uint64))
        return [block], times, rows


def check_flush_interval(flush_interval_s: float) -> None:
    """``flush_interval_s`` in its domain (> 0, ≤ 3600 s, finite), else ValueError."""
    if not (math.isfinite(flush_interval_s) and 0 < flush_interval_s <= 3600):
        raise ValueError(f"flush_interval_s must be > 0 and ≤ 3600 s, not {flush_interval_s!r}")


def block_interval_s(flush_interval_s: float) -> float:
    """The log time a writer's rows are held before they are encoded and added to their chunks."""
    return min(0.1, flush_interval_s / 5)


def check_epoch(epoch_ns: int) -> int:
    """``epoch_ns`` if it is a log time epoch (0 ≤ epoch < 2⁶²: log times stay in MCAP's u64), else
    ValueError."""
    if not 0 <= epoch_ns < 1 << 62:
        raise ValueError(f"epoch_ns out of range: {epoch_ns}")
    return epoch_ns


MAX_PENDING_ROWS = 20000  # rows of one channel held before they are written, whatever their times
# per topic: (the row's struct.pack, the bytearray it packs onto, its size when full, the channel); the
# first two None when rows go to the channel's add
_TopicEntry = tuple[Callable[..., bytes] | None, bytearray | None, int, "_FixedChannel | _VariableChannel"]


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
        clock: str | None = None,
    ) -> None:
        """``indexes=False`` leaves out the message indexes and the data CRC (only to measure their cost);
        ``foxglove=False`` the Foxglove channels (:mod:`twiplab.log.foxglove`). ``clock`` names where a
        given ``epoch_ns`` came from in the ``twiplab.clock`` record: "wall" when it is the wall clock
        read elsewhere (the writer process gets its parent's), else "fixed" when given, "wall" when not."""
        check_flush_interval(flush_interval_s)
        if clock not in (None, "wall", "fixed"):
            raise ValueError(f"clock must be 'wall' or 'fixed', not {clock!r}")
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
        block_s = block_interval_s(flush_interval_s)
        self._max_chunk_ns = int((flush_interval_s - block_s) * 1e9)
        self._max_chunk_bytes = max_chunk_bytes
        self._block_ns = int(block_s * 1e9)
        self.epoch_ns = check_epoch(time.time_ns() if epoch_ns is None else int(epoch_ns))
        self._chunk_start_ns: int | None = None  # the first log time of the rows in open chunks
        self._channels: dict[str, tuple[int, RecordCodec]] = {}
        self._pending: dict[str, _FixedChannel | _VariableChannel] = {}
        self._by_topic: dict[str, _TopicEntry] = {}  # how write() adds a row of each topic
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
                "clock": clock or ("wall" if epoch_ns is None else "fixed"),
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
        # (the 1 kHz loop's path: one dict look-up; a fixed-layout row is one struct.pack onto its
        # channel's buffer, any other goes to its channel)
        try:
            pack, packed, limit, channel = self._by_topic[spec.topic]
        except KeyError:
            pack, packed, limit, channel = self._open(spec)
        t_ns += self.epoch_ns
        if pack is not None:
            try:
                packed += pack(sequence, t_ns, t_ns, *values)  # type: ignore[operator]
            except PACK_ERRORS:  # a value the packed layout does not take: this block's rows wait as values
                self._by_topic[spec.topic] = (None, None, 0, channel)
                full = channel.add(t_ns, sequence, values)
            else:
                full = len(packed) >= limit
        else:
            full = channel.add(t_ns, sequence, values)
        start = self._pending_start_ns
        if start is None:
            self._pending_start_ns = t_ns
        elif full or t_ns - start >= self._block_ns:
            self.write_pending()

    def write_rows(self, t_ns: int, rows: Sequence[tuple[RecordSpec, Sequence[Any], int]]) -> None:
        """:meth:`write` of each ``(spec, values, sequence)`` at ``t_ns``, in turn."""
        write_each(self.write, t_ns, rows)

    def _open(self, spec: RecordSpec) -> _TopicEntry:
        self._pending_of(spec)
        return self._by_topic[spec.topic]

    def _pending_of(self, spec: RecordSpec) -> _FixedChannel | _VariableChannel:
        pending = self._pending.get(spec.topic)
        if pending is None:
            cid, codec = self.channel(spec)
            mirrored = self._mirror is not None and spec.topic in _MIRRORED_TOPICS
            pending = self._pending[spec.topic] = (
                _FixedChannel(cid, codec, mirrored)
                if codec.fixed_layout
                else _VariableChannel(cid, codec, mirrored)
            )
            self._by_topic[spec.topic] = pending.entry()
        return pending

    def pending_rows(self, spec: RecordSpec) -> _FixedChannel | _VariableChannel:
        """The rows of ``spec`` held for the next :meth:`write_pending` (its channel opened now if new),
        for a caller that keeps :meth:`write`'s rule of when the held rows are written itself (the writer
        process of :class:`~twiplab.log.process.ProcessSink`): ``add(log_time, sequence, values)`` holds a
        row as ``write`` would (``log_time`` with the epoch); for a fixed layout, ``packed`` takes rows
        packed with :func:`packed_row` while no row of the block waits as values."""
        return self._pending_of(spec)

    def write_pending(self) -> None:
        """Add the held rows to their channels' chunks in progress."""
        blocks: list[_Block] = []
        t_first, t_last = None, None
        for pending in self._pending.values():
            got, times, rows_or_columns = pending.take()
            if not got:
                continue
            self._by_topic[pending.codec.spec.topic] = pending.entry()  # (packed again)
            for block in got:
                lo, hi = block[2], block[3]
                t_first = lo if t_first is None or lo < t_first else t_first
                t_last = hi if t_last is None or hi > t_last else t_last
            blocks.extend(got)
            spec = pending.codec.spec
            if spec.topic in _MIRRORED_TOPICS:
                if isinstance(pending, _FixedChannel):
                    blocks.extend(self._mirrored(spec, times, None, rows_or_columns))
                else:
                    blocks.extend(self._mirrored(spec, times, rows_or_columns))
        self._pending_start_ns = None
        if not blocks:
            return
        self._room_for(t_first, t_last)  # type: ignore[arg-type]
        self._add_blocks(blocks)

    def _add_blocks(self, blocks: list[_Block]) -> None:
        """Blocks of records, each added to its channel's chunk in progress (closed first when the block
        would make it too large)."""
        writer = self._writer
        for block in blocks:
            cid = block[0]
            held = writer.group(cid)
            if held and held + len(block[4]) > self._max_chunk_bytes:
                writer.close_group(cid)
            writer.add_block(block)
            self.messages_written += len(block[1])

    def write_columns(
        self, spec: RecordSpec, t_ns: Sequence[int] | NDArray[Any], columns: Sequence[Any]
    ) -> None:
        """Log ``len(t_ns)`` records given as per-field columns (spec order); encoded in bulk."""
        n = len(t_ns)
        if not n:
            return
        if self._pending_start_ns is not None:  # rows written before these go on the file before them
            self.write_pending()
        pending = self._pending_of(spec)
        times = (np.asarray(t_ns, dtype=np.int64) + self.epoch_ns).tolist()
        seqs = [0] * n
        blocks: list[_Block]
        if isinstance(pending, _FixedChannel):
            blocks = [pending._column_block(times, seqs, columns)]
        else:
            record = pending.records.record
            parts = [record(0, t, row) for t, row in zip(times, zip(*columns, strict=True), strict=True)]
            offsets = np.cumsum([0, *map(len, parts[:-1])], dtype=np.uint64)
            blocks = [(pending.cid, times, min(times), max(times), b"".join(parts), offsets)]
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
        return [
            _payload_block(self._raw_channel(topic), ts, [0] * len(ts), ps)
            for topic, (ts, ps) in by_topic.items()
        ]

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
