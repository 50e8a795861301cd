"""Speed of ``twiplab replay`` on a 60 s, 1 kHz device log (targets: controller >= 100×, plant >= 20×
faster than real time).

The log is made once with ``twiplab run experiments/paper_sil.yaml --set run.duration_s=60`` (the whole
stack in lockstep; kept in ``--workdir`` between runs). Each phase is timed best-of ``--repeat``:

* read: ``read_log`` of the whole file plus the re-decoding of every raw frame (``load_recording``);
* controller: ``replay_controller`` (estimator + controller + inverse motor model per sample, compare);
* plant: ``replay_plant`` free run and re-anchored every 0.1 s (board: motor model, RK4 plant, sensors;
  then the estimator on the simulated sensors);
* as the CLI does it: ``twiplab replay LOG`` and ``--mode plant`` in a fresh interpreter (import included).

Peer, measured in the same run: the daemon's own loop over the same session (``twiplab run`` lockstep),
which does the controller mode's work plus the device and the logging.

    python benchmarks/bench_replay.py [--seconds 60] [--repeat 3] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from twiplab import protocol as p
from twiplab import replay as r

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "experiments" / "paper_sil.yaml"


def best(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workdir", type=Path)
    args = ap.parse_args()
    work = args.workdir or Path(tempfile.gettempdir()) / "twiplab-bench-replay"
    work.mkdir(parents=True, exist_ok=True)
    log = work / f"sil_{args.seconds:g}s_{p.PROTOCOL_HASH:08x}.mcap"  # remade when the protocol changes
    t0 = time.perf_counter()
    if not log.exists():
        cmd = [sys.executable, "-m", "twiplab", "run", str(SIL), "--set", f"run.duration_s={args.seconds}",
               "-o", str(log)]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True)
        made = time.perf_counter() - t0
        print(f"peer: twiplab run (lockstep, full stack) of the {args.seconds:g} s session: {made:.2f} s "
              f"-> {args.seconds / made:.1f}x real time")  # fmt: skip
    size = log.stat().st_size
    t_read, rec = best(lambda: r.load_recording(log), args.repeat)
    n = rec.samples
    dur = n / rec.info.telemetry_rate_Hz
    print(
        f"log: {log.name}, {size / 1e6:.1f} MB, {n} samples ({dur:.1f} s at {rec.info.telemetry_rate_Hz} Hz)"
    )

    def row(name: str, secs: float, target: float | None = None) -> None:
        goal = (
            ""
            if target is None
            else f"  (target >= {target:g}x: {'met' if dur / secs >= target else 'NOT met'})"
        )
        print(
            f"  {name:<44} {secs:7.3f} s  {dur / secs:8.1f}x real time  {secs / n * 1e6:6.1f} µs/sample{goal}"
        )

    row("read + re-decode (load_recording)", t_read)
    t_ctl, res = best(lambda: r.replay_controller(rec), args.repeat)
    assert res.exact, "the benchmark log must replay exactly"
    row("controller (replay_controller)", t_ctl)
    row("controller incl. read", t_ctl + t_read, 100)
    t_free, _ = best(lambda: r.replay_plant(rec), args.repeat)
    row("plant, free run (replay_plant)", t_free)
    t_anc, _ = best(lambda: r.replay_plant(rec, horizon_s=0.1), args.repeat)
    row("plant, re-anchored every 0.1 s", t_anc)
    row("plant incl. read", t_anc + t_read, 20)
    for mode in ("controller", "plant"):
        cmd = [sys.executable, "-m", "twiplab", "replay", str(log), "--mode", mode, "--json"]
        t_cli, _ = best(lambda cmd=cmd: subprocess.run(cmd, check=True, capture_output=True), 1)
        row(f"CLI: twiplab replay --mode {mode} (fresh process)", t_cli)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
