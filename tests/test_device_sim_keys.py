"""``device`` holds what reaches real firmware; ``device.sim`` what only the simulated board has (issue 10).

An experiment file (or ``--set``) with a simulated-board key directly under ``device`` is refused with one
line naming its new place; the experiment recorded in an older log (the replay recordings were made before the
move) still loads, with those keys migrated.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from tests.conftest import EXPERIMENTS, ROOT, run_cli
from twiplab.config import DeviceConfig, experiment_from_log_metadata, load_experiment
from twiplab.daemon import _DEVICE_PARAMETERS
from twiplab.errors import ConfigError
from twiplab.log import read_log

SIL = EXPERIMENTS / "paper_sil.yaml"
OLD_LOG = ROOT / "replay" / "sil_corrupted.mcap"  # recorded with device.clock, device.faults, device.seed

# a valid value of each moved key, written as it was before the move
OLD_VALUES = {
    "clock": "realtime",
    "substeps": "2",
    "battery_voltage_V": "11.5",
    "hold_until_armed": "false",
    "motor": "{max_duty: 0.9}",
    "sensors": "{gyro_noise_std_rad_s: 0.001}",
    "faults": "{drop_fraction: 0.01}",
    "protocol_hash": "0x12345678",
    "seed": "3",
}


def test_device_holds_exactly_what_the_host_writes_to_the_board():
    # what reaches real firmware: the keys the daemon writes with ParamSet at session start
    written = {key for _, key in _DEVICE_PARAMETERS}
    kept = {f"device.{f.name}" for f in dataclasses.fields(DeviceConfig) if f.name != "sim"}
    assert kept == written
    assert set(DeviceConfig.MOVED_KEYS) == set(OLD_VALUES)


@pytest.mark.parametrize("name", sorted(OLD_VALUES))
def test_an_old_device_key_in_a_file_names_its_new_place(name: str, tmp_path: Path):
    exp = tmp_path / "old.yaml"
    exp.write_text(f"controller: {{type: smc}}\ndevice:\n  {name}: {OLD_VALUES[name]}\n")
    with pytest.raises(ConfigError) as err:
        load_experiment(exp)
    assert str(err.value) == f"{exp}: device.{name}: moved to device.sim.{name}"
    # the same key under device.sim is accepted
    exp.write_text(f"controller: {{type: smc}}\ndevice:\n  sim:\n    {name}: {OLD_VALUES[name]}\n")
    load_experiment(exp)


def test_twiplab_run_with_an_old_key_is_one_line_exit_2_nothing_written(tmp_path: Path):
    exp = tmp_path / "old.yaml"
    exp.write_text("name: old\ncontroller: {type: smc}\ntransport: {kind: sim}\ndevice:\n  clock: lockstep\n")
    out = tmp_path / "run.mcap"
    r = run_cli("run", str(exp), "-o", str(out))
    assert r.returncode == 2
    assert r.stderr == f"twiplab: error: {exp}: device.clock: moved to device.sim.clock\n"
    assert "Traceback" not in r.stderr + r.stdout and not out.exists()


def test_an_old_key_given_with_set_names_set():
    r = run_cli("simdevice", str(SIL), "--set", "device.faults.drop_fraction=0.1", "--duration", "1")
    assert r.returncode == 2
    assert r.stderr == "twiplab: error: --set: device.faults: moved to device.sim.faults\n"


def test_the_experiment_recorded_in_an_older_log_loads_with_its_keys_migrated():
    meta = read_log(OLD_LOG).metadata["twiplab.experiment"]
    recorded = json.loads(meta["resolved"])["device"]
    assert recorded["clock"] == "lockstep" and "sim" not in recorded  # the old layout, as recorded
    exp = experiment_from_log_metadata(meta, "old.mcap")
    sim = exp.device.sim
    assert (sim.clock, sim.seed, sim.faults.corrupt_fraction, sim.faults.drop_fraction) == (
        "lockstep",
        7,
        0.05,
        0.02,
    )
    assert exp.device.telemetry_rate_hz == 500 and exp.device.watchdog_ms == 100
    # a log holding only the text as written (no resolved settings) migrates the same way
    text = "controller: {type: smc}\ndevice:\n  watchdog_ms: 80\n  clock: realtime\n  faults: {seed: 4}\n"
    exp = experiment_from_log_metadata({"yaml": text}, "old.mcap")
    assert (exp.device.watchdog_ms, exp.device.sim.clock, exp.device.sim.faults.seed) == (80, "realtime", 4)
    # but a --set with an old key given now is the user's, and refused
    with pytest.raises(ConfigError, match=r"^--set: device\.seed: moved to device\.sim\.seed$"):
        experiment_from_log_metadata(meta, "old.mcap", ["device.seed=3"])
