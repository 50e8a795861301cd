"""Processor in the loop: the real Cortex-M4F firmware binary in QEMU's netduinoplus2 (STM32F405), the plant
over the HIL link, `twiplab pil` / `twiplab run` as the host."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS
from tests.firmware_support import Board, need
from twiplab import protocol as p
from twiplab.config import load_experiment
from twiplab.firmware_build import build_qemu_firmware
from twiplab.log import read_log

PIL = EXPERIMENTS / "pil_qemu.yaml"
QEMU_DEVICE_ID = 0x51E40500


@pytest.fixture(scope="module", autouse=True)
def toolchain():
    need("arm-none-eabi-gcc")
    need("qemu-system-arm")


def pil(out, *overrides: str) -> subprocess.CompletedProcess:
    sets = [a for o in overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "twiplab", "pil", str(PIL), "-o", str(out), *sets]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def balanced(log) -> None:
    assert int(log.topic("/wire/device_info")["device_id"][0]) == QEMU_DEVICE_ID  # the emulated board
    state = log.topic("/twip/state")
    assert state["pitch_rad"][0] == pytest.approx(0.1, abs=0.01)
    late = state.t >= 0.7
    assert late.any() and np.max(np.abs(state["pitch_rad"][late])) < 0.08
    assert state.t[-1] >= 0.99  # the whole second ran


@pytest.mark.parametrize("controller", ["smc", "none"], ids=["host_smc", "onboard"])
def test_paper_experiment_balances_from_0_1_rad_with_the_firmware_in_qemu(tmp_path, rerun_cli, controller):
    out = tmp_path / f"pil_{controller}.mcap"
    r = pil(out, f"controller.type={controller}")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    log = read_log(out)
    balanced(log)
    tel = log.topic("/wire/telemetry")
    mode = p.Mode.ONBOARD if controller == "none" else p.Mode.ARMED
    assert int(tel["device_mode"][len(tel) // 2]) == mode
    if controller == "none":
        dc = log.topic("/wire/device_control")
        assert len(dc) > 0.8 * len(tel) and np.all(np.isfinite(dc["u_Nm"]))
    check = subprocess.run([rerun_cli, "mcap", "check", str(out)], capture_output=True, text=True, timeout=99)
    assert check.returncode == 0, check.stdout + check.stderr


def test_emulated_board_disarms_on_its_own_watchdog_when_the_host_is_killed(tmp_path):
    exp = load_experiment(PIL)
    elf = build_qemu_firmware(exp)
    plant = subprocess.Popen(
        [sys.executable, "-m", "twiplab", "simdevice", str(PIL), "--hil"], stdout=subprocess.PIPE, text=True
    )
    qemu = host = None
    try:
        assert plant.stdout is not None
        hil = plant.stdout.readline().rsplit("//", 1)[1].strip()
        qemu = subprocess.Popen(
            [
                *("qemu-system-arm", "-M", "netduinoplus2", "-nodefaults", "-display", "none"),
                *("-monitor", "none", "-kernel", str(elf), "-serial", "pty", "-serial", f"tcp:{hil}"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        assert qemu.stdout is not None
        m = re.search(r"(/dev/pts/\d+)", qemu.stdout.readline())
        assert m, "QEMU did not report its pty"
        port = m.group(1)
        host = subprocess.Popen(
            [
                *(sys.executable, "-m", "twiplab", "run", str(PIL), "-o", str(tmp_path / "k.mcap")),
                *("--set", f"transport.serial.port={port}", "--set", "run.duration_s=30"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert host.stderr is not None
        for line in host.stderr:  # status lines "t=  0.2 s ...": the loop runs armed
            if line.startswith("t=") and float(line.split()[1]) > 0.1:
                break
        else:
            pytest.fail("the host never reported a running loop")
        host.send_signal(signal.SIGKILL)  # no chance to disarm: only the board's watchdog can
        host.wait(10)
        board = Board.attach(port)
        first = board.wait(lambda m: isinstance(m, p.Telemetry), timeout_s=30)
        assert first.device_mode == p.Mode.ARMED
        tel = board.wait(lambda m: isinstance(m, p.Telemetry) and m.device_mode != p.Mode.ARMED, timeout_s=99)
        assert tel.status_flags & p.StatusFlags.WATCHDOG_TRIPPED and tel.applied_duty_left_bp == 0
        assert tel.time_us - first.time_us <= 100_000 + 2_000  # within watchdog_timeout_ms, one period late
        board.link.close()
    finally:
        for proc in (host, qemu, plant):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(10)


def test_missing_qemu_is_one_line_saying_what_to_install(tmp_path):
    env = dict(os.environ, PATH=str(tmp_path))  # nothing on PATH
    cmd = [sys.executable, "-m", "twiplab", "pil", str(PIL)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "qemu-system-arm" in lines[0] and "apt-get install qemu-system-arm" in lines[0]
