"""New logs made from existing ones: ``twiplab log trim`` (a time window and/or some topics) and
``twiplab log merge`` (several logs on one timeline).

Both read with the ``mcap`` library's reader and write with its writer (chunked, zstd, with chunk, message,
metadata and attachment indexes), so the output is what any MCAP tool expects. Schemas, channels (with their
metadata), metadata records and attachments are kept; the output records where it came from in a
``twiplab.edit`` metadata record. Time windows are seconds of experiment time (the ``t_s`` of the records).
"""

from __future__ import annotations

import fnmatch
import heapq
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from twiplab import __version__
from twiplab.errors import LogFormatError
from twiplab.log.inspect import MCAP_MAGIC, experiment_offset_ns
from twiplab.progress import Progress


@dataclass
class EditResult:
    output: Path
    messages: int
    topics: list[str]
    start_ns: int | None
    end_ns: int | None


def _reader(f: IO[bytes], path: Path) -> Any:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise LogFormatError(
            f"{path}: {'empty' if not head else 'not an MCAP file (no MCAP magic at the start)'}"
        )
    f.seek(0)
    try:
        reader = make_reader(f)
        if reader.get_summary() is None:
            raise McapError("no summary")
    except (McapError, ValueError, EOFError, OSError) as exc:
        raise LogFormatError(
            f"{path}: cannot be read as a complete MCAP file ({exc}); run `twiplab log recover {path}` first"
        ) from None
    f.seek(0)
    return reader


def _open(path: Path) -> IO[bytes]:
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a directory, expected an .mcap log") from None


def topic_matcher(patterns: Sequence[str] | None) -> Any:
    """A predicate on topic names: comma-separated names or globs (None: every topic)."""
    if not patterns:
        return lambda topic: True
    pats = [p.strip() for item in patterns for p in item.split(",") if p.strip()]
    return lambda topic: any(fnmatch.fnmatchcase(topic, p) for p in pats)


class _Out:
    """The output writer, with schemas and channels registered once per distinct definition."""

    def __init__(self, f: IO[bytes]) -> None:
        from mcap.writer import CompressionType, Writer

        self.w = Writer(f, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        self.w.start(profile="", library=f"twiplab {__version__} (log edit)")
        self.schemas: dict[tuple[str, str, bytes], int] = {}
        self.channels: dict[tuple[str, str, int, tuple[tuple[str, str], ...]], int] = {}
        self.count = 0
        self.first: int | None = None
        self.last: int | None = None

    def channel(self, schema: Any, channel: Any) -> int:
        sid = 0
        if schema is not None:
            key = (schema.name, schema.encoding, bytes(schema.data))
            if key not in self.schemas:
                self.schemas[key] = self.w.register_schema(schema.name, schema.encoding, bytes(schema.data))
            sid = self.schemas[key]
        ckey = (channel.topic, channel.message_encoding, sid, tuple(sorted(channel.metadata.items())))
        if ckey not in self.channels:
            self.channels[ckey] = self.w.register_channel(
                channel.topic, channel.message_encoding, sid, dict(channel.metadata)
            )
        return self.channels[ckey]

    def message(self, cid: int, m: Any) -> None:
        self.w.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
        self.count += 1
        if self.first is None or m.log_time < self.first:
            self.first = m.log_time
        if self.last is None or m.log_time > self.last:
            self.last = m.log_time


def _window_ns(f: IO[bytes], start_s: float | None, end_s: float | None) -> tuple[int | None, int | None]:
    """Experiment-time window [start_s, end_s] as log_time bounds (None: open)."""
    if start_s is None and end_s is None:
        return None, None
    offset = experiment_offset_ns(f)
    f.seek(0)
    lo = None if start_s is None else offset + round(start_s * 1e9)
    hi = None if end_s is None else offset + round(end_s * 1e9)
    return lo, hi


def _copy_extras(reader: Any, out: _Out) -> None:
    for m in reader.iter_metadata():
        out.w.add_metadata(m.name, dict(m.metadata))
    for a in reader.iter_attachments():
        out.w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)


