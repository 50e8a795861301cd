"""``twiplab export run.mcap --csv out.csv``: the state table, or any logged topics as CSV / Parquet.

Export a log to CSV or Parquet, in one of two forms:

* without ``--topics``: one row per ``/twip/state`` sample (t, psi, psi_dot, theta, theta_dot, u, sigma), to
  the file given to ``--csv`` and/or ``--parquet``;
* with ``--topics``: ``--csv`` / ``--parquet`` name a *directory* (created), with one file per topic,
  ``<topic>.csv`` / ``<topic>.parquet`` where the topic's slashes become dots (``/twip/state`` →
  ``twip.state.csv``). Each file has ``log_time_ns`` (the MCAP log time, ns of experiment time) and then
  every field of the topic in the record's order, one row per message. Parquet keeps the logged types
  (float64, int32, uint16, bool, string, binary); CSV writes floats in shortest round-trip form, booleans
  as true/false and bytes as hex.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from twiplab.commands import add_force_option, add_window_options, check_window
from twiplab.errors import LogFormatError, TwiplabError
from twiplab.log import Log, TopicData
from twiplab.log.paths import output_dir, output_path
from twiplab.log.tables import state_table

STATE_COLUMNS = (
    ("t", "s"),
    ("psi", "rad"),
    ("psi_dot", "rad/s"),
    ("theta", "rad"),
    ("theta_dot", "rad/s"),
    ("u", "N·m"),
    ("sigma", ""),
)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "export",
        help="export a log to CSV / Parquet: the state table, or any topics (one file per topic)",
        description=__doc__.split("\n", 2)[2] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="MCAP log")
    p.add_argument(
        "--csv",
        metavar="PATH",
        help="CSV output: a file (state table: t, psi, psi_dot, theta, theta_dot, u, sigma), or with "
        "--topics a directory holding <topic>.csv per topic",
    )
    p.add_argument(
        "--parquet",
        metavar="PATH",
        help="Parquet output: a file (the state table), or with --topics a directory of <topic>.parquet",
    )
    p.add_argument(
        "--topics",
        action="append",
        metavar="LIST",
        help="topics to export, comma-separated names or globs, repeatable: e.g. '/twip/*', "
        "'/wire/telemetry,/link/stats', or 'all' (every topic that decodes)",
    )
    add_window_options(p)
    add_force_option(p)
    return p


# -- the state table --------------------------------------------------------------------------------------


def _write_state_csv(out: Path, cols: dict[str, np.ndarray]) -> None:
    n = len(cols["t"])
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([name for name, _ in STATE_COLUMNS])
        arrays = [np.asarray(cols[name], dtype=np.float64).tolist() for name, _ in STATE_COLUMNS]
        for i in range(n):
            w.writerow([repr(a[i]) for a in arrays])


# -- any topic ---------------------------------------------------------------------------------------------


def topic_file_stem(topic: str) -> str:
    """``/twip/state`` → ``twip.state`` (anything but letters, digits, ``_ - .`` becomes ``_``)."""
    stem = ".".join(p for p in topic.split("/") if p) or "root"
    return re.sub(r"[^A-Za-z0-9_.-]", "_", stem)


def select_topics(log: Log, patterns: list[str]) -> list[str]:
    have = sorted(log.topics)
    wanted: list[str] = []
    unmatched = []
    for item in patterns:
        for pat in (p.strip() for p in item.split(",")):
            if not pat:
                continue
            hits = have if pat in ("all", "*") else [t for t in have if fnmatch.fnmatchcase(t, pat)]
            if not hits:
                unmatched.append(pat)
            wanted.extend(h for h in hits if h not in wanted)
    if unmatched and not wanted:
        topics = ", ".join(have) or "none"
        raise LogFormatError(f"{log.path}: --topics {', '.join(unmatched)}: no such topic (topics: {topics})")
    for pat in unmatched:
        print(f"warning: --topics {pat}: matches no topic of {log.path}", file=sys.stderr)
    return wanted


def topic_table(data: TopicData) -> Any:
    """A ``pyarrow.Table``: ``log_time_ns`` then every field, with the logged types."""
    import pyarrow as pa

    arrays = {"log_time_ns": pa.array(np.asarray(data.log_time_ns, dtype=np.int64))}
    for name, values in data.columns.items():
        key = name if name != "log_time_ns" else "field_log_time_ns"
        arr = np.asarray(values)
        if arr.dtype.kind == "O":
            arrays[key] = pa.array(list(arr))
        else:
            arrays[key] = pa.array(arr)
    return pa.table(arrays)


def _csv_ready(table: Any) -> Any:
    import pyarrow as pa

    for i, f in enumerate(table.schema):
        if pa.types.is_binary(f.type) or pa.types.is_large_binary(f.type):
            col = pa.array([None if v is None else v.hex() for v in table.column(i).to_pylist()], pa.string())
            table = table.set_column(i, f.name, col)
    return table


def export_topics(
    log: Log, topics: list[str], csv_dir: Path | None, parquet_dir: Path | None, *, force: bool = False
) -> list[Path]:
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    written: list[Path] = []
    for d, ext in ((csv_dir, ".csv"), (parquet_dir, ".parquet")):
        if d is not None:
            if d.exists() and not d.is_dir():
                raise TwiplabError(f"{d}: exists and is not a directory (with --topics, give a directory)")
            output_dir(d, [topic_file_stem(t) + ext for t in topics], force=force, inputs=[log.path])
    for d in (csv_dir, parquet_dir):
        if d is not None:
            d.mkdir(parents=True, exist_ok=True)
    for topic in topics:
        table = topic_table(log.topics[topic])
        stem = topic_file_stem(topic)
        if csv_dir is not None:
            p = csv_dir / f"{stem}.csv"
            pacsv.write_csv(_csv_ready(table), p)
            written.append(p)
        if parquet_dir is not None:
            p = parquet_dir / f"{stem}.parquet"
            pq.write_table(table, p)
            written.append(p)
        print(f"{topic}: {table.num_rows} rows, {table.num_columns} columns")
    return written


def run(args: argparse.Namespace) -> int:
    from twiplab.log import read_log, what_is_wrong
    from twiplab.report import time_window

    window = check_window(args)

    if not args.csv and not args.parquet:
        raise TwiplabError("export: give --csv PATH and/or --parquet PATH")
    if args.topics:
        log = time_window(read_log(args.log), *window)
        topics = select_topics(log, args.topics)
        written = export_topics(
            log,
            topics,
            Path(args.csv) if args.csv else None,
            Path(args.parquet) if args.parquet else None,
            force=args.force,
        )
        where = ", ".join(sorted({str(p.parent) for p in written}))
        print(f"{len(written)} files in {where}")
        _bad_input(args.log, what_is_wrong(log, topics), f"{where} holds what could be read")
        return 0
    csv_out = output_path(args.csv, force=args.force, inputs=[args.log]) if args.csv else None
    pq_out = output_path(args.parquet, force=args.force, inputs=[args.log]) if args.parquet else None
    wanted = ["/twip/state", "/twip/control"]
    log = time_window(read_log(args.log, topics=wanted), *window)
    if "/twip/state" not in log.topics or len(log.topics["/twip/state"]) == 0:
        raise LogFormatError(f"{args.log}: no /twip/state samples to export (use --topics for other topics)")
    cols = state_table(log)
    n = len(cols["t"])
    if csv_out is not None:
        _write_state_csv(csv_out, cols)
        print(f"{csv_out}: {n} rows")
    if pq_out is not None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(
            pa.table({name: np.asarray(cols[name], dtype=np.float64) for name, _ in STATE_COLUMNS}), pq_out
        )
        print(f"{pq_out}: {n} rows")
    outs = " and ".join(str(p) for p in (csv_out, pq_out) if p is not None)
    _bad_input(args.log, what_is_wrong(log, wanted), f"{outs} hold{'s' if ' and ' not in outs else ''} "
               f"the {n} rows read")  # fmt: skip
    return 0


def _bad_input(log_path: str, problem: str | None, written: str) -> None:
    """After writing what could be read: the file's problem as one line, exit code 2."""
    if problem:
        raise LogFormatError(f"{log_path}: {problem}; {written}")
