"""What a log holds, read from its MCAP summary: ``twiplab log info`` and the streaming reader of ``log cat``.

``log_info`` reads the summary section through the ``mcap`` library (statistics, channels, chunk indexes,
metadata and attachment indexes) and the few messages it shows (events, device info, the last link
statistics) from only the chunks that hold them, found by the chunk indexes' message-index offsets: a
10-minute log is described without decompressing it. A file without a summary (cut short by a crash) or
without message indexes is scanned instead, chunk by chunk, and the answer says so.

``iter_blocks`` streams the messages of one topic in blocks (one per chunk), each decoded in bulk with numpy
when the records have a fixed layout (twiplab's own records), through a small protobuf wire decoder
otherwise. Names of enum values come from the schema's enum types.

The schema decoder here is a few lines of protobuf wire format (descriptors are protobuf messages too):
``log info`` must answer in a fraction of a second, and the protobuf runtime alone takes longer to import.
"""

from __future__ import annotations

import itertools
import json
import os
import struct
import threading
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from twiplab.errors import LogFormatError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_CHUNK, _OP_MESSAGE, _OP_MESSAGE_INDEX = 0x06, 0x05, 0x07

# =========================================================================================================
# protobuf wire format: descriptors and messages
# =========================================================================================================

# FieldDescriptorProto.Type
_T_DOUBLE, _T_FLOAT, _T_INT64, _T_UINT64, _T_INT32, _T_FIXED64, _T_FIXED32, _T_BOOL = 1, 2, 3, 4, 5, 6, 7, 8
_T_STRING, _T_MESSAGE, _T_BYTES, _T_UINT32, _T_ENUM = 9, 11, 12, 13, 14
_T_SFIXED32, _T_SFIXED64, _T_SINT32, _T_SINT64 = 15, 16, 17, 18
# fixed-width types: numpy dtype of the value after the tag
_FIXED_NUMPY = {
    _T_DOUBLE: "<f8",
    _T_FLOAT: "<f4",
    _T_FIXED64: "<u8",
    _T_SFIXED64: "<i8",
    _T_FIXED32: "<u4",
    _T_SFIXED32: "<i4",
}


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7


