"""What compiling the lockstep tick would buy (issue 15's 20× row), measured on this tree's own source.

The two ways issue 15 names, each applied to the code as it is (no second copy of anything):

1. **Cython, untyped**: a copy of this tree with the tick's modules (:data:`HOT`) compiled in place by
   Cython (``annotation_typing=False``: Python objects throughout, so Python's float operations in Python's
   order; ``-O2 -ffp-contract=off``). Printed: the no-sink tick of both trees (bench_tick.py's harness,
   alternated, best of ``--rounds`` processes × ``--repeat`` runs), and a lockstep log of paper_sil from
   each tree, compared topic by topic with ``read_log`` (floats bitwise; the link's bytes, statistics and
   host clock are wall-clock data and left out).
2. **numba**: the plant's RK4 step (:func:`twiplab.integrate.rk4_held_step`) and eq. (4)'s terms
   (:func:`twiplab.model.make_eq4_terms`) compiled by ``numba.njit`` as they are written. Printed: the
   time to import numba and to compile, a step's time against the Python step's (the peer), and whether
   the two agree bit for bit over ``--states`` random states and commands.

Needs ``pip install cython numba`` (neither is a dependency of twiplab) and a C compiler with Python's
headers. A machine without them prints which part it cannot measure.

    python benchmarks/bench_compiled.py [--rounds 3] [--repeat 5] [--states 100000]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the modules a lockstep tick runs through: board, server, link, pipe, codec, pipeline, estimator, SMC,
# recorder, daemon (not log/process.py: its writer process starts as ``python -m``, which needs a .py)
HOT = (
    "daemon.py",
    "session.py",
    "device/simstm32.py",
    "device/server.py",
    "sensors.py",
    "motor.py",
    "model.py",
    "integrate.py",
    "estimation.py",
    "control/smc.py",
    "pipeline.py",
    "recorder.py",
    "link.py",
    "transport/pipe.py",
    "protocol/codec.py",
)
# wall-clock data, different between any two runs of one tree
WALL_CLOCK_TOPICS = {"/link/rx", "/link/tx", "/link/stats"}


def _bench_tick() -> object:
    spec = importlib.util.spec_from_file_location("bench_tick", ROOT / "benchmarks" / "bench_tick.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compiled_copy(where: Path) -> Path:
    """A copy of this tree's package and experiments with :data:`HOT` built in place by Cython."""
    tree = where / "cython"
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "*.c")
    shutil.copytree(ROOT / "twiplab", tree / "twiplab", ignore=ignore)
    shutil.copytree(ROOT / "experiments", tree / "experiments")
    env = dict(os.environ, CFLAGS="-O2 -ffp-contract=off")
    directives = ["-X", "language_level=3", "-X", "annotation_typing=False", "-X", "binding=True"]
    cmd = [sys.executable, "-m", "Cython.Build.Cythonize", "-i", "-q", "-j", "2", *directives]
    subprocess.run([*cmd, *(f"twiplab/{m}" for m in HOT)], cwd=tree, env=env, check=True, capture_output=True)
    built = sorted(str(p.relative_to(tree)) for p in (tree / "twiplab").rglob("*.so"))
    if len(built) != len(HOT):
        raise RuntimeError(f"Cython built {len(built)} of {len(HOT)} modules: {built}")
    return tree


def lockstep_log(tree: Path, out: Path) -> Path:
    env = dict(os.environ, PYTHONPATH=str(tree))
    experiment = tree / "experiments" / "paper_sil.yaml"
    cmd = [sys.executable, "-m", "twiplab", "run", str(experiment), "-o", str(out)]
    subprocess.run(cmd, env=env, cwd=out.parent, check=True, capture_output=True)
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
    print("1. Cython, untyped, on the tick's modules (the same source)")
    try:
        import Cython
    except ImportError:
        print("   not measured: Cython is not installed (pip install cython)")
        return
    bench_tick = _bench_tick()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        try:
            tree = compiled_copy(Path(tmp))
        except (subprocess.CalledProcessError, RuntimeError) as exc:
            print(f"   not measured: the build failed ({exc})")
            return
        version = getattr(Cython, "__version__", "?")
        print(f"   Cython {version}: {len(HOT)} modules built in {time.perf_counter() - t0:.0f} s")
        best: dict[str, float] = {}
        ticks = 0.0
        for _ in range(rounds):
            for name, where in (("compiled", tree), ("this tree (peer)", ROOT)):
                r = bench_tick.measure(where, repeat)  # type: ignore[attr-defined]
                best[name] = min(best.get(name, math.inf), r["best_s"])
                ticks, duration = r["ticks"], r["duration_s"]
        print(f"   no-sink tick, paper_sil, best of {rounds}×{repeat} runs per tree, alternated:")
        for name, seconds in best.items():
            print(
                f"     {name:18s} {seconds / ticks * 1e6:5.1f} µs/tick  {duration / seconds:5.1f}× real time"
            )
        print(f"     ratio this tree / compiled: {best['this tree (peer)'] / best['compiled']:.2f}")
        logs = Path(tmp) / "logs"
        logs.mkdir()
        a = lockstep_log(ROOT, logs / "python.mcap")
        b = lockstep_log(tree, logs / "compiled.mcap")
        n, bad = differing_columns(a, b)
        verdict = "identical" if not bad else f"DIFFERENT in {len(bad)} columns: {', '.join(bad[:8])}"
        print(f"   lockstep log of paper_sil, {n} deterministic topics: {verdict}")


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
    ap.add_argument("--rounds", type=int, default=3, help="processes per tree, alternated (Cython part)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per process, the best taken (Cython part)")
    ap.add_argument("--states", type=int, default=100_000, help="random states for numba's bit check")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    try:
        load = os.getloadavg()
        print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    part_cython(args.rounds, args.repeat)
    part_numba(args.states)


if __name__ == "__main__":
    main()
