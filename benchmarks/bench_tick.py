"""Speed of the lockstep tick without a log: ``twiplab run``'s loop of paper_sil.yaml with no sink.

The whole tick but the log: the in-process simulated STM32 (plant, sensors, safety), the framed protocol
both ways over the in-process pipe, the host's estimator and SMC, the daemon's glue. The target of issue 15
for this part is 25× real time (≤ 40 µs a tick) with no sink, so that the log's hand-off fits in a
50 µs tick (20×).

Prints, for this tree and for a peer tree (``--peer``, e.g. a worktree of main: the same harness, the same
run, alternated so that the machine's load falls on both alike), the best of ``--repeat`` runs in one
process, µs a tick, the real-time factor, and the ratio.

    python benchmarks/bench_tick.py [--peer PATH] [--repeat 5] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# What each tree runs: the loop with no sink, ``repeat`` times in one process; the best time is printed.
_HARNESS = """
import gc, io, json, sys, time
from pathlib import Path
from twiplab.config import load_experiment
from twiplab.daemon import Daemon
from twiplab.session import open_link
exp = load_experiment(Path(sys.argv[1]))
times, ticks = [], 0
for _ in range(int(sys.argv[2])):
    link, truth, _ = open_link(exp)
    daemon = Daemon(exp, link, [], truth=truth, out=io.StringIO())
    gc.collect()
    t0 = time.perf_counter()
    daemon.run()
    times.append(time.perf_counter() - t0)
    ticks = daemon.telemetry_count
print(json.dumps({"best_s": min(times), "ticks": ticks, "duration_s": exp.run.duration_s}))
"""


def measure(tree: Path, repeat: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    experiment = tree / "experiments" / "paper_sil.yaml"
    out = subprocess.run(
        [sys.executable, "-c", _HARNESS, str(experiment), str(repeat)],
        env=env,
        cwd=tree,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    result: dict[str, float] = json.loads(out.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer", type=Path, help="another tree to measure alike (e.g. a worktree of main)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per process (the best is taken)")
    ap.add_argument("--rounds", type=int, default=3, help="processes per tree, alternated")
    args = ap.parse_args()
    trees = {"this tree": ROOT}
    if args.peer is not None:
        trees[f"peer {args.peer}"] = args.peer.resolve()
    best: dict[str, dict[str, float]] = {}
    for _ in range(args.rounds):
        for name, tree in trees.items():
            r = measure(tree, args.repeat)
            if name not in best or r["best_s"] < best[name]["best_s"]:
                best[name] = r
    print(f"lockstep paper_sil, no sink: best of {args.rounds}×{args.repeat} runs per tree")
    for name, r in best.items():
        per_tick_us = r["best_s"] / r["ticks"] * 1e6
        print(
            f"  {name:40s} {r['best_s']:.3f} s for {r['ticks']:.0f} ticks  {per_tick_us:5.1f} µs/tick  "
            f"{r['duration_s'] / r['best_s']:5.1f}× real time"
        )
    if len(best) == 2:
        (_, ra), (b, rb) = best.items()
        print(f"  ratio {b} / this tree: {rb['best_s'] / ra['best_s']:.2f}")


if __name__ == "__main__":
    main()
