"""Speed of ``twiplab run``: host latency and CPU against ``simdevice`` on a pty, and the lockstep speed.

1. Lockstep: experiments/paper_sil.yaml (5 s at 1 kHz, full stack + MCAP, in-process board) with the log
   ``twiplab run`` writes (this tree's: the writer process, ``twiplab.log.process``; an older tree's: its
   own) — the real-time factor by wall clock (target >= 20×), the loop's CPU per tick and the writer
   process's. Peers in the same run, alternated: the same run with an in-process ``LogWriter``, and with a
   null sink (the loop without a log). Then the controller alone: ``ControlPipeline.step`` on that log's
   Telemetry, µs per sample (the floor of ``replay --mode controller``; target <= 6 µs).
2. Realtime: ``twiplab simdevice experiments/paper_sil.yaml --pty --clock realtime`` in another process at
   1 kHz; the daemon (in this process, MCAP logging on) runs for ``--seconds`` (default 60) with the
   ``run.realtime`` settings of a lab PC (``--rt-priority 80 --rt-cpu 1``, mlockall; each granted or
   refused, printed). Prints the host's latency from a Telemetry frame's last byte read to its Command
   written (p50 / p99 / p99.9 / max), the ticks missed (Telemetry samples lost, and samples whose Command
   took longer than one period; the floor counts those of the armed loop, after the upright check), and
   the daemon's CPU as a share of one core: the loop's process and, separately, the log writer's process
   (target: both together <= 15 %).
   ``--view save`` repeats it with the live Rerun view on. Peers in the same run, each under the same
   scheduling:

   * CPU: a loop that only reads the pty and writes a (pre-encoded) Command per Telemetry frame, against
     its own simdevice, for the same time: the I/O floor of any host; the daemon's CPU is printed as a
     ratio to it, and so is its latency tail (the same bytes read -> Command written: the part of the
     tail any host's I/O has).
   * Tail latency: a loop that only reads the clock — at 1 kHz it spins for the daemon's median latency
     and records how long that window really took; its tail is this machine's own stalls. The daemon's
     p99 / p99.9 / max are printed as ratios to the peer's: the loop must not add a tail of its own.
     So are the armed loop's, the ticks after the upright check: the first ticks answer the Telemetry
     that queued while the daemon set up (their latency counts from when the loop took them).
   * Whose tail: the ticks above the daemon's p99, by tick index, on the loop's cadences (one tick in 100,
     where a 0.1 s block of log rows ends; one in 10, the sinks' wake) against as many ticks drawn at random.
   * Stalls: a busy loop reading the clock (and the hypervisor's steal time): the machine's floor.

    python benchmarks/bench_daemon.py [--seconds 60] [--view off|save] [--skip-realtime]
"""

from __future__ import annotations

import argparse
import inspect
import io
import math
import os
import resource
import select
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from twiplab.config import load_experiment
from twiplab.daemon import Daemon
from twiplab.link import SerialLink
from twiplab.log.writer import LogWriter
from twiplab.protocol import Command, Mode, encode_frame
from twiplab.realtime import RealtimeState
from twiplab.realtime import apply as apply_realtime
from twiplab.session import open_link, write_run_header
from twiplab.transport import SerialTransport

try:
    from twiplab.session import short_waits
except ImportError:  # a tree before it
    short_waits = None  # type: ignore[assignment]
try:  # this tree: the MCAP writer of twiplab run in a process of its own
    from twiplab.log.process import ProcessSink
    from twiplab.session import place_log_writer
except ImportError:  # a tree before it: a writer thread in real time, the writer itself in lockstep
    ProcessSink = None  # type: ignore[assignment,misc]
    place_log_writer = None  # type: ignore[assignment]
try:
    from twiplab.log.threaded import ThreadedSink
except ImportError:  # (this tree: replaced by the writer process)
    ThreadedSink = None  # type: ignore[assignment,misc]

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "experiments" / "paper_sil.yaml"


def run_log(path: Path, lockstep: bool) -> Any:
    """The MCAP sink `twiplab run` of this tree writes its log with."""
    if ProcessSink is not None:
        return ProcessSink(path, background=lockstep)
    writer = LogWriter(path)
    return writer if lockstep or ThreadedSink is None else ThreadedSink(writer)


