"""``twiplab pil EXPERIMENT.yaml``: processor in the loop — the real Cortex-M4F firmware binary in QEMU.

Builds the reference firmware for QEMU's ``netduinoplus2`` (STM32F405) if needed (with the experiment's
design emitted as C when ``controller.type: none``, i.e. ONBOARD), starts the plant (``twiplab simdevice
--hil``, the simulated board's physics) and QEMU (USART1 = host link on a pty, USART2 = HIL link to the
plant), runs ``twiplab run`` against the emulated board, and stops QEMU and the plant on every way out.
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
from typing import Any

from twiplab.commands import add_set_option
from twiplab.config import load_experiment
from twiplab.errors import TwiplabError

_PTY_LINE = re.compile(r"char device redirected to (/dev/pts/\d+) \(label serial0\)")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "pil", help="run an experiment against the real firmware binary in QEMU (netduinoplus2)"
    )
    p.add_argument("experiment", help="experiment YAML file (controller.type: none runs the design ONBOARD)")
    p.add_argument("-o", "--output", help="log file (.mcap); default: logs/<experiment>-<time>.mcap")
    p.add_argument("--view", help="live view mode for twiplab run (default: the experiment's view.mode)")
    add_set_option(p)
    return p


class _Stop(Exception):
    pass


def _start(cmd: list[str], what: str) -> subprocess.Popen[str]:
    try:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    except OSError as exc:
        raise TwiplabError(f"pil: cannot start {what}: {exc}") from None


def _first_line(proc: subprocess.Popen[str], pattern: re.Pattern[str], what: str) -> re.Match[str]:
    assert proc.stdout is not None
    seen: list[str] = []
    for line in proc.stdout:
        m = pattern.search(line)
        if m:
            return m
        seen.append(line.strip())
    raise TwiplabError(f"pil: {what} did not start: {' / '.join(seen[-3:]) or 'no output'}")


def _stop(proc: subprocess.Popen[Any] | None) -> None:
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def run(args: argparse.Namespace) -> int:
    from twiplab.firmware_build import build_qemu_firmware, require_tools

    exp = load_experiment(args.experiment, args.overrides)
    qemu = require_tools("qemu-system-arm")["qemu-system-arm"]
    elf = build_qemu_firmware(exp)
    sets = [a for o in args.overrides for a in ("--set", o)]

    def on_signal(signum: int, frame: Any) -> None:
        raise _Stop()

    signal.signal(signal.SIGTERM, on_signal)
    plant = board = host = None
    try:
        plant = _start(
            [sys.executable, "-m", "twiplab", "simdevice", args.experiment, "--hil", *sets], "the plant"
        )
        hil = _first_line(plant, re.compile(r"HIL plant on socket://([\d.]+:\d+)"), "the HIL plant").group(1)
        board = _start(
            [
                *(qemu, "-M", "netduinoplus2", "-nodefaults", "-display", "none", "-monitor", "none"),
                *("-kernel", str(elf), "-serial", "pty", "-serial", f"tcp:{hil}"),
            ],
            "QEMU",
        )
        port = _first_line(board, _PTY_LINE, "QEMU").group(1)
        print(f"pil: {elf.name} in QEMU netduinoplus2, host link {port}, plant {hil}", flush=True)
        cmd = [sys.executable, "-m", "twiplab", "run", args.experiment, *sets]
        cmd += ["--set", "transport.kind=serial", "--set", f"transport.serial.port={port}"]
        if args.output:
            cmd += ["-o", args.output]
        if args.view:
            cmd += ["--view", args.view]
        host = subprocess.Popen(cmd)
        return host.wait()
    except (_Stop, KeyboardInterrupt):
        return 130
    finally:
        _stop(host)  # the host disarms the board first (its own signal handling), then the rest goes
        _stop(board)
        _stop(plant)