def _fields(buf: bytes) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of a protobuf message; raises ValueError on a malformed one."""
    pos, end = 0, len(buf)
    try:
        while pos < end:
            key, pos = _varint(buf, pos)
            num, wt = key >> 3, key & 7
            v: Any
            if wt == 0:
                v, pos = _varint(buf, pos)
            elif wt == 1:
                v = buf[pos : pos + 8]
                pos += 8
            elif wt == 2:
                n, pos = _varint(buf, pos)
                v = buf[pos : pos + n]
                pos += n
            elif wt == 5:
                v = buf[pos : pos + 4]
                pos += 4
            else:
                raise ValueError(f"wire type {wt}")
            if pos > end:
                raise ValueError("field runs past the message")
            yield num, wt, v
    except IndexError:
        raise ValueError("message cut short") from None


@dataclass(frozen=True)
class PbField:
    name: str
    number: int
    type: int
    type_name: str = ""  # enums: the enum's full name
    repeated: bool = False


@dataclass(frozen=True)
class PbMessage:
    """A message type read from a ``FileDescriptorSet`` schema: fields and the value names of its enums."""

    full_name: str
    fields: tuple[PbField, ...]
    enums: dict[str, dict[int, str]]  # field name -> {value: name}

    def decode(self, data: bytes) -> dict[str, Any]:
        """One message to ``{field: value}`` (proto3: absent fields take their default)."""
        by_num = {f.number: f for f in self.fields}
        out: dict[str, Any] = {f.name: _default(f) for f in self.fields}
        for num, wt, raw in _fields(data):
            f = by_num.get(num)
            if f is None:
                continue
            out[f.name] = _value(f, wt, raw)
        return out

    def fixed_dtype(self) -> Any | None:
        """The numpy dtype of a message with every field present, in order, fixed width (what twiplab's
        writer writes); None if a field has no fixed width."""
        import numpy as np

        parts: list[tuple[str, str]] = []
        for i, f in enumerate(self.fields):
            key = (f.number << 3) | (1 if f.type in (_T_DOUBLE, _T_FIXED64, _T_SFIXED64) else 5)
            if f.repeated:
                return None
            if f.type in _FIXED_NUMPY:
                code = _FIXED_NUMPY[f.type]
            elif f.type in (_T_BOOL, _T_ENUM, _T_UINT32, _T_INT32):  # one-byte varint when < 128
                key = f.number << 3
                code = "?" if f.type == _T_BOOL else "u1"
            else:
                return None
            parts.append((f"_tag{i}", f"V{len(_encode_varint(key))}"))
            parts.append((f.name, code))
        return np.dtype(parts)

    def tags(self) -> list[bytes]:
        out = []
        for f in self.fields:
            wide = f.type in (_T_DOUBLE, _T_FIXED64, _T_SFIXED64)
            wt = (1 if wide else 5) if f.type in _FIXED_NUMPY else 0
            out.append(_encode_varint((f.number << 3) | wt))
        return out


def _encode_varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def _default(f: PbField) -> Any:
    if f.repeated:
        return []
    if f.type in (_T_DOUBLE, _T_FLOAT):
        return 0.0
    if f.type == _T_BOOL:
        return False
    if f.type == _T_STRING:
        return ""
    if f.type == _T_BYTES:
        return b""
    return 0


def _zigzag(v: int) -> int:
    return (v >> 1) ^ -(v & 1)


def _value(f: PbField, wt: int, raw: Any) -> Any:
    t = f.type
    if wt == 0:
        if t == _T_BOOL:
            return bool(raw)
        if t in (_T_SINT32, _T_SINT64):
            return _zigzag(raw)
        if t in (_T_INT32, _T_INT64, _T_ENUM) and raw >= 1 << 63:
            return raw - (1 << 64)
        return raw
    if wt == 1:
        code = {_T_DOUBLE: "<d", _T_FIXED64: "<Q", _T_SFIXED64: "<q"}.get(t, "<Q")
        return struct.unpack(code, raw)[0]
    if wt == 5:
        code = {_T_FLOAT: "<f", _T_FIXED32: "<I", _T_SFIXED32: "<i"}.get(t, "<I")
        return struct.unpack(code, raw)[0]
    if t == _T_STRING:
        return bytes(raw).decode("utf-8", "replace")
    return bytes(raw)


def message_type(schema_name: str, schema_data: bytes) -> PbMessage:
    """The message ``schema_name`` of a serialized ``FileDescriptorSet`` (MCAP protobuf schema)."""
    messages: dict[str, list[Any]] = {}
    enums: dict[str, dict[int, str]] = {}

    def walk_message(data: bytes, prefix: str) -> None:
        name, fields = "", []
        nested, nested_enums = [], []
        for num, _, v in _fields(data):
            if num == 1:
                name = bytes(v).decode()
            elif num == 2:
                fields.append(v)
            elif num == 3:
                nested.append(v)
            elif num == 4:
                nested_enums.append(v)
        full = f"{prefix}.{name}" if prefix else name
        messages[full] = fields
        for e in nested_enums:
            walk_enum(e, full)
        for n in nested:
            walk_message(n, full)

    def walk_enum(data: bytes, prefix: str) -> None:
        name, values = "", {}
        for num, _, v in _fields(data):
            if num == 1:
                name = bytes(v).decode()
            elif num == 2:
                vname, vnum = "", 0
                for n2, _, v2 in _fields(v):
                    if n2 == 1:
                        vname = bytes(v2).decode()
                    elif n2 == 2:
                        vnum = v2 - (1 << 64) if v2 >= 1 << 63 else v2
                values[vnum] = vname
        enums[f"{prefix}.{name}" if prefix else name] = values

    try:
        for num, _, fdp in _fields(schema_data):
            if num != 1:
                continue
            package = ""
            parts = list(_fields(fdp))
            for n, _, v in parts:
                if n == 2:
                    package = bytes(v).decode()
            for n, _, v in parts:
                if n == 4:
                    walk_message(v, package)
                elif n == 5:
                    walk_enum(v, package)
        raw_fields = messages[schema_name]
    except (ValueError, UnicodeDecodeError, KeyError) as exc:
        raise ValueError(f"schema {schema_name!r} unusable: {exc}") from None
    out: list[PbField] = []
    enum_names: dict[str, dict[int, str]] = {}
    for fd in raw_fields:
        name, number, ftype, tname, label = "", 0, 0, "", 1
        for n, _, v in _fields(fd):
            if n == 1:
                name = bytes(v).decode()
            elif n == 3:
                number = v
            elif n == 4:
                label = v
            elif n == 5:
                ftype = v
            elif n == 6:
                tname = bytes(v).decode().lstrip(".")
        out.append(PbField(name, number, ftype, tname, label == 3))
        if ftype == _T_ENUM and tname in enums:
            enum_names[name] = enums[tname]
    return PbMessage(schema_name, tuple(out), enum_names)


# =========================================================================================================
# the summary, chunks and message indexes
# =========================================================================================================


@dataclass
class Channel:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


@dataclass(slots=True)
class Chunk:
    start_ns: int
    end_ns: int
    offset: int
    length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


@dataclass
class Summary:
    """What the summary section says (None: the file has no summary)."""

    library: str
    profile: str
    channels: dict[int, Channel]
    counts: dict[int, int]
    message_count: int
    start_ns: int
    end_ns: int
    chunks: list[Chunk]
    metadata: dict[str, dict[str, str]]
    attachments: list[tuple[str, str, int]]  # name, media type, size
    data_end: int = 0  # offset of the DataEnd record (the data section ends there)
    data_crc: int = 0  # its CRC-32 of the data section (0: not computed by the writer)

    @property
    def has_message_indexes(self) -> bool:
        return bool(self.chunks) and all(
            c.message_index_offsets or c.uncompressed_size == 0 for c in self.chunks
        )


def _open(path: Path) -> IO[bytes]:
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed by the caller
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a directory, expected an .mcap log") from None
    except PermissionError:
        raise LogFormatError(f"{path}: permission denied") from None
    head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        f.close()
        kind = "empty" if not head else "not an MCAP file (no MCAP magic at the start)"
        raise LogFormatError(f"{path}: {kind}")
    return f


def read_summary(f: IO[bytes]) -> Summary | None:
    """The summary section (spec: mcap.dev/spec, "Summary Section"), or None when the file has none or its
    CRC (the footer's summary CRC) does not match.

    Parsed here with ``struct``: the ``mcap`` library's reader takes about 0.4 ms a chunk index, which on a
    10-minute log (1200 chunks) is more than everything else ``log info`` does.
    """
    try:
        size = os.fstat(f.fileno()).st_size
        if size < 2 * len(MCAP_MAGIC) + 29:
            return None
        f.seek(size - len(MCAP_MAGIC) - 29)
        tail = f.read(29 + len(MCAP_MAGIC))
        if tail[-len(MCAP_MAGIC) :] != MCAP_MAGIC or tail[0] != 0x02:
            return None
        summary_start, _offsets_start, crc = struct.unpack_from("<QQI", tail, 9)
        if summary_start == 0 or summary_start >= size:
            return None
        f.seek(len(MCAP_MAGIC))
        head = f.read(9)
        op, hlen = struct.unpack("<BQ", head)
        header = f.read(hlen) if op == 0x01 else b""
        profile, library = _strings(header, 0, 2)[:2] if header else ("", "")
        f.seek(summary_start)
        data = f.read(size - len(MCAP_MAGIC) - 29 - summary_start)
        if crc and zlib.crc32(tail[:25], zlib.crc32(data)) != crc:  # through the footer's offsets
            return None  # a damaged summary is no summary: the file is scanned instead
        summary = _parse_summary(f, data, profile, library)
        f.seek(summary_start - 13)
        end_rec = f.read(13)
        if len(end_rec) == 13 and end_rec[0] == 0x0F:
            summary.data_end = summary_start - 13
            (summary.data_crc,) = struct.unpack_from("<I", end_rec, 9)
        return summary
    except (struct.error, ValueError, UnicodeDecodeError, OSError):
        return None


def _chunk_index(
    data: bytes, s0: int, length: int, layouts: dict[tuple[int, int], struct.Struct]
) -> Chunk | None:
    """A Chunk Index record parsed in one ``struct`` call (a layout per count of channels and length of
    the compression's name: a log with a chunk per channel has thousands of them); None if its lengths do
    not add up (the field-by-field parser then says what is wrong)."""
    (mlen,) = struct.unpack_from("<I", data, s0 + 32)
    if mlen % 10 or 64 + mlen > length:
        return None
    (clen,) = struct.unpack_from("<I", data, s0 + 44 + mlen)
    if 64 + mlen + clen != length:
        return None
    layout = layouts.get((mlen, clen))
    if layout is None:
        layout = layouts[mlen, clen] = struct.Struct(f"<4QI{'HQ' * (mlen // 10)}QI{clen}s2Q")
    v = layout.unpack_from(data, s0)
    k = 5 + mlen // 5
    offsets = {v[5]: v[6]} if k == 7 else dict(zip(v[5:k:2], v[6:k:2], strict=True))
    return Chunk(v[0], v[1], v[2], v[3], offsets, v[k], v[k + 2].decode(), v[k + 3], v[k + 4])


def _parse_summary(f: IO[bytes], data: bytes, profile: str, library: str) -> Summary:
    schemas: dict[int, tuple[str, str, bytes]] = {}
    raw_channels: list[tuple[int, int, str, str]] = []
    chunks: list[Chunk] = []
    counts: dict[int, int] = {}
    message_count = start_ns = end_ns = 0
    meta_at: list[tuple[int, int]] = []
    attachments: list[tuple[str, str, int]] = []
    layouts: dict[tuple[int, int], struct.Struct] = {}
    unpack = struct.unpack_from
    pos, end = 0, len(data)
    while pos + 9 <= end:
        op, length = unpack("<BQ", data, pos)
        s0 = pos + 9
        pos = s0 + length
        if pos > end:
            raise ValueError("summary record runs past the summary")
        if op == 0x08:  # Chunk Index
            chunk = _chunk_index(data, s0, length, layouts)
            if chunk is not None:
                chunks.append(chunk)
                continue
            t0, t1, off, clen, mlen = unpack("<QQQQI", data, s0)
            q = s0 + 36
            offsets = dict(struct.iter_unpack("<HQ", data[q : q + mlen]))
            q += mlen
            (milen,) = unpack("<Q", data, q)
            comp, q = _strings(data, q + 8, 1)
            csize, usize = unpack("<QQ", data, q)
            chunks.append(Chunk(t0, t1, off, clen, offsets, milen, comp, csize, usize))
        elif op == 0x03:  # Schema
            (sid,) = unpack("<H", data, s0)
            name, enc, q = _strings(data, s0 + 2, 2)
            (n,) = unpack("<I", data, q)
            schemas[sid] = (name, enc, bytes(data[q + 4 : q + 4 + n]))
        elif op == 0x04:  # Channel
            cid, sid = unpack("<HH", data, s0)
            topic, menc, _ = _strings(data, s0 + 4, 2)
            raw_channels.append((cid, sid, topic, menc))
        elif op == 0x0B:  # Statistics
            message_count, _sc, _cc, _ac, _mc, _kc, start_ns, end_ns, n = unpack("<QHIIIIQQI", data, s0)
            q = s0 + 46
            counts = dict(struct.iter_unpack("<HQ", data[q : q + n]))
        elif op == 0x0D:  # Metadata Index
            off, mlen = unpack("<QQ", data, s0)
            meta_at.append((off, mlen))
        elif op == 0x0A:  # Attachment Index
            _off, _alen, _lt, _ct, dsize = unpack("<QQQQQ", data, s0)
            name, media, _ = _strings(data, s0 + 40, 2)
            attachments.append((name, media, dsize))
    channels = {}
    for cid, sid, topic, menc in raw_channels:
        sname, senc, sdata = schemas.get(sid, ("", "", b""))
        channels[cid] = Channel(cid, topic, menc, sname, senc, sdata)
    metadata: dict[str, dict[str, str]] = {}
    for off, mlen in meta_at:
        f.seek(off)
        rec = f.read(mlen)
        if len(rec) == mlen and rec[0] == 0x0C:
            name, q = _strings(rec, 9, 1)
            metadata[name] = _strmap(rec, q)
    chunks.sort(key=lambda c: (c.start_ns, c.offset))
    return Summary(
        library, profile, channels, counts, message_count, start_ns, end_ns, chunks, metadata, attachments
    )


_local = threading.local()  # a zstd decompressor per thread (one is not safe to share)


def _decompress(compression: str, raw: bytes | memoryview, size: int) -> bytes:
    if compression == "zstd":
        dctx = getattr(_local, "dctx", None)
        if dctx is None:
            import zstandard

            dctx = _local.dctx = zstandard.ZstdDecompressor()
        return bytes(dctx.decompress(raw, max_output_size=size))
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(raw))
    if compression == "":
        return bytes(raw)
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _chunk_fields(rec: bytes) -> tuple[int, int, str, int, int]:
    """A Chunk record's (uncompressed size, CRC, compression, start and length of its records) from
    ``rec``, the record with its opcode and length: opcode(1) length(8) start(8) end(8) uncompressed
    size(8) crc(4) compression(str) records(u64 + bytes)."""
    usize, crc, n = struct.unpack_from("<QII", rec, 25)
    compression = rec[41 : 41 + n].decode("utf-8", "replace")
    (rlen,) = struct.unpack_from("<Q", rec, 41 + n)
    return usize, crc, compression, 49 + n, rlen


def chunk_data(f: IO[bytes], chunk: Chunk) -> bytes:
    """The decompressed records of a chunk."""
    f.seek(chunk.offset)
    rec = f.read(chunk.length)
    _usize, _crc, compression, start, rlen = _chunk_fields(rec)
    return _decompress(compression, rec[start : start + rlen], chunk.uncompressed_size)


def _chunk_records(fd: int, chunk: Chunk) -> bytes:
    """The decompressed records of a chunk (read with ``pread`` from file descriptor ``fd``, so threads
    share the file), checked against the chunk's CRC (ValueError saying what is wrong)."""
    rec = os.pread(fd, chunk.length, chunk.offset)
    if len(rec) < 41 or rec[0] != _OP_CHUNK:
        raise ValueError("no chunk record where the chunk index points")
    usize, crc, compression, start, rlen = _chunk_fields(rec)
    if start + rlen > len(rec) or usize != chunk.uncompressed_size:
        raise ValueError("chunk record inconsistent with its index")
    with memoryview(rec)[start : start + rlen] as raw:
        try:
            data = _decompress(compression, raw, usize)
        except Exception as exc:  # zstd / lz4 errors of a damaged frame
            raise ValueError(f"does not decompress ({str(exc)[:60]})") from None
    if len(data) != usize:
        raise ValueError(f"decompresses to {len(data)} bytes, not {usize}")
    if crc and zlib.crc32(data) != crc:
        raise ValueError("CRC mismatch")
    return data


def _index_arrays(fd: int, chunk: Chunk, channel_ids: Iterable[int]) -> tuple[Any, Any]:
    """numpy (log times, offsets) of the messages of some channels in a chunk, in file order (read with
    ``pread`` from file descriptor ``fd``)."""
    import numpy as np

    pair = np.dtype([("t", "<u8"), ("o", "<u8")])
    arrays = []
    for cid in channel_ids:
        off = chunk.message_index_offsets.get(cid)
        if off is None:
            continue
        head = os.pread(fd, 15, off)
        op, _length, _cid, nbytes = struct.unpack("<BQHI", head) if len(head) == 15 else (0, 0, 0, 0)
        body = os.pread(fd, nbytes, off + 15) if op == _OP_MESSAGE_INDEX else b""
        if op != _OP_MESSAGE_INDEX or len(body) != nbytes or nbytes % 16:
            raise ValueError(f"no message index at byte {off}")
        arrays.append(np.frombuffer(body, dtype=pair))
    arr = np.concatenate(arrays) if len(arrays) != 1 else arrays[0]
    times, offsets = arr["t"].astype(np.int64), arr["o"].astype(np.int64)
    if len(offsets) > 1 and not (offsets[1:] > offsets[:-1]).all():
        order = np.argsort(offsets, kind="stable")
        times, offsets = times[order], offsets[order]
    return times, offsets


def message_index(f: IO[bytes], chunk: Chunk, channel_id: int) -> list[tuple[int, int]]:
    """(log_time, offset in the decompressed chunk) of each message of a channel in a chunk (file order)."""
    body = _message_index_bytes(f, chunk, channel_id)
    pairs = list(struct.iter_unpack("<QQ", body))
    pairs.sort(key=lambda p: p[1])
    return pairs


def _message_index_bytes(f: IO[bytes], chunk: Chunk, channel_id: int) -> bytes:
    off = chunk.message_index_offsets.get(channel_id)
    if off is None:
        return b""
    f.seek(off)
    head = f.read(9 + 2 + 4)
    op, _length, _cid, nbytes = struct.unpack("<BQHI", head)
    if op != _OP_MESSAGE_INDEX:
        raise ValueError(f"no message index at byte {off}")
    return f.read(nbytes)


def chunk_messages(data: bytes, offsets: Iterable[int]) -> Iterator[tuple[int, int, bytes]]:
    """(log_time, sequence, payload) of the Message records at ``offsets`` of a decompressed chunk."""
    for o in offsets:
        _op, length, _cid, seq, lt = struct.unpack_from("<BQHIQ", data, o)
        yield lt, seq, data[o + 31 : o + 9 + length]


def walk_chunk(data: bytes) -> Iterator[tuple[int, int, int, int]]:
    """(channel id, log_time, record offset, record size) of every Message record of a decompressed chunk."""
    pos, end = 0, len(data)
    unpack = struct.unpack_from
    while pos + 9 <= end:
        op, length = unpack("<BQ", data, pos)
        if op == _OP_MESSAGE:
            cid, _seq, lt = unpack("<HIQ", data, pos + 9)
            yield cid, lt, pos, 9 + length
        pos += 9 + length


# =========================================================================================================
# log info
# =========================================================================================================


@dataclass
class TopicInfo:
    topic: str
    schema: str
    encoding: str
    count: int
    first_ns: int | None
    last_ns: int | None

    @property
    def span_s(self) -> float:
        return 0.0 if self.first_ns is None or self.last_ns is None else (self.last_ns - self.first_ns) * 1e-9

    @property
    def rate_hz(self) -> float | None:
        return (self.count - 1) / self.span_s if self.count > 1 and self.span_s > 0 else None


@dataclass
class LogInfo:
    path: Path
    size_bytes: int
    complete: bool
    problem: str | None
    read_from: str  # "summary" or "scan"
    library: str
    start_ns: int | None
    end_ns: int | None
    wall_start_ns: int | None
    wall_end_ns: int | None
    message_count: int
    chunks: int
    compression: dict[str, int]
    compressed_bytes: int
    uncompressed_bytes: int
    topics: list[TopicInfo]
    metadata: dict[str, dict[str, str]]
    attachments: list[tuple[str, str, int]]
    experiment: str | None
    kind: str | None
    changed_settings: dict[str, Any] | None
    device: dict[str, Any] | None
    events: list[dict[str, Any]] = field(default_factory=list)
    link: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    epoch_ns: int = 0  # log_time of experiment time 0
    damaged: bool = False  # the file is complete, but what it holds does not match its checks
    verified: bool = False  # every CRC was checked (``log info --verify``)

    def t_s(self, log_time_ns: int | None) -> float | None:
        """Experiment time of a log time."""
        return None if log_time_ns is None else (log_time_ns - self.epoch_ns) * 1e-9

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) * 1e-9


def flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}`` (lists are values)."""
    out: dict[str, Any] = {}
    if isinstance(data, dict):
        for k, v in data.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    else:
        out[prefix] = data
    return out


def changed_settings(resolved: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """Dotted key → ``[value, default]`` of every setting of ``resolved`` that differs from ``defaults``
    (``name`` and ``description`` are not settings)."""
    a, b = flatten(resolved), flatten(defaults)
    skip = ("name", "description")
    return {k: [v, b.get(k)] for k, v in sorted(a.items()) if k not in skip and b.get(k, object()) != v}


def _experiment_changes(meta: dict[str, str]) -> dict[str, Any] | None:
    if "changed" in meta:  # written with the log
        try:
            return dict(json.loads(meta["changed"]))
        except (ValueError, TypeError):
            return None
    if "resolved" not in meta:
        return None
    try:
        from twiplab.config import Experiment

        return changed_settings(json.loads(meta["resolved"]), Experiment().resolved())
    except Exception:  # a log of another version: the difference cannot be computed, say nothing
        return None


DEVICE_TOPIC = "/wire/device_info"
EVENT_TOPICS = ("/twip/event", "/wire/event")
LINK_TOPIC = "/link/stats"
_LINK_FIELDS = (
    "frames_ok",
    "crc_errors",
    "framing_errors",
    "unknown_ids",
    "oversize_frames",
    "length_errors",
    "sequence_gaps",
    "telemetry_received",
    "telemetry_lost",
    "commands_sent",
)
_MAX_EVENTS = 200


class _Decoders:
    def __init__(self, channels: dict[int, Channel]) -> None:
        self.channels = channels
        self.types: dict[int, PbMessage | None] = {}
        self.namers: dict[int, dict[str, Any]] = {}

    def decode(self, cid: int, data: bytes) -> dict[str, Any] | None:
        if cid not in self.types:
            ch = self.channels[cid]
            try:
                self.types[cid] = (
                    message_type(ch.schema_name, ch.schema_data) if ch.schema_encoding == "protobuf" else None
                )
            except ValueError:
                self.types[cid] = None
        t = self.types[cid]
        if t is None:
            return None
        try:
            values = t.decode(data)
        except ValueError:
            return None
        if cid not in self.namers:
            kinds = {**known_enums(t.full_name), **t.enums}
            self.namers[cid] = {name: _namer(kind) for name, kind in kinds.items()}
        for name, namer in self.namers[cid].items():
            if isinstance(values.get(name), int):
                values[name] = namer(values[name])
        return values


def _define(
    op: int, buf: bytes, s0: int, schemas: dict[int, tuple[str, str, bytes]], channels: dict[int, Channel]
) -> bool:
    """Take a Schema (0x03) or Channel (0x04) record's body at ``s0``; True when a new channel was added."""
    if op == 0x03:
        (sid,) = struct.unpack_from("<H", buf, s0)
        name, enc, after = _strings(buf, s0 + 2, 2)
        (n,) = struct.unpack_from("<I", buf, after)
        schemas[sid] = (name, enc, bytes(buf[after + 4 : after + 4 + n]))
    elif op == 0x04:
        cid, sid = struct.unpack_from("<HH", buf, s0)
        topic, menc, _ = _strings(buf, s0 + 4, 2)
        if cid not in channels:
            sname, senc, sdata = schemas.get(sid, ("", "", b""))
            channels[cid] = Channel(cid, topic, menc, sname, senc, sdata)
            return True
    return False


