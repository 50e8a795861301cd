"""``twiplab run`` end to end, no hardware: the full stack against the simulated STM32."""

from __future__ import annotations

import errno
import io
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import EXPERIMENTS, children, gone, run_cli
from tests.test_board_safety import TILTED
from twiplab import protocol as p
from twiplab.config import load_experiment
from twiplab.daemon import Daemon, HandshakeError, percentiles
from twiplab.device.server import can_server
from twiplab.link import CanLink
from twiplab.log import LogWriter, read_log
from twiplab.session import open_link
from twiplab.transport import CanTransport, open_pty

SIL = EXPERIMENTS / "paper_sil.yaml"


def run_sil(tmp_path, *overrides: str, name: str = "run"):
    exp = load_experiment(SIL, list(overrides))
    link, truth, _server = open_link(exp)
    out = tmp_path / f"{name}.mcap"
    with LogWriter(out) as log:
        daemon = Daemon(exp, link, [log], truth=truth, out=io.StringIO())
        outcome = daemon.run()
    link.close()
    return outcome, read_log(out), daemon


def commands(log):
    c = log.topic("/wire/command")
    return c["mode"], c.t


@pytest.fixture(scope="module")
def sil(tmp_path_factory):
    return run_sil(tmp_path_factory.mktemp("sil"), "run.duration_s=4.0")


def test_smc_balances_through_the_full_stack(sil):
    outcome, log, _ = sil
    assert outcome.reason == "end" and outcome.exit_code == 0
    truth = log.topic("/sim/truth")
    late = truth.t >= 3.0
    assert late.any()
    assert np.max(np.abs(truth["pitch_rad"][late])) < 0.05
    assert truth["pitch_rad"][0] == pytest.approx(0.4363)
    est = log.topic("/twip/state")
    assert bool(est["is_estimate"][0])
    # the estimate follows the truth (same sample instants)
    n = min(len(est), len(truth))
    assert np.max(np.abs(est["pitch_rad"][:n] - truth["pitch_rad"][:n])) < 0.03


def test_every_way_out_disarms_normal_end(sil):
    _, log, _ = sil
    modes, _t = commands(log)
    assert int(modes[-1]) == p.Mode.DISARMED
    assert int(p.Mode.ARMED) in set(modes.tolist())


def test_log_holds_raw_frames_that_redecode_bit_for_bit(sil):
    _, log, _ = sil
    rx = log.topic("/link/rx")
    dec = p.StreamDecoder()
    telemetry = []
    for chunk in rx["data"]:
        telemetry += [d.message for d in dec.feed(bytes(chunk)) if isinstance(d.message, p.Telemetry)]
    logged = log.topic("/wire/telemetry")
    assert len(telemetry) == len(logged) > 3000
    names = [f.name for f in p.MESSAGE_INFOS[[i.name for i in p.MESSAGE_INFOS].index("Telemetry")].fields]
    for i in (0, 1234, len(telemetry) - 1):
        assert tuple(telemetry[i]) == tuple(int(logged[n][i]) for n in names)
    tx = log.topic("/link/tx")
    dec = p.StreamDecoder()
    cmds = [
        d.message for chunk in tx["data"] for d in dec.feed(bytes(chunk)) if isinstance(d.message, p.Command)
    ]
    assert len(cmds) == len(log.topic("/wire/command"))


def test_log_has_the_common_schema_and_link_stats(sil):
    _, log, _ = sil
    for topic in (
        "/twip/state",
        "/twip/control",
        "/twip/actuator",
        "/estimator/state",
        "/link/stats",
        "/wire/telemetry",
        "/wire/command",
        "/wire/device_info",
        "/twip/event",
    ):
        assert topic in log.topics, topic
    stats = log.topic("/link/stats")
    assert stats["crc_errors"][-1] == 0 and stats["telemetry_lost"][-1] == 0
    assert log.topic("/twip/control")["controller"][0] == 1  # smc


def test_lockstep_runs_are_deterministic(tmp_path):
    _, a, _ = run_sil(tmp_path, "run.duration_s=1.0", name="a")
    _, b, _ = run_sil(tmp_path, "run.duration_s=1.0", name="b")
    for topic in ("/twip/state", "/twip/control", "/wire/telemetry", "/wire/command", "/sim/truth"):
        ta, tb = a.topic(topic), b.topic(topic)
        assert np.array_equal(ta.log_time_ns, tb.log_time_ns)
        for name in ta.columns:
            assert np.array_equal(ta[name], tb[name], equal_nan=True), (topic, name)
    _, c, _ = run_sil(tmp_path, "run.duration_s=1.0", "device.sim.seed=8", name="c")
    assert not np.array_equal(a.topic("/wire/telemetry")["gyro_y"], c.topic("/wire/telemetry")["gyro_y"])


