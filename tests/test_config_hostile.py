"""Issue 11: hostile experiment files and ``--set`` overrides, through the CLI as an attacker would run it.

Every case must end in one line on stderr (``twiplab: error: ...``), exit code 2, no traceback, nothing
written, within 5 s of CPU and 1 GB of address space (kernel limits: a blow-up is killed, so it fails here
whatever the machine's load; a hang on I/O is caught by the wall-clock guard). The corpus is generated here;
no input file is checked in.
"""

from __future__ import annotations

import dataclasses
import math
import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any, get_type_hints

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from tests.conftest import EXPERIMENTS
from twiplab.config import Experiment, load_experiment_text
from twiplab.errors import ConfigError

PAPER = EXPERIMENTS / "paper_sim.yaml"
PAPER_TEXT = PAPER.read_text()
MEMORY_LIMIT = 1 << 30
CPU_LIMIT_S = 5
HANG_GUARD_S = 60  # wall clock, only against a process blocked for good (a shared CI machine may be slow)


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    resource.setrlimit(resource.RLIMIT_CPU, (CPU_LIMIT_S, CPU_LIMIT_S))


def _nested_list(depth: int) -> str:
    return "[" * depth + "]" * depth


def _laughs() -> str:
    lines = ['a0: &a0 "lol"']
    for i in range(1, 10):
        refs = ", ".join([f"*a{i - 1}"] * 10)
        lines.append(f"a{i}: &a{i} [{refs}]")
    lines.append("name: *a9")
    return "\n".join(lines) + "\n"


FILES: dict[str, str | bytes] = {
    "billion_laughs": _laughs(),
    "laughs_in_float": PAPER_TEXT.replace("rho: 5.0", "rho: &r 5.0") + "\nrun: {duration_s: *r}\n",
    "recursive_alias": "name: &a [*a]\n",
    "recursive_mapping": "controller: &c {type: smc, pid: *c}\n",
    "deep_list": "name: " + _nested_list(10_000) + "\n",
    "deep_mapping": "".join("  " * i + "a:\n" for i in range(3000)) + "  " * 3000 + "b: 1\n",
    "deep_flow_mapping": "x: " + "{a: " * 5000 + "1" + "}" * 5000 + "\n",
    "duplicate_key": PAPER_TEXT + "\ncontroller:\n  type: lqr\n",
    "duplicate_inner_key": "controller:\n  type: smc\n  rho: 1.0\n  rho: 2.0\n",
    "merge_key": "base: &b {rho: 1}\ncontroller:\n  <<: *b\n  type: smc\n",
    "huge_x0": "controller: {type: smc}\nplant:\n  x0: [" + ", ".join(["0"] * 120_000) + "]\n",
    "over_size_cap": "# " + "x" * 300_000 + "\ncontroller: {type: smc}\n",
    "long_name": f"name: {'n' * 300}\ncontroller: {{type: smc}}\n",
    "huge_string": "controller: {type: smc}\ndescription: " + "d" * 200_000 + "\n",
    "name_with_nul": 'name: "a\\0b"\ncontroller: {type: smc}\n',
    "name_traversal": "name: ../../outside\ncontroller: {type: smc}\n",
    "name_absolute": "name: /tmp/twiplab_abs\ncontroller: {type: smc}\n",
    "not_utf8": b"\xff\xfe\x00garbage\x80\x81",
    "binary_garbage": bytes(range(256)) * 20,
    "top_level_list": "- a\n- b\n",
    "two_documents": "controller: {type: smc}\n---\ncontroller: {type: lqr}\n",
    "unhashable_key": "? [a, b]\n: 1\n",
    "tab_indent": "controller:\n\ttype: smc\n",
    "huge_integer": "controller: {type: smc}\nsimulation: {seed: " + "9" * 5000 + "}\n",
    "unknown_name_long": "controller: {type: smc, beta: " + "q" * 100_000 + "}\n",
    "pow_tower_beta": PAPER_TEXT.replace('beta: "abs(x4)/40 + 7/200*sin(x4)**2"', 'beta: "9**9**9"'),
    "pow_tower_tau_B": PAPER_TEXT.replace('tau_B: "0.9*', 'tau_B: "10**10**10 + 0.9*'),
    "unary_minus_chain": PAPER_TEXT.replace('gamma: "', 'gamma: "' + "-" * 10_000),
    "unary_minus_short_chain": PAPER_TEXT.replace('gamma: "', 'gamma: "' + "-" * 1900),
    "long_sum": PAPER_TEXT.replace('tau_W: "', 'tau_W: "' + "+".join(["x2"] * 600) + " + "),
    "long_if_chain": PAPER_TEXT.replace(
        'tau_W: "', 'tau_W: "' + " if x1 > 0 else ".join(["1"] * 100) + " + "
    ),
    "nested_parentheses": PAPER_TEXT.replace('tau_W: "', 'tau_W: "' + "(" * 900 + "1" + ")" * 900 + " + "),
}


def _file_with(key: str, value: Any) -> str:
    """The paper's experiment with one setting changed (written as YAML: NaN as .nan, inf as .inf)."""
    data = yaml.safe_load(PAPER_TEXT)
    node = data
    *sections, leaf = key.split(".")
    for name in sections:
        node = node.setdefault(name, {})
    node[leaf] = value
    return yaml.safe_dump(data, allow_unicode=True)


