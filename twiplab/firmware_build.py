"""Building the reference firmware (``firmware/`` of a twiplab checkout) with its design.

``twiplab pil`` uses it: the firmware for QEMU's netduinoplus2, with the experiment's design emitted as C
(``twiplab design --emit-c``) when the experiment runs ONBOARD (``controller.type: none``). Builds go to one
directory per design (``firmware/build/pil/<experiment hash>``) and ``make`` rebuilds only what changed.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from twiplab.config import Experiment
from twiplab.errors import TwiplabError

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"

# tool -> what to install (Debian / Ubuntu package names)
TOOLS = {
    "make": "make",
    "arm-none-eabi-gcc": "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    "qemu-system-arm": "qemu-system-arm",
}


def require_tools(*tools: str) -> dict[str, str]:
    """Paths of the tools; a missing one is one line saying what to install."""
    found: dict[str, str] = {}
    for tool in tools:
        exe = shutil.which(tool)
        if exe is None:
            raise TwiplabError(f"{tool} not found: install it (Debian/Ubuntu: apt-get install {TOOLS[tool]})")
        found[tool] = exe
    return found


def build_qemu_firmware(exp: Experiment, firmware_dir: Path = FIRMWARE_DIR) -> Path:
    """The QEMU firmware ELF for ``exp`` (built if needed); ONBOARD experiments link their emitted design."""
    from twiplab.emit_c import emit_design, experiment_hash

    if not (firmware_dir / "Makefile").is_file():
        raise TwiplabError(f"{firmware_dir}: no firmware sources here (twiplab pil needs a twiplab checkout)")
    require_tools("make", "arm-none-eabi-gcc")
    onboard = exp.controller.type == "none"
    build = firmware_dir / "build" / "pil" / (f"{experiment_hash(exp):08x}" if onboard else "host")
    cmd = ["make", "-s", "-C", str(firmware_dir), "qemu", f"BUILD={build}"]
    if onboard:
        design = build / "design"
        emit_design(exp, design)
        cmd.append(f"DESIGN={design}")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        detail = (r.stderr or r.stdout).strip().splitlines()
        raise TwiplabError(
            f"firmware build failed: {detail[-1] if detail else 'make exit ' + str(r.returncode)}"
        )
    return build / "qemu" / "twip_qemu.elf"