def _interesting(channels: dict[int, Channel]) -> dict[int, str]:
    want = {DEVICE_TOPIC: "device", LINK_TOPIC: "link", **dict.fromkeys(EVENT_TOPICS, "event")}
    return {cid: want[ch.topic] for cid, ch in channels.items() if ch.topic in want}


def log_info(path: str | Path, *, verify: bool = False) -> LogInfo:
    """Describe a log: from its summary when it has one with message indexes, else by scanning it.

    The summary's own CRC is checked (it is read anyway); the data is not read, like ``mcap info`` and
    ``ros2 bag info``. ``verify=True`` reads the whole file through :func:`twiplab.log.read_log`, which
    checks every CRC (each chunk, the data section, the summary), and says what is damaged."""
    p = Path(path)
    f = _open(p)
    with f:
        size = os.fstat(f.fileno()).st_size
        summary = read_summary(f)
        if summary is not None and summary.has_message_indexes:
            info = _from_summary(p, f, size, summary)
        else:
            info = _from_scan(p, f, size, summary)
            if summary is not None and summary.message_count != info.message_count:
                info.damaged = True
                claimed, held = summary.message_count, info.message_count
                info.problem = f"the summary claims {claimed} messages, the file holds {held}"
            elif summary is None and info.complete and _has_summary_offset(f, size):
                info.damaged = True
                info.problem = "the summary section's CRC does not match (damaged): described from a scan"
    if verify:
        from twiplab.log.reader import read_log

        log = read_log(p, (), need_messages=False)  # every chunk decompressed and checked, none decoded
        info.verified = True
        why = log.what_is_wrong(())
        if log.damage:
            info.damaged = True
            info.problem = why
        elif why and info.problem is None and not log.complete:
            info.problem = why
    run = info.metadata.get("twiplab.run", {})
    exp = info.metadata.get("twiplab.experiment", {})
    info.kind = run.get("kind")
    info.experiment = exp.get("name")
    info.changed_settings = _experiment_changes(exp)
    if "twiplab.summary" in info.metadata:
        try:
            info.summary = json.loads(info.metadata["twiplab.summary"].get("json", "null"))
        except ValueError:
            info.summary = None
    epoch = metadata_epoch_ns(info.metadata)
    if epoch is not None:
        info.epoch_ns = epoch
    elif info.start_ns is not None and info.start_ns > 10**17:
        info.epoch_ns = info.start_ns
    for e in info.events:
        e.setdefault("t_s", info.t_s(e["log_time_ns"]))
    if info.start_ns is not None:
        if info.start_ns > 10**17:  # log_time is wall-clock time (ns since the Unix epoch)
            info.wall_start_ns, info.wall_end_ns = info.start_ns, info.end_ns
        elif run.get("start_unix_ns", "").isdigit():  # log_time is experiment time; the start is in metadata
            w0 = int(run["start_unix_ns"])
            info.wall_start_ns, info.wall_end_ns = w0 + info.start_ns, w0 + (info.end_ns or 0)
    return info


