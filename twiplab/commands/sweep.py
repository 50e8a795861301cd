"""``twiplab sweep SWEEP.yaml -o DIR`` and ``twiplab sweep report DIR``: robustness maps of the design.

* ``twiplab sweep SWEEP.yaml -o DIR``: every run of the sweep (``experiments/sweep_*.yaml``) by the batch
  simulator, on all local cores (``--workers``) or a Dask cluster (``--cluster local`` for a LocalCluster,
  ``--cluster tcp://scheduler:8786`` for a running one; dask-jobqueue gives one on SLURM/PBS). One row per
  run in DIR/results.parquet. Interrupted, it continues where it stopped when run again. ``--logs N``:
  full MCAP logs of N runs (the balanced run closest to falling, the earliest fall, random ones) for
  ``twiplab view`` and ``twiplab report``.
* ``twiplab sweep report DIR``: heat maps of the balanced fraction over two axes, the critical value along
  one axis, the controllers side by side (PNG and PDF) and DIR/summary.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from twiplab.errors import TwiplabError


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "sweep",
        help="robustness sweep: many closed loops at once, a Parquet table and robustness maps",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("target", help="sweep YAML file, or `report`")
    p.add_argument("directory", nargs="?", help="report: the sweep directory")
    p.add_argument("-o", "--output", metavar="DIR", help="the sweep directory (results, logs)")
    p.add_argument(
        "--workers", type=int, metavar="N", help="local processes / LocalCluster workers (default: cores)"
    )
    p.add_argument("--cluster", metavar="ADDRESS", help="`local` (a Dask LocalCluster) or tcp://host:port")
    p.add_argument("--logs", type=int, default=0, metavar="N", help="write full MCAP logs of N runs")
    p.add_argument("--force", action="store_true", help="replace the results of another sweep in DIR")
    p.add_argument("-x", "--x-axis", metavar="KEY", help="report: the heat map's x axis (default: the first)")
    p.add_argument(
        "-y", "--y-axis", metavar="KEY", help="report: the heat map's y axis (default: the second)"
    )
    return p


def run(args: argparse.Namespace) -> int:
    if args.target == "report":
        from twiplab.sweep.report import write_sweep_report

        if not args.directory:
            raise TwiplabError("sweep report: give the sweep DIR")
        files = write_sweep_report(Path(args.directory), x_axis=args.x_axis, y_axis=args.y_axis)
        for f in files:
            print(f)
        return 0
    if args.directory:
        raise TwiplabError(f"sweep: unexpected argument {args.directory!r} (the directory goes after -o)")
    if not args.output:
        raise TwiplabError("sweep: give the output directory with -o DIR")
    if args.workers is not None and args.workers < 1:
        raise TwiplabError(f"--workers {args.workers}: must be at least 1")
    if args.logs < 0:
        raise TwiplabError(f"--logs {args.logs}: must be 0 or more")
    if args.cluster is not None and args.cluster != "local" and "://" not in args.cluster:
        raise TwiplabError(
            f"--cluster {args.cluster}: expected `local` or an address such as tcp://host:8786"
        )
    from twiplab.sweep.run import choose_logged_runs, read_results, run_sweep, write_logs
    from twiplab.sweep.spec import load_sweep

    sweep = load_sweep(args.target)
    out = Path(args.output)
    t0 = time.perf_counter()
    results = run_sweep(sweep, out, workers=args.workers, cluster=args.cluster, force=args.force)
    elapsed = time.perf_counter() - t0
    table, _ = read_results(out)
    balanced = sum(bool(v) for v in table.column("balanced").to_pylist())
    where = f"Dask ({args.cluster})" if args.cluster else "local processes"
    print(f"{sweep.spec.name or sweep.source}: {table.num_rows} runs on {where} in {elapsed:.1f} s; "
          f"{balanced} balanced, {table.num_rows - balanced} not")  # fmt: skip
    stopped = [v for v in table.column("stopped_by").to_pylist() if v]
    if stopped:
        runs = f"{len(stopped)} run{'s' * (len(stopped) != 1)}"
        print(f"{runs} stopped early where an expression was undefined (column stopped_by; they count "
              f"as not balanced), the first: {stopped[0]}")  # fmt: skip
    print(f"results: {results}")
    if args.logs:
        for path in write_logs(sweep, out, choose_logged_runs(table, args.logs, sweep.spec.seed)):
            print(f"log: {path}")
    sys.stdout.flush()
    return 0
