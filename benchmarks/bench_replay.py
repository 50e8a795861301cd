"""Speed of ``twiplab replay`` on a 60 s, 1 kHz device log (targets: controller mode including reading the
log >= 100x real time (aim 300x); plant >= 20x).

The log is made once with ``twiplab run experiments/paper_sil.yaml --set run.duration_s=60`` (the whole
stack in lockstep; kept in ``--workdir`` between runs, remade when the protocol or this tree's log writer
changes: a replay reads what the current writer writes). Each phase is timed best-of ``--repeat``, in a
process of its own per source tree (this one, and with ``--before DIR`` another, alternated, so a change of
machine load affects both alike):

* read: ``load_recording`` (``read_log`` of the topics replay needs plus the re-decoding of every raw frame),
  of what controller mode reads (``need_truth=False`` where the tree has it) and of what plant mode reads;
* controller: ``replay_controller`` (estimator + controller + inverse motor model per sample, compare;
  on a machine with an idle second core the controller runs in a second process beside the estimator,
  printed as "2 process(es)"; CPU times include that process's);
* controller incl. read: ``replay_controller_log`` (what the CLI runs: the reading overlapped with the
  estimator by two processes where the machine has an idle second core, "2 process(es)"); for a tree
  without it, read + controller as two calls; with ``--before``, measured again in ``--rounds`` rounds
  alternated between the trees (each a process per tree, best of ``--repeat``): the row is the best of
  every measurement of it, the rounds are printed;
* peer, the controller alone: the daemon's per-sample work on the decoded Telemetry, nothing else
  (``ControlPipeline.step`` with the device clock, in a plain loop);
* plant: ``replay_plant`` free run and re-anchored every 0.1 s;
* as the CLI does it: ``twiplab replay LOG --mode controller|plant`` in a fresh interpreter, as a user's
  install runs it: with its compiled bytecode cached (here in ``--workdir``, whatever
  ``PYTHONDONTWRITEBYTECODE`` says; one warm-up run first), best of ``--repeat``.

    python benchmarks/bench_replay.py [--seconds 60] [--repeat 3] [--before DIR [--rounds 3]] [--workdir DIR]
                                      [--split]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "experiments" / "paper_sil.yaml"


CPU: dict[str, float] = {}  # phase -> best CPU time of this process [s] (the machine may be shared)


def cpu_time() -> float:
    """CPU time of this process and of its children that ended (controller mode's second process)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def best(fn: Callable[[], Any], repeat: int, phase: str = "") -> tuple[float, Any]:
    """Best wall time of ``repeat`` runs (and, under ``phase``, the best CPU time in :data:`CPU`)."""
    times: list[float] = []
    cpus: list[float] = []
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), cpu_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpus.append(cpu_time() - c0)
    if phase:
        CPU[phase] = min(cpus)
    return min(times), out


def measure(log: Path, repeat: int, split: bool | None = None) -> dict[str, Any]:
    """The phases, in this process (whichever twiplab PYTHONPATH gives it); ``split``: the two-process
    paths forced (True) or as the machine's load decides (None)."""
    import inspect

    from twiplab import replay as r
    from twiplab.pipeline import ControlPipeline, DeviceClock

    # the controller replay of the file as the CLI runs it, first (as the CLI: no recording in memory yet);
    # trees before it: the read, then the replay (below)
    if hasattr(r, "replay_controller_log"):
        replay = r.replay_controller_log
        t_whole, whole = best(lambda: replay(log, split=split), repeat, "controller_incl_read")
        assert whole.exact, "the benchmark log must replay exactly"
        whole_processes, whole_how = whole.processes, "replay_controller_log"
    # what the CLI's controller mode reads (trees before need_truth read the same for both modes)
    controller_only = "need_truth" in inspect.signature(r.load_recording).parameters
    kw = {"need_truth": False} if controller_only else {}
    t_read, rec_ctl = best(lambda: r.load_recording(log, **kw), repeat, "read")
    t_read_plant, rec = best(lambda: r.load_recording(log), repeat, "read_plant") if controller_only else (
        t_read, rec_ctl)  # fmt: skip
    CPU.setdefault("read_plant", CPU["read"])
    n = rec.samples
    t_ctl, res = best(lambda: r.replay_controller(rec_ctl, split=split), repeat, "controller")
    assert res.exact, "the benchmark log must replay exactly"
    processes = getattr(res, "processes", 1)  # 2: its controller ran in a second process

    if not hasattr(r, "replay_controller_log"):
        t_whole, whole_processes, whole_how = t_read + t_ctl, processes, "read + controller"
        CPU["controller_incl_read"] = CPU["read"] + CPU["controller"]

    def controller_alone() -> None:
        pipe, clock = ControlPipeline(rec.experiment, rec.info), DeviceClock()
        step, seconds = pipe.step, clock.seconds
        for tel in rec.telemetry[:n]:
            step(seconds(tel.time_us), tel)

    with r.gc_paused():
        t_alone, _ = best(controller_alone, repeat, "controller_alone")
    t_free, _ = best(lambda: r.replay_plant(rec), repeat, "plant_free")
    t_anc, _ = best(lambda: r.replay_plant(rec, horizon_s=0.1), repeat, "plant_anchored")
    return {
        "samples": n,
        "duration_s": n / rec.info.telemetry_rate_Hz,
        "read": t_read,
        "read_plant": t_read_plant,
        "controller": t_ctl,
        "controller_alone": t_alone,
        "plant_free": t_free,
        "plant_anchored": t_anc,
        "cpu": CPU,
        "controller_processes": processes,
        "controller_incl_read": t_whole,
        "controller_incl_read_processes": whole_processes,
        "controller_incl_read_how": whole_how,
    }


