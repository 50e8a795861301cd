"""A vectorised reader of twiplab's MCAP logs: the same :class:`~twiplab.log.mcap_log.Log` as ``read_log``.

``read_log`` walks every record in Python (about 4 µs a message: 10 s for a 10-minute 1 kHz log with four
topics). This reader walks the top-level records in Python, but inside a chunk it takes each *run* of
back-to-back Message records of one channel and one size (what ``LogWriter`` writes: a block of a channel's
fixed-layout records) in one step: the run's extent is found by checking every record's opcode, length and
channel id with numpy (exact: record k+1 starts where record k's length says), and its payloads and log
times are gathered as strided numpy views. No MCAP message index is needed (twiplab's writer omits them).

Channels that are not fixed-layout twiplab records (foreign protobuf, JSON, ...) are rebuilt as raw messages
and decoded by ``decode_messages`` of :mod:`twiplab.log.mcap_log`. Files it does not understand at all (no
MCAP magic, missing file) raise the same :class:`~twiplab.errors.LogFormatError` as ``read_log``.

The tests check that it returns exactly what ``read_log`` returns for complete, truncated and foreign logs.

:func:`load_log` is what ``twiplab view``, ``report`` and ``export`` read with: it adds the numeric fields of
JSON channels, and raises only when nothing can be shown; :func:`what_is_wrong` is the one line those
commands print (exit code 2) after writing whatever the file did hold.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard

from twiplab.errors import LogFormatError
from twiplab.log.mcap_log import (
    MCAP_MAGIC,
    ChannelInfo,
    Log,
    RawMessage,
    TopicData,
    _Buf,
    _iter_records,
    chunk_records,
    decode_messages,
    default_specs,
    parse_channel,
    parse_schema,
    scan_mcap,
)
from twiplab.log.schema import RecordCodec, RecordSpec, schema_bytes

_MSG_HEADER = 31  # opcode(1) + length(8) + channel(2) + sequence(4) + log_time(8) + publish_time(8)


@dataclass
class _ChannelParts:
    """Where one channel's messages are: per chunk, the decompressed bytes and message offsets."""

    buffers: list[bytes] = field(default_factory=list)  # decompressed chunks
    # per chunk: (offset, n, record size)
    runs: list[list[tuple[int, int, int]]] = field(default_factory=list)
    raw: list[RawMessage] = field(default_factory=list)  # messages found by walking (fallback)
    order: list[tuple[str, int]] = field(default_factory=list)  # ("v", i) vectorised part / ("r", i) raw


class _Scanner:
    def __init__(self, want: set[str] | None) -> None:
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.parts: dict[int, _ChannelParts] = {}
        self.want = want
        self.wanted: set[int] | None = None if want is None else set()

    # -- records other than messages (same semantics as scan_mcap's handle) ---------------------------------

    def handle(self, op: int, buf: bytes, s: int, e: int) -> bool:
        """Handle a non-chunk record; returns True if it was a Message (for index checks)."""
        if op == 0x05:
            cid, seq, lt, pt = struct.unpack_from("<HIQQ", buf, s)
            if self.wanted is None or cid in self.wanted:
                p = self.parts.setdefault(cid, _ChannelParts())
                p.order.append(("r", len(p.raw)))
                p.raw.append(RawMessage(cid, seq, lt, pt, bytes(buf[s + 22 : e])))
            return True
        if op == 0x03:
            sid, schema = parse_schema(buf, s)
            self.schemas[sid] = schema
        elif op == 0x04:
            ch = parse_channel(buf, s, self.schemas)
            cid, topic = ch.id, ch.topic
            if cid not in self.channels:
                self.channels[cid] = ch
                if self.wanted is not None and topic in self.want:  # type: ignore[operator]
                    self.wanted.add(cid)
        return False

    # -- chunks --------------------------------------------------------------------------------------------

    def chunk(self, inner: bytes) -> None:
        """Walk one decompressed chunk; runs of same-size messages of one channel are taken in one step."""
        size = len(inner)
        pos = 0
        unpack = struct.unpack_from
        while pos < size:
            if pos + 9 > size:
                raise EOFError(pos)
            op, length = unpack("<BQ", inner, pos)
            rs = 9 + length
            if pos + rs > size:
                raise EOFError(pos)
            if op != 0x05 or length < 22:
                self.handle(op, inner, pos + 9, pos + rs)
                pos += rs
                continue
            (cid,) = unpack("<H", inner, pos + 9)
            m = _run_length(inner, pos, rs, length, cid)
            if self.wanted is None or cid in self.wanted:
                p = self.parts.setdefault(cid, _ChannelParts())
                if p.order and p.order[-1][0] == "v" and p.buffers[p.order[-1][1]] is inner:
                    p.runs[p.order[-1][1]].append((pos, m, rs))
                else:
                    p.order.append(("v", len(p.runs)))
                    p.buffers.append(inner)
                    p.runs.append([(pos, m, rs)])
            pos += m * rs