def _has_summary_offset(f: IO[bytes], size: int) -> bool:
    """The footer points at a summary section (whether or not that summary is intact)."""
    if size < 2 * len(MCAP_MAGIC) + 29:
        return False
    f.seek(size - len(MCAP_MAGIC) - 29)
    tail = f.read(29)
    return tail[0] == 0x02 and struct.unpack_from("<Q", tail, 9)[0] != 0


def _base(p: Path, size: int, summary: Summary | None) -> LogInfo:
    return LogInfo(
        path=p,
        size_bytes=size,
        complete=summary is not None,
        problem=None,
        read_from="summary",
        library=summary.library if summary else "",
        start_ns=None,
        end_ns=None,
        wall_start_ns=None,
        wall_end_ns=None,
        message_count=0,
        chunks=0,
        compression={},
        compressed_bytes=0,
        uncompressed_bytes=0,
        topics=[],
        metadata=summary.metadata if summary else {},
        attachments=summary.attachments if summary else [],
        experiment=None,
        kind=None,
        changed_settings=None,
        device=None,
    )


def _note(info: LogInfo, what: str, cid: int, lt: int, values: dict[str, Any] | None, topic: str) -> None:
    if values is None:
        return
    if what == "device":
        if info.device is None:
            info.device = values
    elif what == "link":
        info.link = {k: values[k] for k in _LINK_FIELDS if k in values}
    elif len(info.events) < _MAX_EVENTS:
        info.events.append({"topic": topic, "log_time_ns": lt, **values})


