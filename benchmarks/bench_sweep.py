"""Speed of ``twiplab sweep``: 1000 runs × 5 s at 1 kHz (RK4) of paper_sim_nominal's closed loop.

Printed side by side, measured in the same run:

* ``twiplab sim``'s simulator per run, in a loop (the peer);
* the batch simulator at 1, 10, 100 and 1000 runs in one process (how the cost per run scales);
* the whole sweep (1000 runs, initial pitch × torque limit) on the local process pool and on a Dask
  LocalCluster with as many workers: target < 30 s on a 2-core machine (aim < 10 s), Dask overhead ≤ 20 %;
* memory: the peak RSS of the sweeping process and of its workers for 250 and 1000 runs (flat: the rows
  stream to Parquet chunk by chunk).

    python benchmarks/bench_sweep.py [--runs 1000] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from twiplab.config import load_experiment
from twiplab.control.factory import make_controller
from twiplab.sim import simulate
from twiplab.sweep.batch import Run, simulate_batch
from twiplab.sweep.run import run_sweep
from twiplab.sweep.spec import load_sweep

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = ROOT / "experiments" / "paper_sim_nominal.yaml"


def sweep_file(d: Path, runs: int, duration_s: float) -> Path:
    n_pitch = max(1, runs // 4)
    path = d / f"bench_{runs}.yaml"
    path.write_text(
        f"""name: bench_{runs}
base: {NOMINAL}
axes:
  - key: plant.x0[2]
    range: {{start: 0.05, stop: 1.4, num: {n_pitch}}}
  - key: plant.torque_limit_Nm
    values: [null, 1.0, 0.6, 0.4]
  - key: simulation.duration_s
    values: [{duration_s}]
chunk_runs: {max(1, runs // 4)}
""",
        encoding="utf-8",
    )
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    base = load_experiment(NOMINAL)
    pitches = [0.05 + 1.35 * i / 9 for i in range(10)]

    t0 = time.perf_counter()
    for th in pitches[:5]:
        e = load_experiment(NOMINAL, [f"plant.x0=[0.02, 0, {th}, 0]"])
        simulate(e, make_controller(e))
    per_sim = (time.perf_counter() - t0) / 5
    print(f"twiplab sim, one run at a time : {per_sim * 1e3:8.1f} ms per run (5 s at 1 kHz)")

    for n in (1, 10, 100, 1000):
        exps = [
            load_experiment(NOMINAL, [f"plant.x0=[0.02, 0, {pitches[i % 10]}, 0]"]) for i in range(min(n, 10))
        ]
        runs = [Run(exps[i % len(exps)], make_controller(exps[i % len(exps)])) for i in range(n)]
        t0 = time.perf_counter()
        simulate_batch(runs)
        dt = time.perf_counter() - t0
        print(f"batch of {n:5d} runs, 1 process  : {dt:7.2f} s, {dt / n * 1e3:8.1f} ms per run "
              f"({per_sim / (dt / n):5.1f}× twiplab sim)")  # fmt: skip
    del base

    with tempfile.TemporaryDirectory() as d, open(os.devnull, "w") as quiet:
        spec = load_sweep(sweep_file(Path(d), args.runs, 5.0))
        t0 = time.perf_counter()
        run_sweep(spec, Path(d) / "local", workers=args.workers, progress=quiet)
        t_local = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_sweep(spec, Path(d) / "dask", workers=args.workers, cluster="local", progress=quiet)
        t_dask = time.perf_counter() - t0
        print(f"sweep of {len(spec.points)} runs × 5 s, {args.workers} local processes: {t_local:6.1f} s "
              f"(target < 30 s: {'met' if t_local < 30 else 'MISSED'}; aim < 10 s: "
              f"{'met' if t_local < 10 else 'not met'})")  # fmt: skip
        overhead = t_dask / t_local - 1.0
        print(f"same sweep on a Dask LocalCluster ({args.workers} workers): {t_dask:6.1f} s, overhead "
              f"{overhead * 100:+.0f} % (limit 20 %: {'met' if overhead <= 0.2 else 'MISSED'})")  # fmt: skip
        for n in (250, 1000):
            s = load_sweep(sweep_file(Path(d), n, 0.5))
            run_sweep(s, Path(d) / f"mem{n}", workers=args.workers, progress=quiet)
            me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
            print(
                f"memory after a sweep of {n:5d} runs: this process {me:6.0f} MB peak, "
                f"workers {kids:6.0f} MB peak"
            )


if __name__ == "__main__":
    main()
