"""run.realtime: each request is granted or refused by the kernel and reported, never silently."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

from twiplab import realtime

PROBE = """
import os, sys
from twiplab import realtime
if sys.argv[3] == "nobody":  # drop root after start-up (the interpreter's own files may not be readable)
    os.setgroups([])
    os.setgid(65534)
    os.setuid(65534)
state = realtime.apply(priority=int(sys.argv[1]), cpu=int(sys.argv[2]), lock_memory=True)
for g in state.grants:
    print(g.line())
policy = os.sched_getscheduler(0)
print("policy", policy, "affinity", sorted(os.sched_getaffinity(0)))
state.restore()
print("restored", os.sched_getscheduler(0), sorted(os.sched_getaffinity(0)))
"""


def _probe(priority: int, cpu: int, as_nobody: bool) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", PROBE, str(priority), str(cpu), "nobody" if as_nobody else "root"],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.skipif(os.geteuid() != 0, reason="granting SCHED_FIFO and mlockall needs root (CI runs as root)")
def test_root_is_granted_everything_and_restore_undoes_it() -> None:
    cpu = min(os.sched_getaffinity(0))
    r = _probe(10, cpu, as_nobody=False)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "realtime: SCHED_FIFO priority 10: granted" in lines
    assert f"realtime: CPU affinity {{{cpu}}}: granted" in lines
    assert "realtime: mlockall (current and future pages): granted" in lines
    assert f"policy {os.SCHED_FIFO} affinity [{cpu}]" in lines
    before = sorted(os.sched_getaffinity(0))
    assert lines[-1] == f"restored {os.SCHED_OTHER} {before}"


@pytest.mark.skipif(os.geteuid() != 0, reason="dropping to an unprivileged user needs root to start with")
def test_an_unprivileged_user_is_refused_with_the_reason() -> None:
    r = _probe(80, 999, as_nobody=True)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "realtime: SCHED_FIFO priority 80: refused (not root and RLIMIT_RTPRIO is" in out
    assert "realtime: CPU affinity {999}: refused (Invalid argument; CPUs here:" in out
    assert "realtime: mlockall (current and future pages): refused (RLIMIT_MEMLOCK is" in out
    assert f"policy {os.SCHED_OTHER}" in out  # nothing was changed by the refusals


def test_nothing_requested_changes_nothing() -> None:
    state = realtime.apply(priority=None, cpu=None, lock_memory=False)
    assert state.grants == []


@pytest.mark.skipif(os.geteuid() != 0, reason="granting SCHED_FIFO needs root (CI runs as root)")
def test_twiplab_run_says_what_was_granted_and_records_it(tmp_path) -> None:
    from tests.conftest import EXPERIMENTS, run_cli
    from twiplab.log import read_log

    out = tmp_path / "rt.mcap"
    r = run_cli(
        "run", str(EXPERIMENTS / "paper_sil.yaml"), "-o", str(out),
        "--set", "run.duration_s=0.2", "--set", "run.realtime.priority=10",
        "--set", "run.realtime.lock_memory=true",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "realtime: SCHED_FIFO priority 10: granted" in r.stderr
    assert "realtime: mlockall (current and future pages): granted" in r.stderr
    writer = "log writer process at normal priority, off the loop's CPU"
    no_cpu = "the loop has no CPU of its own (run.realtime.cpu)"
    assert f"realtime: {writer}: refused ({no_cpu})" in r.stderr
    meta = read_log(out, need_messages=False).metadata["twiplab.realtime"]
    assert meta == {
        "SCHED_FIFO priority 10": "granted",
        "mlockall (current and future pages)": "granted",
        writer: f"refused: {no_cpu}",
    }


def test_a_priority_out_of_range_is_refused_by_the_loader() -> None:
    from tests.conftest import EXPERIMENTS, run_cli

    r = run_cli("run", str(EXPERIMENTS / "paper_sil.yaml"), "--set", "run.realtime.priority=100")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "twiplab: error: --set: run.realtime.priority: must be an integer in 1..99, got 100"
    ]


def test_short_waits_only_on_a_cpu_of_the_loops_own() -> None:
    from twiplab.link import SerialLink
    from twiplab.session import short_waits
    from twiplab.transport import SerialTransport
    from twiplab.transport.serial_port import WAIT_SLICE_S

    board, port = os.openpty()
    try:
        link = SerialLink(SerialTransport(os.ttyname(port)))
        shared = realtime.apply(priority=None, cpu=None, lock_memory=False)
        answer = short_waits(link, shared)
        assert answer is not None and not answer.granted
        assert "run.realtime.cpu" in answer.reason
        assert link.transport.wait_slice_s is None  # a shared core: one select per wait
        pinned = realtime.apply(priority=None, cpu=min(os.sched_getaffinity(0)), lock_memory=False)
        try:
            with _timer_slack(50_000):  # (Linux's default: a select of this thread may sleep 50 µs more)
                answer = short_waits(link, pinned)
        finally:
            pinned.restore()
        assert answer is not None and answer.granted, answer
        assert link.transport.wait_slice_s == pytest.approx(WAIT_SLICE_S - 50e-6)
        assert answer.line() == "realtime: short waits (130 µs selects between frames): granted"
        link.close()
    finally:
        os.close(board)
        os.close(port)


def _set_timer_slack(ns: int) -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    assert libc.prctl(29, ns, 0, 0, 0) == 0, os.strerror(ctypes.get_errno())  # PR_SET_TIMERSLACK


@contextlib.contextmanager
def _timer_slack(ns: int) -> Iterator[None]:
    """This thread's timer slack set to ``ns`` (the kernel's own setter), then back to the default."""
    _set_timer_slack(ns)
    try:
        yield
    finally:
        _set_timer_slack(0)  # (0: back to the thread's default)


def test_a_short_wait_never_sleeps_past_the_longest_slice_whatever_the_threads_slack() -> None:
    """A select of an ordinary thread may sleep its timer slack past its timeout; the slices are cut by
    that much (a select longer than WAIT_SLICE_S lets the core go cold), and a slack that leaves no useful
    slice is a refusal naming it, not a silent long wait."""
    from twiplab.link import SerialLink
    from twiplab.session import MIN_WAIT_SLICE_S, short_waits
    from twiplab.transport import SerialTransport
    from twiplab.transport.serial_port import WAIT_SLICE_S

    board, port = os.openpty()
    link = SerialLink(SerialTransport(os.ttyname(port)))
    pinned = realtime.apply(priority=None, cpu=min(os.sched_getaffinity(0)), lock_memory=False)
    try:
        with _timer_slack(30_000):
            answer = short_waits(link, pinned)
        assert answer is not None and answer.granted, answer
        assert link.transport.wait_slice_s == pytest.approx(WAIT_SLICE_S - 30e-6)
        link.transport.wait_slice_s = None
        slack_ns = round((WAIT_SLICE_S - MIN_WAIT_SLICE_S) * 1e9) + 1_000
        with _timer_slack(slack_ns):
            answer = short_waits(link, pinned)
        assert answer is not None and not answer.granted
        assert answer.line() == (
            f"realtime: short waits: refused (the loop thread's timer slack is {slack_ns / 1000:.0f} µs: "
            f"a select may sleep longer than {WAIT_SLICE_S * 1e6:.0f} µs)"
        )
        assert link.transport.wait_slice_s is None
    finally:
        pinned.restore()
        link.close()
        os.close(board)
        os.close(port)


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_a_real_time_loop_sleeps_whole_slices() -> None:
    """A real-time thread's select has no slack (fs/select.c), so its slices are WAIT_SLICE_S whole."""
    from twiplab.link import SerialLink
    from twiplab.session import short_waits
    from twiplab.transport import SerialTransport
    from twiplab.transport.serial_port import WAIT_SLICE_S

    board, port = os.openpty()
    link = SerialLink(SerialTransport(os.ttyname(port)))
    scheduling = realtime.apply(priority=1, cpu=min(os.sched_getaffinity(0)), lock_memory=False)
    try:
        assert all(g.granted for g in scheduling.grants), scheduling.grants
        with _timer_slack(50_000):
            answer = short_waits(link, scheduling)
    finally:
        scheduling.restore()
        link.close()
        os.close(board)
        os.close(port)
    assert answer is not None and answer.granted, answer
    assert link.transport.wait_slice_s == WAIT_SLICE_S