def _from_summary(p: Path, f: IO[bytes], size: int, s: Summary) -> LogInfo:
    info = _base(p, size, s)
    info.message_count = s.message_count
    info.start_ns, info.end_ns = (s.start_ns, s.end_ns) if s.message_count else (None, None)
    info.chunks = len(s.chunks)
    for c in s.chunks:
        info.compression[c.compression or "none"] = info.compression.get(c.compression or "none", 0) + 1
        info.compressed_bytes += c.compressed_size
        info.uncompressed_bytes += c.uncompressed_size
    holding: dict[int, list[Chunk]] = {}
    for c in s.chunks:
        for cid in c.message_index_offsets:
            holding.setdefault(cid, []).append(c)
    for cid, ch in sorted(s.channels.items(), key=lambda kv: kv[1].topic):
        chunks = holding.get(cid, [])
        first = last = None
        for c in chunks:  # by start time: stop once no later chunk can hold an earlier message
            if first is not None and c.start_ns > first:
                break
            times = [t for t, _ in message_index(f, c, cid)]
            if times:
                first = min(times) if first is None else min(first, *times)
        for c in sorted(chunks, key=lambda c: c.end_ns, reverse=True):
            if last is not None and c.end_ns < last:
                break
            times = [t for t, _ in message_index(f, c, cid)]
            if times:
                last = max(times) if last is None else max(last, *times)
        info.topics.append(
            TopicInfo(ch.topic, ch.schema_name, ch.message_encoding, s.counts.get(cid, 0), first, last)
        )
    dec = _Decoders(s.channels)
    for cid, what in _interesting(s.channels).items():
        chunks = holding.get(cid, [])
        if what == "link":
            chunks = sorted(chunks, key=lambda c: c.end_ns)[-1:]
        elif what == "device":
            chunks = chunks[:1]
        for c in chunks:
            data = chunk_data(f, c)
            offsets = [o for _, o in message_index(f, c, cid)]
            for lt, _seq, payload in chunk_messages(data, offsets):
                _note(info, what, cid, lt, dec.decode(cid, payload), s.channels[cid].topic)
    info.events.sort(key=lambda e: e["log_time_ns"])
    return info


def _from_scan(p: Path, f: IO[bytes], size: int, s: Summary | None) -> LogInfo:
    """Walk the file's records (it has no summary, or no message indexes), streaming.

    Counts and time spans come from the message index records that follow each chunk when the writer wrote
    them (twiplab's does): a chunk is decompressed only when it defines a channel not yet known, holds
    messages of the few topics shown in full (events, device info, link statistics), or has no index.
    """
    info = _base(p, size, s)
    info.read_from = "scan"
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, Channel] = dict(s.channels) if s else {}
    counts: dict[int, list[int]] = {}
    metadata: dict[str, dict[str, str]] = dict(info.metadata)
    dec = _Decoders(channels)
    interesting = _interesting(channels)

    def count(cid: int, lt: int) -> None:
        c = counts.get(cid)
        if c is None:
            counts[cid] = [1, lt, lt]
        else:
            c[0] += 1
            if lt < c[1]:
                c[1] = lt
            if lt > c[2]:
                c[2] = lt

    def define(op: int, buf: bytes, s0: int) -> None:
        if _define(op, buf, s0, schemas, channels):
            interesting.clear()
            interesting.update(_interesting(channels))

    def walk(inner: bytes, only_defs: bool, counted: bool) -> None:
        """The records of a decompressed chunk: definitions, and messages (counted unless ``counted``)."""
        ip = 0
        while ip + 9 <= len(inner):
            iop, ilen = struct.unpack_from("<BQ", inner, ip)
            if ip + 9 + ilen > len(inner):
                raise EOFError
            if iop == _OP_MESSAGE:
                if not only_defs:
                    cid, _seq, lt = struct.unpack_from("<HIQ", inner, ip + 9)
                    if not counted:
                        count(cid, lt)
                    what = interesting.get(cid)
                    if what is not None:
                        payload = inner[ip + 31 : ip + 9 + ilen]
                        _note(info, what, cid, lt, dec.decode(cid, payload), channels[cid].topic)
            else:
                define(iop, inner, ip + 9)
            ip += 9 + ilen

    # a chunk waits for the message indexes after it: (its compressed record, the channels they list)
    pending: list[Any] = []  # [chunk record bytes, {cid: [times]}]

    def settle() -> None:
        """Account for the chunk read last, now that its message indexes (if any) are known."""
        if not pending:
            return
        rec, index = pending.pop()
        indexed = bool(index)
        need = not indexed or any(c not in channels or c in interesting for c in index)
        if need:
            usize, _crc, comp, start, rlen = _chunk_fields(rec)
            walk(_decompress(comp, rec[start : start + rlen], usize), False, indexed)
        for cid, times in index.items():
            c = counts.setdefault(cid, [0, times[0], times[0]])
            c[0] += len(times)
            c[1], c[2] = min(c[1], min(times)), max(c[2], max(times))

    complete = False
    pos = len(MCAP_MAGIC)
    end_ok = pos
    f.seek(pos)
    try:
        while pos < size:
            head = f.read(9)
            if len(head) < 9:
                raise EOFError
            op, length = struct.unpack("<BQ", head)
            if pos + 9 + length > size:
                raise EOFError
            if op == _OP_MESSAGE_INDEX and pending:
                body = f.read(length)
                (cid,) = struct.unpack_from("<H", body, 0)
                times = [t for t, _o in struct.iter_unpack("<QQ", body[6:])]
                if times:
                    pending[-1][1][cid] = times
            elif op == _OP_CHUNK:
                settle()
                rec = head + f.read(length)
                usize, _crc, comp, _start, rlen = _chunk_fields(rec)
                info.chunks += 1
                info.compression[comp or "none"] = info.compression.get(comp or "none", 0) + 1
                info.compressed_bytes += rlen
                info.uncompressed_bytes += usize
                pending.append([rec, {}])
            elif op == _OP_MESSAGE:
                settle()
                body = f.read(length)
                cid, _seq, lt = struct.unpack_from("<HIQ", body, 0)
                count(cid, lt)
                what = interesting.get(cid)
                if what is not None:
                    _note(info, what, cid, lt, dec.decode(cid, body[22:]), channels[cid].topic)
            elif op in (0x0F, 0x02):
                settle()
                complete = True
                end_ok = pos + 9 + length
                break
            else:
                settle()
                body = f.read(length)
                if op == 0x0C:
                    name, after = _strings(body, 0, 1)
                    metadata[name] = _strmap(body, after)
                elif op == 0x01:
                    info.library = _strings(body, 0, 2)[1]
                else:
                    define(op, body, 0)
            pos += 9 + length
            end_ok = pos
        settle()
    except EOFError:
        if pending:  # the last chunk is whole, its message indexes are not: read the chunk itself
            pending[-1][1] = {}
            try:
                settle()
            except (EOFError, struct.error, ValueError):
                pending.clear()
        info.problem = f"file ends inside a record at byte {end_ok} of {size} (cut short)"
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        pending.clear()
        info.problem = f"unreadable record after byte {end_ok}: {exc}"
    else:
        if not complete:
            info.problem = f"no footer: the file ends at byte {size} without a summary (cut short?)"
    info.complete = complete and info.problem is None
    info.metadata = metadata
    for cid, ch in sorted(channels.items(), key=lambda kv: kv[1].topic):
        n, t0, t1 = counts.get(cid, [0, None, None])
        info.topics.append(TopicInfo(ch.topic, ch.schema_name, ch.message_encoding, n, t0, t1))  # type: ignore[arg-type]
    info.message_count = sum(c[0] for c in counts.values())
    if counts:
        info.start_ns = min(c[1] for c in counts.values())
        info.end_ns = max(c[2] for c in counts.values())
    info.events.sort(key=lambda e: e["log_time_ns"])
    return info


def _strings(buf: bytes, pos: int, n: int) -> list[Any]:
    """``n`` length-prefixed strings from ``pos``; the list ends with the position after them."""
    out: list[Any] = []
    for _ in range(n):
        (k,) = struct.unpack_from("<I", buf, pos)
        out.append(bytes(buf[pos + 4 : pos + 4 + k]).decode())
        pos += 4 + k
    out.append(pos)
    return out


