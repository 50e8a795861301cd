"""``twiplab view run.mcap``: a log in the Rerun viewer with twiplab's blueprint (or ``--save`` an .rrd)."""

from __future__ import annotations

import argparse
import sys

from twiplab.commands import add_force_option, output_path
from twiplab.commands.report import seconds
from twiplab.errors import LogFormatError, TwiplabError
from twiplab.log.paths import derived_path
from twiplab.progress import working


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "view",
        help="show a log in the Rerun viewer (twiplab's blueprint: Figs. 2-4, σ, 3D robot, device data)",
        description="Show an MCAP log in the Rerun viewer with twiplab's blueprint. Every numeric field of "
        "every topic becomes a time series at <topic>/<field>; the known topics are arranged as the paper's "
        "Figures 2-4, σ with its boundary layer, raw IMU, encoders and link statistics, next to a 3D robot "
        "moving with ψ and θ (its pose decimated to --robot-rate). Default: spawn the native viewer; without "
        "a display this falls back to saving <log>.rrd. Example: twiplab view run.mcap --start 2 --end 4",
    )
    p.add_argument("log", help="MCAP log (from twiplab sim / run, or another tool: what decodes is shown)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--save", metavar="OUT.rrd", help="write a Rerun recording file instead (no display)")
    where.add_argument(
        "--connect",
        nargs="?",
        const="",
        metavar="URL",
        help="stream to a running viewer (default URL: rerun+http://127.0.0.1:<grpc-port>/proxy)",
    )
    where.add_argument(
        "--serve",
        action="store_true",
        help="serve a web viewer (rerun --serve-web on --bind, default 127.0.0.1)",
    )
    p.add_argument("--bind", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--grpc-port", type=_port, default=9876, help="gRPC port (default 9876)")
    p.add_argument("--web-port", type=_port, default=9090, help="web viewer port for --serve (default 9090)")
    p.add_argument(
        "--robot-rate",
        type=float,
        default=50.0,
        metavar="HZ",
        help="rate of the 3D robot's pose and colour (default 50 Hz; 0 = every sample); series are never "
        "decimated",
    )
    p.add_argument("--start", type=seconds, metavar="S", help="show from this experiment time on [s]")
    p.add_argument("--end", type=seconds, metavar="S", help="show up to this experiment time [s]")
    add_force_option(p)
    return p


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a port number") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: a port is 1..65535")
    return v


def without_huge_pages() -> None:
    """Stop numpy asking for transparent huge pages for large arrays (``madvise(MADV_HUGEPAGE)``, its
    default on Linux) in this process.

    This command writes each page of the log's columns once and exits; with the kernel's THP ``defrag``
    setting ``madvise`` (the common default) every huge page is compacted and zeroed synchronously on first
    touch, which cost a 10-minute log's read 0.7-1.3 s of system time here, against 0.1 s with ordinary
    pages. (numpy reads ``NUMPY_MADVISE_HUGEPAGE`` only at import: this is its setting at run time.)
    """
    import numpy as np

    setter = getattr(getattr(np, "_core", None), "multiarray", None)
    set_madvise = getattr(setter, "_set_madvise_hugepage", None)
    if set_madvise is not None:
        set_madvise(False)


def run(args: argparse.Namespace) -> int:
    from twiplab.log import read_log, what_is_wrong
    from twiplab.report import time_window

    if args.save:
        out = output_path(args.save, force=args.force, inputs=[args.log])
    start, end = getattr(args, "start", None), getattr(args, "end", None)
    if start is not None and end is not None and end <= start:
        raise TwiplabError(f"--start {start:g} s, --end {end:g} s: the end must come after the start")
    without_huge_pages()
    log = read_log(args.log)  # nothing to show: one line, exit 2, nothing written
    problem = what_is_wrong(log)
    log = time_window(log, start, end)
    from twiplab.view.convert import send_log  # (Rerun's import after the log's columns: less memory at once)
    from twiplab.view.stream import resolve, rrd_beside, start_web_server

    # Where the view goes (address, ports, URL, files) comes from this command line and safe defaults only:
    # the settings recorded in the log (its experiment's view.*) never decide it, so a log cannot make
    # this command listen on all interfaces or stream the data elsewhere.
    bind, grpc_port, web_port = args.bind, args.grpc_port, args.web_port
    if args.save:
        mode = "save"
        rrd = out
    else:
        mode = "serve" if args.serve else ("connect" if args.connect is not None else "spawn")
        rrd = rrd_beside(args.log)  # where a fallback to save writes
        if rrd.exists():  # e.g. the live view's recording of this run: keep it
            rrd = derived_path(args.log, ".view.rrd")  # numbered when that exists too
    url = args.connect or None
    target = resolve(
        mode, rrd_path=rrd, url=url, bind=bind, grpc_port=grpc_port, web_port=web_port, stderr=sys.stderr
    )
    if target.mode == "serve":
        start_web_server(target, sys.stderr)
    with working(f"sending {args.log}"):
        conv = send_log(log, target, robot_rate_hz=args.robot_rate, drop_sent_columns=True)
    for note in conv.notes:
        print(f"note: {note}", file=sys.stderr)
    tabs = ", ".join(t.title for t in conv.layout.tabs)
    print(
        f"{args.log}: {conv.rows} records, {len(conv.entities)} entities in {conv.seconds:.2f} s "
        f"(3D robot at {args.robot_rate:g} Hz); panels: {tabs}"
    )
    print(f"view: {target.describe()}")
    if problem:  # what could be read is shown; the file itself is reported as bad input
        shown = f"{target.rrd_path} holds" if target.mode == "save" else "the view shows"
        raise LogFormatError(f"{args.log}: {problem}; {shown} the {conv.rows} records read")
    return 0
