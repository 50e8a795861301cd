"""The C firmware in the loop: its native port reads sensors and writes PWM over the HIL link to the plant
of `twiplab simdevice --hil`, and `twiplab run` balances the robot through it (host-side SMC, and ONBOARD
with the design emitted as C)."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, run_cli
from tests.firmware_support import Board, HilRig, build_posix
from twiplab import protocol as p
from twiplab.log import read_log

SIL = EXPERIMENTS / "paper_sil.yaml"
# a stall of this shared machine must not end a cross-process run early (not a test of the silence timeout)
PATIENT = ("safety.silence_timeout_ms=500",)
# The firmware's lockstep clock with a 50 ms silence wait instead of the spec's 5 ms: its 100 ms watchdog is
# 50 unanswered 2 ms periods, which the 5 ms wait makes 0.25 s of a host stalled by this shared machine and
# a WATCHDOG_TRIP that says nothing about the firmware (50 ms: 2.5 s). test_firmware_posix checks the 5 ms.
LOCKSTEP = ("--clock", "lockstep", "--lockstep-silence-ms", "50")


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    return build_posix(tmp_path_factory.mktemp("fw"))


def run_through(rig: HilRig, out, *overrides: str):
    sets = [a for o in (*PATIENT, *overrides) for a in ("--set", o)]
    args = ["run", str(SIL), "-o", str(out), "--view", "off", "--set", "transport.kind=serial"]
    return run_cli(*args, "--set", f"transport.serial.port={rig.port}", *sets)


def test_host_smc_balances_through_the_c_firmware_and_the_hil_plant(tmp_path, exe):
    rig = HilRig(SIL, [str(exe), *LOCKSTEP])
    try:
        r = run_through(rig, tmp_path / "hil.mcap", "run.duration_s=3.0")
    finally:
        rig.close()
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_log(tmp_path / "hil.mcap")
    info = log.topic("/wire/device_info")
    assert int(info["device_id"][0]) == 0x7F17A000  # the C firmware answered, not the simulated board
    state = log.topic("/twip/state")
    assert state["pitch_rad"][0] == pytest.approx(0.4363, abs=0.01)  # held at plant.x0 until armed
    late = state.t >= 2.0
    assert late.any() and np.max(np.abs(state["pitch_rad"][late])) < 0.05
    tel = log.topic("/wire/telemetry")
    assert int(tel["device_mode"][len(tel) // 2]) == p.Mode.ARMED
    assert int(log.topic("/wire/command")["mode"][-1]) == p.Mode.DISARMED  # the run ended by disarming


def test_onboard_mode_runs_the_emitted_design_and_balances(tmp_path):
    design = tmp_path / "design"
    r = run_cli("design", str(SIL), "--set", "controller.type=none", "--emit-c", str(design))
    assert r.returncode == 0, r.stderr
    onboard = build_posix(tmp_path / "build", design)
    rig = HilRig(SIL, [str(onboard), *LOCKSTEP])
    try:
        r = run_through(rig, tmp_path / "onboard.mcap", "run.duration_s=3.0", "controller.type=none")
    finally:
        rig.close()
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_log(tmp_path / "onboard.mcap")
    tel = log.topic("/wire/telemetry")
    assert int(tel["device_mode"][len(tel) // 2]) == p.Mode.ONBOARD
    dc = log.topic("/wire/device_control")
    assert len(dc) > 0.8 * len(tel) and np.all(np.isfinite(dc["sigma"])) and np.all(np.isfinite(dc["u_Nm"]))
    duty = tel["applied_duty_left_bp"]
    assert np.max(np.abs(duty)) > 1000  # the board drove the motors itself
    state = log.topic("/twip/state")
    late = state.t >= 2.0  # from 0.4363 rad: a bounded oscillation of a few centiradians (sign switching)
    assert late.any() and np.max(np.abs(state["pitch_rad"][late])) < 0.08


def test_tilt_cutoff_on_the_boards_own_pitch_estimate_disarms_a_falling_robot(exe):
    rig = HilRig(SIL, [str(exe), *LOCKSTEP])
    try:
        board = Board.attach(rig.port)
        board.hello()
        board.command(p.Mode.DISARMED)  # as a host starts: the first sample before arming
        board.wait(lambda m: isinstance(m, p.Telemetry))
        board.command(p.Mode.ARMED)  # zero torque: released at 0.4363 rad, the robot falls
        board.wait(lambda m: isinstance(m, p.Event) and m.code == p.EventCode.ARMED)
        cut = board.wait(
            lambda m: isinstance(m, p.Event) and m.code == p.EventCode.TILT_LIMIT,
            timeout_s=60,
            feed=lambda: board.command(p.Mode.ARMED),
        )
        assert 700 <= cut.detail <= 760  # mrad: just past tilt_limit_rad = 0.7, within one tick
        tel = board.wait(lambda m: isinstance(m, p.Telemetry))
        assert tel.device_mode == p.Mode.DISARMED and tel.status_flags & p.StatusFlags.TILT_CUTOFF
        assert tel.applied_duty_left_bp == 0
        board.link.close()
    finally:
        rig.close()


def test_board_disarms_on_its_own_watchdog_when_the_host_is_killed(tmp_path, exe):
    rig = HilRig(SIL, [str(exe), *LOCKSTEP])
    host = subprocess.Popen(
        [
            *(
                sys.executable,
                "-m",
                "twiplab",
                "run",
                str(SIL),
                "-o",
                str(tmp_path / "k.mcap"),
                "--view",
                "off",
            ),
            *("--set", "transport.kind=serial", "--set", f"transport.serial.port={rig.port}"),
            *("--set", "run.duration_s=30", "--set", PATIENT[0]),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert host.stderr is not None
        for line in host.stderr:  # status lines "t=  0.5 s ...": the loop is running armed
            if line.startswith("t=") and float(line.split()[1]) > 0.3:
                break
        else:
            pytest.fail(
                "the host never reported a running loop: " + (host.stderr.read() if host.stderr else "")
            )
        host.send_signal(signal.SIGKILL)  # no chance to disarm: only the board's watchdog can
        host.wait(10)
        board = Board.attach(rig.port)  # (reads away what piled up while the host was dying)
        first = board.wait(lambda m: isinstance(m, p.Telemetry))  # sent after the host's last Command
        assert first.device_mode == p.Mode.ARMED  # nobody disarmed it
        tel = board.wait(lambda m: isinstance(m, p.Telemetry) and m.device_mode != p.Mode.ARMED, timeout_s=30)
        assert tel.device_mode == p.Mode.DISARMED
        assert tel.status_flags & p.StatusFlags.WATCHDOG_TRIPPED and tel.applied_duty_left_bp == 0
        assert tel.time_us - first.time_us <= 100_000 + 2_000  # within watchdog_timeout_ms, one period late
        board.link.close()
    finally:
        if host.poll() is None:
            host.kill()
            host.wait(10)
        rig.close()