def _strmap(buf: bytes, pos: int) -> dict[str, str]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    end = pos + n
    out = {}
    while pos < end:
        k, v, pos = _strings(buf, pos, 2)
        out[k] = v
    return out


# -- presentation ------------------------------------------------------------------------------------------


def _iso(ns: int | None) -> str | None:
    if ns is None:
        return None
    import datetime

    t = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return str(n)  # pragma: no cover


def _event_text(e: dict[str, Any]) -> str:
    if e["topic"] == "/twip/event":
        t = e.get("t_s")
        return f"t = {t:.3f} s  {e.get('severity', '')}: {e.get('code', '')}: {e.get('message', '')}"
    rest = ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("topic", "log_time_ns", "code", "t_s"))
    return f"t = {e['t_s']:.3f} s  device event {e.get('code')} ({rest})"


def info_json(info: LogInfo) -> dict[str, Any]:
    """Everything ``log info`` shows, as plain JSON data."""
    return {
        "path": str(info.path),
        "size_bytes": info.size_bytes,
        "complete": info.complete,
        "problem": info.problem,
        "read_from": info.read_from,
        "verified": info.verified,
        "library": info.library,
        "start_log_time_ns": info.start_ns,
        "end_log_time_ns": info.end_ns,
        "wall_clock_start": _iso(info.wall_start_ns),
        "wall_clock_end": _iso(info.wall_end_ns),
        "duration_s": info.duration_s,
        "message_count": info.message_count,
        "chunks": info.chunks,
        "compression": info.compression,
        "compressed_bytes": info.compressed_bytes,
        "uncompressed_bytes": info.uncompressed_bytes,
        "kind": info.kind,
        "experiment": info.experiment,
        "changed_settings": info.changed_settings,
        "topics": [
            {
                "topic": t.topic,
                "schema": t.schema,
                "encoding": t.encoding,
                "count": t.count,
                "first_log_time_ns": t.first_ns,
                "last_log_time_ns": t.last_ns,
                "first_t_s": info.t_s(t.first_ns),
                "last_t_s": info.t_s(t.last_ns),
                "span_s": t.span_s,
                "rate_hz": t.rate_hz,
            }
            for t in info.topics
        ],
        "device": {k: (v.hex() if isinstance(v, bytes) else v) for k, v in info.device.items()}
        if info.device
        else None,
        "events": info.events,
        "link": info.link,
        "summary": info.summary,
        "metadata": sorted(info.metadata),
        "attachments": [{"name": n, "media_type": m, "size_bytes": z} for n, m, z in info.attachments],
    }


def format_info(info: LogInfo) -> str:
    """The text of ``twiplab log info`` (like ``ros2 bag info``)."""
    lines = [f"{info.path}"]

    def row(label: str, value: object) -> None:
        lines.append(f"  {label + ':':<18} {value}")

    status = "complete" if info.complete else f"CUT SHORT: {info.problem}"
    row("status", status)
    row("size", f"{_size(info.size_bytes)} ({info.size_bytes} bytes)")
    if info.experiment or info.kind:
        row("experiment", f"{info.experiment or '?'} ({info.kind or '?'})")
    row("start", _iso(info.wall_start_ns) or "unknown")
    row("end", _iso(info.wall_end_ns) or "unknown")
    row("duration", f"{info.duration_s:.3f} s")
    row("messages", info.message_count)
    comp = ", ".join(f"{k} {v}" for k, v in sorted(info.compression.items())) or "none"
    ratio = (
        f", {info.compressed_bytes / info.uncompressed_bytes:.0%} of {_size(info.uncompressed_bytes)}"
        if (info.uncompressed_bytes)
        else ""
    )
    row("chunks", f"{info.chunks} ({comp}{ratio})")
    row("read from", "the summary section" if info.read_from == "summary" else "a scan of every record")
    if info.verified:
        row("verified", "DAMAGED (see below)" if info.damaged else "every CRC checked: chunks, data, summary")
    else:
        row("verified", "no: the data was not read (--verify checks every CRC)")
    if info.library:
        row("written by", info.library)
    if info.device:
        d = info.device
        fw = f"{d.get('firmware_major', '?')}.{d.get('firmware_minor', '?')}.{d.get('firmware_patch', '?')}"
        build = d.get("firmware_build")
        lines.append(
            f"  {'device:':<18} firmware {fw}"
            + (f" (build {build:08x})" if isinstance(build, int) else "")
            + (f", protocol 0x{d['protocol_hash']:08x}" if isinstance(d.get("protocol_hash"), int) else "")
            + (f", id 0x{d['device_id']:08x}" if isinstance(d.get("device_id"), int) else "")
            + f", reset cause {d.get('reset_cause', '?')}"
        )
    if info.link:
        lk = info.link
        lines.append(
            f"  {'link:':<18} "
            + ", ".join(
                f"{k.replace('_', ' ')} {v}"
                for k, v in lk.items()
                if v or k in ("frames_ok", "telemetry_lost")
            )
        )
    lines.append(f"  topics ({len(info.topics)}; times: experiment time t [s]):")
    w = max([len(t.topic) for t in info.topics] + [5])
    ws = max([len(t.schema) for t in info.topics] + [6])
    for t in info.topics:
        rate = f"{t.rate_hz:9.2f} Hz" if t.rate_hz is not None else f"{'':>9} --"
        span = (
            f"{info.t_s(t.first_ns) or 0:10.3f} .. {info.t_s(t.last_ns) or 0:10.3f} s"
            if t.first_ns is not None
            else f"{'':>10}    {'':>10} --"
        )
        lines.append(f"    {t.topic:<{w}}  {t.schema:<{ws}}  {t.count:>9} msgs  {rate}  {span}")
    if info.changed_settings is not None:
        lines.append(f"  settings differing from the defaults ({len(info.changed_settings)}):")
        for k, (v, d) in info.changed_settings.items():
            lines.append(
                f"    {k} = {json.dumps(v, ensure_ascii=False)}"
                f"  (default {json.dumps(d, ensure_ascii=False)})"
            )
    if info.events:
        lines.append(f"  events ({len(info.events)}{'+' if len(info.events) >= _MAX_EVENTS else ''}):")
        for e in info.events[:50]:
            lines.append(f"    {_event_text(e)}")
        if len(info.events) > 50:
            lines.append(f"    ... {len(info.events) - 50} more (--json lists them)")
    if info.attachments:
        lines.append("  attachments: " + ", ".join(f"{n} ({m}, {z} bytes)" for n, m, z in info.attachments))
    lines.append("  metadata: " + (", ".join(sorted(info.metadata)) or "none"))
    return "\n".join(lines)


# -- experiment time ---------------------------------------------------------------------------------------

EPOCH_KEYS = ("log_time_epoch_ns", "epoch_unix_ns", "epoch_ns")


def metadata_epoch_ns(metadata: dict[str, dict[str, str]]) -> int | None:
    """The log_time of experiment time 0, when the log's metadata states it (``twiplab.clock``)."""
    for record in ("twiplab.clock", "twiplab.run"):
        meta = metadata.get(record, {})
        for key in EPOCH_KEYS:
            if meta.get(key, "").lstrip("-").isdigit():
                return int(meta[key])
    return None


def experiment_offset_ns(f: IO[bytes], summary: Summary | None = None) -> int:
    """``log_time − t`` in ns, t the experiment time: log_time of t = 0.

    From the ``twiplab.run`` metadata when it states the epoch, else from the first message of a record
    with a ``t_s`` field (twiplab's records), else 0 when log times are small (experiment time), else the
    first log time. ``summary``: the file's, when the caller has read it already."""
    if summary is None:
        f.seek(0)
        summary = read_summary(f)
    if summary is None:
        raise LogFormatError(f"{getattr(f, 'name', 'log')}: no summary; run `twiplab log recover` first")
    epoch = metadata_epoch_ns(summary.metadata)
    if epoch is not None:
        return epoch
    timed: dict[int, tuple[PbMessage, int]] = {}
    for cid, ch in summary.channels.items():
        if ch.schema_encoding != "protobuf":
            continue
        try:
            t = message_type(ch.schema_name, ch.schema_data)
        except ValueError:
            continue
        for fd in t.fields:
            if fd.name == "t_s" and fd.type == _T_DOUBLE:
                timed[cid] = (t, fd.number)
    for chunk in summary.chunks[:4]:
        data = chunk_data(f, chunk)
        for cid, lt, o, rs in walk_chunk(data):
            if cid in timed:
                t_s = timed[cid][0].decode(data[o + 31 : o + rs]).get("t_s")
                if isinstance(t_s, float) and t_s == t_s:
                    return lt - round(t_s * 1e9)
    return 0 if summary.start_ns < 10**17 else summary.start_ns