def test_balances_and_counts_with_5_percent_corrupted_frames(tmp_path):
    outcome, log, _daemon = run_sil(
        tmp_path, "run.duration_s=4.0", "device.sim.faults.corrupt_fraction=0.05", "safety.crc_burst_count=50"
    )
    assert outcome.reason == "end", outcome.message
    stats = log.topic("/link/stats")
    rejected = stats["crc_errors"][-1] + stats["framing_errors"][-1]
    assert rejected > 100  # ~5 % of ~4000 Telemetry frames
    assert stats["telemetry_lost"][-1] > 100
    truth = log.topic("/sim/truth")
    assert np.max(np.abs(truth["pitch_rad"][truth.t >= 3.0])) < 0.05


def test_device_going_silent_disarms_within_100_ms(tmp_path):
    outcome, log, _ = run_sil(tmp_path, "run.duration_s=3.0", "device.sim.faults.silent_after_s=0.5")
    assert outcome.exit_code != 0 and outcome.reason == "telemetry_silence"
    assert "no Telemetry" in outcome.message
    rx = log.topic("/link/rx")
    tx = log.topic("/link/tx")
    last_rx_ns = int(rx["host_time_ns"][-1])
    disarm = [int(t) for t, d in zip(tx["host_time_ns"], tx["data"], strict=True) if t > last_rx_ns]
    assert disarm, "no Command after the last bytes received"
    assert (disarm[0] - last_rx_ns) / 1e6 < 100
    modes, _ = commands(log)
    assert int(modes[-1]) == p.Mode.DISARMED


def test_device_reset_mid_run_is_detected_and_logged(tmp_path):
    outcome, log, _ = run_sil(tmp_path, "run.duration_s=3.0", "device.sim.faults.reset_at_s=1.0")
    assert outcome.reason == "device_reset" and outcome.exit_code != 0
    codes = list(log.topic("/twip/event")["code"])
    assert "device_reset" in codes
    infos = log.topic("/wire/device_info")
    assert int(infos["reset_cause"][-1]) == p.ResetCause.SOFTWARE


@pytest.mark.parametrize(
    "fault", ["device.sim.faults.reset_at_s=0.537", "device.sim.faults.silent_after_s=0.5"]
)
def test_a_safety_stop_keeps_every_sample_record_the_loop_held(tmp_path, fault):
    """A safety stop mid-run still logs every per-sample record of the host, one per Telemetry sample, up
    to the last one received (the rows of a tick are handed to the sinks together)."""
    outcome, log, daemon = run_sil(tmp_path, "run.duration_s=3.0", fault)
    assert outcome.reason in ("device_reset", "telemetry_silence"), outcome.message
    telemetry = log.topic("/wire/telemetry")
    assert len(telemetry) == daemon.telemetry_count > 400
    for topic in ("/twip/state", "/estimator/state", "/twip/control", "/twip/actuator", "/sim/truth"):
        records = log.topic(topic)
        assert np.array_equal(records.log_time_ns, telemetry.log_time_ns), topic
        assert records["t_s"][-1] == daemon.t


class _NotesWhenTelemetryIsLogged:
    """A LogWriter that notes, as each Telemetry row reaches it, how many Commands the daemon has sent
    and whether it has disarmed: the order of what the loop does and what it logs."""

    def __init__(self, log: LogWriter) -> None:
        self.log, self.daemon, self.seen = log, None, []
        self.metadata, self.write_columns, self.close = log.metadata, log.write_columns, log.close

    def write(self, spec, t_ns, values, sequence=0) -> None:
        if spec.topic == "/wire/telemetry":
            self.seen.append((self.daemon.commands_sent, self.daemon.disarm_written))
        self.log.write(spec, t_ns, values, sequence)

    def write_rows(self, t_ns, rows) -> None:
        for spec, values, sequence in rows:
            self.write(spec, t_ns, values, sequence)


def _run_noting(tmp_path, *overrides: str, sink_type: type = _NotesWhenTelemetryIsLogged):
    exp = load_experiment(SIL, list(overrides))
    link, truth, _server = open_link(exp)
    try:
        with LogWriter(tmp_path / "noted.mcap") as log:
            sink = sink_type(log)
            daemon = sink.daemon = Daemon(exp, link, [sink], truth=truth, out=io.StringIO())
            outcome = daemon.run()
    finally:
        link.close()
    return outcome, sink.seen, daemon, read_log(tmp_path / "noted.mcap")


