"""The design emitted as C (`twiplab design --emit-c`) computes what the host computes, in float32.

A native harness (firmware/tests/design_harness.c) runs the emitted estimator and controller on every
Telemetry sample of the reference recordings and on every state of a paper_sim run; the Python
pipeline / controller are the reference. Tolerances (float32 against float64): σ has the same sign wherever
|σ| > 1e-4, and u agrees within 1e-4 relative to the size of the terms it is the sum of (|u_eq| + |u_sw|
for the SMC: u itself passes through zero, where a relative error of u alone has no meaning).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, ROOT, run_cli
from tests.firmware_support import FIRMWARE, need
from twiplab.config import load_experiment
from twiplab.control.factory import make_controller
from twiplab.emit_c import emit_design, experiment_hash
from twiplab.pipeline import ControlPipeline, DeviceClock, sensor_scales
from twiplab.replay import load_recording
from twiplab.sim import simulate

RECORDINGS = sorted((ROOT / "replay").glob("*.mcap"))
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-Wshadow", "-O2"]


def harness(exp, where: Path) -> Path:
    cc = need("cc")
    emitted = emit_design(exp, where)
    exe = where / "design_harness"
    cmd = [cc, *STRICT, "-I", str(where), "-o", str(exe), str(FIRMWARE / "tests" / "design_harness.c")]
    r = subprocess.run([*cmd, str(emitted.source), "-lm"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return exe


def run_harness(exe: Path, args: list[str], lines: list[str]) -> np.ndarray:
    r = subprocess.run([str(exe), *args], input="".join(lines), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return np.array([[float(v) for v in line.split()] for line in r.stdout.splitlines()])


def assert_smc_agrees(sigma_c, u_c, sigma_py, u_py, term_size) -> None:
    decided = np.abs(sigma_py) > 1e-4
    assert decided.sum() > 0.9 * len(sigma_py)
    assert np.all(np.sign(sigma_c[decided]) == np.sign(sigma_py[decided]))
    err = np.abs(u_c[decided] - u_py[decided]) / term_size[decided]
    assert err.max() < 1e-4, f"worst relative error {err.max():.3g}"


@pytest.mark.parametrize("recording", RECORDINGS, ids=lambda p: p.stem)
def test_emitted_estimator_and_smc_match_the_host_on_every_recorded_sample(tmp_path, recording):
    rec = load_recording(recording)
    exe = harness(rec.experiment, tmp_path / "design")
    pipe = ControlPipeline(rec.experiment, rec.info)
    clock = DeviceClock()
    ref = [pipe.step(clock.seconds(tel.time_us), tel) for tel in rec.telemetry]
    sc = sensor_scales(rec.info)
    scales = [repr(sc.gyro_rad_s_per_count), repr(sc.accel_m_s2_per_count), repr(sc.mag_uT_per_count)]
    lines = [
        f"{t.time_us} {t.encoder_left} {t.encoder_right} {t.gyro_x} {t.gyro_y} {t.gyro_z} "
        f"{t.accel_x} {t.accel_y} {t.accel_z} {t.mag_x} {t.mag_y} {t.mag_z}\n"
        for t in rec.telemetry
    ]
    c = run_harness(exe, [*scales, repr(sc.rad_per_count)], lines)
    assert c.shape == (len(ref), 9)
    x_py = np.array([s.x for s in ref])
    # the estimate itself: float32 Mahony filter and observer against float64
    worst = np.max(np.abs(c[:, :4] - x_py), axis=0)
    assert np.all(worst < [1e-5, 2e-4, 1e-5, 1e-5]), worst
    sigma_py = np.array([s.control.sigma for s in ref])
    u_py = np.array([s.u_commanded_Nm for s in ref])
    size = np.array([abs(s.control.u_equivalent) + abs(s.control.u_switching) for s in ref])
    assert_smc_agrees(c[:, 4], c[:, 5], sigma_py, u_py, size)
    # the torque limit and the motor map: the duty of each motor
    decided = np.abs(sigma_py) > 1e-4
    duty_py = np.array([s.duty_left for s in ref])
    assert np.max(np.abs(c[decided, 7] - duty_py[decided])) < 1e-4


def _states(result) -> list[str]:
    return [" ".join(repr(float(v)) for v in (t, *x)) + "\n" for t, x in zip(result.t, result.x, strict=True)]


def test_emitted_smc_matches_the_paper_sim_run(tmp_path):
    exp = load_experiment(EXPERIMENTS / "paper_sim.yaml")
    result = simulate(exp)
    c = run_harness(harness(exp, tmp_path / "d"), ["control"], _states(result))
    ctrl = make_controller(exp)
    outs = [ctrl.step(t, *x) for t, x in zip(result.t, result.x, strict=True)]
    sigma = np.array([o.sigma for o in outs])
    np.testing.assert_array_equal(sigma, result.control["sigma"])  # the reference is the sim's controller
    size = np.array([abs(o.u_equivalent) + abs(o.u_switching) for o in outs])
    assert_smc_agrees(c[:, 0], c[:, 1], sigma, np.array([o.u for o in outs]), size)


@pytest.mark.parametrize("kind", ["lqr", "pid"])
def test_emitted_baselines_match_their_python_controllers(tmp_path, kind):
    exp = load_experiment(
        EXPERIMENTS / "paper_sim.yaml", [f"controller.type={kind}", "plant.x0=[0.0, 0.0, 0.1, 0.0]"]
    )
    exp_dev = load_experiment(
        EXPERIMENTS / "paper_sim.yaml",
        [f"controller.type={kind}", "plant.x0=[0.0, 0.0, 0.1, 0.0]", "device.telemetry_rate_hz=1000"],
    )
    result = simulate(exp)
    c = run_harness(harness(exp_dev, tmp_path / "d"), ["control"], _states(result))
    ctrl = make_controller(exp)
    u = np.array([ctrl.step(t, *x).u for t, x in zip(result.t, result.x, strict=True)])
    assert np.all(np.isnan(c[:, 0]))  # no sliding variable
    np.testing.assert_allclose(c[:, 1], u, rtol=1e-4, atol=1e-4 * np.max(np.abs(u)))


def test_cli_writes_the_design_with_the_experiment_hash(tmp_path):
    out = tmp_path / "design"
    r = run_cli("design", str(EXPERIMENTS / "paper_sil.yaml"), "--emit-c", str(out))
    assert r.returncode == 0, r.stderr
    header = (out / "twip_design.h").read_text()
    h = experiment_hash(load_experiment(EXPERIMENTS / "paper_sil.yaml"))
    assert f"#define TWIP_DESIGN_EXPERIMENT_HASH 0x{h:08X}u" in header
    assert (out / "twip_design.c").is_file()


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("controller.beta=1e40*abs(x4)", "does not fit single precision"),
        ("controller.gamma=1e-60 + abs(x2)", "underflows single precision"),
    ],
)
def test_an_expression_c_cannot_express_is_one_line_exit_2_nothing_written(tmp_path, setting, says):
    out = tmp_path / "design"
    r = run_cli("design", str(EXPERIMENTS / "paper_sil.yaml"), "--emit-c", str(out), "--set", setting)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "controller." in lines[0], r.stderr
    assert not out.exists()
