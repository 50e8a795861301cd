"""``twiplab log recover run.mcap``: a valid MCAP from a log cut short by a crash; ``twiplab log info``."""

from __future__ import annotations

import argparse
from pathlib import Path

from mcap.writer import CompressionType, Writer

from twiplab import __version__
from twiplab.commands import output_path
from twiplab.errors import LogFormatError
from twiplab.log.mcap_log import scan_mcap


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("log", help="log file tools: recover a crashed log, show what a log holds")
    verbs = p.add_subparsers(dest="log_command", metavar="VERB")
    verbs.required = True
    r = verbs.add_parser("recover", help="rewrite everything readable of a cut-short MCAP into a valid file")
    r.add_argument("log", help="the MCAP log (e.g. left by a killed daemon)")
    r.add_argument("-o", "--output", help="output file (default: <log>.recovered.mcap)")
    i = verbs.add_parser("info", help="topics, message counts, time span and metadata of a log")
    i.add_argument("log")
    return p


def recover(src: Path, dst: Path) -> tuple[int, float, str]:
    scan = scan_mcap(src)
    if not scan.channels and not scan.messages:
        raise LogFormatError(f"{src}: nothing readable ({scan.problem})")
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"twiplab {__version__} (recovered)")
        schema_ids: dict[tuple[str, bytes], int] = {}
        channel_ids: dict[int, int] = {}
        for cid, ch in sorted(scan.channels.items()):
            key = (ch.schema_name, ch.schema_data)
            if key not in schema_ids:
                schema_ids[key] = w.register_schema(ch.schema_name, ch.schema_encoding, ch.schema_data)
            channel_ids[cid] = w.register_channel(ch.topic, ch.message_encoding, schema_ids[key], ch.metadata)
        last = 0
        n = 0
        for m in scan.messages:
            if m.channel_id in channel_ids:
                w.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                last = max(last, m.log_time)
                n += 1
        for name, meta in scan.metadata.items():
            w.add_metadata(name, meta)
        w.add_metadata(
            "twiplab.recovered",
            {"source": str(src), "why": scan.problem or "complete", "end_offset": str(scan.end_offset)},
        )
        w.finish()
    return n, last * 1e-9, scan.problem or "the file was complete"


def run(args: argparse.Namespace) -> int:
    src = Path(args.log)
    if args.log_command == "recover":
        dst = output_path(args.output) if args.output else src.with_suffix(".recovered.mcap")
        n, t_end, why = recover(src, dst)
        print(f"{dst}: {n} messages recovered, up to t = {t_end:.3f} s ({src}: {why})")
        return 0
    scan = scan_mcap(src)
    counts: dict[int, list[int]] = {}
    for m in scan.messages:
        c = counts.setdefault(m.channel_id, [0, m.log_time, m.log_time])
        c[0] += 1
        c[1] = min(c[1], m.log_time)
        c[2] = max(c[2], m.log_time)
    print(f"{src}: {'complete' if scan.complete else 'INCOMPLETE: ' + (scan.problem or '')}")
    for cid, ch in sorted(scan.channels.items(), key=lambda kv: kv[1].topic):
        n, t0, t1 = counts.get(cid, [0, 0, 0])
        print(f"  {ch.topic:<24} {ch.schema_name:<28} {n:>8} msgs  {t0 * 1e-9:8.3f} .. {t1 * 1e-9:8.3f} s")
    for name in scan.metadata:
        print(f"  metadata: {name}")
    return 0
