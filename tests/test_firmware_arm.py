"""The firmware builds for the Cortex-M4F (QEMU netduinoplus2 and the STM32F407 board) with the strict
flags, with and without an emitted design, within the board's flash and a bounded stack."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import EXPERIMENTS, run_cli
from tests.firmware_support import FIRMWARE, need

sys.path.insert(0, str(FIRMWARE / "tools"))
from stack_usage import analyse

FLASH_BYTES = 1024 * 1024
STACK_LIMIT_BYTES = 4096  # what the firmware may use of the 128 KiB SRAM (the rest is data and headroom)


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    out = tmp_path_factory.mktemp("design")
    r = run_cli(
        "design", str(EXPERIMENTS / "pil_qemu.yaml"), "--set", "controller.type=none", "--emit-c", str(out)
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize("target", ["qemu", "stm32f407"])
@pytest.mark.parametrize("onboard", [False, True], ids=["host_control", "onboard_design"])
def test_builds_for_the_cortex_m4f_within_flash_and_stack(tmp_path, design, target, onboard):
    need("arm-none-eabi-gcc")
    cmd = ["make", "-C", str(FIRMWARE), target, f"BUILD={tmp_path}"]
    if onboard:
        cmd.append(f"DESIGN={design}")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr  # the strict flags: -Werror -pedantic -Wdouble-promotion
    sizes = [line.split() for line in r.stdout.splitlines() if line.split()[:1] and line.split()[0].isdigit()]
    text, data = int(sizes[-1][0]), int(sizes[-1][1])  # arm-none-eabi-size
    assert 0 < text + data < FLASH_BYTES
    stack = analyse(tmp_path / target)
    assert 0 < stack["worst_case_bytes"] < STACK_LIMIT_BYTES
    library = {"atan2f", "cosf", "expf", "sinf", "sqrtf", "memcpy", "memset", "__aeabi_l2f"}
    assert set(stack["not_counted"]) <= library
    # no double arithmetic slipped in (soft-float double helpers would be linked)
    nm = subprocess.run(
        ["arm-none-eabi-nm", str(next((tmp_path / target).glob("*.elf")))], capture_output=True, text=True
    )
    assert "__aeabi_dadd" not in nm.stdout and "__aeabi_dmul" not in nm.stdout
