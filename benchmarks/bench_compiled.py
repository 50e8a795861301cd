"""What compiling the lockstep tick buys (issue 15's 20× row), measured on this tree's own source.

The two ways issue 15 names, each applied to the code as it is (no second copy of anything):

1. **Cython** (what ``pip install`` builds, ``setup.py``: untyped, C doubles where a ``.pxd`` is beside a
   module): this tree as installed, its compiled
   tick modules in use, against the same tree with ``TWIPLAB_PURE_PYTHON=1`` (every module from its
   source), alternated ``--rounds`` times: bench_daemon.py's lockstep (paper_sil with twiplab run's log,
   and with no log), and the controller alone. Then a lockstep log of paper_sil from each, compared topic
   by topic with ``read_log`` (floats bitwise; the link's bytes, statistics and host clock are wall-clock
   data and left out).
2. **numba**: the plant's RK4 step (:func:`twiplab.integrate.rk4_held_step`) and eq. (4)'s terms
   (:func:`twiplab.model.make_eq4_terms`) compiled by ``numba.njit`` as they are written. Printed: the
   time to import numba and to compile, a step's time against the Python step's (the peer), and whether
   the two agree bit for bit over ``--states`` random states and commands. (numba is not a dependency:
   ``pip install numba`` to measure it.)

    python benchmarks/bench_compiled.py [--rounds 2] [--repeat 5] [--states 100000]
"""

from __future__ import annotations

import argparse
import os
import random
import re
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# wall-clock data, different between any two runs of one tree
WALL_CLOCK_TOPICS = {"/link/rx", "/link/tx", "/link/stats"}
_LOOP = re.compile(r"loop ([0-9.]+) s -> ([0-9.]+)× real time")
_CONTROLLER = re.compile(r"controller alone .*?: ([0-9.]+) µs per sample")


def _env(pure: bool) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("TWIPLAB_PURE_PYTHON", None)
    if pure:
        env["TWIPLAB_PURE_PYTHON"] = "1"
    return env


def lockstep_figures(pure: bool, repeat: int) -> dict[str, float]:
    """bench_daemon.py's lockstep part in a process of its own: the loop's seconds with twiplab run's log
    and with no log, and the controller alone's µs a sample."""
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "bench_daemon.py"),
            "--skip-realtime",
            "--repeat",
            str(repeat),
        ],
        env=_env(pure),
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    figures: dict[str, float] = {}
    for line in out.splitlines():
        loop, controller = _LOOP.search(line), _CONTROLLER.search(line)
        if loop and "twiplab run's log" in line:
            figures["log"] = float(loop.group(1))
        elif loop and "null sink" in line:
            figures["no log"] = float(loop.group(1))
        elif controller:
            figures["controller"] = float(controller.group(1))
    return figures


def lockstep_log(pure: bool, out: Path) -> Path:
    cmd = [
        sys.executable,
        "-m",
        "twiplab",
        "run",
        str(ROOT / "experiments" / "paper_sil.yaml"),
        "-o",
        str(out),
    ]
    subprocess.run(cmd, env=_env(pure), cwd=out.parent, check=True, capture_output=True)
    return out


def differing_columns(a_path: Path, b_path: Path) -> tuple[int, list[str]]:
    """(topics compared, the columns that differ) between two logs, floats bitwise."""
    import numpy as np

    from twiplab.log.reader import read_log

    a, b = read_log(a_path), read_log(b_path)
    topics = sorted((set(a.topics) | set(b.topics)) - WALL_CLOCK_TOPICS)
    bad = []
    for topic in topics:
        ta, tb = a.topics.get(topic), b.topics.get(topic)
        if ta is None or tb is None:
            bad.append(f"{topic} (in one log only)")
            continue
        ca, cb = {"log_time_ns": ta.log_time_ns, **ta.columns}, {"log_time_ns": tb.log_time_ns, **tb.columns}
        for column in sorted(ca.keys() | cb.keys()):
            if column == "host_time_ns":
                continue
            x, y = np.asarray(ca.get(column)), np.asarray(cb.get(column))
            if x.dtype == object or y.dtype == object:
                same = list(x) == list(y)
            else:
                same = x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes()
            if not same:
                bad.append(f"{topic}:{column}")
    return len(topics), bad


