"""Firmware budget: code size and worst-case stack of the STM32F407 build, and instructions per control
cycle of the Cortex-M4F binary in QEMU (``-icount shift=0``: one instruction per ns of emulated time),
against a 168 MHz / 1 kHz budget (168 000 cycles per period). The peer in the same run: the same core
cycle with the host controlling (ARMED) next to the cycle with the emitted design running ONBOARD.

    python benchmarks/bench_firmware.py [EXPERIMENT.yaml]     (default experiments/pil_qemu.yaml)

Needs make, arm-none-eabi-gcc (+ newlib) and qemu-system-arm. Instructions are not cycles: a Cortex-M4
executes most in one cycle, loads, branches and flash wait states cost more (CPI of about 1.2-1.5)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "firmware" / "tools"))

from stack_usage import analyse  # noqa: E402

from twiplab.config import load_experiment  # noqa: E402
from twiplab.emit_c import emit_design  # noqa: E402

BUDGET = 168_000_000 // 1000


def make(build: Path, target: str, design: Path | None = None) -> str:
    cmd = ["make", "-s", "-C", str(ROOT / "firmware"), target, f"BUILD={build}"]
    if design is not None:
        cmd.append(f"DESIGN={design}")
    return subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=600).stdout


def main() -> int:
    experiment = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "experiments" / "pil_qemu.yaml"
    exp = load_experiment(experiment, ["controller.type=none"])
    with tempfile.TemporaryDirectory() as tmp:
        build = Path(tmp)
        design = build / "design"
        emit_design(exp, design)
        for label, d in (("host control", None), ("with the ONBOARD design", design)):
            where = build / ("onboard" if d else "host")
            size = make(where, "stm32f407", d).strip().splitlines()
            stack = analyse(where / "stm32f407")
            print(f"STM32F407 build, {label} (arm-none-eabi-size):\n  " + "\n  ".join(size[-2:]))
            print(
                f"  worst-case stack {stack['worst_case_bytes']} bytes (main {stack['main_bytes']}, "
                f"interrupt {stack['interrupt_bytes']}, FPU exception frame 104; library calls not counted: "
                f"{', '.join(stack['not_counted'])})"  # type: ignore[arg-type]
            )
        make(build / "bench", "qemu-bench", design)
        elf = build / "bench" / "qemu" / "twip_bench.elf"
        qemu = [
            "qemu-system-arm",
            "-M",
            "netduinoplus2",
            "-nodefaults",
            "-display",
            "none",
            "-monitor",
            "none",
        ]
        proc = subprocess.Popen(
            [*qemu, "-icount", "shift=0", "-kernel", str(elf), "-serial", "stdio"],
            stdout=subprocess.PIPE,
            text=True,
        )
        figures: dict[str, int] = {}
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("bench done"):
                break
            _, what, value = line.split()
            figures[what] = int(value)
        proc.terminate()
        proc.wait(10)
    print(f"instructions per control cycle in QEMU (-icount shift=0); budget {BUDGET} cycles at 168 MHz:")
    for what, n in figures.items():
        print(f"  {what:8s} {n:7d} instructions = {100 * n / BUDGET:.1f} % of the budget")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