def headline(log: Path, repeat: int, split: bool | None = None) -> dict[str, Any]:
    """Only the controller replay of the file including its reading, as the CLI runs it (a tree without
    ``replay_controller_log``: the read, then the replay), best of ``repeat`` in this process."""
    from twiplab import replay as r

    def whole() -> Any:
        if hasattr(r, "replay_controller_log"):
            return r.replay_controller_log(log, split=split)
        return r.replay_controller(r.load_recording(log, need_truth=False), split=split)

    seconds, res = best(whole, repeat, "controller_incl_read")
    assert res.exact, "the benchmark log must replay exactly"
    return {"seconds": seconds, "cpu": CPU["controller_incl_read"], "processes": getattr(res, "processes", 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", type=Path, help="another source tree to measure too (before/after)")
    ap.add_argument("--workdir", type=Path)
    forced = "force the two-process paths in both trees (default: as the CLI, by the machine's load)"
    ap.add_argument("--split", action="store_true", help=forced)
    alternated = "with --before: rounds of 'controller incl. read' alternated between the trees"
    ap.add_argument("--rounds", type=int, default=3, help=alternated)
    ap.add_argument("--measure", type=Path, help=argparse.SUPPRESS)  # internal: one tree's phases as JSON
    ap.add_argument("--headline", type=Path, help=argparse.SUPPRESS)  # internal: that row only, as JSON
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.repeat, True if args.split else None)))
        return 0
    if args.headline:
        print(json.dumps(headline(args.headline, args.repeat, True if args.split else None)))
        return 0
    from twiplab import protocol as p

    work = args.workdir or Path(tempfile.gettempdir()) / "twiplab-bench-replay"
    work.mkdir(parents=True, exist_ok=True)
    # remade when the protocol or the log writer (its file layout: chunks per channel...) changes
    writer = zlib.crc32((ROOT / "twiplab" / "log" / "writer.py").read_bytes())
    log = work / f"sil_{args.seconds:g}s_{p.PROTOCOL_HASH:08x}_{writer:08x}.mcap"
    if not log.exists():
        cmd = [sys.executable, "-m", "twiplab", "run", str(SIL), "--set", f"run.duration_s={args.seconds}",
               "-o", str(log)]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True)
    trees = {"after": ROOT, **({"before": args.before.resolve()} if args.before else {})}

    def run(tree: Path, *cmd: str, cached: bool = False) -> subprocess.CompletedProcess:
        env = {**os.environ, "PYTHONPATH": str(tree)}  # cwd = the work dir: no tree comes from ''
        if cached:  # bytecode compiled once, kept outside the source trees
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
        return subprocess.run([sys.executable, *cmd], cwd=work, env=env, check=True, capture_output=True,
                              text=True)  # fmt: skip

    phases: dict[str, dict[str, Any]] = {}
    cli: dict[str, dict[str, float]] = {name: {} for name in trees}
    cli_cpu: dict[str, dict[str, float]] = {name: {} for name in trees}  # the child's user + system time

    def child_cpu() -> float:
        t = os.times()
        return t.children_user + t.children_system

    for name, tree in reversed(trees.items()) if args.before else trees.items():
        split = ("--split",) if args.split else ()
        out = run(tree, __file__, "--measure", str(log), "--repeat", str(args.repeat), *split)
        phases[name] = json.loads(out.stdout)
        for mode in ("controller", "plant"):
            replay = ("-m", "twiplab", "replay", str(log), "--mode", mode, "--json")
            run(tree, *replay, cached=True)  # warm-up: the bytecode cache
            times, cpus = [], []
            for _ in range(args.repeat):
                t0, c0 = time.perf_counter(), child_cpu()
                run(tree, *replay, cached=True)
                times.append(time.perf_counter() - t0)
                cpus.append(child_cpu() - c0)
            cli[name][mode], cli_cpu[name][mode] = min(times), min(cpus)
    # the target's row again, in rounds alternated between the trees (the machine's speed drifts): the best
    # of every measurement of it
    rounds: dict[str, list[float]] = {name: [] for name in trees}
    if args.before:
        for _ in range(args.rounds):
            for name, tree in reversed(trees.items()):
                split = ("--split",) if args.split else ()
                got = json.loads(run(tree, __file__, "--headline", str(log), "--repeat", str(args.repeat),
                                     *split).stdout)  # fmt: skip
                rounds[name].append(got["seconds"])
                ph = phases[name]
                if got["seconds"] < ph["controller_incl_read"]:
                    ph["controller_incl_read"] = got["seconds"]
                    ph["controller_incl_read_processes"] = got["processes"]
                ph["cpu"]["controller_incl_read"] = min(ph["cpu"]["controller_incl_read"], got["cpu"])
    print(f"log: {log.name}, {log.stat().st_size / 1e6:.1f} MB, {phases['after']['samples']} samples")
    print(f"machine: {os.cpu_count()} cores, 1-minute load average {os.getloadavg()[0]:.2f} at the end")
    if args.split:
        print("--split: two processes forced in both trees (the CLI rows: as the machine's load decides)")
    for name, ph in phases.items():
        n, dur = ph["samples"], ph["duration_s"]

        def row(what: str, secs: float, target: float | None = None, dur: float = dur, n: int = n) -> None:
            goal = (
                ""
                if target is None
                else f"  (target >= {target:g}x: {'met' if dur / secs >= target else 'NOT met'})"
            )
            rate = f"{dur / secs:8.1f}x real time {secs / n * 1e6:6.1f} µs/sample"
            print(f"  {what:<48} {secs:7.3f} s {rate}{goal}")

        print(f"{name} ({trees[name]}):")
        row("read + re-decode (load_recording, controller)", ph["read"])
        row("read + re-decode (load_recording, plant)", ph["read_plant"])
        processes = ph.get("controller_processes", 1)
        row(f"controller (replay_controller, {processes} process(es))", ph["controller"])
        whole = ph["controller_incl_read"]
        how = f"{ph['controller_incl_read_how']}, {ph['controller_incl_read_processes']} process(es)"
        row(f"controller incl. read ({how})", whole, 100)
        row("peer: the controller alone (ControlPipeline.step)", ph["controller_alone"])
        ratio = whole / ph["controller_alone"]
        print(f"  controller incl. read / the controller alone: {ratio:.2f}")
        row("plant, free run (replay_plant)", ph["plant_free"])
        row("plant, re-anchored every 0.1 s", ph["plant_anchored"])
        row("plant incl. read", ph["plant_anchored"] + ph["read_plant"], 20)
        cpu = ph["cpu"]
        print(f"  CPU time of the same phases (best of {args.repeat}; less affected by a busy machine):")
        row("  controller incl. read (CPU)", cpu["controller_incl_read"], 100)
        row("  peer: the controller alone (CPU)", cpu["controller_alone"])
        row("  plant incl. read (CPU)", cpu["plant_anchored"] + cpu["read_plant"], 20)
        for mode, secs in cli[name].items():
            row(f"CLI: twiplab replay --mode {mode} (fresh process)", secs)
            row(f"  CLI --mode {mode}: its CPU time", cli_cpu[name][mode])
    if "before" in phases:
        a, b = phases["after"], phases["before"]
        for what, key in (
            ("read", "read"),
            ("controller", "controller"),
            ("plant re-anchored", "plant_anchored"),
        ):
            print(f"before -> after, {what}: {b[key]:.3f} -> {a[key]:.3f} s ({b[key] / a[key]:.2f}x faster)")
        for name, values in rounds.items():
            each = ", ".join(f"{v:.3f}" for v in values)
            print(f"controller incl. read, rounds alternated ({name}, best of {args.repeat} each): {each} s")
        ctl_a, ctl_b = a["controller_incl_read"], b["controller_incl_read"]
        dur = a["duration_s"]
        print(f"before -> after, controller incl. read: {dur / ctl_b:.1f}x -> {dur / ctl_a:.1f}x real time")
        for mode in ("controller", "plant"):
            before, after = cli["before"][mode], cli["after"][mode]
            gain = f"{before:.3f} -> {after:.3f} s ({before / after:.2f}x faster)"
            print(f"before -> after, CLI --mode {mode}: {gain}")
            before, after = cli_cpu["before"][mode], cli_cpu["after"][mode]
            print(f"before -> after, CPU of CLI --mode {mode}: {before:.3f} -> {after:.3f} s")
        ca, cb = a["cpu"], b["cpu"]
        for what, keys in (("read", ("read",)), ("controller incl. read", ("controller_incl_read",))):
            before, after = sum(cb[k] for k in keys), sum(ca[k] for k in keys)
            print(
                f"before -> after, CPU of {what}: {before:.3f} -> {after:.3f} s ({before / after:.2f}x less)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