class NullSink:
    """The peer without a log: takes every call, does nothing."""

    def write(self, spec: Any, t_ns: int, values: Any, sequence: int = 0) -> None:
        pass

    def write_rows(self, t_ns: int, rows: Any) -> None:
        pass

    def write_columns(self, spec: Any, t_ns: Any, columns: Any) -> None:
        pass

    def metadata(self, name: str, values: dict[str, str]) -> None:
        pass

    def close(self) -> None:
        pass


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def writer_process_cpu_s(log: Any) -> float:
    """CPU time the log's writer process has used so far (/proc/PID/stat, 10 ms steps); nan if none."""
    pid = getattr(log, "pid", None)
    if pid is None:
        return math.nan
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) * _TICK_S  # utime + stime


BOARD_CPUS: set[int] | None = None  # where the simulated board runs (None: it inherits this process's)
BOARD_PRIORITY: int | None = None  # its SCHED_FIFO priority (it stands in for a board with its own clock)


def _simdevice() -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "twiplab", "simdevice", str(SIL), "--pty", "--clock", "realtime"],
        stdout=subprocess.PIPE,
        text=True,
    )
    if BOARD_CPUS is not None:
        os.sched_setaffinity(proc.pid, BOARD_CPUS)
    if BOARD_PRIORITY is not None:
        try:
            os.sched_setscheduler(proc.pid, os.SCHED_FIFO, os.sched_param(BOARD_PRIORITY))
        except OSError:  # refused (no root): the board runs as any process does
            pass
    assert proc.stdout is not None
    path = proc.stdout.readline().split(" serving on ")[1].split(" (")[0]
    return proc, path


