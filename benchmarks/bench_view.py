"""Speed of the view (prints figures; not a test).

1. ``twiplab view LOG --save OUT.rrd`` of a 10-minute 1 kHz simulation log (made once with
   ``twiplab sim experiments/paper_sim.yaml --set simulation.duration_s=600``); targets <= 5 s wall and
   <= 400 MB peak RSS. Peer in the same run: ``rerun mcap convert`` of the same log; with ``--before DIR``
   also the ``twiplab view`` of another source tree (before/after). Each is its own process (wall, CPU,
   peak RSS from ``os.wait4``), alternated ``--repeat`` times; the best run of each is printed.
2. Live view at 1 kHz: the rows of a device run (``twiplab run experiments/paper_sil.yaml``: every topic the
   daemon writes, ~9 rows a tick) fed one at a time through ``RerunSink.write``, as the daemon does:
   CPU of the control process per row and per 1 ms tick (the packer thread included, measured with
   ``time.process_time``) against the same loop with the view off; the worker process's CPU reported
   separately (it runs on another core). Then a paced 1 kHz loop for a few seconds with and without the
   sink: how late each tick starts (p50 / p99 / max), i.e. whether the loop's timing holds.
3. The daemon itself at 1 kHz in real time, against ``twiplab simdevice --pty --clock realtime`` in another
   process (so this process holds only what runs on the host): the CPU of the control process (loop, log
   writer thread, view packer thread; the Rerun worker is a process of its own) and the loop latency the
   daemon reports (p50 / p99 / max, Telemetry received to Command sent), view off against view save.

    python benchmarks/bench_view.py [--minutes 10] [--repeat 2] [--before DIR] [--live-seconds 5]
        [--daemon-seconds 5] [--workdir DIR] [--skip-file] [--skip-live] [--skip-daemon]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "twiplab", *args], capture_output=True, text=True, check=False
    )


def measured(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> tuple[float, float, float, str]:
    """(wall s, CPU s (user + system), peak RSS MB, output) of one run of ``cmd`` as its own process."""
    with tempfile.TemporaryFile("w+") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
        _, status, usage = os.wait4(proc.pid, 0)  # this process's own rusage, not all children's
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        text = out.read()
    if proc.returncode:
        sys.exit(f"{' '.join(cmd)}: exit {proc.returncode}\n{text}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, text


def bench_file(workdir: Path, minutes: float, repeat: int, before: Path | None) -> None:
    """``twiplab view LOG --save`` against its peer ``rerun mcap convert LOG`` (and the ``--before`` tree's
    ``twiplab view``), alternated ``repeat`` times in this run; best wall time and peak RSS of each."""
    log = workdir / f"sim_{minutes:g}min.mcap"
    if not log.exists():
        print(f"making {log} ({minutes:g} min at 1 kHz) ...", flush=True)
        r = sh("sim", str(ROOT / "experiments/paper_sim.yaml"), "-o", str(log),
               "--set", f"simulation.duration_s={minutes * 60:g}")  # fmt: skip
        if r.returncode:
            sys.exit(r.stderr)
    rerun = shutil.which("rerun")
    view = [sys.executable, "-m", "twiplab", "view", str(log), "--force", "--save"]
    runs: dict[str, tuple[list[str], dict[str, str] | None]] = {
        "twiplab view --save": ([*view, str(workdir / "view.rrd")], {**os.environ, "PYTHONPATH": str(ROOT)}),
    }
    if before is not None:
        runs["twiplab view --save (--before tree)"] = (
            [*view, str(workdir / "before.rrd")],
            {**os.environ, "PYTHONPATH": str(before)},
        )
    if rerun is not None:
        runs["peer: rerun mcap convert"] = (
            [rerun, "mcap", "convert", str(log), "-o", str(workdir / "peer.rrd")],
            None,
        )
    results: dict[str, list[tuple[float, float, float]]] = {name: [] for name in runs}
    for _ in range(repeat):
        for name, (cmd, env) in runs.items():  # alternated: a change of machine load affects all alike
            wall, cpu, rss, _ = measured(cmd, workdir, env)
            results[name].append((wall, cpu, rss))
            for out in workdir.glob("*.rrd"):
                out.unlink()  # hundreds of MB: their write-back would disturb the timing of what follows
            os.sync()  # (and what was under write-back already: it cost the next run seconds of system time)
    size_in = log.stat().st_size / 1e6
    print(f"$ twiplab view {log.name} --save view.rrd   ({minutes:g} min of 1 kHz log, {size_in:.0f} MB)")
    best = {name: min(r, key=lambda x: x[0]) for name, r in results.items()}
    for name, (wall, cpu, rss) in best.items():
        print(f"  {name:<38} best of {repeat}: {wall:6.2f} s wall, {cpu:6.2f} s CPU, peak RSS {rss:6.0f} MB")
    wall, cpu, rss = best["twiplab view --save"]
    met = {True: "met", False: "NOT met"}
    print(f"  targets: <= 5 s wall: {met[wall <= 5]}; <= 400 MB peak RSS: {met[rss <= 400]}")
    peer = best.get("peer: rerun mcap convert")
    if peer is not None:
        print(f"  twiplab / rerun mcap convert: wall {wall / peer[0]:.2f}x, CPU {cpu / peer[1]:.2f}x, "
              f"RSS {rss / peer[2]:.2f}x")  # fmt: skip
    old = best.get("twiplab view --save (--before tree)")
    if old is not None:
        print(f"  before -> after: wall {old[0]:.2f} -> {wall:.2f} s, CPU {old[1]:.2f} -> {cpu:.2f} s, "
              f"RSS {old[2]:.0f} -> {rss:.0f} MB")  # fmt: skip


def device_rows(workdir: Path) -> list[tuple]:
    """(spec, t_ns, values) of a simulated-device run, in time order (what the daemon writes)."""
    from twiplab.log import read_log
    from twiplab.log.catalog import all_specs

    log = workdir / "sil.mcap"
    if not log.exists():
        r = sh("run", str(ROOT / "experiments/paper_sil.yaml"), "-o", str(log))
        if r.returncode:
            sys.exit(r.stderr)
    data = read_log(log)
    specs = {s.topic: s for s in all_specs()}
    rows = []
    for topic, td in data.topics.items():
        spec = specs.get(topic)
        if spec is None:
            continue
        cols = [td.columns[f.name] for f in spec.fields]
        for i, t in enumerate(td.log_time_ns.tolist()):
            rows.append((t, spec, tuple(c[i].item() if hasattr(c[i], "item") else c[i] for c in cols)))
    rows.sort(key=lambda r: r[0])
    return [(s, t, v) for t, s, v in rows]


def bench_live(workdir: Path, seconds: float) -> None:
    from twiplab.view.live import RerunSink
    from twiplab.view.stream import Target

    rows = device_rows(workdir)
    ticks = max(1, int(rows[-1][1] // 1_000_000) + 1)
    per_tick = len(rows) / ticks
    print(f"\nlive view: {len(rows)} rows of a device run ({per_tick:.1f} rows per 1 ms tick, "
          f"{len({r[0].topic for r in rows})} topics)")  # fmt: skip

    class Off:
        def write(self, spec, t_ns, values, sequence=0):
            pass

    def feed(sink) -> float:
        c0 = time.process_time()
        w = sink.write
        for spec, t, values in rows:
            w(spec, t, values, 0)
        return time.process_time() - c0

    off = min(feed(Off()) for _ in range(3))
    child0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    sink = RerunSink(Target(mode="save", rrd_path=workdir / "live.rrd"), "bench", rate_hz=50.0)
    c0 = time.process_time()
    w0 = time.perf_counter()
    # Feed at the pace of the log's own clock compressed 1:1 would take the run's duration; the CPU cost
    # per row does not depend on the pace, so feed as fast as possible but let the packer run as it would.
    on_feed = feed(sink)
    sink.close()
    on_total = time.process_time() - c0
    wall = time.perf_counter() - w0
    child1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker_cpu = (child1.ru_utime + child1.ru_stime) - (child0.ru_utime + child0.ru_stime)
    n = len(rows)
    extra_row = (on_total - off) / n * 1e6
    print(f"  off:  {off / n * 1e6:.3f} µs/row")
    print(
        f"  view: write() calls {on_feed / n * 1e6:.3f} µs/row; with the packer thread "
        f"{on_total / n * 1e6:.3f} µs/row (control process CPU, {wall:.2f} s wall incl. worker finishing)"
    )
    print(
        f"  cost of the view in the control process: {extra_row:.2f} µs/row = "
        f"{extra_row * per_tick:.1f} µs per 1 ms tick = {extra_row * per_tick / 10:.2f} % of a tick"
    )
    print(
        f"  worker process (own core, Rerun encoding + .rrd): {worker_cpu:.2f} s CPU for {ticks / 1000:.1f} s"
        f" of data = {worker_cpu / (ticks / 1000) * 100:.1f} % of a core at 1 kHz"
    )
    print(f"  rows dropped: {sink.dropped_rows + sink.shed_rows}")

    # Paced loop: does a 1 kHz loop keep its timing with the sink on?
    def paced(sink_or_none, secs: float) -> np.ndarray:
        period = 1e-3
        lateness = []
        k = 0
        start = time.perf_counter()
        i = 0
        while k < secs * 1000:
            due = start + k * period
            while (now := time.perf_counter()) < due:
                if due - now > 2e-4:
                    time.sleep(1e-4)
            lateness.append(now - due)
            if sink_or_none is not None:
                for _ in range(int(round(per_tick))):
                    spec, t, values = rows[i % n]
                    sink_or_none.write(spec, t + (i // n) * rows[-1][1], values, 0)
                    i += 1
            k += 1
        return np.array(lateness) * 1e6

    base = paced(None, seconds)
    sink = RerunSink(Target(mode="save", rrd_path=workdir / "live_paced.rrd"), "bench-paced", rate_hz=50.0)
    with_view = paced(sink, seconds)
    sink.close()
    for name, lat in (("view off", base), ("view on ", with_view)):
        print(
            f"  paced 1 kHz loop, {name}: tick start late by p50 {np.median(lat):.0f} µs, "
            f"p99 {np.percentile(lat, 99):.0f} µs, max {lat.max():.0f} µs"
        )


def _simdevice() -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "twiplab", "simdevice", str(ROOT / "experiments/paper_sil.yaml"), "--pty",
         "--clock", "realtime"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    line = proc.stdout.readline()  # "simdevice: serving on /dev/pts/N (realtime)"
    if not line.startswith("simdevice: serving on "):
        sys.exit(line + proc.stderr.read())
    return proc, line.split(" serving on ")[1].split(" (")[0]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def bench_daemon(workdir: Path, seconds: float, repeats: int = 2) -> None:
    import io

    from twiplab.config import load_experiment
    from twiplab.control.factory import make_controller
    from twiplab.daemon import Daemon
    from twiplab.link import SerialLink
    from twiplab.log.process import ProcessSink
    from twiplab.transport import SerialTransport
    from twiplab.view.live import make_live_sink

    print(f"\ndaemon at 1 kHz, real time, {seconds:g} s against simdevice in another process:")
    # view mode → (control process CPU µs per tick, worker CPU s, simdevice share of a core, outcome) per run;
    # "save@10" is save with view.rate_hz = 10 instead of the default (rows shipped, and sent to Rerun, 10×/s)
    results: dict[str, list[tuple[float, float, float, Any]]] = {"off": [], "save": [], "save@10": []}
    for k in range(repeats):
        for key in results:  # alternated, so drifting machine load affects all alike
            mode, _, rate = key.partition("@")
            proc, path = _simdevice()
            try:
                sets = [
                    f"run.duration_s={seconds:g}",
                    "transport.kind=serial",
                    f"transport.serial.port={path}",
                ]
                exp = load_experiment(
                    ROOT / "experiments/paper_sil.yaml", sets + ([f"view.rate_hz={rate}"] if rate else [])
                )
                make_controller(exp)  # the design (and its imports) before the link opens, as `twiplab run`
                out = workdir / f"daemon_{mode}{rate}_{k}.mcap"
                log = ProcessSink(out)
                sinks = [log]
                live = make_live_sink(exp.view, out, mode=mode, experiment=exp)
                if live is not None:
                    sinks.append(live)
                link = SerialLink(SerialTransport(path, exp.transport.serial.baudrate))
                c0, w0 = time.process_time(), time.perf_counter()
                outcome = Daemon(exp, link, sinks, out=io.StringIO()).run()
                cpu, wall = time.process_time() - c0, time.perf_counter() - w0
                k0 = _children_cpu()
                if live is not None:
                    live.close()
                worker = _children_cpu() - k0
                log.close()
                link.close()
            finally:
                proc.terminate()
                proc.wait(10)
            device = _children_cpu() - k0 - worker
            ticks = max(outcome.summary.get("telemetry_received") or 0, 1)
            results[key].append((cpu / ticks * 1e6, worker, device / wall, outcome))
    for mode, runs in results.items():
        for per_tick, worker, device_share, outcome in runs:
            sm = outcome.summary
            end = "" if outcome.reason == "end" else f"; ENDED EARLY: {outcome.message}"
            print(
                f"  view {mode:7s}: control process {per_tick:4.0f} µs CPU per tick (Rerun worker "
                f"{worker:.2f} s CPU incl. start-up; simdevice {device_share * 100:3.0f} % of a core); "
                f"latency p50 {sm['latency_p50_us']:.0f} µs, p99 {sm['latency_p99_us']:.0f} µs, max "
                f"{sm['latency_max_us']:.0f} µs; {sm['telemetry_received']} ticks, "
                f"{sm['missing_samples']} missing samples, {sm['sequence_gaps']} sequence gaps{end}"
            )

    def median(key: str) -> float | None:  # over the runs that lasted (one ended early is another load)
        done = [r[0] for r in results[key] if r[3].reason == "end"]
        return float(np.median(done)) if done else None

    off = median("off")
    for key in ("save", "save@10"):
        on = median(key)
        if off is None or on is None:
            print(f"  control process CPU per tick, view {key} / off: n/a (no complete run to compare)")
            continue
        verdict = "OK" if on <= 1.10 * off else "OVER"
        print(
            f"  control process CPU per tick, view {key} / off (medians of complete runs): {on / off:.3f} "
            f"({(on / off - 1) * 100:+.1f} %): {verdict} (≤ +10 %)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--live-seconds", type=float, default=5.0)
    ap.add_argument("--daemon-seconds", type=float, default=5.0)
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--repeat", type=int, default=2, help="runs of each in the file benchmark (alternated)")
    ap.add_argument("--before", type=Path, help="another source tree whose `twiplab view` to time too")
    ap.add_argument("--skip-file", action="store_true")
    ap.add_argument("--skip-live", action="store_true")
    ap.add_argument("--skip-daemon", action="store_true")
    args = ap.parse_args()
    workdir = args.workdir or Path(tempfile.gettempdir()) / "twiplab_bench_view"
    workdir.mkdir(parents=True, exist_ok=True)
    print(f"machine: {os.cpu_count()} CPUs, Python {sys.version.split()[0]}; work dir {workdir}")
    if not args.skip_file:
        bench_file(workdir, args.minutes, args.repeat, args.before)
    if not args.skip_live:
        bench_live(workdir, args.live_seconds)
    if not args.skip_daemon:
        bench_daemon(workdir, args.daemon_seconds)


if __name__ == "__main__":
    main()