def trim(
    src: str | Path,
    dst: str | Path,
    *,
    start_s: float | None = None,
    end_s: float | None = None,
    topics: Sequence[str] | None = None,
) -> EditResult:
    """Copy the messages of ``src`` between ``start_s`` and ``end_s`` (experiment time, inclusive) on the
    topics matching ``topics`` to a new log ``dst``."""
    sp, dp = Path(src), Path(dst)
    want = topic_matcher(topics)
    with _open(sp) as f:
        reader = _reader(f, sp)
        lo, hi = _window_ns(f, start_s, end_s)
        summary = reader.get_summary()
        names = sorted({c.topic for c in summary.channels.values() if want(c.topic)})
        if not names:
            have = ", ".join(sorted({c.topic for c in summary.channels.values()})) or "none"
            raise LogFormatError(f"{sp}: --topics {', '.join(topics or [])}: no such topic (topics: {have})")
        total = summary.statistics.message_count if summary.statistics else 0
        with open(dp, "wb") as g, Progress(total, f"trim {sp.name}") as bar:
            out = _Out(g)
            ids: dict[int, int] = {}
            for schema, channel, message in reader.iter_messages(
                topics=names, start_time=lo, end_time=None if hi is None else hi + 1, log_time_order=True
            ):
                cid = ids.get(channel.id)
                if cid is None:
                    cid = ids[channel.id] = out.channel(schema, channel)
                out.message(cid, message)
                if not out.count & 0xFFF:
                    bar.update(out.count)
            for ch in summary.channels.values():  # channels without a message in the window are kept too
                if want(ch.topic) and ch.id not in ids:
                    ids[ch.id] = out.channel(summary.schemas.get(ch.schema_id), ch)
            _copy_extras(reader, out)
            out.w.add_metadata(
                "twiplab.edit",
                {
                    "operation": "trim",
                    "source": str(sp),
                    "start_s": "" if start_s is None else repr(start_s),
                    "end_s": "" if end_s is None else repr(end_s),
                    "topics": ",".join(topics or []),
                },
            )
            out.w.finish()
    return EditResult(dp, out.count, names, out.first, out.last)


def _merged(streams: list[Iterator[tuple[Any, Any, Any]]]) -> Iterator[tuple[int, tuple[Any, Any, Any]]]:
    def keyed(
        i: int, it: Iterator[tuple[Any, Any, Any]]
    ) -> Iterator[tuple[int, int, int, tuple[Any, Any, Any]]]:
        for n, item in enumerate(it):
            yield item[2].log_time, i, n, item

    for _, i, _, item in heapq.merge(*(keyed(i, s) for i, s in enumerate(streams))):
        yield i, item


def merge(sources: Iterable[str | Path], dst: str | Path) -> EditResult:
    """All messages of ``sources`` in one log, in log-time order; a topic with the same schema in several
    sources becomes one channel (a topic with different schemas stays one channel per schema)."""
    paths = [Path(s) for s in sources]
    files = [_open(p) for p in paths]
    try:
        readers = [_reader(f, p) for f, p in zip(files, paths, strict=True)]
        dp = Path(dst)
        total = sum(r.get_summary().statistics.message_count for r in readers)
        with open(dp, "wb") as g, Progress(total, "merge") as bar:
            out = _Out(g)
            ids: dict[tuple[int, int], int] = {}
            streams = [r.iter_messages(log_time_order=True) for r in readers]
            topics: set[str] = set()
            for i, (schema, channel, message) in _merged(streams):
                cid = ids.get((i, channel.id))
                if cid is None:
                    cid = ids[(i, channel.id)] = out.channel(schema, channel)
                    topics.add(channel.topic)
                out.message(cid, message)
                if not out.count & 0xFFF:
                    bar.update(out.count)
            for r in readers:
                _copy_extras(r, out)
            out.w.add_metadata("twiplab.edit", {"operation": "merge", "sources": "\n".join(map(str, paths))})
            out.w.finish()
    finally:
        for f in files:
            f.close()
    return EditResult(dp, out.count, sorted(topics), out.first, out.last)
