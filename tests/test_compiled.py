"""The compiled tick modules (setup.py: Cython, from the same source) change nothing but speed.

What a user relies on: a log made with the compiled modules is the log the source makes, bit for bit; a
module edited after it was compiled runs as edited (never the stale compiled copy); ``TWIPLAB_PURE_PYTHON=1``
runs everything from source (for a profiler); ``twiplab --version`` says which. These need a tree where
``pip install`` compiled the modules. Where none were compiled (no C compiler, no Cython) they are
skipped with that reason, unless ``TWIPLAB_EXPECT_COMPILED=1`` (set by .ci/run) makes it a failure.
"""

from __future__ import annotations

import json
import os
import re
import shutil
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
    """``twiplab run`` of paper_sil to ``out``; its exit code and its output without the latency figures
    (wall-clock)."""
    sets = [a for s in settings for a in ("--set", s)]
    args = ("-m", "twiplab", "run", str(EXPERIMENTS / "paper_sil.yaml"), "-o", str(out), *sets)
    said = _python(*args, pure=pure, check=False)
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
