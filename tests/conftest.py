from __future__ import annotations

import io
import os
import select
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"

# The value range of each integer wire type (independent of the codec under test).
INT_RANGES = {
    "u8": (0, 255),
    "u16": (0, 65535),
    "u32": (0, 2**32 - 1),
    "i8": (-128, 127),
    "i16": (-32768, 32767),
    "i32": (-(2**31), 2**31 - 1),
}

settings.register_profile(
    "twiplab", max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "twiplab"))


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``twiplab ARGS`` in a fresh interpreter, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "twiplab", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


def ok(r: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    """A CLI run that exited 0 (else its output is the failure's message)."""
    assert r.returncode == 0, r.stdout + r.stderr
    return r


def gone(pid: int, timeout_s: float = 60.0) -> bool:
    """Wait until process ``pid`` (not necessarily ours) has ended; whether it did within the time."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout_s)[0])
    finally:
        os.close(fd)


def children(pid: int) -> list[int]:
    """The PIDs of process ``pid``'s children now (its main thread's: for `twiplab run`, its log writer)."""
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


class Unseekable(io.RawIOBase):
    """The bytes of a file as a pipe gives them: the ``mcap`` library's ``make_reader`` then streams them
    front to back (no summary)."""

    def __init__(self, data: bytes) -> None:
        self._src = io.BytesIO(data)

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # type: ignore[no-untyped-def]
        chunk = self._src.read(len(b))
        b[: len(chunk)] = chunk
        return len(chunk)


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="session")
def rerun_cli() -> str:
    exe = shutil.which("rerun")
    if exe is None:
        pytest.fail("the rerun CLI (installed with rerun-sdk) is not on PATH")
    return exe
