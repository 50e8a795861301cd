"""``twiplab fit``: least squares on device recordings recovers the parameters the simulated STM32 ran with.

The recordings come from the full stack in-process (``twiplab run`` against the lockstep simulated board,
default sensor noise). The board's motors (``device.sim.motor``) and its friction (``disturbance``, which the
simulated board applies to its plant) are set to KNOWN values unlike the host's model (``motor``: the
datasheet defaults, no friction). The fit sees only what a real log has (Telemetry, the estimator's
pitch); the expected values below are computed here from those known constants, not by twiplab.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, run_cli
from twiplab.cli import main
from twiplab.config import load_experiment
from twiplab.fit import model_accelerations
from twiplab.log import read_log
from twiplab.model import Coefficients, TwipParameters, xdot

SIL = EXPERIMENTS / "paper_sil.yaml"

# The simulated device's "real" motors and friction (the host's model keeps the defaults of twiplab.motor:
# k_t = 8.4848e-3 N·m/A, k_e = 1.15748e-2 V·s/rad, R_a = 2.1818 Ω, 30:1, 12 V, efficiency 1).
GEAR = 30.0
SUPPLY_V = 12.0
TRUE_KT = 0.0098  # N·m/A
TRUE_KE = 0.0095  # V·s/rad
TRUE_RA = 2.4  # Ω
TRUE_A = GEAR * TRUE_KT * SUPPLY_V / TRUE_RA  # stall torque of one motor, N·m  (1.47, host model: 1.40)
TRUE_B = GEAR**2 * TRUE_KT * TRUE_KE / TRUE_RA  # back-EMF damping, N·m·s/rad  (0.0349, host: 0.0405)
TRUE_FB = 0.03  # N·m, joint Coulomb friction of both wheels
TRUE_CW = 0.025  # N·m·s/rad, ground viscous friction (the paper's disturbance has 0.0275·x2)
WIDTH = 0.1  # rad/s, the Coulomb law's width (fit's default --coulomb-width)
TRUTH = {"a": TRUE_A, "b": TRUE_B, "f_B": TRUE_FB, "c_W": TRUE_CW}

DEVICE = (
    f"device.sim.motor.torque_constant_Nm_per_A={TRUE_KT}",
    f"device.sim.motor.back_emf_V_s_per_rad={TRUE_KE}",
    f"device.sim.motor.armature_resistance_ohm={TRUE_RA}",
    f"disturbance.tau_B=-{TRUE_FB}*tanh((x2 - x4)/{WIDTH})",
    f"disturbance.tau_W={TRUE_CW}*x2",
)
# Excitation: the paper's balancing run from θ0 = 0.4363 rad (SMC, whose switching moves the wheels back
# and forth every millisecond: motor and Coulomb friction), and two LQR runs from upright that drive to a
# wheel angle of ±5 rad and stop there (rolling: the ground friction).
RUNS = {
    "balance": ("run.duration_s=4",),
    "forward": ("run.duration_s=4", "controller.type=lqr", "plant.x0=[0,0,0,0]", "reference.x_d=[5,0,0,0]"),
    "back": ("run.duration_s=4", "controller.type=lqr", "plant.x0=[0,0,0,0]", "reference.x_d=[-5,0,0,0]"),
}


def record(path: Path, *overrides: str) -> Path:
    """``twiplab run experiments/paper_sil.yaml -o PATH --set ...`` in this process."""
    args = ["run", str(SIL), "-o", str(path), "--view", "off"]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 0
    return path


def fit_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[dict, str]:
    """``twiplab fit ARGS --json`` in this process: the parsed JSON and what went to stderr."""
    capsys.readouterr()
    assert main(["fit", *args, "--json"]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def by_name(doc: dict) -> dict[str, dict]:
    return {q["name"]: q for q in doc["parameters"]}


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    d = tmp_path_factory.mktemp("fit")
    return [str(record(d / f"{name}.mcap", *DEVICE, *extra)) for name, extra in RUNS.items()]


@pytest.fixture(scope="module")
def fitted(recordings: list[str], tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("fitted") / "fitted.yaml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["fit", *recordings, "--json", "-o", str(out)]) == 0
    return json.loads(buf.getvalue()), out


def test_recovers_the_devices_motor_and_friction_within_5_percent(fitted: tuple[dict, Path]) -> None:
    doc, _ = fitted
    got = by_name(doc)
    assert set(got) == set(TRUTH)
    for name, true in TRUTH.items():
        q = got[name]
        err = q["estimate"] - true
        assert abs(err) < 0.05 * true, (name, q["estimate"], true)
        # the 95 % interval is honest: the truth lies inside it, or close (2 half-widths)
        assert abs(err) <= 2.0 * q["ci95"], (name, q["estimate"], q["ci95"], true)
    # the host's model was the datasheet motor without friction: the fit says how far off it was
    assert got["a"]["experiment"] == pytest.approx(1.4, rel=1e-6)
    assert got["a"]["relative_change"] == pytest.approx(TRUE_A / 1.4 - 1.0, abs=0.05)
    assert not doc["warnings"]
    assert doc["segments"] == 3 and doc["duration_s"] > 10.0


def test_written_experiment_loads_with_the_fitted_values_and_runs(
    fitted: tuple[dict, Path], recordings: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc, out = fitted
    got = by_name(doc)
    exp = load_experiment(out)
    m = exp.motor_params()
    # what the host now believes about its motors: a and b as fitted (k_t/R_a and k_e, the identifiable
    # combinations, with the gear ratio, supply voltage and R_a kept)
    assert (m.gear_ratio, m.supply_voltage_V, m.gearbox_efficiency) == (GEAR, SUPPLY_V, 1.0)
    a = m.gear_ratio * m.torque_constant_Nm_per_A * m.supply_voltage_V / m.armature_resistance_ohm
    b = m.gear_ratio**2 * m.torque_constant_Nm_per_A * m.back_emf_V_s_per_rad / m.armature_resistance_ohm
    assert a == pytest.approx(got["a"]["estimate"], rel=1e-9)
    assert b == pytest.approx(got["b"]["estimate"], rel=1e-9)
    assert a == pytest.approx(TRUE_A, rel=0.05) and b == pytest.approx(TRUE_B, rel=0.05)
    assert m.back_emf_V_s_per_rad == pytest.approx(TRUE_KE, rel=0.05)  # k_e alone is identifiable
    # the friction the simulators will apply: τ_W = c_W·x2, τ_B = −f_B·tanh((x2 − x4)/ω_s)
    tau_W, tau_B = exp.disturbance.tau_W_expr, exp.disturbance.tau_B_expr
    assert tau_W is not None and tau_B is not None
    assert tau_W(0.0, 0.0, 2.0, 0.0, 0.0) == pytest.approx(2.0 * got["c_W"]["estimate"], rel=1e-5)
    assert tau_B(0.0, 0.0, 5.0, 0.0, 0.0) == pytest.approx(-got["f_B"]["estimate"], rel=1e-5)
    assert tau_B(0.0, 0.0, 0.0, 0.0, WIDTH) == pytest.approx(
        got["f_B"]["estimate"] * math.tanh(1.0), rel=1e-5
    )
    # the simulated device itself is unchanged: still the "real" motors
    assert exp.device.sim.motor["torque_constant_Nm_per_A"] == TRUE_KT
    assert exp.name == "paper_sil_fitted"
    # it runs: the full stack with the fitted host model balances the robot
    log_path = tmp_path / "check.mcap"
    assert main(["run", str(out), "-o", str(log_path), "--view", "off", "--set", "run.duration_s=2"]) == 0
    truth = read_log(log_path).topic("/sim/truth")
    assert np.max(np.abs(truth["pitch_rad"][truth.t > 1.5])) < 0.05
    # fed back: fitting the same recordings against the written file finds nothing left to change
    again = by_name(fit_json(capsys, *recordings, "--experiment", str(out))[0])
    for name in TRUTH:
        assert again[name]["experiment"] == pytest.approx(got[name]["estimate"], rel=1e-3), name
        assert abs(again[name]["relative_change"]) < 1e-3, name


def test_geometry_option_recovers_L_and_J_from_a_wrong_start(
    recordings: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    table1 = TwipParameters()  # what the simulated plant is
    # start the fit from a plant unlike the simulated one: L 0.08 m (true 0.09), J_θp 0.0035 (true 0.0027)
    wrong = ["--set", "plant.params.L=0.08", "--set", "plant.params.J_theta=0.0035"]
    got = by_name(fit_json(capsys, *recordings, "--geometry", *wrong)[0])
    assert got["L"]["experiment"] == pytest.approx(0.08) and got["J_theta"]["experiment"] == 0.0035
    for name, true in (("L", table1.L), ("J_theta", table1.J_theta), *TRUTH.items()):
        q = got[name]
        assert abs(q["estimate"] - true) < 0.05 * true, (name, q["estimate"], true)
        assert abs(q["estimate"] - true) <= 2.0 * q["ci95"], (name, q["estimate"], q["ci95"], true)


def test_table_names_parameters_and_what_is_written(
    recordings: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["fit", *recordings]) == 0
    text = capsys.readouterr().out
    for needle in (
        "stall torque a, per motor",
        "ground viscous friction c_W",
        "motor.torque_constant_Nm_per_A",
        "motor.back_emf_V_s_per_rad",
        "disturbance.tau_B",
        "condition number",
    ):
        assert needle in text


def test_a_run_that_hardly_moves_is_flagged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # balancing from upright: the robot stands still, only the SMC's switching moves the wheels a little
    log = record(tmp_path / "still.mcap", *DEVICE, "run.duration_s=2", "plant.x0=[0,0,0,0]")
    doc, err = fit_json(capsys, str(log))
    flagged = {w.split(" ")[0] for w in doc["warnings"]}
    assert {"f_B", "c_W"} <= flagged
    assert "poorly determined" in err


def test_duty_is_scaled_by_the_logged_battery_voltage(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a board on a 10.8 V battery (it reports it in Telemetry); its motors see 10.8 V at full duty
    low = ("device.sim.battery_voltage_V=10.8", "device.sim.motor.supply_voltage_V=10.8")
    log = str(record(tmp_path / "low.mcap", *DEVICE, *low, *RUNS["balance"]))
    doc, _ = fit_json(capsys, log)
    assert doc["battery_V"] == pytest.approx(10.8)
    # a is the stall torque at the model's 12 V: the motor constant, independent of the battery's state
    assert by_name(doc)["a"]["estimate"] == pytest.approx(TRUE_A, rel=0.02)
    ignored, _ = fit_json(capsys, log, "--no-battery")
    assert by_name(ignored)["a"]["estimate"] == pytest.approx(TRUE_A * 10.8 / 12.0, rel=0.02)


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    text = d / "notes.mcap"
    text.write_text("not a log\n")
    sim = d / "sim.mcap"
    assert main(["sim", str(EXPERIMENTS / "paper_sim_nominal.yaml"), "-o", str(sim), "--view", "off",
                 "--set", "simulation.duration_s=0.2"]) == 0  # fmt: skip
    gains = ("pitch_kp", "pitch_kd", "wheel_kp", "wheel_kd")
    zero_pid = (
        "controller.type=pid",
        "plant.x0=[0,0,0,0]",
        "run.duration_s=1",
        *(f"controller.pid.{k}=0" for k in gains),
    )
    return {
        "not MCAP": text,
        "simulation log": sim,
        "too short": record(d / "short.mcap", "run.duration_s=0.3"),
        "never armed": record(d / "unarmed.mcap", "run.duration_s=0.5", "run.arm=false"),
        "no excitation": record(d / "zero.mcap", *zero_pid),
    }


@pytest.mark.parametrize(
    ("case", "says"),
    [
        ("not MCAP", "not an MCAP file"),
        ("simulation log", "simulation log"),
        ("too short", "too short"),
        ("never armed", "no armed samples"),
        ("no excitation", "no excitation"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    bad_inputs: dict[str, Path], case: str, says: str, tmp_path
) -> None:
    path = bad_inputs[case]
    out = tmp_path / "fitted.yaml"
    r = run_cli("fit", str(path), "-o", str(out))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"twiplab: error: {path}: ") and says in lines[0]
    assert r.stdout == "" and not out.exists()


def test_model_accelerations_are_eq_3() -> None:
    c = Coefficients.from_parameters(TwipParameters())
    rng = np.random.default_rng(3)
    x = rng.uniform([-5, -10, -1.2, -5], [5, 10, 1.2, 5], size=(50, 4))
    v, tw = rng.uniform(-2, 2, 50), rng.uniform(-0.5, 0.5, 50)
    psi_dd, theta_dd = model_accelerations(c, x, v, tw)
    for i in range(50):
        ref = xdot(x[i], v[i], 0.0, tw[i], c)  # u + τ_B enters as one torque
        assert psi_dd[i] == pytest.approx(ref[1], rel=1e-12, abs=1e-12)
        assert theta_dd[i] == pytest.approx(ref[3], rel=1e-12, abs=1e-12)
