"""The board contract (issue 10) and hard faults (issue 11) through the real pty and CLI paths."""

from __future__ import annotations

import io
import os
import resource
import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, run_cli
from twiplab import protocol as wire
from twiplab.config import load_experiment
from twiplab.daemon import Daemon
from twiplab.log import LogWriter, read_log
from twiplab.session import open_link

SIL = EXPERIMENTS / "paper_sil.yaml"
FRD = '["+x", "-y", "-z"]'


def _simdevice(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "twiplab", "simdevice", str(SIL), "--pty", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()  # waits for "simdevice: serving on /dev/pts/N (clock)", no sleep
    assert line.startswith("simdevice: serving on "), line + proc.stderr.read()
    return proc, line.split(" serving on ")[1].split(" (")[0]


def _run_args(path: str, out, *overrides: str) -> list[str]:
    args = ["run", str(SIL), "-o", str(out), "--set", "transport.kind=serial"]
    args += ["--set", f"transport.serial.port={path}"]
    # not a test of the silence timeout: a stall of this shared machine must not end a run early
    args += ["--set", "safety.silence_timeout_ms=500"]
    for o in overrides:
        args += ["--set", o]
    return args


# A test of signals, not of balancing in realtime on a loaded machine: the board balances by itself
# (ONBOARD: its physics and controller run period by period whatever the host's timing), so no tilt limit
# is reached. (A high cut-off alone is not enough: the board's own estimate of a robot falling under full
# duty overshoots the ground's 1.45 rad, as the firmware's would.)
_NO_TILT_STOP = ("safety.tilt_limit_rad=1.5", "device.tilt_cutoff_rad=1.5", "controller.type=none")
_ONBOARD_BOARD = ("--set", "controller.type=none")


def _modes(log) -> set[int]:
    return set(log.topic("/wire/command")["mode"].tolist())


def test_an_frd_mounted_imu_balances_with_its_axes_and_is_refused_without(tmp_path):
    proc, path = _simdevice("--set", f"device.sim.sensors.imu_axes={FRD}")
    try:
        refused = run_cli(*_run_args(path, tmp_path / "refused.mcap", "run.duration_s=1.0"))
        # the same board, a new session (a fresh robot at x0), now with the mounting declared
        ok = run_cli(
            *_run_args(path, tmp_path / "ok.mcap", "run.duration_s=2.0", f"estimator.imu_axes={FRD}")
        )
    finally:
        proc.terminate()
        proc.wait(10)
    assert refused.returncode == 2, refused.stderr
    line = refused.stderr.strip().splitlines()[-1]
    assert "gravity reads along −z" in line and "estimator.imu_axes" in line
    assert "Traceback" not in refused.stderr
    assert int(wire.Mode.ARMED) not in _modes(read_log(tmp_path / "refused.mcap"))
    assert ok.returncode == 0, ok.stderr
    log = read_log(tmp_path / "ok.mcap")
    pitch = log.topic("/twip/state")["pitch_rad"]
    assert pitch[0] == pytest.approx(0.4363, abs=0.03)  # the second session starts at x0 again
    assert np.abs(pitch[-200:]).max() < 0.05  # balanced
    infos = log.topic("/wire/device_info")
    assert int(infos["reset_cause"][-1]) == wire.ResetCause.SOFTWARE  # the new session restarted it


def test_a_board_that_refuses_to_arm_is_never_reported_armed(tmp_path):
    """A board tilted beyond its own cut-off refuses every arming (ARM_REFUSED, detail TILT_CUTOFF)."""
    out = tmp_path / "refusing.mcap"
    done = run_cli(
        "run", str(SIL), "-o", str(out), "--set", "plant.x0=[0.02,0,0.9,0]",
        "--set", "device.tilt_cutoff_rad=0.7", "--set", "safety.tilt_limit_rad=1.4",
    )  # fmt: skip
    assert done.returncode != 0
    line = done.stderr.strip().splitlines()[-1]
    assert "did not arm within safety.arm_timeout_ms = 200" in line and "TILT_CUTOFF" in line
    log = read_log(out)
    assert not log.topic("/twip/actuator")["armed"].any()
    events = log.topic("/twip/event")
    assert "device_arm_refused" in events["code"].tolist()
    assert log.summary["stop_reason"] == "arm_refused"


def test_a_low_battery_disarms_after_one_second_armed_and_stops_the_run(tmp_path):
    """Spec §14 item 10: below low_battery_cutoff_V continuously for 1 s while armed, the board disarms and
    latches LOW_BATTERY; the host stops with the board's reason and a non-zero exit."""
    out = tmp_path / "low.mcap"
    done = run_cli("run", str(SIL), "-o", str(out), "--set", "device.sim.battery_voltage_V=9.0")
    assert done.returncode != 0
    assert "LOW_BATTERY" in done.stderr.strip().splitlines()[-1]
    log = read_log(out)
    act = log.topic("/twip/actuator")
    armed_t = act["t_s"][act["armed"]]
    assert armed_t.size and 0.99 <= armed_t[-1] - armed_t[0] <= 1.01  # armed for the 1 s hold, then not
    events = log.topic("/twip/event")
    codes = events["code"].tolist()
    trip = [t for t, c in zip(events["t_s"].tolist(), codes, strict=True) if c == "device_low_battery"]
    assert trip and trip[0] == pytest.approx(armed_t[0] + 1.0, abs=0.01)
    assert log.summary["stop_reason"] == "device_low_battery"


def test_device_parameters_are_written_read_back_and_a_refused_one_refuses_arming(tmp_path):
    good = run_cli("run", str(SIL), "-o", str(tmp_path / "g.mcap"), "--set", "run.duration_s=0.3")
    assert good.returncode == 0, good.stderr
    log = read_log(tmp_path / "g.mcap")
    sets = log.topic("/wire/param_set")
    assert set(sets["param_id"].tolist()) == {
        wire.Param.WATCHDOG_TIMEOUT_MS,
        wire.Param.TELEMETRY_RATE_HZ,
        wire.Param.TILT_LIMIT_RAD,
    }
    assert len(log.topic("/wire/param_value")) >= len(wire.PARAMS)
    assert "watchdog_timeout_ms" in log.metadata["twiplab.device"]["parameters"]
    bad = run_cli("run", str(SIL), "-o", str(tmp_path / "b.mcap"), "--set", "device.watchdog_ms=5")
    assert bad.returncode == 2
    assert "did not accept device.watchdog_ms = 5" in bad.stderr and "Traceback" not in bad.stderr
    assert int(wire.Mode.ARMED) not in _modes(read_log(tmp_path / "b.mcap"))


def test_lockstep_with_corrupted_and_dropped_frames_runs_the_whole_experiment(tmp_path):
    proc, path = _simdevice(
        "--set", "device.sim.faults.corrupt_fraction=0.05", "--set", "device.sim.faults.drop_fraction=0.02"
    )
    try:
        done = run_cli(*_run_args(path, tmp_path / "lossy.mcap", "run.duration_s=1.5"))
    finally:
        proc.terminate()
        proc.wait(10)
    assert done.returncode == 0, done.stderr
    log = read_log(tmp_path / "lossy.mcap")
    s = log.summary
    assert s["stop_reason"] == "end"
    # ~7 % of ~1500 Telemetry frames are lost: counted both ways, each named
    assert s["missing_samples"] > 40 and s["sequence_gaps"] > 40
    assert f"{s['missing_samples']} missing samples, {s['sequence_gaps']} sequence gaps" in done.stdout


@pytest.mark.parametrize("signame", ["SIGHUP", "SIGQUIT", "SIGUSR1", "SIGINT"])
def test_every_stop_signal_disarms_and_finalises_even_with_a_second_one(tmp_path, signame):
    proc, path = _simdevice("--clock", "realtime", *_ONBOARD_BOARD)
    out = tmp_path / "sig.mcap"
    try:
        run = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "twiplab",
                *_run_args(path, out, "run.duration_s=30", "run.status_rate_hz=20", *_NO_TILT_STOP),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(3):  # status lines: the loop is running
            assert run.stderr.readline()
        sig = getattr(signal, signame)
        run.send_signal(sig)
        run.send_signal(sig)  # a second one, during the shutdown
        _, err = run.communicate(timeout=60)
    finally:
        proc.terminate()
        proc.wait(10)
    assert run.returncode == 128 + sig, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    log = read_log(out)
    assert log.complete and log.summary is not None
    assert int(log.topic("/wire/command")["mode"][-1]) == wire.Mode.DISARMED


def _limit_file_size() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))