def realtime(
    seconds: float,
    view: str,
    workdir: Path,
    silence_ms: float,
    schedule: Callable[[Sequence[int]], RealtimeState],
) -> tuple[float, np.ndarray, int]:
    """The daemon at 1 kHz over a pty; returns (its CPU share of one core, its latencies in µs, the ticks
    of its upright check, before it arms). As in
    ``twiplab run``, the sinks exist before ``schedule`` makes this thread real-time, and the log writer's
    thread is passed as its helper (SCHED_FIFO one below the loop, on its CPU, where the tree has that)."""
    proc, path = _simdevice()
    try:
        exp = load_experiment(
            SIL,
            [
                "transport.kind=serial",
                f"transport.serial.port={path}",
                f"run.duration_s={seconds}",
                "run.status_rate_hz=1",  # (printed to a StringIO)
                f"safety.silence_timeout_ms={silence_ms}",
            ],
        )
        link = SerialLink(SerialTransport(path, exp.transport.serial.baudrate))
        out = workdir / f"rt_{view}.mcap"
        sinks: list[Any] = []
        log = run_log(out, lockstep=False)
        sinks.append(log)
        if view != "off":
            from twiplab.view.live import make_live_sink

            exp = replace(exp, view=replace(exp.view, mode=view))  # type: ignore[arg-type]
            live = make_live_sink(exp.view, out)
            if live is not None:
                sinks.append(live)
        daemon = Daemon(exp, link, sinks, out=io.StringIO())
        writer_clock = _thread_clock(log)
        wall0, cpu0, main0 = time.perf_counter(), time.process_time(), time.thread_time()
        writer0 = time.clock_gettime(writer_clock) if writer_clock is not None else math.nan
        process0 = writer_process_cpu_s(log)
        writer_id: int | None = getattr(log, "native_id", None)  # (an older tree's thread)
        scheduling = schedule([writer_id] if writer_id else [])
        if short_waits is not None:  # as twiplab run does (an older tree: one select per wait)
            waits = short_waits(link, scheduling)
            if waits is not None:
                print(waits.line())
        if place_log_writer is not None and ProcessSink is not None and isinstance(log, ProcessSink):
            print(place_log_writer(log.pid, scheduling).line())
        try:
            outcome = daemon.run()
        finally:
            scheduling.restore()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        main_cpu = time.thread_time() - main0
        writer_cpu = time.clock_gettime(writer_clock) - writer0 if writer_clock is not None else math.nan
        process_cpu = writer_process_cpu_s(log) - process0
        for s in sinks[1:]:
            s.close()
        log.close()
        link.close()
    finally:
        proc.terminate()
        proc.wait(10)
    lat = np.asarray(daemon.latencies_us)
    assert daemon.device_info is not None
    period_us = 1e6 / daemon.device_info.telemetry_rate_Hz
    late = int(np.count_nonzero(lat > period_us))
    late_armed = int(np.count_nonzero(lat[daemon.arm_after :] > period_us))
    print(
        f"realtime, pty, {daemon.device_info.telemetry_rate_Hz} Hz, {seconds:g} s, MCAP on, view {view}: "
        f"stop '{outcome.reason}'"
    )
    print(f"  latency (last Telemetry byte read -> Command written): {_tail(lat)} over {lat.size} ticks")
    print(
        f"  ticks missed: {daemon.missing_samples} missing samples, {late} Commands later than one period "
        f"({late - late_armed} of them in the upright check, before arming)"
    )
    if math.isnan(process_cpu):  # an older tree: the writer is a thread of this process
        print(
            f"  daemon CPU: {100 * cpu / wall:.1f} % of one core ({cpu:.2f} s CPU in {wall:.2f} s, "
            f"{cpu / lat.size * 1e6:.0f} µs per tick): the loop's thread {100 * main_cpu / wall:.1f} %, "
            f"the log writer's thread {100 * writer_cpu / wall:.1f} %; load average {_load()}"
        )
        total = cpu
    else:
        total = cpu + process_cpu
        print(
            f"  daemon CPU: {100 * total / wall:.1f} % of one core ({total:.2f} s CPU in {wall:.2f} s, "
            f"{total / lat.size * 1e6:.0f} µs per tick): the loop's process {100 * cpu / wall:.1f} % "
            f"({cpu / lat.size * 1e6:.0f} µs per tick; its loop thread {100 * main_cpu / wall:.1f} %), "
            f"the log writer's process {100 * process_cpu / wall:.1f} % "
            f"({process_cpu / lat.size * 1e6:.0f} µs per tick); load average {_load()}"
        )
    floor_met = np.percentile(lat, 99) <= 1000 and daemon.missing_samples == 0 and late_armed == 0
    print(
        f"  floor p99 <= 1000 µs and no tick missed (no sample lost, no armed Command late): "
        f"{'met' if floor_met else 'MISSED'}; "
        f"aim p99 <= 200 µs: {'met' if np.percentile(lat, 99) <= 200 else 'not met'}; "
        f"CPU of the loop's process <= 15 %: {'met' if cpu / wall <= 0.15 else 'MISSED'}"
        + ("" if math.isnan(process_cpu) else f" (with the writer process: {100 * total / wall:.1f} %)")
    )
    print("  " + tail_by_tick(lat))
    first = ", ".join(f"{v:.0f}" for v in lat[:10])
    armed = lat[daemon.arm_after :]
    print(
        f"  the armed loop (ticks from {daemon.arm_after} on, after the upright check; the first ticks "
        f"answer the Telemetry read while the daemon set up, from when the loop took them: {first} µs): "
        f"{_tail(armed)}"
    )
    return total / wall, lat, daemon.arm_after


def _tail(lat: np.ndarray) -> str:
    """Latencies (µs) as printed: p50, p99, p99.9 and max."""
    p50, p99, p999 = np.percentile(lat, (50, 99, 99.9))
    return f"p50 {p50:.0f} µs, p99 {p99:.0f} µs, p99.9 {p999:.0f} µs, max {lat.max():.0f} µs"


def tail_by_tick(lat: np.ndarray) -> str:
    """Which ticks make the latency tail: those above p99, by tick index, on the loop's own cadences — one
    tick in 100 (a 0.1 s block of log rows ends) and one in 10 (the sinks' 10 ms wake). Peer: as many
    ticks drawn at random (seeded), the most that then fall on one of the 100 or 10 residues (99th
    percentile of 200 draws). A tail of the loop's own work falls on its cadences; the machine's does not."""
    slow = np.flatnonzero(lat > np.percentile(lat, 99))
    if not slow.size:
        return "latency tail by tick: no tick above p99"
    by_100 = np.bincount(slow % 100, minlength=100)
    rest = slow[slow % 100 != by_100.argmax()]
    on_10 = int(np.bincount(rest % 10, minlength=10).max())
    rng = np.random.default_rng(0)

    def chance(n: int, m: int) -> float:
        fullest = [np.bincount(rng.integers(0, m, n), minlength=m).max() for _ in range(200)]
        return float(np.percentile(fullest, 99))

    return (
        f"latency tail by tick: of the {slow.size} ticks above p99, {int(by_100.max())} fall one in 100 "
        f"ticks (at random: at most {chance(slow.size, 100):.0f}), {on_10} more one in 10 "
        f"(at random: at most {chance(rest.size, 10):.0f})"
    )


