"""The command line as a user meets it: sim writes a log and a summary; bad input is one line, exit 2."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS
from twiplab.log import read_log


def test_sim_writes_log_and_prints_summary(cli, tmp_path):
    out = tmp_path / "run.mcap"
    r = cli("sim", str(EXPERIMENTS / "paper_sim_nominal.yaml"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    for words in ("reaching time", "settling time", "peak |θ|", "peak |u|", "final ‖x‖"):
        assert words in r.stdout
    log = read_log(out)
    assert len(log.topic("/twip/state")) == 5000


def test_export_csv_has_one_row_per_controller_sample(cli, tmp_path):
    out = tmp_path / "run.mcap"
    assert cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "-o", str(out)).returncode == 0
    table = tmp_path / "out.csv"
    r = cli("export", str(out), "--csv", str(table))
    assert r.returncode == 0, r.stderr
    with open(table) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5000
    assert set(("t", "psi", "psi_dot", "theta", "theta_dot", "u", "sigma")) <= set(rows[0])
    log = read_log(out)
    ctrl = log.topic("/twip/control")
    assert float(rows[1234]["sigma"]) == ctrl["sigma"][1234]
    assert float(rows[1234]["u"]) == ctrl["u_applied_Nm"][1234]
    assert float(rows[0]["theta"]) == pytest.approx(0.4363)
    assert np.isclose(float(rows[-1]["t"]), 4.999)


BAD = [
    ("controller:\n  typ: smc\n", "controller.typ", "unknown key"),
    ("plant: {}\n", "controller.type", "required key is missing"),
    ("controller: {type: mpc}\n", "controller.type", "must be one of"),
    ("controller: {type: smc, rho: fast}\n", "controller.rho", "expected a number"),
    ("controller: {type: smc, beta: 'abs(x4'}\n", "controller.beta", "does not parse"),
    ("controller: {type: smc, gamma: 'x9*2'}\n", "controller.gamma", "unknown variable 'x9'"),
    (
        "controller: {type: smc}\ndisturbance: {tau_W: 'os.system(1)'}\n",
        "disturbance.tau_W",
        "unknown function",
    ),
    ("controller: {type: smc}\nplant: {x0: [0, 0]}\n", "plant.x0", "4 items"),
    ("controller: [smc\n", "", "not valid YAML"),
]


@pytest.mark.parametrize("text, key, problem", BAD)
def test_bad_experiment_is_one_line_exit_2_and_nothing_written(cli, tmp_path, text, key, problem):
    exp = tmp_path / "bad.yaml"
    exp.write_text(text)
    out = tmp_path / "run.mcap"
    r = cli("sim", str(exp), "-o", str(out))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(exp) in lines[0] and key in lines[0] and problem in lines[0]
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_missing_experiment_file(cli, tmp_path):
    r = cli("sim", str(tmp_path / "nope.yaml"), "-o", str(tmp_path / "x.mcap"))
    assert r.returncode == 2 and "nope.yaml: no such file" in r.stderr


def test_export_of_a_non_mcap_file(cli, tmp_path):
    bogus = tmp_path / "not.mcap"
    bogus.write_text("hello")
    r = cli("export", str(bogus), "--csv", str(tmp_path / "o.csv"))
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