_HEAD = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2")])  # a Message record's first 11 bytes


def _run_length(buf: bytes, pos: int, rs: int, length: int, cid: int) -> int:
    """How many back-to-back Message records of content ``length`` on channel ``cid`` start at ``pos``.

    Exact, not a guess: record k starts at pos + k·rs because every record before it has length ``length``,
    and each one's opcode, length and channel id are checked. Checked in growing windows, so records of
    varying size (one-record runs) cost O(1) each.
    """
    total = (len(buf) - pos) // rs
    done = 1
    window = 128
    while done < total:
        k = min(window, total - done)
        head = np.ndarray((k,), _HEAD, buf, pos + done * rs, (rs,))
        ok = (head["op"] == 5) & (head["len"] == length) & (head["ch"] == cid)
        if not ok.all():
            return done + int(np.argmin(ok))
        done += k
        window *= 8
    return done


def _strided(buf: bytes, start: int, count: int, stride: int, width: int) -> np.ndarray:
    """``count`` rows of ``width`` bytes, ``stride`` bytes apart from ``start`` (copied; bounds checked)."""
    if count and start + (count - 1) * stride + width > len(buf):
        raise ValueError("rows run past the buffer")
    return np.ndarray((count, width), np.uint8, buf, start, (stride, 1)).copy()