def _thread_clock(sink: Any) -> int | None:
    """The CPU clock of a ThreadedSink's thread (POSIX), to split the daemon's CPU between the threads."""
    thread = getattr(sink, "_thread", None)
    try:
        return time.pthread_getcpuclockid(thread.ident)  # type: ignore[union-attr,arg-type]
    except (AttributeError, OSError, TypeError):
        return None


def pty_peer(seconds: float, schedule: Callable[[Sequence[int]], RealtimeState]) -> tuple[float, np.ndarray]:
    """Peer: read the pty, write one pre-encoded DISARMED Command per Telemetry frame (its 0x00
    delimiter), nothing else; returns its CPU share of one core and its latencies (µs, the bytes read ->
    the Command written, as the daemon's are timed)."""
    proc, path = _simdevice()
    frames = 0
    try:
        port = SerialTransport(path)
        command = encode_frame(Command(0, 0, int(Mode.DISARMED), 0), 0)
        scheduling = schedule([])
        clock = time.perf_counter
        took: list[float] = []
        try:
            end = clock() + seconds
            wall0, cpu0 = clock(), time.process_time()
            while clock() < end:
                data = port.read(0.05)
                t_rx = clock()
                for _ in range(data.count(0)):
                    port.write(command)
                    took.append(clock() - t_rx)
                    frames += 1
            wall, cpu = clock() - wall0, time.process_time() - cpu0
        finally:
            scheduling.restore()
        port.close()
    finally:
        proc.terminate()
        proc.wait(10)
    lat = np.asarray(took) * 1e6
    print(
        f"peer: a loop that only reads the pty and writes a Command, {seconds:g} s: {frames} frames, "
        f"CPU {100 * cpu / wall:.1f} % of one core; latency {_tail(lat)}; load average {_load()}"
    )
    return cpu / wall, lat


