"""``twiplab log recover run.mcap``: a valid MCAP from a log cut short by a crash; ``twiplab log info``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twiplab.commands import output_path
from twiplab.log import read_log
from twiplab.log.recover import recover_log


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


def run(args: argparse.Namespace) -> int:
    src = Path(args.log)
    if args.log_command == "recover":
        dst = output_path(args.output) if args.output else src.with_suffix(".recovered.mcap")
        r = recover_log(src, dst)
        print(
            f"{dst}: {r.messages} messages recovered, up to t = {r.last_t_s:.3f} s "
            f"({src}: {r.problem or 'the file was complete'})"
        )
        if r.damage:  # data lost beyond the cut: say which parts, exit 2
            print(
                f"{src}: {len(r.damage)} damaged part(s) skipped: {'; '.join(map(str, r.damage))}",
                file=sys.stderr,
            )
            return 2
        return 0
    log = read_log(src, need_messages=False)
    print(f"{src}: {'complete' if log.complete else 'INCOMPLETE: ' + (log.problem or '')}")
    for ch in sorted(log.channels.values(), key=lambda c: c.topic):
        td = log.topics.get(ch.topic)
        n, t0, t1 = (len(td), td.t[0], td.t[-1]) if td is not None and len(td) else (0, 0.0, 0.0)
        print(f"  {ch.topic:<24} {ch.schema_name:<28} {n:>8} msgs  {t0:8.3f} .. {t1:8.3f} s")
    for name in log.metadata:
        print(f"  metadata: {name}")
    problem = log.what_is_wrong()
    if problem:
        print(f"{src}: {problem}", file=sys.stderr)
        return 2
    return 0
