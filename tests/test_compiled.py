"""The compiled tick modules (setup.py: Cython, from the same source) change nothing but speed.

What a user relies on: a log made with the compiled modules is the log the source makes, bit for bit; a
module edited after it was compiled runs as edited (never the stale compiled copy); ``TWIPLAB_PURE_PYTHON=1``
runs everything from source (for a profiler); ``twiplab --version`` says which. These need a tree where
``pip install`` compiled the modules. Where none were compiled (no C compiler, no Cython) they are
skipped with that reason, unless ``TWIPLAB_EXPECT_COMPILED=1`` (set by .ci/run) makes it a failure.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, ROOT
from twiplab import _compiled
from twiplab.log.reader import read_log

PACKAGE = ROOT / "twiplab"
COMPILED = json.loads(_compiled.MANIFEST.read_text()) if _compiled.MANIFEST.is_file() else {}
WALL_CLOCK_TOPICS = {"/link/rx", "/link/tx", "/link/stats"}  # wall-clock data: differ between any two runs

if not COMPILED and os.environ.get("TWIPLAB_EXPECT_COMPILED") == "1":
    raise AssertionError("TWIPLAB_EXPECT_COMPILED=1 but pip install compiled no module (see its output)")
needs_compiled = pytest.mark.skipif(
    not COMPILED, reason="nothing was compiled at install here (no C compiler or no Cython): pure Python only"
)


def _env(pure: bool, path: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(path))
    env.pop(_compiled.PURE_PYTHON_VARIABLE, None)
    if pure:
        env[_compiled.PURE_PYTHON_VARIABLE] = "1"
    return env


def _python(*args: str, pure: bool = False, path: Path = ROOT, check: bool = True) -> str:
    """``python ARGS`` in a fresh interpreter with this tree (or ``path``) first on its path; its output
    (``check``: it exited 0), else its exit code and output."""
    r = subprocess.run(
        [sys.executable, *args], env=_env(pure, path), cwd=path, capture_output=True, text=True, timeout=300
    )
    if check:
        assert r.returncode == 0, r.stdout + r.stderr
        return r.stdout
    return f"exit {r.returncode}: {r.stdout}{r.stderr}"


def _run(out: Path, *settings: str, pure: bool) -> str:
    """``twiplab run`` of paper_sil to ``out``; its exit code and its output without the latency figures and
    the status lines (wall-clock: one every 1/run.status_rate_hz seconds of wall time, so a slower run has
    more)."""
    sets = [a for s in settings for a in ("--set", s)]
    args = ("-m", "twiplab", "run", str(EXPERIMENTS / "paper_sil.yaml"), "-o", str(out), *sets)
    said = _python(*args, pure=pure, check=False)
    said = re.sub(r"(?m)^t= *[-0-9.]+ s  θ=.*sequence gaps \d+\n", "", said)
    return re.sub(r"latency p50 \d+ µs p99 \d+ µs", "latency …", said.replace(str(out), "LOG"))


def _differences(a_path: Path, b_path: Path) -> list[str]:
    a, b = read_log(a_path), read_log(b_path)
    assert set(a.topics) == set(b.topics)
    bad = []
    for topic in sorted(set(a.topics) - WALL_CLOCK_TOPICS):
        ta, tb = a.topics[topic], b.topics[topic]
        if ta.log_time_ns.tobytes() != tb.log_time_ns.tobytes():
            bad.append(f"{topic}: log times")
        assert ta.columns.keys() == tb.columns.keys()
        for name in ta.columns:
            if name == "host_time_ns":
                continue
            x, y = np.asarray(ta.columns[name]), np.asarray(tb.columns[name])
            same = list(x) == list(y) if x.dtype == object else x.tobytes() == y.tobytes()
            if not same:
                bad.append(f"{topic}: {name}")
    return bad


@needs_compiled
@pytest.mark.parametrize(
    "settings",
    [
        ("run.duration_s=2.0",),
        # frames corrupted and dropped, then a board reset (the run stops, exit 1): the codec's error
        # paths, the daemon's and the board's
        (
            "run.duration_s=2.0",
            "device.sim.faults.corrupt_fraction=0.05",
            "device.sim.faults.drop_fraction=0.02",
            "device.sim.faults.reset_at_s=1.0",
        ),
    ],
    ids=["nominal", "faults"],
)
def test_the_compiled_modules_log_the_lockstep_run_bit_for_bit_as_their_source(
    tmp_path: Path, settings: tuple[str, ...]
) -> None:
    source, compiled = tmp_path / "source.mcap", tmp_path / "compiled.mcap"
    said = _run(source, *settings, pure=True)
    assert _run(compiled, *settings, pure=False) == said
    assert said.startswith("exit 1: " if "reset_at_s" in " ".join(settings) else "exit 0: "), said
    assert read_log(source).topics["/twip/state"].columns["pitch_rad"].size > 900
    assert _differences(source, compiled) == []


@needs_compiled
def test_the_compiled_modules_are_the_ones_imported_and_pure_python_asks_for_the_source() -> None:
    show = "import importlib; print(*(importlib.import_module(m).__file__ for m in {names!r}))"
    names = sorted(COMPILED)
    compiled = _python("-c", show.format(names=names)).split()
    assert all(not f.endswith(".py") for f in compiled), compiled
    pure = _python("-c", show.format(names=names), pure=True).split()
    assert all(f.endswith(".py") for f in pure), pure
    version = _python("-m", "twiplab", "--version")
    assert f"{len(names)} of {len(names)} compiled tick modules in use" in version
    pure_version = _python("-m", "twiplab", "--version", pure=True)
    assert "pure Python (TWIPLAB_PURE_PYTHON is set" in pure_version


@needs_compiled
def test_a_module_edited_after_it_was_compiled_runs_as_edited(tmp_path: Path) -> None:
    shutil.copytree(PACKAGE, tmp_path / "twiplab", ignore=shutil.ignore_patterns("__pycache__"))
    edited = "twiplab.integrate"
    assert edited in COMPILED
    source = tmp_path / "twiplab" / "integrate.py"
    source.write_text(source.read_text() + "\nEDITED_AFTER_THE_BUILD = True\n")
    out = _python(
        "-c",
        "import twiplab.integrate as i, twiplab.model as m\n"
        "print(i.__file__, getattr(i, 'EDITED_AFTER_THE_BUILD', False), m.__file__)\n"
        "from twiplab.cli import main; main(['--version'])",
        path=tmp_path,
    ).split("\n")
    integrate_file, flag, model_file = out[0].split()
    assert integrate_file == str(source) and flag == "True"
    assert not model_file.endswith(".py")  # the others still compiled
    assert f"{len(COMPILED) - 1} of {len(COMPILED)} compiled tick modules in use" in out[1]
    assert "changed since compiled: twiplab.integrate" in out[1]


@needs_compiled
def test_an_edited_pxd_runs_the_source_and_an_absent_one_is_no_change(tmp_path: Path) -> None:
    """The compiled estimator was built from estimation.py and its types in estimation.pxd: an edit of the
    .pxd since the build runs the source (as an edited .py does); an installed package ships no .pxd, and
    the .py alone decides there."""
    shutil.copytree(PACKAGE, tmp_path / "twiplab", ignore=shutil.ignore_patterns("__pycache__"))
    types = tmp_path / "twiplab" / "estimation.pxd"
    assert "twiplab.estimation" in COMPILED and types.is_file()
    show = "import twiplab.estimation as e, twiplab.cli as c; print(e.__file__); c.main(['--version'])"
    types.write_text(types.read_text() + "\n# edited after the build\n")
    edited = _python("-c", show, path=tmp_path).split("\n")
    assert edited[0] == str(tmp_path / "twiplab" / "estimation.py")
    assert "changed since compiled: twiplab.estimation" in edited[1]
    types.unlink()
    installed = _python("-c", show, path=tmp_path).split("\n")
    assert not installed[0].endswith(".py")
    assert f"{len(COMPILED)} of {len(COMPILED)} compiled tick modules in use" in installed[1]
    (tmp_path / "twiplab" / "estimation.py").write_text(PACKAGE.joinpath("estimation.py").read_text() + "\n")
    assert _python("-c", show, path=tmp_path).startswith(str(tmp_path / "twiplab" / "estimation.py"))


def test_without_a_manifest_nothing_is_redirected(tmp_path: Path) -> None:
    """A pure-Python install (no twiplab/_compiled.json): the finder is not installed, the source runs."""
    shutil.copytree(PACKAGE, tmp_path / "twiplab", ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    (tmp_path / "twiplab" / "_compiled.json").unlink(missing_ok=True)
    out = _python(
        "-c",
        "import sys, twiplab.daemon as d, twiplab._compiled as c\n"
        "print(d.__file__, any(isinstance(f, c.SourceWhenStale) for f in sys.meta_path))\n"
        "print(c.describe())",
        path=tmp_path,
    ).split("\n")
    assert out[0] == f"{tmp_path / 'twiplab' / 'daemon.py'} False"
    assert out[1] == "pure Python (nothing compiled at install)"


# --- the estimator, typed by twiplab/estimation.pxd: bit for bit its source, on any input -------------------


def _bits(value: object) -> object:
    """A value as something that compares equal only when it is the same bit for bit (floats by their IEEE
    bytes, −0.0 included; an exception by its type). Any NaN is "nan": IEEE 754 leaves open which of two NaN
    operands of a + or * the result carries, and a C compiler orders a commutative operation's operands as it
    likes (CPython's own build too), so a NaN's sign and payload are not a property of the source."""
    if isinstance(value, float):  # (a numpy float64 too: the source may return one, C doubles return floats)
        return "nan" if value != value else struct.pack("<d", value).hex()
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, tuple | list):
        return [_bits(v) for v in value]
    if isinstance(value, dict):
        return sorted((_bits(k), _bits(v)) for k, v in value.items())
    if isinstance(value, BaseException):
        return type(value).__name__
    return value if value is None or isinstance(value, bool) else repr(value)


def _whole_state(obj: object) -> dict[str, object]:
    """Every slot of an estimator object (the filters inside a StateEstimator too), as :func:`_bits`."""
    state: dict[str, object] = {}
    for name in type(obj).__slots__:  # type: ignore[attr-defined]
        value = getattr(obj, name)
        inner = type(value).__module__ == "twiplab.estimation"  # (the filters of a StateEstimator)
        state[name] = _whole_state(value) if inner else _bits(value)
    return state


def _estimator_samples(seed: int) -> list[tuple]:
    """Telemetry-like samples with the edge cases mixed in: duplicate and out-of-order times, gaps longer than
    reset_after_gap_s, NaN and infinite times, all-zero accelerometer frames, counts far beyond int32 and
    beyond 2^53, encoder counters wrapping around int32, float counts (NaN, inf), numpy scalars."""
    rng = random.Random(seed)
    t, left, right = 0.0, rng.randrange(-(2**31), 2**31), rng.randrange(-(2**31), 2**31)
    out: list[tuple] = []
    for k in range(1500):
        t += rng.choice((1e-3, 1e-3, 1e-3, 1e-3, 0.999e-3, 2e-3, 1.000001e-3, 0.3))
        left = ((left + rng.randint(-40, 40) + 2**31) % 2**32) - 2**31  # an int32 counter, wrapping
        right = ((right + rng.randint(-40, 40) + 2**31) % 2**32) - 2**31
        imu: list = [rng.randint(-300, 300) for _ in range(3)]
        imu += [rng.randint(-900, 900), rng.randint(-200, 200), 16384 + rng.randint(-900, 900)]
        imu += [rng.randint(-2000, 2000) for _ in range(3)]
        ts: object = t
        case = rng.randrange(40)
        if case == 0:
            ts = t - 2e-3  # out of order
        elif case == 1:
            ts = t - 1e-3 if out else t  # a duplicate time
        elif case == 2:
            t += rng.choice((0.5000001, 0.6, 3.0))  # a gap: the estimator starts over
            ts = t
        elif case == 3:
            imu[3:6] = [0, 0, 0]  # no gravity reference
        elif case == 4:
            imu[rng.randrange(9)] = rng.choice((2**31 - 1, -(2**31), 2**53 + 1, -(2**60) - 3, 10**30))
        elif case == 5:
            left, right = rng.choice(((2**40 + 7, -(2**45)), (10**20, -(10**19) - 1), (2**31 - 1, -(2**31))))
        elif case == 6:
            imu[rng.randrange(9)] = rng.choice((math.nan, -math.nan, math.inf, -math.inf, 0.5, -0.0))
        elif case == 7:
            imu[6:9] = [10**400, -1, 2]  # beyond any float: an error where the magnetometer is read
        elif case == 8:
            ts = rng.choice((math.nan, math.inf if k > 1400 else math.nan))
        elif case == 9:
            ts = np.float64(t)
            imu = [np.int64(v) if isinstance(v, int) and abs(v) < 2**62 else v for v in imu]
        elif case == 10:
            imu[0:3] = [rng.choice((2**40, -(2**41), 3 * 10**12)) for _ in range(3)]  # a huge rotation
        out.append((ts, left, right, tuple(imu)))
    return out


ESTIMATOR_SETTINGS: list[dict[str, object]] = [
    {},
    {"use_magnetometer": False},
    {"accel_compensation_filter_s": 0.0, "mahony_ki": 0.0},
    {"wheel_damping": 1.0, "encoder_offset_left_counts": 2**31 - 5, "encoder_offset_right_counts": -(10**12)},
    {"wheel_damping": 6.0, "reset_after_gap_s": 2.5, "gyro_bias_limit_rad_s": 0.0},  # cosh overflows
]


def estimator_transcript(seed: int) -> list[object]:
    """What StateEstimator (each of ESTIMATOR_SETTINGS), MahonyFilter and AngleTrackingObserver do with the
    samples of ``seed``: each call's result or exception, and every attribute after it, as :func:`_bits`.
    tests/test_compiled.py runs this in two interpreters, compiled and from source."""
    from twiplab.estimation import AngleTrackingObserver, MahonyFilter, StateEstimator

    samples = _estimator_samples(seed)
    transcript: list[object] = []

    def call(obj: object, method: str, *args: object) -> None:
        try:
            transcript.append(_bits(getattr(obj, method)(*args)))
        except (ArithmeticError, ValueError, TypeError) as exc:
            transcript.append(_bits(exc))
        transcript.append(_whole_state(obj))

    for settings in ESTIMATOR_SETTINGS:
        est = StateEstimator(**settings)  # type: ignore[arg-type]
        for t_s, left, right, imu in samples:
            call(est, "update_counts", t_s, left, right, imu)
        call(est, "update", samples[0][0], 5, -5, (1, 2, 3), (0, 0, 100), None)
        transcript.append(_bits(est.internals()))
    rng = random.Random(seed)
    special = (0.0, -0.0, math.nan, math.inf, -math.inf, 1e300, 1e-300)
    flt, obs = MahonyFilter(), AngleTrackingObserver()
    for _ in range(3000):
        values = [rng.gauss(0.0, 1.0) if rng.random() < 0.9 else rng.choice(special) for _ in range(10)]
        values[9] = rng.choice((1e-3, 1e-3, 2e-3, 0.0, -1e-3, math.nan, 0.05, values[9]))
        call(flt, "update_components", *values)
        call(obs, "update", values[0], values[9])
    return transcript


@needs_compiled
@pytest.mark.parametrize("seed", [1, 2])
def test_the_compiled_estimator_computes_what_its_source_does_bit_for_bit(seed: int) -> None:
    """twiplab.estimation is compiled with C doubles (twiplab/estimation.pxd): the same samples, edge cases
    included, give the same results, errors and internal state, bit for bit, as the source run by Python."""
    assert "twiplab.estimation" in COMPILED
    run = (
        "import json, sys, twiplab.estimation as e; from tests.test_compiled import estimator_transcript\n"
        f"print(e.__file__); json.dump(estimator_transcript({seed}), sys.stdout)"
    )
    compiled_file, compiled = _python("-c", run).split("\n", 1)
    source_file, source = _python("-c", run, pure=True).split("\n", 1)
    assert not compiled_file.endswith(".py") and source_file.endswith("estimation.py")
    said, want = json.loads(compiled), json.loads(source)
    assert len(said) == len(want)
    for k, (got, expected) in enumerate(zip(said, want, strict=True)):
        assert got == expected, f"step {k}: compiled {got!r}, source {expected!r}"
    results = [r for r in want if not isinstance(r, dict)]
    for outcome in ("ValueError", "OverflowError"):  # the edge cases were reached
        assert outcome in results, outcome
