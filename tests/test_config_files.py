"""Issue 12.12: configuration a user can work with: `twiplab init`, `twiplab config show`, the JSON Schema of
the experiment file, and edits that keep a file's comments."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

from tests.conftest import EXPERIMENTS, run_cli
from twiplab.config import load_experiment, load_experiment_text
from twiplab.config.roundtrip import edit_experiment_text
from twiplab.config.template import SCHEMA_PATH, differences, json_schema_text

# the experiment files (experiments/ also holds sweep specifications: a base experiment and axes)
SHIPPED = sorted(p for p in EXPERIMENTS.glob("*.yaml") if "axes" not in yaml.safe_load(p.read_text()))


@pytest.fixture(scope="module")
def validator() -> jsonschema.Draft202012Validator:
    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_the_checked_in_json_schema_is_generated_from_the_schema():
    assert SCHEMA_PATH.read_text(encoding="utf-8") == json_schema_text(), (
        "experiments/experiment.schema.json is out of date: run python -m twiplab.config.template"
    )
    check = [sys.executable, "-m", "twiplab.config.template", "--check"]
    r = subprocess.run(check, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_experiments_satisfy_the_json_schema(path: Path, validator):
    assert not [e.message for e in validator.iter_errors(yaml.safe_load(path.read_text()))]


@pytest.mark.parametrize(
    "doc",
    [
        {"controller": {"type": "smc", "rhoo": 1}},
        {"controller": {"type": "smc", "rho": -1}},
        {"controller": {"type": "fuzzy"}},
        {"controller": {}},
        {"controller": {"type": "smc"}, "plant": {"x0": [0, 0, 0]}},
        {"controller": {"type": "smc"}, "safety": {"tilt_limit_rad": 4}},
        {"controller": {"type": "smc"}, "name": "../escape"},
        {"controller": {"type": "smc"}, "device": {"sim": {"motor": {"gear_ratioo": 3}}}},
        {"controller": {"type": "smc"}, "device": {"clock": "lockstep"}},
    ],
)
def test_the_json_schema_refuses_what_the_loader_refuses(doc, validator):
    assert list(validator.iter_errors(doc))


@pytest.mark.parametrize("origin", [None, "paper_sim", "lab_serial", "lab_can"])
def test_init_writes_a_commented_template_with_every_key(origin, tmp_path: Path, validator):
    out = tmp_path / "exp.yaml"
    args = ["init", "-o", str(out)] + (["--from", origin] if origin else [])
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    exp = load_experiment(out)
    source = load_experiment(EXPERIMENTS / f"{origin}.yaml") if origin else None
    if source is not None:
        assert exp.resolved() == source.resolved()
    else:
        assert not differences(exp)
    # every key of the resolved experiment is written, each with its documentation as a comment
    data = yaml.safe_load(text)
    assert _keys(data) == _keys(exp.resolved())
    assert "safety:" in text and "tilt_limit_rad: 0." in text
    assert "# |θ| beyond this disarms, rad; a finite number in (0, 3.14159]" in text
    assert "# off | spawn" in text and "one of off | spawn | connect | serve | save" in text
    assert not list(validator.iter_errors(data))
    # an existing file is not replaced without --force
    r = run_cli(*args)
    assert r.returncode == 2 and "exists" in r.stderr and out.read_text() == text
    assert run_cli(*args, "--force").returncode == 0


def _keys(data, prefix=""):
    out = set()
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        out.add(key)
        if isinstance(v, dict):
            out |= _keys(v, key)
    return out


def test_init_from_an_unknown_name_is_one_line():
    r = run_cli("init", "--from", "paper_simm")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "paper_sim" in r.stderr


def test_config_show_prints_the_resolved_experiment_and_the_differences():
    r = run_cli("config", "show", str(EXPERIMENTS / "lab_can.yaml"), "--set", "controller.rho=3.5")
    assert r.returncode == 0, r.stderr
    shown = yaml.safe_load(r.stdout)
    assert shown["controller"]["rho"] == 3.5 and shown["transport"]["kind"] == "can"
    assert shown["safety"]["silence_timeout_ms"] == 50.0  # a default, filled in
    r = run_cli("config", "show", str(EXPERIMENTS / "lab_can.yaml"), "--diff", "--json")
    assert r.returncode == 0, r.stderr
    diff = json.loads(r.stdout)
    assert diff["transport"] == {"kind": "can"}
    assert diff["safety"] == {"tilt_limit_rad": 0.6}
    assert "estimator" not in diff and "rho" not in diff.get("controller", {})
    r = run_cli("config", "show", str(EXPERIMENTS / "lab_can.yaml"), "--set", "safety.tilt_limit_rad=.nan")
    assert r.returncode == 2 and r.stderr.startswith("twiplab: error: --set: safety.tilt_limit_rad")


def test_edits_keep_the_comments_of_the_file():
    text = (EXPERIMENTS / "paper_sim.yaml").read_text()
    exp = load_experiment_text(text, "paper_sim.yaml")
    edited = edit_experiment_text(
        text,
        {
            "motor": {"gear_ratio": 50.0},
            "plant": {"params": {"L": 0.1}},
            "device": {"sim": {"motor": {"max_duty": 0.9}}},
        },
    )
    assert "# Section 4.1 of the paper" in edited and "# ρ of the reaching condition (27)" in edited
    new = load_experiment_text(edited, "edited.yaml")
    assert (
        new.motor.gear_ratio == 50.0
        and new.plant.params.L == 0.1
        and new.device.sim.motor == {"max_duty": 0.9}
    )
    assert differences(new, exp) == {
        "plant": {"params": {"L": 0.1}},
        "motor": {"gear_ratio": 50.0},
        "device": {"sim": {"motor": {"max_duty": 0.9}}},
    }
