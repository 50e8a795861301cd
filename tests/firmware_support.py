"""Building and driving the C firmware's native port (firmware/ports/posix) from tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from twiplab import protocol as p
from twiplab.link import SerialLink
from twiplab.transport.serial_port import SerialTransport

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"


def need(tool: str) -> str:
    exe = shutil.which(tool)
    if exe is None:
        pytest.skip(f"{tool} is not installed (Debian: see firmware/README.md)")
    return exe


def build_posix(build_dir: Path, design: Path | None = None) -> Path:
    need("make")
    need("cc")
    cmd = ["make", "-s", "-C", str(FIRMWARE), "posix", f"BUILD={build_dir}"]
    if design is not None:
        cmd.append(f"DESIGN={design}")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return build_dir / "posix" / "twip_posix"


class Board:
    """The native firmware in a subprocess, with the test as its host on the pty."""

    def __init__(self, exe: Path | None, *args: str, port: str | None = None) -> None:
        self.proc: subprocess.Popen[str] | None = None
        if exe is not None:
            self.proc = subprocess.Popen(
                [str(exe), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            assert self.proc.stdout is not None
            line = self.proc.stdout.readline()  # "twip-firmware: serving on /dev/pts/N (clock)"
            assert line.startswith("twip-firmware: serving on "), line
            port = line.split(" serving on ")[1].split(" (")[0]
        assert port is not None
        self.path = port
        self.link = SerialLink(SerialTransport(self.path))
        self.received: list[Any] = []
        self._pending: list[tuple[Any, int]] = []  # (message, frame sequence number)
        self.telemetry_seq: int | None = None  # sequence number of the last Telemetry received
        self.drain()

    def drain(self) -> None:
        """Read what piled up while nobody listened (a full pty drops what the board writes after it)."""
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            self.link.receive(0.01)
        self._pending.clear()

    @classmethod
    def attach(cls, port: str) -> Board:
        """The test as the host of a board someone else started."""
        return cls(None, port=port)

    def send(self, msg: Any) -> None:
        self.link.send(msg)

    def hello(self, protocol_hash: int = p.PROTOCOL_HASH) -> p.DeviceInfo:
        self.send(p.HostHello(protocol_hash))
        return self.wait(lambda m: isinstance(m, p.DeviceInfo) and m.handshake != p.Handshake.NO_HELLO)

    def command(self, mode: int, left: int = 0, right: int = 0, telemetry_seq_echo: int = 0) -> None:
        self.send(p.Command(left, right, int(mode), telemetry_seq_echo))

    def wait(
        self, pred: Callable[[Any], bool], timeout_s: float = 5.0, feed: Callable[[], None] | None = None
    ) -> Any:
        """The first message from now on satisfying ``pred`` (the timeout only guards a broken build)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while self._pending:
                msg, seq = self._pending.pop(0)
                self.received.append(msg)
                if isinstance(msg, p.Telemetry):
                    self.telemetry_seq = seq
                if pred(msg):
                    return msg
            if feed is not None:
                feed()
            self._pending.extend((item.message, item.seq) for item in self.link.receive(0.01))
        raise AssertionError(f"no matching message within {timeout_s} s; last: {self.received[-5:]}")

    def close(self) -> None:
        self.link.close()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)


class HilRig:
    """`twiplab simdevice EXP --hil` (the plant) and a firmware executable connected to it (the board)."""

    def __init__(self, experiment: Path, firmware: list[str], *overrides: str) -> None:
        sets = [a for o in overrides for a in ("--set", o)]
        self.plant = subprocess.Popen(
            [sys.executable, "-m", "twiplab", "simdevice", str(experiment), "--hil", *sets],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.plant.stdout is not None
        line = self.plant.stdout.readline()  # "simdevice: HIL plant on socket://127.0.0.1:PORT"
        assert line.startswith("simdevice: HIL plant on socket://"), line
        self.hil_address = line.rsplit("//", 1)[1].strip()
        self.board = subprocess.Popen(
            [*firmware, "--hil", self.hil_address], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        assert self.board.stdout is not None
        line = self.board.stdout.readline()
        assert line.startswith("twip-firmware: serving on "), line + (
            self.board.stderr.read() if self.board.stderr else ""
        )
        self.port = line.split(" serving on ")[1].split(" (")[0]

    def close(self) -> None:
        for proc in (self.board, self.plant):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(10)