def clock_peer(seconds: float, window_us: float, period_s: float = 1e-3) -> np.ndarray:
    """Peer of the latency tail: at 1 kHz (waiting in select, as the daemon waits for bytes), spin for
    ``window_us`` reading the clock and record how long the window really took (µs)."""
    window = window_us * 1e-6
    took = []
    clock = time.perf_counter
    next_t = clock()
    end = next_t + seconds
    while next_t < end:
        next_t += period_s
        wait = next_t - clock()
        if wait > 0:
            select.select([], [], [], wait)
        t0 = clock()
        while clock() - t0 < window:
            pass
        took.append(clock() - t0)
    return np.asarray(took) * 1e6


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _steal_ticks() -> int | None:
    """Clock ticks this VM's CPUs were runnable but not run by the hypervisor (Linux /proc/stat)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8])
    except (OSError, IndexError, ValueError):
        return None


def machine_jitter(seconds: float) -> None:
    """Peer: a loop that does nothing but read the clock. Its stalls are the machine's, not twiplab's; a
    realtime latency figure cannot be better than this floor."""
    steal0 = _steal_ticks()
    end = time.perf_counter() + seconds
    last = time.perf_counter()
    gaps: list[float] = []
    while True:
        now = time.perf_counter()
        if now > end:
            break
        if now - last > 0.0005:
            gaps.append(now - last)
        last = now
    steal1 = _steal_ticks()
    g = np.array(gaps) * 1e3
    steal = "" if steal0 is None or steal1 is None else f"; hypervisor steal {steal1 - steal0} ticks"
    print(
        f"peer: busy loop reading the clock for {seconds:g} s: {int((g > 0.5).sum())} stalls > 0.5 ms, "
        f"{int((g > 1.0).sum())} > 1 ms, {int((g > 50).sum())} > 50 ms, max {g.max() if g.size else 0:.1f} ms"
        f"{steal}"
    )


def lockstep(workdir: Path, repeat: int) -> None:
    """paper_sil in lockstep with twiplab run's log, and its two peers, alternated ``repeat`` times; the
    best of each. ``ls0.mcap`` is twiplab run's log (for the controller-alone row)."""
    exp = load_experiment(SIL)
    kinds: list[tuple[str, Callable[[Path], Any]]] = [
        ("twiplab run's log" + (" (writer process)" if ProcessSink is not None else ""),
         lambda path: run_log(path, lockstep=True)),
        ("peer: in-process LogWriter", LogWriter),
        ("peer: null sink (no log)", lambda path: NullSink()),
    ]  # fmt: skip
    best: dict[str, tuple[float, float, float, float]] = {}  # loop wall, loop CPU, writer CPU, to file
    ticks = 0
    for i in range(repeat):
        for k, (name, make) in enumerate(kinds):
            link, truth, _ = open_link(exp)
            log = make(workdir / f"ls{i}.mcap" if k == 0 else workdir / f"peer{k}_{i}.mcap")
            write_run_header(log, exp, link)  # as twiplab run does (the replay of the log needs it)
            d = Daemon(exp, link, [log], truth=truth, out=io.StringIO())
            w0 = writer_process_cpu_s(log)
            t0, c0 = time.perf_counter(), time.process_time()
            d.run()
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            dw = writer_process_cpu_s(log) - w0
            log.close()
            done = time.perf_counter() - t0  # the file complete
            link.close()
            ticks = d.telemetry_count
            if name not in best or dt < best[name][0]:
                best[name] = (dt, dc, dw, done)
    print(
        f"lockstep, in-process board, paper_sil ({exp.run.duration_s:g} s at "
        f"{exp.device.telemetry_rate_hz} Hz, full stack), best of {repeat}, alternated; "
        f"load average {_load()}:"
    )
    from twiplab._compiled import describe

    print(f"  (twiplab here: {describe()})")
    for name, (dt, dc, dw, done) in best.items():
        factor = exp.run.duration_s / dt
        writer = "" if math.isnan(dw) else f"; the writer process's CPU {dw / ticks * 1e6:.0f} µs per tick"
        target = f" (target >= 20×: {'met' if factor >= 20 else 'NOT met'})" if name == kinds[0][0] else ""
        print(
            f"  {name}: loop {dt:.3f} s -> {factor:.1f}× real time{target}; the loop's CPU "
            f"{dc / ticks * 1e6:.0f} µs per tick{writer}; the file complete after {done:.3f} s"
        )
    if ProcessSink is not None:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        ProcessSink(workdir / "empty.mcap").close()  # start-up and finish, no rows
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
        print(
            f"  (of the writer process's CPU, its start-up and finish alone: {cpu:.3f} s, "
            f"{time.perf_counter() - t0:.3f} s wall; it overlaps the handshake and the run)"
        )
    run_t, peer_t = best[kinds[0][0]][0], best[kinds[1][0]][0]
    print(f"  loop with twiplab run's log / with the in-process LogWriter: {run_t / peer_t:.2f}")