def test_a_full_disk_mid_run_disarms_and_stops_at_once(tmp_path):
    out = tmp_path / "full.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "twiplab", "run", str(SIL), "-o", str(out), "--set", "run.duration_s=20"],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=_limit_file_size,
    )
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert "cannot write the log" in lines[-1] and "Traceback" not in done.stderr
    assert 0 < os.path.getsize(out) <= 300_000
    rec = run_cli("log", "recover", str(out), "-o", str(tmp_path / "rec.mcap"))
    assert rec.returncode == 0, rec.stderr
    kept = read_log(tmp_path / "rec.mcap").topic("/wire/telemetry")
    assert len(kept) > 100 and kept.t[-1] < 20.0  # what was written is readable; the run stopped early


def test_output_on_dev_full_is_one_line_exit_2():
    # /dev/full exists, so only --force gets past the no-overwrite rule to the full disk
    done = run_cli("run", str(SIL), "-o", "/dev/full", "--force", "--set", "run.duration_s=0.2")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "twiplab: error: /dev/full: cannot write the log: No space left on device"
    ]
    refused = run_cli("run", str(SIL), "-o", "/dev/full", "--set", "run.duration_s=0.2")
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        "twiplab: error: /dev/full: exists; refusing to overwrite it (give --force to replace it)"
    ]


