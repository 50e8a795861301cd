"""``twiplab log recover``: a valid MCAP file from a log cut short by a crash or damaged in places.

Everything the reader can verify is kept: every chunk whose CRC holds (and every record outside the
chunks), with the metadata. Damaged chunks are skipped and named; they are never re-written with fresh CRCs,
so the output holds only data that was read as written. The output is written with the ``mcap`` library's
writer (chunked, indexed, with CRCs) and carries a ``twiplab.recovered`` metadata record saying what was
skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from twiplab import __version__
from twiplab.errors import LogFormatError
from twiplab.log.reader import Damage, _epoch, _payloads, _scan, _sequences, _times, read_bytes


@dataclass(frozen=True)
class Recovered:
    messages: int
    last_t_s: float  # experiment time of the last message kept
    damage: tuple[Damage, ...]
    problem: str | None  # where the source was cut short, None if it was not


def recover_log(src: str | Path, dst: str | Path) -> Recovered:
    """Write every verified record of ``src`` to ``dst``; one line (LogFormatError) if nothing is readable."""
    src = Path(src)
    sc = _scan(read_bytes(src), None)
    channels = sc.channels()
    if not channels and not sc.metadata:
        raise LogFormatError(f"{src}: nothing readable ({sc.problem or 'no channels, no metadata'})")
    messages: list[tuple[int, int, int, bytes]] = []  # (log_time, channel, sequence, data)
    for cid, parts in sc.parts.items():
        if cid not in channels:
            continue
        times = _times(parts).tolist()
        seqs = _sequences(parts)
        for t, seq, data in zip(times, seqs, _payloads(parts), strict=True):
            messages.append((t, cid, seq, data))
    messages.sort(key=lambda m: m[0])
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile="", library=f"twiplab {__version__} (recovered)")
        for name, meta in sc.metadata.items():
            w.add_metadata(name, meta)
        schema_ids: dict[tuple[str, str, bytes], int] = {}
        channel_ids: dict[int, int] = {}
        for cid, ch in sorted(channels.items()):
            key = (ch.schema_name, ch.schema_encoding, ch.schema_data)
            if key not in schema_ids:
                schema_ids[key] = w.register_schema(*key) if ch.schema_name or ch.schema_data else 0
            channel_ids[cid] = w.register_channel(ch.topic, ch.message_encoding, schema_ids[key], ch.metadata)
        for t, cid, seq, data in messages:
            w.add_message(channel_ids[cid], t, data, t, seq)
        w.add_metadata(
            "twiplab.recovered",
            {
                "source": src.name,
                "cut_short": sc.problem or "no",
                "skipped": "; ".join(str(d) for d in sc.damage) or "nothing",
            },
        )
        w.finish()
    last = (messages[-1][0] - _epoch(sc.metadata)) * 1e-9 if messages else 0.0
    return Recovered(len(messages), last, tuple(sc.damage), sc.problem)