def controller_alone(log: Path, repeat: int) -> None:
    """The host's computation per sample without I/O — ``ControlPipeline.step`` (estimator, SMC, inverse
    motor model) on the Telemetry of a lockstep log, best of ``repeat`` — beside its peer, the same loop
    over the same samples doing nothing."""
    import gc

    from twiplab.pipeline import ControlPipeline, DeviceClock
    from twiplab.replay import load_recording

    rec = load_recording(log)
    telemetry = rec.telemetry[: rec.samples]
    clock = DeviceClock()
    samples = [(clock.seconds(tel.time_us), tel) for tel in telemetry]

    def steps() -> None:
        assert rec.info is not None
        step = ControlPipeline(rec.experiment, rec.info).step
        for t, tel in samples:
            step(t, tel)

    def empty() -> None:
        for _t, _tel in samples:
            pass

    def best(fn: object) -> float:
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()  # type: ignore[operator]
            times.append(time.perf_counter() - t0)
        return min(times) / len(samples) * 1e6

    gc.disable()
    try:
        step_us, empty_us = best(steps), best(empty)
    finally:
        gc.enable()
    print(
        f"controller alone (ControlPipeline.step on {len(samples)} recorded samples): {step_us:.2f} µs per "
        f"sample = {1e3 / step_us:.0f}× real time at 1 kHz (target <= 6 µs: "
        f"{'met' if step_us <= 6 else 'not met'}); peer, the empty loop: {empty_us:.3f} µs"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--view", default="off", choices=["off", "save"])
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--skip-lockstep", action="store_true", help="only the realtime part (and its peers)")
    ap.add_argument(
        "--silence-ms",
        type=float,
        default=50.0,
        help="safety.silence_timeout_ms for the realtime run (the product's 50 ms stops it at the first "
        "stall "
        "of a noisy machine; a larger value keeps measuring through them)",
    )
    ap.add_argument("--jitter-seconds", type=float, default=15.0, help="length of the machine-jitter peer")
    ap.add_argument(
        "--save-latency",
        type=Path,
        metavar="FILE.npy",
        help="also save the realtime run's latencies (µs, one a tick, in tick order) and the peers' "
        "(FILE.pty.npy, FILE.clock.npy) for a closer look",
    )
    ap.add_argument("--repeat", type=int, default=3, help="lockstep runs (the best counts)")
    ap.add_argument("--rt-priority", type=int, default=80, help="run.realtime.priority for the realtime part")
    ap.add_argument("--rt-cpu", type=int, default=1, help="run.realtime.cpu for the realtime part")
    ap.add_argument(
        "--board-cpu",
        default="other",
        choices=["other", "same"],
        help="where the simulated board runs: on the other CPUs (default; the real board is its own chip) "
        "or on --rt-cpu, sharing the daemon's core and its caches",
    )
    args = ap.parse_args()
    global BOARD_CPUS, BOARD_PRIORITY
    BOARD_PRIORITY = args.rt_priority
    if hasattr(os, "sched_getaffinity"):
        others = os.sched_getaffinity(0) - {args.rt_cpu}
        BOARD_CPUS = others if args.board_cpu == "other" and others else {args.rt_cpu}

    def schedule(helpers: Sequence[int]) -> RealtimeState:
        if helpers and "helper_threads" in inspect.signature(apply_realtime).parameters:
            return apply_realtime(args.rt_priority, args.rt_cpu, True, helper_threads=helpers)  # type: ignore[call-arg]
        return apply_realtime(args.rt_priority, args.rt_cpu, True)  # (an older tree: no helpers)

    with tempfile.TemporaryDirectory() as d:
        if not args.skip_lockstep:
            lockstep(Path(d), args.repeat)
            controller_alone(Path(d) / "ls0.mcap", 5 * args.repeat)
        if args.skip_realtime:
            return
        machine_jitter(args.jitter_seconds)
        scheduling = schedule([])
        scheduling.restore()
        for grant in scheduling.grants:
            print(grant.line())
        print(
            f"simulated board (simdevice, SCHED_FIFO {BOARD_PRIORITY}) on CPUs {sorted(BOARD_CPUS or ())}; "
            f"load average {_load()}"
        )
        peer_cpu, pty_lat = pty_peer(args.seconds, schedule)
        steal0 = _steal_ticks()
        cpu, lat, arm_after = realtime(args.seconds, args.view, Path(d), args.silence_ms, schedule)
        if args.save_latency:
            np.save(args.save_latency, lat)
            np.save(args.save_latency.with_suffix(".pty.npy"), pty_lat)
        scheduling = schedule([])
        try:
            steal1 = _steal_ticks()
            if steal0 is not None and steal1 is not None:
                print(f"  hypervisor steal during the realtime run: {steal1 - steal0} ticks")
            print(f"  daemon CPU / peer CPU: {cpu / peer_cpu:.1f}×")
            window = float(np.percentile(lat, 50))
            peer = clock_peer(args.seconds, window)
            if args.save_latency:
                np.save(args.save_latency.with_suffix(".clock.npy"), peer)
            print(
                f"peer: a loop that only reads the clock, spinning {window:.0f} µs at 1 kHz for "
                f"{args.seconds:g} s: p99 {np.percentile(peer, 99):.0f} µs, "
                f"p99.9 {np.percentile(peer, 99.9):.0f} µs, max {peer.max():.0f} µs"
            )
            for what, ours in (("daemon", lat), ("the armed loop", lat[arm_after:])):
                for whose, of in (("clock peer's", peer), ("pty peer's (its I/O alone)", pty_lat)):
                    ratios = ", ".join(
                        f"{name} {value(ours) / value(of):.2f}×"
                        for name, value in (
                            ("p99", lambda a: np.percentile(a, 99)),
                            ("p99.9", lambda a: np.percentile(a, 99.9)),
                            ("max", np.max),
                        )
                    )
                    print(f"  {what} latency tail / {whose}: {ratios}")
        finally:
            scheduling.restore()


if __name__ == "__main__":
    main()
