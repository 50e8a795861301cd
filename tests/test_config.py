"""The experiment configuration: immutable data, derived expressions, --set, YAML words, recorded logs."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
from dataclasses import replace

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS
from twiplab.config import (
    Experiment,
    experiment_from_log_metadata,
    load_experiment,
    load_experiment_text,
)
from twiplab.control.factory import make_controller
from twiplab.errors import ConfigError, ExpressionError
from twiplab.log.writer import experiment_metadata
from twiplab.motor import DCMotorParams
from twiplab.sim import simulate

PAPER = EXPERIMENTS / "paper_sim.yaml"


def test_an_experiment_cannot_be_changed_in_place():
    exp = load_experiment(PAPER)
    with pytest.raises(dataclasses.FrozenInstanceError):
        exp.controller.rho = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        exp.name = "other"  # type: ignore[misc]


def test_replace_keeps_the_parsed_bounds_and_the_source():
    """Issue 9: a copy made by dataclasses.replace used to log NaN for every β bound and warn of a
    disturbance beyond its bound that was not there."""
    exp = load_experiment(PAPER, ["simulation.duration_s=1.0"])
    copy = replace(exp, controller=replace(exp.controller, rho=5.0))
    assert copy.source == str(PAPER) and copy.text == exp.text
    result = simulate(copy)
    assert np.isfinite(result.beta_bound).all() and result.beta_bound.max() > 0
    assert result.matched_within.all() and result.unmatched_within.all()
    assert not [e for e in result.events if e[2] == "disturbance_exceeds_bound"]


def test_replace_derives_the_expression_of_the_new_text():
    exp = load_experiment(PAPER)
    copy = replace(exp, disturbance=replace(exp.disturbance, tau_B="0.5*x4"))
    assert copy.disturbance.tau_B_expr(0.0, 0.0, 0.0, 0.0, 2.0) == pytest.approx(1.0)
    assert exp.disturbance.tau_B_expr.text != copy.disturbance.tau_B_expr.text


def test_replace_refuses_a_value_outside_its_domain():
    exp = load_experiment(PAPER)
    for bad in (math.nan, math.inf, -1.0, 0.0):
        with pytest.raises(ConfigError, match=r"safety\.tilt_limit_rad: must be a finite number in \(0, "):
            replace(exp.safety, tilt_limit_rad=bad)
    with pytest.raises(ConfigError, match=r"controller\.beta"):
        replace(exp.controller, beta="x9")


def test_an_experiment_pickles_with_its_expressions():
    exp = load_experiment(PAPER)
    _ = exp.controller.beta_expr  # cached on the instance
    back = pickle.loads(pickle.dumps(exp))
    assert back == exp
    assert back.controller.beta_expr(0, 0, 0, 0, 1.5) == exp.controller.beta_expr(0, 0, 0, 0, 1.5)


def test_motor_is_typed_and_device_motor_overrides_it():
    exp = load_experiment(PAPER, ["motor.gear_ratio=50", "device.sim.motor.armature_resistance_ohm=3.0"])
    assert isinstance(exp.motor, DCMotorParams) and exp.motor.gear_ratio == 50.0
    dev = exp.device_motor_params()
    assert dev.gear_ratio == 50.0 and dev.armature_resistance_ohm == 3.0
    with pytest.raises(ConfigError, match=r"motor\.gear_ratioo: unknown key"):
        load_experiment(PAPER, ["motor.gear_ratioo=50"])
    with pytest.raises(
        ConfigError, match=r"device\.sim\.motor\.max_duty: must be a finite number in \(0, 1\]"
    ):
        load_experiment(PAPER, ["device.sim.motor.max_duty=1.5"])


def test_design_error_names_the_key_it_refers_to():
    exp = load_experiment(PAPER, ["controller.delta=[6.9, 2.2, -13.7]"])
    with pytest.raises(ConfigError) as err:
        make_controller(exp)
    assert err.value.key == "controller.delta" and "Lemma 1" in err.value.problem
    exp = load_experiment(PAPER, ["controller.Q=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]"])
    with pytest.raises(ConfigError) as err:
        make_controller(exp)
    assert err.value.key == "controller.Q"


def test_set_errors_name_set_not_the_file():
    """Issue 12.13."""
    with pytest.raises(ConfigError) as err:
        load_experiment(PAPER, ["controller.rho=-3"])
    assert str(err.value).startswith("--set: controller.rho: must be")
    with pytest.raises(ConfigError) as err:
        load_experiment(PAPER, ["controller.rhoo=3"])
    assert str(err.value).startswith("--set: controller.rhoo: unknown key")
    with pytest.raises(ConfigError) as err:
        load_experiment(PAPER, ["plant.x0=[0, 0, nan, 0]"])
    assert err.value.source == "--set"
    # an error in the file itself still names the file, even with an unrelated --set
    with pytest.raises(ConfigError) as err:
        load_experiment_text("controller: {type: smc, rho: -1}\n", "exp.yaml", ["run.duration_s=2"])
    assert str(err.value).startswith("exp.yaml: controller.rho: must be")


@pytest.mark.parametrize("word", ["off", "spawn", "save"])
def test_yaml_words_meet_enums_as_written(word):
    """Issue 10 host.5: YAML 1.1 read `off` as false and the error said `got False`."""
    exp = load_experiment(PAPER, [f"view.mode={word}"])
    assert exp.view.mode == word
    exp = load_experiment_text(f"controller: {{type: smc}}\nview: {{mode: {word}}}\n", "exp.yaml")
    assert exp.view.mode == word


def test_boolean_settings_accept_yaml_words_and_numbers_read_as_numbers():
    for word, value in (("yes", True), ("no", False), ("on", True), ("off", False), ("true", True)):
        assert load_experiment(PAPER, [f"run.arm={word}"]).run.arm is value
    assert load_experiment(PAPER, ["controller.rho=1e3"]).controller.rho == 1000.0
    with pytest.raises(ConfigError, match="expected true or false"):
        load_experiment(PAPER, ["run.arm=1"])
    with pytest.raises(ConfigError, match="expected an integer, got '0755'"):
        load_experiment(PAPER, ["simulation.seed=0755"])  # YAML 1.1 would read an octal 493


def test_new_keys_have_their_defaults_and_domains():
    exp = load_experiment(PAPER)
    assert exp.log.flush_interval_s == 0.5
    assert exp.safety.arm_timeout_ms == 200
    assert exp.estimator.imu_axes == ("+x", "+y", "+z")
    assert exp.estimator.encoder_signs == (1, 1)
    frd = load_experiment(PAPER, ['estimator.imu_axes=["+x", "-y", "-z"]', "estimator.encoder_signs=[1, -1]"])
    assert frd.estimator.imu_axes == ("+x", "-y", "-z") and frd.estimator.encoder_signs == (1, -1)
    for bad, why in (
        ('estimator.imu_axes=["+x", "+x", "+z"]', "each of x, y, z once"),
        ('estimator.imu_axes=["x", "+y", "+z"]', "must be one of"),
        ("estimator.encoder_signs=[1, 0]", "one of -1, 1"),
        ("log.flush_interval_s=0", "(0, 60]"),
        ("log.flush_interval_s=61", "(0, 60]"),
        ("safety.arm_timeout_ms=0", "1..10000"),
    ):
        with pytest.raises(ConfigError, match=why.replace("(", r"\(").replace("]", r"\]")):
            load_experiment(PAPER, [bad])


@pytest.mark.parametrize(
    "name", ["../escape", "/abs/path", "a/b", "nul\x00byte", "x" * 101, "", ".hidden", "line\nbreak"]
)
def test_name_must_be_a_safe_file_name(name):
    with pytest.raises(ConfigError, match=r"^exp\.yaml: name: must"):
        load_experiment_text(f"name: {json.dumps(name)}\ncontroller: {{type: smc}}\n", "exp.yaml")


def test_expressions_that_fail_at_run_time_raise_a_clean_error_with_key_and_time():
    exp = load_experiment(PAPER, ["disturbance.tau_B=sqrt(-x4)"])  # fine at the origin, not later
    with pytest.raises(ExpressionError) as err:
        exp.disturbance.tau_B_expr(0.25, 0.0, 0.0, 0.0, 1.0)
    assert err.value.key == "disturbance.tau_B" and err.value.t == 0.25
    assert str(err.value).startswith("disturbance.tau_B: ") and "t = 0.25 s" in str(err.value)
    exp = load_experiment(PAPER, ["controller.gamma=exp(x2)"])
    with pytest.raises(ExpressionError, match=r"controller\.gamma: .* at t = 1 s"):
        exp.controller.gamma_expr(1.0, 0.0, 1000.0, 0.0, 0.0)


def test_the_recorded_experiment_is_read_back_from_log_metadata():
    exp = load_experiment(PAPER, ["controller.rho=3.5", "view.mode=off"])
    meta = experiment_metadata(exp)
    back = experiment_from_log_metadata(meta, "run.mcap (recorded experiment)")
    assert back == exp
    assert back.source == str(PAPER) and back.text == exp.text
    again = experiment_from_log_metadata(meta, "run.mcap (recorded experiment)", ["controller.rho=2.0"])
    assert again.controller.rho == 2.0
    # a log written before a key existed still reads (defaults fill in), one written with only the text too
    old = json.loads(meta["resolved"])
    del old["log"], old["safety"]["arm_timeout_ms"]
    old["motor"] = {}
    assert experiment_from_log_metadata({"resolved": json.dumps(old)}, "old.mcap") == replace(
        exp, source="old.mcap", text=""
    )
    assert experiment_from_log_metadata({"yaml": exp.text}, "x.mcap").controller.rho == 5.0
    for damaged, why in (
        ({"resolved": "{not json"}, "not valid JSON"),
        ({"resolved": "[" * 100_000}, "not valid JSON"),
        ({"resolved": json.dumps({"controller": {"type": "smc", "rho": math.nan}})}, "controller.rho"),
        ({}, "no experiment recorded"),
    ):
        with pytest.raises(ConfigError, match=why) as err:
            experiment_from_log_metadata(damaged, "bad.mcap (recorded experiment)")
        assert err.value.source == "bad.mcap (recorded experiment)"


def test_every_shipped_experiment_loads():
    for path in sorted(EXPERIMENTS.glob("*.yaml")):
        if path.stem.startswith("sweep_"):
            continue  # a sweep specification (a base experiment and axes), not an experiment
        assert isinstance(load_experiment(path), Experiment), path