def read_log_fast(path: str | Path, topics: Iterable[str] | None = None) -> Log:
    """``read_log(path, topics)``, vectorised over chunk indexes (same result; see the module docstring)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        scan_mcap(p)  # raises the reader's own one-line error
        raise
    if not data.startswith(MCAP_MAGIC):
        scan_mcap(p)
        raise LogFormatError(f"{p}: not an MCAP file")  # pragma: no cover - scan_mcap raised already
    want = set(topics) if topics is not None else None
    sc = _Scanner(want)
    complete = False
    problem: str | None = None
    end_offset = len(MCAP_MAGIC)
    dctx = zstandard.ZstdDecompressor()
    try:
        for op, s, e in _iter_records(data, len(MCAP_MAGIC), len(data)):
            if op == 0x06:
                inner = chunk_records(data, s, dctx, p)
                sc.chunk(inner)
            elif op == 0x0C:
                b = _Buf(data, s)
                name = b.string()
                sc.metadata[name] = b.strmap()
            elif op == 0x0F or op == 0x02:
                end_offset = e
                complete = True
                break
            elif op != 0x01:
                sc.handle(op, data, s, e)
            end_offset = e
    except EOFError:
        problem = f"file ends inside a record at byte {end_offset} of {len(data)}"
    except (struct.error, zstandard.ZstdError, UnicodeDecodeError) as exc:
        problem = f"unreadable record after byte {end_offset}: {exc}"
    if not complete and problem is None:
        problem = f"no footer: the file ends at byte {len(data)} without a summary (cut short?)"
    decoded, undecodable = _decode(sc, default_specs())
    return Log(
        path=p,
        topics=decoded,
        metadata=sc.metadata,
        complete=complete,
        problem=problem,
        channels=sc.channels,
        undecodable=undecodable,
    )


def _decode(sc: _Scanner, specs: list[RecordSpec]) -> tuple[dict[str, TopicData], dict[str, str]]:
    by_schema = {(s.full_name, schema_bytes(s)): s for s in specs}
    topics: dict[str, TopicData] = {}
    undecodable: dict[str, str] = {}
    for cid, parts in sc.parts.items():
        ch = sc.channels.get(cid)
        if ch is None:
            continue
        spec = by_schema.get((ch.schema_name, ch.schema_data))
        cols = _fixed_columns(spec, parts) if spec is not None else None
        if cols is not None:
            times, columns = cols
            topics[ch.topic] = TopicData(ch.topic, ch.schema_name, times, columns)
            continue
        # Anything else: rebuild the raw messages in file order and let the reference decoder do it.
        msgs = _raw_messages(cid, parts)
        if not msgs:
            continue
        try:
            t, u = decode_messages({cid: ch}, msgs, specs)
        except OverflowError:  # a corrupt record header: log times beyond int64
            undecodable[ch.topic] = "corrupt records (log times out of range)"
            continue
        topics.update(t)
        undecodable.update(u)
    return topics, undecodable


def _fixed_columns(spec: RecordSpec, parts: _ChannelParts) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    codec = RecordCodec(spec)
    if not codec.fixed_layout:
        return None
    dtype = codec.numpy_dtype
    width = dtype.itemsize
    rows: list[np.ndarray] = []
    times: list[np.ndarray] = []
    for kind, i in parts.order:
        if kind == "r":  # a message outside any chunk
            m = parts.raw[i]
            if len(m.data) != width:
                return None
            rows.append(np.frombuffer(m.data, dtype=np.uint8).reshape(1, width))
            times.append(np.array([m.log_time], dtype=np.int64))
            continue
        u8 = parts.buffers[i]
        for start, n, rs in parts.runs[i]:
            if rs - 31 != width:
                return None
            rows.append(_strided(u8, start + _MSG_HEADER, n, rs, width))
            times.append(_strided(u8, start + 15, n, rs, 8).view("<u8").reshape(-1).astype(np.int64))
    if not rows:
        return None
    raw = np.ascontiguousarray(np.concatenate(rows))
    template = codec._template
    pos = 0
    for i, f in enumerate(spec.fields):
        tag = np.frombuffer(template[2 * i], dtype=np.uint8)
        if raw.shape[0] and not np.all(raw[:, pos : pos + tag.size] == tag):
            return None
        pos += tag.size + dtype[f.name].itemsize
    arr = raw.reshape(-1).view(dtype)
    columns = {f.name: np.ascontiguousarray(arr[f.name]) for f in spec.fields}
    return np.concatenate(times), columns


def _raw_messages(cid: int, parts: _ChannelParts) -> list[RawMessage]:
    out: list[RawMessage] = []
    for kind, i in parts.order:
        if kind == "r":
            out.append(parts.raw[i])
            continue
        buf = parts.buffers[i]
        for start, n, rs in parts.runs[i]:
            for o in range(start, start + n * rs, rs):
                _, seq, lt, pt = struct.unpack_from("<HIQQ", buf, o + 9)
                out.append(RawMessage(cid, seq, lt, pt, buf[o + _MSG_HEADER : o + rs]))
    return out


# =========================================================================================================
# JSON channels (written by other tools) and the user-facing loader
# =========================================================================================================


def _flatten(obj: object, prefix: str, out: dict[str, object]) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, bool | int | float) and prefix:
        out[prefix] = obj


def json_topic(ch: ChannelInfo, msgs: list[RawMessage]) -> TopicData | None:
    """Numeric and boolean fields of JSON messages (nested objects flattened as ``a.b``), NaN where absent."""
    import json

    rows: list[dict[str, object]] = []
    times: list[int] = []
    for m in msgs:
        try:
            obj = json.loads(m.data)
        except (ValueError, UnicodeDecodeError):
            continue
        flat: dict[str, object] = {}
        _flatten(obj, "", flat)
        rows.append(flat)
        times.append(m.log_time)
    names: list[str] = []
    for r in rows:
        for k in r:
            if k not in names:
                names.append(k)
    if not names:
        return None
    cols = {n: np.array([float(r.get(n, np.nan)) for r in rows]) for n in names}  # type: ignore[arg-type]
    return TopicData(ch.topic, ch.schema_name, np.array(times, dtype=np.int64), cols)


def _last_time_s(log: Log) -> float | None:
    ends = [int(td.log_time_ns.max()) for td in log.topics.values() if len(td)]
    return max(ends) * 1e-9 if ends else None


def foreign_channels(log: Log, topics: Iterable[str] | None = None) -> list[ChannelInfo]:
    """Channels (of ``topics``, or all) whose schema is none of twiplab's records: written by another tool."""
    known = {(s.full_name, schema_bytes(s)) for s in default_specs()}
    want = set(topics) if topics is not None else None
    seen: set[str] = set()
    out = []
    for ch in log.channels.values():
        if (want is None or ch.topic in want) and ch.topic not in seen:
            seen.add(ch.topic)
            if (ch.schema_name, ch.schema_data) not in known:
                out.append(ch)
    return out