for key, value in [
    ("safety.tilt_limit_rad", math.nan),
    ("safety.tilt_limit_rad", math.inf),
    ("safety.silence_timeout_ms", math.nan),
    ("safety.silence_timeout_ms", math.inf),
    ("safety.crc_burst_window_ms", math.nan),
    ("device.tilt_cutoff_rad", math.nan),
    ("controller.boundary_layer", math.nan),
    ("plant.torque_limit_Nm", math.nan),
    ("run.duration_s", math.nan),
    ("transport.handshake_timeout_s", math.nan),
    ("controller.rho", math.inf),
    ("controller.rate_hz", math.nan),
    ("controller.lqr.Q", [-10.0, 1.0, 100.0, 1.0]),
    ("device.watchdog_ms", 100_000),
    ("device.sim.protocol_hash", 2**40),
    ("device.sim.protocol_hash", -1),
    ("simulation.seed", -1),
    ("simulation.substeps", 1e9),
    ("plant.params.M_B", math.nan),
    ("plant.params.g", math.inf),
    ("plant.x0", [0.0, 0.0, math.nan, 0.0]),
    ("estimator.mahony_kp", math.nan),
    ("estimator.wheel_bandwidth_hz", -5.0),
]:
    FILES[f"{key}={value}"] = _file_with(key, value)

SETS = [
    "controller.rho=.nan",
    "controller.rate_hz=.nan",
    "controller.rho=.inf",
    "controller.lqr.R=-1",
    "controller.beta=9**9**9",
    "disturbance.tau_B=10**10**10",
    "disturbance.tau_W=" + "-" * 10_000 + "1",
    "view.mode=bogus",
    "simulation.seed=-1",
    "plant.x0=[0, 0, 0, 0, 0]",
    "plant.x0=" + _nested_list(20_000),
    "name=&a [*a]",
    "name=../x",
    "no_equals_sign",
    "=3",
    "a..b=1",
    "k" * 20_000 + "=1",
    "controller.rho.deeper=1",
]


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "twiplab", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=HANG_GUARD_S,
        preexec_fn=_limits,
    )


def _check_refused(r: subprocess.CompletedProcess, cwd: Path, what: str) -> None:
    assert r.returncode == 2, (what, r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, (what, r.stderr[-2000:])
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("twiplab: error: "), (what, r.stderr[:500])
    assert len(lines[0]) < 400, (what, lines[0][:500])
    assert list(cwd.iterdir()) == [], (what, list(cwd.iterdir()))


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    d = tmp_path / "cwd"
    d.mkdir()
    return d


@pytest.mark.slow
@pytest.mark.parametrize("case", list(FILES))
def test_hostile_experiment_file(case: str, tmp_path: Path, workdir: Path):
    path = tmp_path / "exp.yaml"
    content = FILES[case]
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    _check_refused(_run(["sim", str(path)], workdir), workdir, case)


@pytest.mark.slow
@pytest.mark.parametrize("item", SETS, ids=[s[:40] for s in SETS])
def test_hostile_set_override(item: str, workdir: Path):
    r = _run(["sim", str(PAPER), "--set", item], workdir)
    _check_refused(r, workdir, item[:80])
    assert "paper_sim.yaml" not in r.stderr  # issue 12.13: the error is --set's, not the file's


@pytest.mark.slow
def test_not_a_regular_file(tmp_path: Path, workdir: Path):
    fifo = tmp_path / "exp.fifo"
    os.mkfifo(fifo)  # no writer: opening it would block for good
    for path in (fifo, Path("/dev/zero"), tmp_path, tmp_path / "missing.yaml"):
        _check_refused(_run(["sim", str(path)], workdir), workdir, str(path))


# -- any YAML document is an Experiment or one ConfigError --------------------------------------------------


def _schema_keys(cls: Any) -> dict[str, Any]:
    """The schema as nested key names (for documents that reach deep into the loader)."""
    out: dict[str, Any] = {}
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        out[f.name] = _schema_keys(tp) if dataclasses.is_dataclass(tp) else None
    return out


SCHEMA_KEYS = _schema_keys(Experiment)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from(["smc", "lqr", "off", "sin(x4)**2", "9**9**9", "x1/0", "+x", "-z", "[1, 2]"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)


@st.composite
def documents(draw: st.DrawFn, keys: dict[str, Any] | None = None, depth: int = 0) -> Any:
    keys = SCHEMA_KEYS if keys is None else keys
    chosen = draw(st.lists(st.sampled_from(sorted(keys)), max_size=6, unique=True))
    doc: dict[str, Any] = {}
    for name in chosen:
        sub = keys[name]
        if sub is not None and depth < 3 and draw(st.booleans()):
            doc[name] = draw(documents(sub, depth + 1))
        else:
            doc[name] = draw(values)
    return doc


def _assert_experiment_or_one_error(text: str) -> None:
    try:
        exp = load_experiment_text(text, "h.yaml")
    except ConfigError as exc:
        msg = str(exc)
        assert msg.startswith("h.yaml") and "\n" not in msg and len(msg) < 400, msg
    else:
        assert isinstance(exp, Experiment)
        assert math.isfinite(exp.safety.tilt_limit_rad) and math.isfinite(exp.run.duration_s)


@given(documents())
def test_any_structured_document_is_an_experiment_or_one_error(doc: dict[str, Any]):
    _assert_experiment_or_one_error(yaml.safe_dump(doc, allow_unicode=True))


@given(st.text(max_size=300))
def test_any_text_is_an_experiment_or_one_error(text: str):
    _assert_experiment_or_one_error(text)


@given(st.text(alphabet=st.sampled_from(list("[]{}:,-&*!|>'\"#%@`?\n abc01.")), max_size=200))
def test_any_yaml_punctuation_is_an_experiment_or_one_error(text: str):
    _assert_experiment_or_one_error(text)