@pytest.mark.parametrize("args", [["--duration", "nan"], ["--tcp", "99999"], ["--duration", "-1"]])
def test_simdevice_bad_numbers_are_one_line_exit_2(args):
    done = run_cli("simdevice", str(SIL), *args, timeout=30)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert args[0] in done.stderr and "Traceback" not in done.stderr


def test_can_virtual_simdevice_shuts_its_bus_down(tmp_path):
    done = run_cli("simdevice", str(SIL), "--can", f"virtual:twip-shut-{os.getpid()}", "--duration", "0.3")
    assert done.returncode == 0, done.stderr
    assert "not properly shut down" not in done.stderr


def test_after_the_pty_vanishes_the_host_says_the_disarm_could_not_be_written(tmp_path):
    proc, path = _simdevice("--clock", "realtime", *_ONBOARD_BOARD)
    out = tmp_path / "vanished.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "twiplab", *_run_args(path, out, "run.duration_s=30", *_NO_TILT_STOP)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for _ in range(2):  # status lines: the loop is running
            assert run.stderr.readline()
        proc.kill()  # the board and its pty are gone
        proc.wait(10)
        _, err = run.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert run.returncode == 1, err
    last = err.strip().splitlines()[-1]
    assert "the DISARMED Command could not be written" in last and "NOT disarmed by the host" in last
    assert "Traceback" not in err
    assert read_log(out).summary["disarm_written"] is False


def test_an_expression_that_fails_mid_run_is_a_clean_stop(tmp_path):
    out = tmp_path / "expr.mcap"
    done = run_cli("run", str(SIL), "-o", str(out), "--set", "controller.beta=sqrt(1 - t)")
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("twiplab: controller.beta: ") and "at t = 1.0" in last and "disarmed" in last
    assert "Traceback" not in done.stderr
    log = read_log(out)
    assert log.complete and log.summary["stop_reason"] == "expression"
    assert int(log.topic("/wire/command")["mode"][-1]) == wire.Mode.DISARMED


def test_onboard_mode_reports_what_the_board_did(tmp_path):
    out = tmp_path / "onboard.mcap"
    done = run_cli(
        "run",
        str(SIL),
        "-o",
        str(out),
        "--set",
        "controller.type=none",
        "--set",
        "run.duration_s=1.5",
        "--set",
        "run.status_rate_hz=1000",  # a status line however fast the run goes (lockstep: wall time)
    )
    assert done.returncode == 0, done.stderr
    status = [line for line in done.stderr.splitlines() if line.startswith("t=")]
    assert status and "σ=nan" not in status[-1] and "u=nan" not in status[-1]
    log = read_log(out)
    act = log.topic("/twip/actuator")
    tel = log.topic("/wire/telemetry")
    assert np.abs(act["duty_left"]).max() > 0.05  # the duties the board applied
    assert np.abs(tel["applied_duty_left_bp"]).max() > 500
    assert np.abs(act["torque_total_Nm"]).max() > 0.1
    assert act["armed"][-1]
    assert log.summary["peak_abs_u_Nm"] > 0.1


def _garbage_burst_run(tmp_path, garbage: bytes):
    exp = load_experiment(SIL, ["run.duration_s=2.0"])
    link, truth, server = open_link(exp)
    host_end = link.transport
    serve = host_end.on_idle
    calls = [0]

    def serve_then_burst() -> None:
        serve()
        calls[0] += 1
        if calls[0] == 300:  # ~0.3 s into the run, the line delivers a burst of noise
            server.link.transport.write(garbage)

    host_end.on_idle = serve_then_burst
    with LogWriter(tmp_path / "burst.mcap") as log:
        outcome = Daemon(exp, link, [log], truth=truth, out=io.StringIO()).run()
    link.close()
    return outcome


@pytest.mark.parametrize("zeros", [False, True], ids=["no-delimiters", "with-delimiters"])
def test_a_4_kB_garbage_burst_is_counted_and_stops_like_a_crc_burst(tmp_path, zeros):
    rng = np.random.default_rng(7)
    garbage = rng.integers(0 if zeros else 1, 256, 4096, dtype=np.uint8).tobytes()
    outcome = _garbage_burst_run(tmp_path, garbage)
    assert outcome.reason == "crc_burst", outcome.message
    s = outcome.summary
    assert s["bytes_discarded"] >= 4000
    assert s["rejected_frames"] >= 50  # the bytes of ~55 maximum-length frames, not "one lost frame"
    assert "bytes discarded" in outcome.message