def test_each_telemetry_is_logged_after_the_command_that_answers_it(tmp_path):
    """A sink's slow call (a block of rows handed off) must not delay the Command: sample k's rows reach
    the sinks once its Command is out (the first DISARMED Command, then one a sample)."""
    outcome, seen, daemon, log = _run_noting(tmp_path, "run.duration_s=1.0")
    assert outcome.reason == "end", outcome.message
    assert len(seen) == daemon.telemetry_count > 900
    assert [sent for sent, _ in seen] == list(range(2, len(seen) + 2))
    assert len(log.topic("/wire/telemetry")) == len(seen)


def test_a_stop_before_the_command_disarms_first_then_logs_the_sample_it_stopped_on(tmp_path):
    """The board refuses to arm (tilted past its cut-off): the host stops on a sample, before that
    sample's Command. The DISARMED Commands go out before the sample is logged, and it is logged."""
    outcome, seen, daemon, log = _run_noting(tmp_path, *TILTED, "safety.tilt_limit_rad=1.4")
    assert outcome.reason == "arm_refused", outcome.message
    assert [written for _, written in seen[:-1]] == [None] * (len(seen) - 1)
    # sent: the first DISARMED Command, one for each sample before this one, then 3 DISARMED (not its own)
    assert seen[-1] == (1 + (len(seen) - 1) + 3, True)
    telemetry = log.topic("/wire/telemetry")
    assert len(telemetry) == len(seen) == daemon.telemetry_count
    assert telemetry.log_time_ns[-1] == round(daemon.t * 1e9)  # the sample it stopped on


class _FullOnceDisarmed(_NotesWhenTelemetryIsLogged):
    """The disk fills just as the daemon disarms: the first Telemetry row written after the DISARMED
    Commands went out fails as a full disk's write does."""

    def write(self, spec, t_ns, values, sequence=0) -> None:
        if spec.topic == "/wire/telemetry" and self.daemon.disarm_written:
            raise OSError(errno.ENOSPC, "No space left on device")
        super().write(spec, t_ns, values, sequence)


def test_a_log_that_fails_while_a_stop_is_logged_names_the_failure_and_the_stop(tmp_path):
    outcome, _, daemon, _ = _run_noting(
        tmp_path, *TILTED, "safety.tilt_limit_rad=1.4", sink_type=_FullOnceDisarmed
    )
    assert daemon.disarm_written is True and outcome.exit_code == 1
    assert outcome.reason == "log_write"
    assert outcome.message.startswith("cannot write the log: [Errno 28] No space left on device")
    assert "(the run had stopped: the device did not arm within safety.arm_timeout_ms" in outcome.message


def test_protocol_hash_mismatch_refuses_to_arm(tmp_path):
    exp = load_experiment(SIL, [f"device.sim.protocol_hash={p.PROTOCOL_HASH ^ 0x55}"])
    link, truth, _ = open_link(exp)
    out = tmp_path / "m.mcap"
    with LogWriter(out) as log, pytest.raises(HandshakeError) as err:
        Daemon(exp, link, [log], truth=truth, out=io.StringIO()).run()
    msg = str(err.value).lower()  # hex digits in either case
    assert f"0x{p.PROTOCOL_HASH:08x}" in msg and f"0x{p.PROTOCOL_HASH ^ 0x55:08x}" in msg
    modes, _ = commands(read_log(out))
    assert int(p.Mode.ARMED) not in set(modes.tolist())


def test_cli_hash_mismatch_is_exit_2(tmp_path):
    r = run_cli("run", str(SIL), "-o", str(tmp_path / "x.mcap"), "--set", "device.sim.protocol_hash=1")
    assert r.returncode == 2
    assert "protocol hash mismatch" in r.stderr and "0x00000001" in r.stderr
    assert "Traceback" not in r.stderr


def test_log_only_run_logs_the_device_controller(tmp_path):
    outcome, log, _ = run_sil(tmp_path, "run.duration_s=2.5", "controller.type=none")
    assert outcome.reason == "end"
    ctrl = log.topic("/twip/control")
    assert set(ctrl["controller"].tolist()) == {4}  # device
    assert np.isfinite(ctrl["sigma"]).all() and len(log.topic("/wire/device_control")) > 2400
    # the board's u is the total torque (N·m), logged as the controller's output and what the wheels got
    dc = log.topic("/wire/device_control")
    np.testing.assert_array_equal(ctrl["u_Nm"], dc["u_Nm"][: len(ctrl)])
    assert np.abs(dc["u_Nm"]).max() > 0.1  # the board balanced the robot from 0.4363 rad
    truth = log.topic("/sim/truth")
    assert np.abs(truth["pitch_rad"][truth.t > 2.0]).max() < 0.05
    modes, _ = commands(log)
    assert int(p.Mode.ONBOARD) in set(modes.tolist())


