"""``twiplab log VERB``: the log toolbox (info, cat, plot, trim, merge, recover)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, TextIO

from twiplab.commands import add_force_option, add_window_options, check_window
from twiplab.errors import LogFormatError, TwiplabError
from twiplab.log.paths import derived_path, output_path

_EXAMPLES = {
    "info": "twiplab log info runs/paper_sim_20261214-101500.mcap\n  twiplab log info run.mcap --json\n"
    "  twiplab log info run.mcap --verify",
    "cat": "twiplab log cat run.mcap /twip/state --fields pitch_rad,wheel_rate_rad_s --start 1 --end 2\n"
    "  twiplab log cat run.mcap /wire/telemetry --fields device_mode,status_flags --every 100 --format csv",
    "plot": "twiplab log plot run.mcap /twip/state.pitch_rad /twip/control.sigma -o pitch.png\n"
    "  twiplab log plot run.mcap /twip/control.u_applied_Nm --start 0 --end 1 -o u.pdf",
    "trim": "twiplab log trim run.mcap -o first_second.mcap --start 0 --end 1\n"
    "  twiplab log trim run.mcap -o twip.mcap --topics '/twip/*'",
    "merge": "twiplab log merge run.mcap extra.mcap -o both.mcap",
    "recover": "twiplab log recover runs/killed.mcap   (writes runs/killed.recovered.mcap)",
}


def _verb(verbs: Any, name: str, help: str, description: str) -> argparse.ArgumentParser:
    return verbs.add_parser(
        name,
        help=help,
        description=f"{description}\n\nexample:\n  {_EXAMPLES[name]}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "log",
        help="log tools: info, cat, plot, trim, merge, recover",
        description="Look into, cut and repair MCAP logs from the shell.\n\nexamples:\n  "
        + "\n  ".join(v.split("\n")[0] for v in _EXAMPLES.values()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    verbs = p.add_subparsers(dest="log_command", metavar="VERB")
    verbs.required = True

    i = _verb(
        verbs,
        "info",
        "what a log holds: size, time span, topics with counts and rates, experiment, device, events",
        "Describe a log like `ros2 bag info`: file size, wall-clock start and end, duration, per topic the "
        "message count, rate and time span, the experiment and the settings that differ from the defaults, "
        "the device (firmware, hash, reset cause), events, link losses, and whether the file is complete. "
        "Read from the summary section when the file has one (fast; its CRC is checked, the data is not "
        "read, as with `mcap info`); a file cut short is scanned, and says so. --verify reads the whole "
        "file and checks every CRC (each chunk, the data section, the summary), like `mcap doctor`.",
    )
    i.add_argument("log", help="MCAP log")
    i.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    i.add_argument(
        "--verify", action="store_true", help="read the whole file and check every CRC (exit 2 if damaged)"
    )

    c = _verb(
        verbs,
        "cat",
        "print the messages of one topic (chosen fields, a time window) as a table, CSV or JSON lines",
        "Print the messages of one topic, streamed: experiment time t_s and the chosen fields (default: "
        "all), enum fields by name. The table has a header line; CSV has a header row; JSON lines have "
        "one object a message.",
    )
    c.add_argument("log", help="MCAP log")
    c.add_argument("topic", help="topic, e.g. /twip/state")
    c.add_argument("--fields", metavar="A,B", help="comma-separated field names (default: every field)")
    add_window_options(c)
    c.add_argument("--every", type=int, default=1, metavar="N", help="print every N-th message only")
    c.add_argument("--format", choices=("table", "csv", "jsonl"), default="table", help="output format")
    c.add_argument("--raw-enums", action="store_true", help="print enum fields as numbers, not names")

    pl = _verb(
        verbs,
        "plot",
        "plot fields of a log over experiment time into one figure (PNG, PDF or SVG)",
        "Plot one or more fields over experiment time, one panel per unit-less field name group (like "
        "mavgraph). Without -o the figure is shown when a display is available, else written to "
        "<log>.plot.png.",
    )
    pl.add_argument("log", help="MCAP log")
    pl.add_argument("series", nargs="+", metavar="TOPIC.FIELD", help="e.g. /twip/state.pitch_rad")
    pl.add_argument("-o", "--output", metavar="FIG", help="figure file: .png, .pdf or .svg")
    add_window_options(pl, "samples")
    add_force_option(pl)

    t = _verb(
        verbs,
        "trim",
        "copy a time window and/or some topics of a log into a new log",
        "Copy the messages between --start and --end (experiment time, inclusive) on the topics matching "
        "--topics to a new log, keeping schemas, channel and file metadata and attachments.",
    )
    t.add_argument("log", help="MCAP log")
    t.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="the new log")
    add_window_options(t, "messages")
    t.add_argument("--topics", action="append", metavar="GLOB", help="topics to keep, names or globs")
    add_force_option(t)

    m = _verb(
        verbs,
        "merge",
        "merge several logs into one, in log-time order",
        "Merge logs into one, in log-time order, keeping schemas, metadata and attachments of every input "
        "(a topic with the same schema in several inputs becomes one channel).",
    )
    m.add_argument("logs", nargs="+", metavar="LOG", help="MCAP logs")
    m.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="the merged log")
    add_force_option(m)

    r = _verb(
        verbs,
        "recover",
        "rewrite everything readable of a cut-short MCAP into a valid file",
        "Read a log cut short by a crash up to its last complete record and write a complete MCAP file.",
    )
    r.add_argument("log", help="the MCAP log (e.g. left by a killed daemon)")
    r.add_argument("-o", "--output", help="output file (default: a new <log>.recovered[_N].mcap)")
    add_force_option(r)
    return p


# -- cat ----------------------------------------------------------------------------------------------------


def _text_columns(block: Any, fields: list[str], namers: dict[str, Any]) -> list[list[str]]:
    """Each column of a block as strings: floats in shortest round-trip form, enums by name."""
    cols: list[list[str]] = [list(map(repr, block.t_s.tolist()))]
    for name in fields:
        v = block.columns[name]
        values = v.tolist() if hasattr(v, "tolist") else list(v)
        namer = namers.get(name)
        if namer is not None:
            cols.append(list(map(str, _named(v, namer))))
        elif values and isinstance(values[0], bool):
            cols.append(["true" if x else "false" for x in values])
        elif values and isinstance(values[0], float):
            cols.append(list(map(repr, values)))
        elif values and isinstance(values[0], bytes):
            cols.append([x.hex() for x in values])
        else:
            cols.append(list(map(str, values)))
    return cols


def _import_arrow_csv() -> None:
    import pyarrow.csv  # noqa: F401


def _named(v: Any, namer: Any) -> list[Any]:
    """An enum column by name: each distinct value named once (a value that is not an integer as it is)."""
    import numpy as np

    a = np.asarray(v)
    if a.dtype.kind in "iu" and a.ndim == 1:
        distinct, inverse = np.unique(a, return_inverse=True)
        names = np.array([namer(x) for x in distinct.tolist()] or [""], dtype=object)
        return names[inverse].tolist()  # type: ignore[no-any-return]
    return [namer(x) if isinstance(x, int) else x for x in (v.tolist() if hasattr(v, "tolist") else v)]


class _CsvOut:
    """CSV rows written in batches by Arrow's CSV writer (floats in shortest round-trip form, booleans as
    true/false, strings quoted where needed): several times faster than formatting each value in Python.
    A batch is formatted and written on a worker thread (Arrow releases the interpreter lock) while the
    next one is read and decoded; one batch at a time, so memory stays bounded and the order kept."""

    BATCH_ROWS = 1 << 16

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.parts: list[dict[str, Any]] = []
        self.rows = 0
        self._pool: Any = None
        self._pending: Any = None

    def add(self, block: Any, fields: list[str], namers: dict[str, Any]) -> None:
        cols: dict[str, Any] = {"t_s": block.t_s}
        for name in fields:
            v = block.columns[name]
            namer = namers.get(name)
            if namer is not None:
                v = _named(v, namer)
            elif isinstance(v, list) and v and isinstance(v[0], bytes):
                v = [x.hex() for x in v]
            cols[name] = v
        self.parts.append(cols)
        self.rows += len(block)
        if self.rows >= self.BATCH_ROWS:
            self.flush(wait=False)

    def flush(self, wait: bool = True) -> None:
        """Hand the rows so far to the writing thread (and with ``wait``, wait until all is written)."""
        if self.parts:
            import pyarrow as pa

            names = list(self.parts[0])
            tables = [pa.table({n: pa.array(p[n]) for n in names}) for p in self.parts]
            table = pa.concat_tables(tables, promote_options="permissive") if len(tables) > 1 else tables[0]
            self.parts, self.rows = [], 0
            self._wait()
            buf = getattr(self.out, "buffer", None)
            if buf is None:  # a text stream without bytes underneath (tests): here, in order
                self._write(table, None)
            else:
                if self._pool is None:
                    from concurrent.futures import ThreadPoolExecutor

                    self.out.flush()
                    self._pool = ThreadPoolExecutor(1, thread_name_prefix="twiplab-csv")
                self._pending = self._pool.submit(self._write, table, buf)
        if wait:
            self._wait()
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None

    def _wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()  # raises here what the writing thread met (a closed pipe)

    def _write(self, table: Any, buf: Any) -> None:
        import pyarrow.csv as pacsv

        options = pacsv.WriteOptions(include_header=False, quoting_style="needed")
        if buf is not None:  # formatted into Arrow's own buffer (no interpreter lock), written in one call
            import pyarrow as pa

            sink = pa.BufferOutputStream()
            pacsv.write_csv(table, sink, write_options=options)
            buf.write(memoryview(sink.getvalue()))
            buf.flush()
        else:
            import io

            b = io.BytesIO()
            pacsv.write_csv(table, b, write_options=options)
            self.out.write(b.getvalue().decode())


def _json_column(v: Any, namer: Any) -> list[str]:
    """A column's values as JSON text (floats in shortest round-trip form, NaN and infinities as null,
    bytes as hex, enums by name): what ``json.dumps`` gives for each, made a column at a time."""
    import numpy as np

    if namer is not None:
        text: dict[Any, str] = {}
        return [text.get(x) or text.setdefault(x, json.dumps(_json_value(x, None))) for x in _named(v, namer)]
    if isinstance(v, np.ndarray) and v.ndim == 1:
        if v.dtype.kind == "f":
            out = list(map(float.__repr__, v.astype(np.float64).tolist()))
            for i in np.flatnonzero(~np.isfinite(v)).tolist():
                out[i] = "null"
            return out
        if v.dtype.kind in "iu":
            return list(map(int.__repr__, v.tolist()))
        if v.dtype.kind == "b":
            return ["true" if x else "false" for x in v.tolist()]
    return [json.dumps(_json_value(x, None)) for x in (v.tolist() if hasattr(v, "tolist") else v)]


def _json_value(x: Any, namer: Any) -> Any:
    if namer is not None and isinstance(x, int) and not isinstance(x, bool):
        return namer(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, bytes):
        return x.hex()
    return x


def cat(args: argparse.Namespace, out: TextIO) -> int:
    from twiplab.log.inspect import TopicReader

    start, end = check_window(args)
    if args.every < 1:
        raise TwiplabError(f"--every {args.every}: must be 1 or more")
    fields = [f.strip() for f in args.fields.split(",") if f.strip()] if args.fields else None
    rows = 0
    seen = 0
    if args.format == "csv":  # Arrow's import (a tenth of a second) overlaps the reading of the summary
        import threading

        threading.Thread(target=_import_arrow_csv, name="twiplab-import", daemon=True).start()
    with TopicReader(args.log, args.topic) as reader:
        fields = reader.check_fields(fields)
        namers = {} if args.raw_enums else reader.enum_names
        header = ["t_s", *fields]
        # one row: a format applied to each row's values, made column by column (what json.dumps of a
        # dict of them and an f"{s:>14}" per cell give)
        json_row = "{" + ", ".join(json.dumps(h).replace("%", "%%") + ": %s" for h in header) + "}\n"
        table_row = "  ".join(["%14s"] * len(header)) + "\n"
        csv_out = _CsvOut(out)
        if args.format == "csv":
            out.write(",".join(header) + "\n")
        elif args.format == "table":
            out.write("  ".join(f"{h:>14}" for h in header) + "\n")
        for block in reader.blocks(fields, start, end):
            n = len(block)
            if args.every > 1:
                import numpy as np

                idx = np.flatnonzero((np.arange(seen, seen + n) % args.every) == 0)
                seen += n
                if not len(idx):
                    continue
                block.t_s = block.t_s[idx]
                block.columns = {
                    k: (v[idx] if hasattr(v, "shape") else [v[i] for i in idx.tolist()])
                    for k, v in block.columns.items()
                }
            if args.format == "jsonl":
                cols = [_json_column(block.t_s, None)] + [
                    _json_column(block.columns[f], namers.get(f)) for f in fields
                ]
                out.write("".join(map(json_row.__mod__, zip(*cols, strict=True))))
            elif args.format == "csv":
                csv_out.add(block, fields, namers)
            else:
                out.write(
                    "".join(map(table_row.__mod__, zip(*_text_columns(block, fields, namers), strict=True)))
                )
            rows += len(block)
        csv_out.flush()
        problem = reader.problem
    if problem:
        raise LogFormatError(f"{args.log}: {problem}; the {rows} rows before it were printed")
    return 0


# -- plot ---------------------------------------------------------------------------------------------------


def plot(args: argparse.Namespace) -> int:
    from twiplab.log.inspect import TopicReader

    start, end = check_window(args)
    if args.output:
        out = output_path(args.output, force=args.force, inputs=[args.log])
        if out.suffix.lower() not in (".png", ".pdf", ".svg"):
            raise TwiplabError(f"{out}: the figure must be .png, .pdf or .svg")
    else:
        out = None
    wanted: dict[str, list[str]] = {}
    for item in args.series:
        topic, sep, fieldname = item.rpartition(".")
        if not sep or not topic.startswith("/") or not fieldname:
            raise TwiplabError(f"{item}: expected TOPIC.FIELD, e.g. /twip/state.pitch_rad")
        wanted.setdefault(topic, []).append(fieldname)
    import numpy as np

    series: list[tuple[str, Any, Any]] = []
    problems = []
    for topic, fields in wanted.items():
        with TopicReader(args.log, topic) as reader:
            ts: list[Any] = []
            cols: dict[str, list[Any]] = {f: [] for f in fields}
            for block in reader.blocks(fields, start, end):
                ts.append(block.t_s)
                for f in fields:
                    cols[f].append(np.asarray(block.columns[f], dtype=np.float64))
            if reader.problem:
                problems.append(reader.problem)
        t = np.concatenate(ts) if ts else np.zeros(0)
        for f in fields:
            series.append((f"{topic}.{f}", t, np.concatenate(cols[f]) if cols[f] else np.zeros(0)))
    import matplotlib

    show = out is None and _display()
    if not show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5), layout="constrained")
    for label, t, v in series:
        ax.plot(t, v, label=label, linewidth=0.9)
    ax.set_xlabel("experiment time t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(Path(args.log).name)
    if show:
        plt.show()
        print(f"{args.log}: {', '.join(s[0] for s in series)} shown")
    else:
        if out is None:
            out = derived_path(args.log, ".plot.png")
        fig.savefig(out, dpi=120)
        print(f"{out}: {', '.join(f'{s[0]} ({len(s[1])} samples)' for s in series)}")
    plt.close(fig)
    if problems:
        raise LogFormatError(f"{args.log}: {problems[0]}; the figure holds what precedes it")
    return 0


def _display() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform == "darwin"


# -- run ----------------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    verb = args.log_command
    if verb == "recover":
        from twiplab.log.recover import recover_log

        src = Path(args.log)
        dst = (
            output_path(args.output, force=args.force, inputs=[src])
            if args.output
            else derived_path(src, ".recovered.mcap")
        )
        r = recover_log(src, dst)
        print(
            f"{dst}: {r.messages} messages recovered, up to t = {r.last_t_s:.3f} s "
            f"({src}: {r.problem or 'the file was complete'})"
        )
        if r.damage:  # data lost beyond the cut: say which parts, exit 2
            raise LogFormatError(
                f"{src}: {len(r.damage)} damaged part(s) skipped: {'; '.join(map(str, r.damage))}"
            )
        return 0
    if verb == "info":
        from twiplab.log.inspect import format_info, info_json, log_info

        info = log_info(args.log, verify=args.verify)
        if args.json:
            print(json.dumps(info_json(info), ensure_ascii=False, default=str))
        else:
            print(format_info(info))
        if info.damaged:  # which parts: the one reader's checks (CRC per chunk) name them
            from twiplab.log import read_log

            why = info.problem if info.verified else None
            why = why or read_log(args.log, need_messages=False).what_is_wrong() or info.problem or "damaged"
            raise LogFormatError(why if why.startswith(str(args.log)) else f"{args.log}: {why}")
        if not info.complete or info.problem:  # what could be read is shown; the file itself is bad input
            raise LogFormatError(f"{args.log}: {info.problem}")
        return 0
    if verb == "cat":
        return cat(args, sys.stdout)
    if verb == "plot":
        return plot(args)
    from twiplab.log import edit

    if verb == "trim":
        start, end = check_window(args)
        dst = output_path(args.output, force=args.force, inputs=[args.log])
        res = edit.trim(args.log, dst, start_s=start, end_s=end, topics=args.topics)
    else:
        dst = output_path(args.output, force=args.force, inputs=args.logs)
        res = edit.merge(args.logs, dst)
    span = "" if res.start_ns is None else f" spanning {((res.end_ns or 0) - res.start_ns) * 1e-9:.3f} s"
    print(f"{res.output}: {res.messages} messages on {len(res.topics)} topics{span}")
    return 0
