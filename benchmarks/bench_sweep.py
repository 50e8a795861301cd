"""Speed of ``twiplab sweep``: 1000 runs × 5 s at 1 kHz (RK4) of paper_sim_nominal's closed loop.

Printed side by side, measured in the same run:

* the load average before and after (the machine may be shared: read the figures beside it);
* ``twiplab sim``'s simulator per run, in a loop (the peer);
* the batch simulator at 1, 10, 100 and 1000 runs in one process (how the cost per run scales), wall and
  CPU time;
* one chunk of the sweep computed in this process (a second peer: what one worker does per chunk);
* the whole sweep (1000 runs, initial pitch × torque limit) on the local process pool: target < 30 s on a
  2-core machine (aim < 10 s);
* the same sweep on Dask: ``--cluster local`` end to end (the LocalCluster's start and stop included), and
  on a LocalCluster that is already running (as ``--cluster tcp://…`` finds a cluster; its workers are
  fresh processes that import twiplab on their first task): the overhead over the local pool, limit 20 %;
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
from twiplab.sweep.run import chunks_of, compute_chunk, run_sweep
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


def load_average() -> str:
    return Path("/proc/loadavg").read_text().strip() if Path("/proc/loadavg").exists() else "n/a"


def children_cpu_s() -> float:
    """CPU time of the finished worker processes (the local pool's, once it has shut down)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def overhead(name: str, t: float, t_local: float) -> None:
    ratio = t / t_local - 1.0
    print(f"{name}: {t:6.1f} s, overhead over the local pool {ratio * 100:+.0f} % "
          f"(limit 20 %: {'met' if ratio <= 0.2 else 'MISSED'})")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    print(f"load average before: {load_average()}")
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
        t0, c0 = time.perf_counter(), time.process_time()
        simulate_batch(runs)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"batch of {n:5d} runs, 1 process  : {dt:7.2f} s ({cpu:6.2f} s CPU), "
              f"{dt / n * 1e3:8.1f} ms per run ({per_sim / (dt / n):5.1f}× twiplab sim)")  # fmt: skip

    with tempfile.TemporaryDirectory() as d, open(os.devnull, "w") as quiet:
        spec = load_sweep(sweep_file(Path(d), args.runs, 5.0))
        chunk = chunks_of(spec)[1]
        t0, c0 = time.perf_counter(), time.process_time()
        compute_chunk(spec, chunk.start, chunk.stop)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"one sweep chunk ({len(chunk)} runs) in this process: {dt:6.2f} s ({cpu:.2f} s CPU)")
        t0, c0 = time.perf_counter(), children_cpu_s()
        run_sweep(spec, Path(d) / "local", workers=args.workers, progress=quiet)
        t_local, cpu = time.perf_counter() - t0, children_cpu_s() - c0
        print(f"sweep of {len(spec.points)} runs × 5 s, {args.workers} local processes: {t_local:6.1f} s "
              f"({cpu:.1f} s CPU in the workers; target < 30 s: {'met' if t_local < 30 else 'MISSED'}; "
              f"aim < 10 s: {'met' if t_local < 10 else 'not met'})")  # fmt: skip
        t0 = time.perf_counter()
        run_sweep(spec, Path(d) / "dask", workers=args.workers, cluster="local", progress=quiet)
        overhead(f"same sweep, --cluster local ({args.workers} workers, start and stop included)",
                 time.perf_counter() - t0, t_local)  # fmt: skip
        from distributed import LocalCluster

        t0 = time.perf_counter()
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:  # fmt: skip
            t_start = time.perf_counter() - t0
            t0 = time.perf_counter()
            run_sweep(spec, Path(d) / "running", cluster=cluster.scheduler_address, progress=quiet)
            t_running = time.perf_counter() - t0
            t0 = time.perf_counter()
        t_stop = time.perf_counter() - t0
        overhead(f"same sweep on a running LocalCluster ({args.workers} workers)", t_running, t_local)
        print(f"  (starting that LocalCluster took {t_start:.1f} s, stopping it {t_stop:.1f} s)")
        for n in (250, 1000):
            s = load_sweep(sweep_file(Path(d), n, 0.5))
            run_sweep(s, Path(d) / f"mem{n}", workers=args.workers, progress=quiet)
            me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
            print(
                f"memory after a sweep of {n:5d} runs: this process {me:6.0f} MB peak, "
                f"workers {kids:6.0f} MB peak"
            )
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