# -- across processes and buses -------------------------------------------------------------------------


def _start_simdevice(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "twiplab", "simdevice", str(SIL), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()  # "simdevice: serving on /dev/pts/N (clock)": waits for it, no sleep
    assert line.startswith("simdevice: serving on "), line + proc.stderr.read()
    return proc, line.split(" serving on ")[1].split(" (")[0].removeprefix("CAN ")


def test_end_to_end_over_a_pty_with_simdevice_in_another_process(tmp_path):
    proc, path = _start_simdevice("--pty")
    try:
        out = tmp_path / "pty.mcap"
        r = run_cli(
            "run",
            str(SIL),
            "-o",
            str(out),
            "--set",
            "transport.kind=serial",
            "--set",
            f"transport.serial.port={path}",
            "--set",
            "run.duration_s=1.5",
            "--set",
            "safety.silence_timeout_ms=500",  # a stall of this shared machine must not end the run early
        )
        assert r.returncode == 0, r.stderr
        log = read_log(out)
        assert len(log.topic("/wire/telemetry")) > 1400
        assert "/sim/truth" not in log.topics  # the plant is in the other process
        modes, _ = commands(log)
        assert int(modes[-1]) == p.Mode.DISARMED
    finally:
        proc.terminate()
        proc.wait(10)


def test_end_to_end_over_a_python_can_virtual_bus(tmp_path):
    channel = f"twiplab-e2e-{os.getpid()}"
    # (not a test of the silence timeout: a stall of this shared machine must not end the run early)
    exp = load_experiment(SIL, ["run.duration_s=1.0", "transport.kind=can", "safety.silence_timeout_ms=500"])
    server = can_server(exp, CanTransport("virtual", channel), "lockstep")
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        link = CanLink(CanTransport("virtual", channel))
        out = tmp_path / "can.mcap"
        with LogWriter(out) as log:
            outcome = Daemon(exp, link, [log], out=io.StringIO()).run()
        link.close()
    finally:
        server.stop_event.set()
        thread.join(5)
    assert outcome.reason == "end", outcome.message
    log = read_log(out)
    assert len(log.topic("/wire/telemetry")) >= 990
    assert log.topic("/link/stats")["torn_samples"][-1] == 0
    theta = log.topic("/twip/state")["pitch_rad"]
    assert abs(theta[-1]) < abs(theta[0])


def test_sigterm_disarms_and_finalises_the_log(tmp_path):
    proc, path = _start_simdevice("--pty", "--clock", "realtime", "--set", "controller.type=none")
    out = tmp_path / "term.mcap"
    try:
        run = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "twiplab",
                "run",
                str(SIL),
                "-o",
                str(out),
                "--set",
                "transport.kind=serial",
                "--set",
                f"transport.serial.port={path}",
                "--set",
                "run.duration_s=30",
                "--set",
                "run.status_rate_hz=20",
                "--set",
                "safety.silence_timeout_ms=500",  # the test is of the signal, not of a stall of this machine
                "--set",
                "safety.tilt_limit_rad=1.5",  # nor of balancing in realtime on a loaded machine
                "--set",
                "device.tilt_cutoff_rad=1.5",
                "--set",
                "controller.type=none",  # the board balances by itself (ONBOARD), whatever the host's timing
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(4):  # status lines: the loop is running
            line = run.stderr.readline()
            assert line, run.stdout.read()
        run.send_signal(signal.SIGTERM)
        _, err = run.communicate(timeout=30)
        assert run.returncode == 143, err
        assert "SIGTERM" in err
    finally:
        proc.terminate()
        proc.wait(10)
    log = read_log(out)
    assert log.complete
    modes, _ = commands(log)
    assert int(modes[-1]) == p.Mode.DISARMED
    assert log.summary is not None and log.summary["stop_reason"] == "terminated"


def test_sigkill_then_log_recover(tmp_path):
    proc, path = _start_simdevice("--pty", "--clock", "realtime", "--set", "controller.type=none")
    out = tmp_path / "kill.mcap"
    try:
        run = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "twiplab",
                "run",
                str(SIL),
                "-o",
                str(out),
                "--set",
                "transport.kind=serial",
                "--set",
                f"transport.serial.port={path}",
                "--set",
                "run.duration_s=30",
                "--set",
                "run.status_rate_hz=10",
                "--set",
                "safety.silence_timeout_ms=500",  # the test is of the signal, not of a stall of this machine
                "--set",
                "safety.tilt_limit_rad=1.5",  # nor of balancing in realtime on a loaded machine
                "--set",
                "device.tilt_cutoff_rad=1.5",
                "--set",
                "controller.type=none",  # the board balances by itself (ONBOARD), whatever the host's timing
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(12):  # > 1 s of running: at least one closed 0.5 s chunk is on disk
            assert run.stderr.readline()
        writers = children(run.pid)
        run.kill()
        run.wait(10)
    finally:
        proc.terminate()
        proc.wait(10)
    assert all(gone(pid) for pid in writers)  # the log's writer process has finished the file
    r = run_cli("log", "recover", str(out), "-o", str(tmp_path / "rec.mcap"))
    assert r.returncode == 0, r.stderr
    rec = read_log(tmp_path / "rec.mcap")
    assert rec.complete
    n = len(rec.topic("/wire/telemetry"))
    assert n >= 400  # ≥ 0.5 s at 1 kHz survived
    assert rec.topic("/wire/telemetry").t[-1] >= 0.5
    from mcap.reader import make_reader

    with open(tmp_path / "rec.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count > 0


# -- bad input: one line, exit 2, nothing armed -------------------------------------------------------------


def test_port_that_does_not_exist(tmp_path):
    r = run_cli(
        "run",
        str(SIL),
        "-o",
        str(tmp_path / "x.mcap"),
        "--set",
        "transport.kind=serial",
        "--set",
        "transport.serial.port=/dev/ttyTWIPLAB9",
    )
    assert r.returncode == 2
    assert r.stderr.strip() == "twiplab: error: /dev/ttyTWIPLAB9: no such device"
    assert not (tmp_path / "x.mcap").exists()


def test_busy_port(tmp_path):
    master, path, slave = open_pty()
    from twiplab.transport import SerialTransport

    holder = SerialTransport(path, 921600)
    try:
        r = run_cli(
            "run",
            str(SIL),
            "-o",
            str(tmp_path / "x.mcap"),
            "--set",
            "transport.kind=serial",
            "--set",
            f"transport.serial.port={path}",
        )
    finally:
        holder.close()
        master.close()
        os.close(slave)
    assert r.returncode == 2 and "busy" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.skipif(os.geteuid() == 0, reason="root may open any device file, so permission cannot be denied")
def test_permission_denied(tmp_path):
    dev = tmp_path / "ttyFAKE"
    dev.write_bytes(b"")
    dev.chmod(0)
    r = run_cli("run", str(SIL), "--set", "transport.kind=serial", "--set", f"transport.serial.port={dev}")
    assert r.returncode == 2 and "permission denied" in r.stderr


def test_can_interface_that_is_not_there(tmp_path):
    r = run_cli(
        "run",
        str(SIL),
        "-o",
        str(tmp_path / "x.mcap"),
        "--set",
        "transport.kind=can",
        "--set",
        "transport.can.channel=twipnope0",
    )
    assert r.returncode == 2
    assert "CAN socketcan:twipnope0" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_device_that_never_answers_the_handshake(tmp_path):
    master, path, slave = open_pty()  # nothing serves it
    try:
        r = run_cli(
            "run",
            str(SIL),
            "-o",
            str(tmp_path / "x.mcap"),
            "--set",
            "transport.kind=serial",
            "--set",
            f"transport.serial.port={path}",
            "--set",
            "transport.handshake_timeout_s=0.5",
        )
        sent = master.read(0.0)
    finally:
        master.close()
        os.close(slave)
    assert r.returncode == 2 and "no answer to the handshake within 0.5 s" in r.stderr
    dec = p.StreamDecoder()
    msgs = [d.message for d in dec.feed(sent)]
    assert msgs and all(not (isinstance(m, p.Command) and m.mode == p.Mode.ARMED) for m in msgs)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(0.0, 1e6, allow_nan=False), min_size=1, max_size=300),
    st.lists(st.sampled_from([0.0, 1.0, 25.0, 50.0, 90.0, 99.0, 99.9, 100.0]), min_size=1, max_size=4),
)
def test_link_stats_percentiles_are_numpys(values, qs):
    """/link/stats' latency p50/p99 come from a sorted list: the same numbers np.percentile gives."""
    assert percentiles(values, qs) == np.percentile(values, qs).tolist()


def test_link_stats_percentiles_of_no_latencies_are_nan():
    assert all(np.isnan(percentiles([], (50, 99))))