# =========================================================================================================
# log cat: one topic's rows, streamed
# =========================================================================================================


@dataclass
class Block:
    """Rows of one topic: experiment time and the selected fields (numpy arrays or lists)."""

    t_s: Any
    columns: dict[str, Any]

    def __len__(self) -> int:
        return len(self.t_s)


def known_enums(schema_name: str) -> dict[str, dict[int, str] | type]:
    """Enum fields of a twiplab record from its definition: field name -> {value: name}, or the IntEnum /
    IntFlag class of a wire field. For flag sets (their bit names) and for logs whose schema does not
    declare the enums (written before they were protobuf enums); the schema's own enums take precedence."""
    out: dict[str, dict[int, str] | type] = {}
    if schema_name.startswith("twiplab.wire."):
        from twiplab import protocol

        for info in protocol.MESSAGE_INFOS:
            if f"twiplab.wire.{info.name}" == schema_name:
                for fi in info.fields:
                    if fi.enum and hasattr(protocol, fi.enum):
                        out[fi.name] = getattr(protocol, fi.enum)
    elif schema_name.startswith("twiplab."):
        from twiplab.log.device_records import DEVICE_RECORDS
        from twiplab.log.records import CORE_RECORDS

        for spec in (*CORE_RECORDS, *DEVICE_RECORDS):
            if spec.full_name == schema_name:
                out.update({f.name: f.enum.names() for f in spec.fields if f.enum is not None})
    return out


def _namer(kind: dict[int, str] | type) -> Any:
    """A function value -> name for an enum (dict of names, IntEnum) or a flag set (IntFlag: ``A|B``)."""
    import enum

    if isinstance(kind, dict):
        return lambda v: kind.get(v, str(v))
    if issubclass(kind, enum.IntFlag):
        bits = [(int(m), str(m.name)) for m in kind]  # type: ignore[attr-defined]

        def flags(v: int) -> str:
            names = [n for b, n in bits if v & b]
            rest = v & ~sum(b for b, _ in bits)
            if rest:
                names.append(f"0x{rest:x}")
            return "|".join(names) or "0"

        return flags
    names = {int(m): m.name for m in kind}  # type: ignore[attr-defined]
    return lambda v: names.get(v, str(v))