def part_cython(rounds: int, repeat: int) -> None:
    from twiplab._compiled import describe

    state = describe()
    print(f"1. Cython on the tick's modules, untyped but where a .pxd gives C doubles (this tree: {state})")
    if state.startswith("pure Python"):
        print("   not measured: nothing runs compiled here (pip install . where a C compiler is at hand)")
        return
    best: dict[str, dict[str, float]] = {"compiled": {}, "from source (peer)": {}}
    for _ in range(rounds):
        for name, pure in (("compiled", False), ("from source (peer)", True)):
            for key, value in lockstep_figures(pure, repeat).items():
                best[name][key] = min(best[name].get(key, value), value)
    from twiplab.config import load_experiment

    exp = load_experiment(ROOT / "experiments" / "paper_sil.yaml")
    duration_s = exp.run.duration_s
    ticks = round(duration_s * exp.device.telemetry_rate_hz) + 1  # (t = 0 too: the loop's count)
    print(f"   lockstep paper_sil, best of {rounds} processes × {repeat} runs each, alternated:")
    for name, f in best.items():
        print(
            f"     {name:19s} with twiplab run's log {f['log']:.3f} s "
            f"({duration_s / f['log']:.1f}× real time), "
            f"no log {f['no log'] / ticks * 1e6:.1f} µs/tick ({duration_s / f['no log']:.1f}×); "
            f"controller alone {f['controller']:.2f} µs a sample"
        )
    c, p = best["compiled"], best["from source (peer)"]
    print(
        f"     ratio from source / compiled: with the log {p['log'] / c['log']:.2f}, no log "
        f"{p['no log'] / c['no log']:.2f}, controller alone {p['controller'] / c['controller']:.2f}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        a = lockstep_log(True, Path(tmp) / "source.mcap")
        b = lockstep_log(False, Path(tmp) / "compiled.mcap")
        n, bad = differing_columns(a, b)
    verdict = "identical" if not bad else f"DIFFERENT in {len(bad)} columns: {', '.join(bad[:8])}"
    print(f"   lockstep log of paper_sil, {n} deterministic topics, compiled against from source: {verdict}")


def part_numba(states: int) -> None:
    print("2. numba on the RK4 step and eq. (4), as written")
    t0 = time.perf_counter()
    try:
        import numba
    except ImportError:
        print("   not measured: numba is not installed (pip install numba)")
        return
    t_import = time.perf_counter() - t0
    from twiplab.integrate import rk4_held_step
    from twiplab.model import Coefficients, TwipParameters, make_eq4_terms

    terms = make_eq4_terms(Coefficients.from_parameters(TwipParameters()))
    terms_jit, step_jit = numba.njit(terms), numba.njit(rk4_held_step)
    args = (1e-3, 0.1, 0.2, 0.05, 0.4, 0.5, 0.02)
    t0 = time.perf_counter()
    step_jit(terms_jit, *args)
    t_compile = time.perf_counter() - t0
    rng = random.Random(15)
    differ = 0
    for _ in range(states):
        x1, x2, x3, x4 = (rng.uniform(-3.0, 3.0) for _ in range(4))
        drive, damping = rng.uniform(-2.0, 2.0), rng.uniform(0.0, 0.1)
        same_args = (1e-3, x1, x2, x3, x4, drive, damping)
        if rk4_held_step(terms, *same_args) != step_jit(terms_jit, *same_args):
            differ += 1
    n = 50_000
    t_py = timeit.timeit(lambda: rk4_held_step(terms, *args), number=n) / n
    t_nb = timeit.timeit(lambda: step_jit(terms_jit, *args), number=n) / n
    print(f"   numba {numba.__version__}: import {t_import:.2f} s, first call (compile) {t_compile:.2f} s")
    print(f"   a step: numba {t_nb * 1e6:.2f} µs, Python (peer) {t_py * 1e6:.2f} µs, ratio {t_py / t_nb:.2f}")
    print(
        f"   bit for bit over {states} random states and commands: {states - differ} equal, {differ} differ"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="processes per mode, alternated (Cython part)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per process, the best taken (Cython part)")
    ap.add_argument("--states", type=int, default=100_000, help="random states for numba's bit check")
    ap.add_argument("--numba-only", action="store_true", help=argparse.SUPPRESS)  # (part 2's own process)
    args = ap.parse_args()
    if args.numba_only:
        part_numba(args.states)
        return
    try:
        load = os.getloadavg()
        print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    part_cython(args.rounds, args.repeat)
    sys.stdout.flush()
    # numba compiles Python functions: in a process of its own that imports the tick's modules from source
    own = [sys.executable, __file__, "--numba-only", "--states", str(args.states)]
    subprocess.run(own, env=_env(pure=True), check=True)


if __name__ == "__main__":
    main()
