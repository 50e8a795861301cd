"""A text summary of a py-spy profile of the lockstep loop: the top frames, by self and by total time.

Record the loop (5 s of paper_sil at 1 kHz, in-process board, MCAP on, written as ``twiplab run`` writes
it: by a process of its own, which py-spy does not sample; ``--runs`` repeats it) and summarise:

    py-spy record -r 1000 -f raw -o lockstep.txt -- python benchmarks/flame_summary.py --run --runs 5
    python benchmarks/flame_summary.py lockstep.txt [--top 25]

(``--no-sink``: the loop without any log, the part benchmarks/bench_tick.py times.)

(``-o lockstep.svg`` without ``-f raw`` gives the flame graph itself.) Only samples inside
``Daemon.run`` count, and none inside an import (the first run's start-up), so the shares are of the loop.
"""

from __future__ import annotations

import argparse
import collections
import io
import os
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def run_loop(runs: int, sink: bool = True) -> None:
    import tempfile

    from twiplab.config import load_experiment
    from twiplab.daemon import Daemon
    from twiplab.log.writer import LogWriter
    from twiplab.session import open_link

    try:  # as twiplab run logs: the writer in a process of its own (py-spy samples this process only)
        from twiplab.log.process import ProcessSink

        def make_log(path: Path, epoch_ns: int) -> Any:
            return ProcessSink(path, epoch_ns=epoch_ns, background=True)

    except ImportError:  # a tree before it: the writer in the loop's process
        make_log = LogWriter  # type: ignore[assignment]

    exp = load_experiment(ROOT / "experiments" / "paper_sil.yaml")
    with tempfile.TemporaryDirectory() as d:
        for i in range(runs):
            link, truth, _ = open_link(exp)
            t0 = time.perf_counter()
            if sink:
                log = make_log(Path(d) / f"ls{i}.mcap", epoch_ns=0)
                Daemon(exp, link, [log], truth=truth, out=io.StringIO()).run()
                log.close()
            else:  # the tick without its log (benchmarks/bench_tick.py times this)
                Daemon(exp, link, [], truth=truth, out=io.StringIO()).run()
            print(f"run {i}: {time.perf_counter() - t0:.3f} s")


def _frame(text: str) -> str:
    name, _, where = text.partition(" (")
    path = where.split(":")[0]
    for marker in ("/twiplab/", "/site-packages/"):
        if marker in path:
            path = path.split(marker, 1)[1]
            break
    return f"{name} ({path})" if where else name


def summarise(path: Path, top: int) -> str:
    own: collections.Counter[str] = collections.Counter()
    total: collections.Counter[str] = collections.Counter()
    samples = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        frames = stack.split(";")
        names = [f.split(" (")[0] for f in frames]
        if "Daemon.run" not in names or any("_find_and_load" in n for n in names):
            continue
        n = int(count)
        samples += n
        frames = [_frame(f) for f in frames[names.index("Daemon.run") :]]
        own[frames[-1]] += n
        for f in set(frames):
            total[f] += n
    lines = [f"{samples} samples inside Daemon.run", "", "self time:"]
    lines += [f"  {100 * n / samples:5.1f} %  {f}" for f, n in own.most_common(top)]
    lines += ["", "total time (the frame and what it calls):"]
    lines += [f"  {100 * n / samples:5.1f} %  {f}" for f, n in total.most_common(top)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("raw", nargs="?", type=Path, help="a py-spy `-f raw` (collapsed stacks) file")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--run", action="store_true", help="run the lockstep loop (to be recorded by py-spy)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--no-sink", action="store_true", help="with --run: no log at all (the tick alone)")
    args = ap.parse_args()
    if args.run:
        # py-spy samples Python frames only: the loop runs from source, never the compiled tick modules
        # (the same code: setup.py, twiplab/_compiled.py)
        os.environ["TWIPLAB_PURE_PYTHON"] = "1"
        run_loop(args.runs, sink=not args.no_sink)
    elif args.raw is not None:
        print(summarise(args.raw, args.top))
    else:
        ap.error("give a py-spy raw file, or --run")


if __name__ == "__main__":
    main()