def _is_twiplab_log(log: Log) -> bool:
    return any(name.startswith("twiplab.") for name in log.metadata) or len(foreign_channels(log)) < len(
        {c.topic for c in log.channels.values()}
    )


def _list(items: list[str], most: int = 3) -> str:
    return ", ".join(items[:most]) + (f" and {len(items) - most} more" if len(items) > most else "")


def what_is_wrong(log: Log, topics: Iterable[str] | None = None) -> str | None:
    """What is wrong with a log that could be read (in part), as one clause; None if nothing is.

    * cut short or unreadable from some byte on: where it ends (the byte, and the last record's time);
    * channels (of ``topics``, or all) that are not twiplab records, and how they are shown;
    * topics that do not decode.
    """
    parts: list[str] = []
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


def load_log(path: str | Path, topics: Iterable[str] | None = None, *, decode_json: bool = True) -> Log:
    """Read a log for display: :func:`read_log_fast`, plus the numeric fields of JSON channels.

    Says nothing itself: :func:`what_is_wrong` tells the caller what to report once its output is written.
    Raises :class:`LogFormatError` (one line, exit 2) only when nothing can be shown; the line then says why
    (not MCAP, cut short before any message, a log written by another tool without the wanted topics, ...).
    """
    log = read_log_fast(path, topics)
    if decode_json and log.undecodable:
        json_cids = [
            c.id for c in log.channels.values() if c.message_encoding == "json" and c.topic in log.undecodable
        ]
        if json_cids:
            scan = scan_mcap(path, want_topics={log.channels[c].topic for c in json_cids})
            by_cid: dict[int, list[RawMessage]] = {}
            for m in scan.messages:
                by_cid.setdefault(m.channel_id, []).append(m)
            for cid in json_cids:
                td = json_topic(log.channels[cid], by_cid.get(cid, []))
                if td is not None:
                    log.topics[td.topic] = td
                    log.undecodable.pop(td.topic, None)
    if not log.topics:
        if topics is not None and log.channels:
            have = sorted({c.topic for c in log.channels.values()})
            what = f"no messages on {', '.join(sorted(set(topics)))} (its topics: {', '.join(have)})"
        else:
            what = "no messages twiplab can show"
        why = what_is_wrong(log, topics)
        if log.channels and not _is_twiplab_log(log) and "not a twiplab log" not in (why or ""):
            what = f"not a twiplab log: {what}"
        raise LogFormatError(f"{path}: {what}" + (f": {why}" if why else ""))
    return log