class TopicReader:
    """The messages of one topic of a log, streamed block by block (one block per chunk)."""

    def __init__(self, path: str | Path, topic: str) -> None:
        self.path = Path(path)
        self.topic = topic
        self.problem: str | None = None
        self._f = _open(self.path)
        self.summary = read_summary(self._f)
        self.indexed = self.summary is not None and self.summary.has_message_indexes
        channels = self.summary.channels if self.summary else self._scan_channels()
        self.channel_ids = sorted(cid for cid, ch in channels.items() if ch.topic == topic)
        if not self.channel_ids:
            have = ", ".join(sorted({c.topic for c in channels.values()})) or "none"
            self._f.close()
            raise LogFormatError(f"{self.path}: no topic {topic} in this log (topics: {have})")
        ch = channels[self.channel_ids[0]]
        if ch.schema_encoding != "protobuf":
            self._f.close()
            raise LogFormatError(
                f"{self.path}: {topic}: schema encoding {ch.schema_encoding!r} not supported"
            )
        try:
            self.type = message_type(ch.schema_name, ch.schema_data)
        except ValueError as exc:
            self._f.close()
            raise LogFormatError(f"{self.path}: {topic}: {exc}") from None
        self.field_names = [f.name for f in self.type.fields]
        enums: dict[str, dict[int, str] | type] = {**known_enums(ch.schema_name), **self.type.enums}
        self.enum_names = {name: _namer(kind) for name, kind in enums.items()}
        self._dtype = self.type.fixed_dtype()
        self._tags = self.type.tags()
        self.offset_ns = 0
        if self.summary is not None:
            self.offset_ns = experiment_offset_ns(self._f, self.summary)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> TopicReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _scan_channels(self) -> dict[int, Channel]:
        channels: dict[int, Channel] = {}
        for _data, _msgs, chans in self._scan():
            channels.update(chans)
        return channels

    # -- where the messages are --------------------------------------------------------------------------

    def _scan(self) -> Iterator[tuple[bytes, list[tuple[int, int, int, int]], dict[int, Channel]]]:
        """Walk a file without usable indexes: per chunk (or top-level run of records), its bytes, its
        messages (cid, log_time, offset, size) and the channels defined so far."""
        f = self._f
        f.seek(len(MCAP_MAGIC))
        schemas: dict[int, tuple[str, str, bytes]] = {}
        channels: dict[int, Channel] = {}
        pos = len(MCAP_MAGIC)

        def define(op: int, buf: bytes, s0: int) -> None:
            _define(op, buf, s0, schemas, channels)

        while True:
            head = f.read(9)
            if len(head) < 9:
                if head:
                    self.problem = f"file ends inside a record at byte {pos} (cut short)"
                elif self.problem is None:
                    self.problem = "no footer: the file ends without a summary (cut short?)"
                return
            op, length = struct.unpack("<BQ", head)
            body = f.read(length)
            if len(body) < length:
                self.problem = f"file ends inside a record at byte {pos} (cut short)"
                return
            rec = head + body
            pos += 9 + length
            if op in (0x0F, 0x02):
                self.problem = None
                return
            try:
                if op == _OP_CHUNK:
                    usize, _crc, comp, start, rlen = _chunk_fields(rec)
                    data = _decompress(comp, rec[start : start + rlen], usize)
                    msgs = []
                    ip = 0
                    while ip + 9 <= len(data):
                        iop, ilen = struct.unpack_from("<BQ", data, ip)
                        if iop == _OP_MESSAGE:
                            cid, _seq, lt = struct.unpack_from("<HIQ", data, ip + 9)
                            msgs.append((cid, lt, ip, 9 + ilen))
                        else:
                            define(iop, data, ip + 9)
                        ip += 9 + ilen
                    yield data, msgs, channels
                elif op == _OP_MESSAGE:
                    cid, _seq, lt = struct.unpack_from("<HIQ", rec, 9)
                    yield rec, [(cid, lt, 0, len(rec))], channels
                else:
                    define(op, rec, 9)
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                self.problem = f"unreadable record after byte {pos}: {exc}"
                return

    BATCH_BYTES = 8 << 20  # decompressed chunk bytes decoded at once

    def _located(self, lo_ns: int | None, hi_ns: int | None) -> Iterator[tuple[bytes, Any, Any]]:
        """(records, log times, record offsets) of this topic's messages, a batch of chunks at a time.

        With message indexes, the chunks holding the topic are read, decompressed and checked against
        their CRC on worker threads (zstd and zlib release the GIL), a batch or two ahead of the decoding;
        a batch's chunks are joined into one buffer, so it is decoded at once.
        A chunk whose CRC does not match is skipped and named in :attr:`problem`."""
        import numpy as np

        want = set(self.channel_ids)
        if self.indexed:
            assert self.summary is not None
            margin = 1_000_000_000  # t_s and log_time may differ a little (device clock vs host clock)
            batches: list[list[tuple[int, Chunk]]] = [[]]
            size = 0
            for number, c in enumerate(self.summary.chunks, start=1):
                if not want & c.message_index_offsets.keys():
                    continue
                if lo_ns is not None and c.end_ns < lo_ns - margin:
                    continue
                if hi_ns is not None and c.start_ns > hi_ns + margin:
                    continue
                if size >= self.BATCH_BYTES:
                    batches.append([])
                    size = 0
                batches[-1].append((number, c))
                size += c.uncompressed_size
            if not batches[-1]:
                return
            yield from self._read_ahead(batches)
            return
        for data, msgs, _ in self._scan():
            sel = [(lt, o) for cid, lt, o, _rs in msgs if cid in want]
            if sel:
                arr = np.array(sel, dtype=np.uint64).reshape(-1, 2)
                yield data, arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)

    def _read_ahead(self, batches: list[list[tuple[int, Chunk]]]) -> Iterator[tuple[bytes, Any, Any]]:
        """The batches loaded by worker threads (one a core, at most two), in order, a few ahead."""
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        workers = max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1))
        pool = ThreadPoolExecutor(workers, thread_name_prefix="twiplab-read")
        try:
            ahead: deque[Any] = deque()
            for batch in batches:
                ahead.append(pool.submit(self._load, batch))
                if len(ahead) > workers:
                    yield ahead.popleft().result()
            while ahead:
                yield ahead.popleft().result()
        finally:  # also when the reader stops early (a closed pipe): what is not started is not read
            pool.shutdown(wait=True, cancel_futures=True)

    def _load(self, batch: list[tuple[int, Chunk]]) -> tuple[bytes, Any, Any]:
        """The records of a batch of chunks joined, with the log times and offsets (into the joined
        records) of this topic's messages, in file order."""
        import numpy as np

        fd = self._f.fileno()
        parts: list[bytes] = []
        times: list[Any] = []
        offsets: list[Any] = []
        base = 0
        for number, c in batch:
            try:
                data = _chunk_records(fd, c)
                t, o = _index_arrays(fd, c, self.channel_ids)
            except (ValueError, struct.error) as exc:
                where = f"chunk {number} (bytes {c.offset}-{c.offset + c.length})"
                self.problem = self.problem or f"{where}: {exc}, skipped"
                continue
            parts.append(data)
            times.append(t)
            offsets.append(o + base)
            base += len(data)
        if not parts:
            return b"", np.zeros(0, np.int64), np.zeros(0, np.int64)
        joined = parts[0] if len(parts) == 1 else b"".join(parts)
        return joined, np.concatenate(times), np.concatenate(offsets)

    # -- decoding ------------------------------------------------------------------------------------------

    def _decode(self, data: bytes, offsets: Any, fields: list[str]) -> dict[str, Any]:
        if self._dtype is not None and len(offsets):
            try:
                return self._decode_fixed(data, offsets, fields)
            except ValueError:  # not all in twiplab's fixed layout: the general decoder below
                pass
        return self._decode_general(data, offsets, fields)

    def _decode_fixed(self, data: bytes, offsets: Any, fields: list[str]) -> dict[str, Any]:
        """Messages in the fixed layout (every field present, in order, fixed width) copied out with numpy:
        each record's opcode, length, channel and every field's tag are checked first (ValueError if one
        differs)."""
        import numpy as np

        dt = self._dtype
        assert dt is not None
        size = dt.itemsize
        rs = 31 + size  # Message record: opcode, length, channel, sequence, log and publish time, payload
        n = len(offsets)
        if int(offsets.min()) < 0 or int(offsets.max()) + rs > len(data):
            raise ValueError("record past the chunk")
        u8 = np.frombuffer(data, dtype=np.uint8)
        breaks = np.flatnonzero(np.diff(offsets) != rs) + 1
        if len(breaks) * 4 > n:  # records of several channels interleaved: gather them one by one
            recs = u8[offsets[:, None] + np.arange(rs)]
        else:  # runs of back-to-back records (how writers lay out a channel's block): whole slices
            bounds = [0, *breaks.tolist(), n]
            runs = []
            for a, b in itertools.pairwise(bounds):
                o = int(offsets[a])
                runs.append(u8[o : o + (b - a) * rs].reshape(b - a, rs))
            recs = runs[0] if len(runs) == 1 else np.concatenate(runs)
        cols, expect = self._layout_check(rs)
        for c, e in zip(cols.tolist(), expect.tolist(), strict=True):  # strided views: no copy
            if not (recs[:, c] == e).all():
                raise ValueError("layout")
        if len(self.channel_ids) == 1:
            lo, hi = struct.pack("<H", self.channel_ids[0])
            if not ((recs[:, 9] == lo).all() and (recs[:, 10] == hi).all()):
                raise ValueError("channel")
        full = np.dtype({"names": dt.names, "formats": [dt.fields[k][0] for k in dt.names],
                         "offsets": [31 + dt.fields[k][1] for k in dt.names], "itemsize": rs})  # fmt: skip
        arr = recs.reshape(-1).view(full)
        return {name: np.ascontiguousarray(arr[name]) for name in fields}

    def _layout_check(self, rs: int) -> tuple[Any, Any]:
        """The byte positions in a Message record that a fixed-layout message fixes (opcode, length, each
        field's tag) and their values."""
        import numpy as np

        dt = self._dtype
        assert dt is not None
        fixed = {0: _OP_MESSAGE, **{1 + i: b for i, b in enumerate(struct.pack("<Q", rs - 9))}}
        for i, tag in enumerate(self._tags):
            at = 31 + dt.fields[f"_tag{i}"][1]
            fixed.update({at + k: b for k, b in enumerate(tag)})
        cols = np.array(sorted(fixed), dtype=np.intp)
        return cols, np.array([fixed[c] for c in cols.tolist()], dtype=np.uint8)

    def _decode_general(self, data: bytes, offsets: Any, fields: list[str]) -> dict[str, Any]:
        # the general case: every message through the protobuf wire decoder
        cols: dict[str, list[Any]] = {name: [] for name in fields}
        for o in offsets.tolist():
            (length,) = struct.unpack_from("<Q", data, o + 1)
            try:
                values = self.type.decode(data[o + 31 : o + 9 + length])
            except ValueError:
                values = {}
            for name in fields:
                cols[name].append(values.get(name))
        return cols

    def check_fields(self, fields: list[str] | None) -> list[str]:
        """The fields asked for (default: all but t_s); a field the topic does not have is an error."""
        fields = list(fields or [n for n in self.field_names if n != "t_s"])
        bad = [n for n in fields if n not in self.field_names]
        if bad:
            raise LogFormatError(
                f"{self.path}: {self.topic} has no field {', '.join(bad)} "
                f"(fields: {', '.join(self.field_names)})"
            )
        return fields

    def blocks(
        self, fields: list[str] | None = None, start_s: float | None = None, end_s: float | None = None
    ) -> Iterator[Block]:
        """Blocks of rows (experiment time ``t_s`` and ``fields``) with start_s <= t_s <= end_s."""
        import numpy as np

        fields = self.check_fields(fields)
        has_t = "t_s" in self.field_names
        lo = None if start_s is None else self.offset_ns + round(start_s * 1e9)
        hi = None if end_s is None else self.offset_ns + round(end_s * 1e9)
        for data, times, offsets in self._located(lo, hi):
            cols = self._decode(data, offsets, fields + (["t_s"] if has_t and "t_s" not in fields else []))
            t = cols["t_s"] if has_t else (times - self.offset_ns) * 1e-9
            t = np.asarray(t, dtype=np.float64) if not isinstance(t, np.ndarray) else t
            if start_s is not None or end_s is not None:
                keep = np.ones(len(t), dtype=bool)
                t_ns = np.round(
                    t * 1e9
                )  # compared at ns resolution, as log times are (0.2 == 0.19999999999999998)
                if start_s is not None:
                    keep &= t_ns >= round(start_s * 1e9)
                if end_s is not None:
                    keep &= t_ns <= round(end_s * 1e9)
                if not keep.all():
                    idx = np.flatnonzero(keep)
                    t = t[idx]
                    cols = {
                        k: (v[idx] if isinstance(v, np.ndarray) else [v[i] for i in idx.tolist()])
                        for k, v in cols.items()
                    }
            if len(t):
                yield Block(t, {k: cols[k] for k in fields})
