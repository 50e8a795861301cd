"""The simulated board does what the C firmware does (``firmware/core/twip_fw.c``, the reference; its own
tests are in ``test_firmware_posix.py``): it refuses to arm while tilted beyond its cut-off, a mismatching
HostHello while armed disarms it, and its tilt cut-off acts on its own pitch estimate from its own IMU,
never on the plant's true state. Through a real pty (``twiplab simdevice``), ``twiplab run`` and the
in-process board."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, run_cli
from tests.firmware_support import Board
from twiplab import protocol as p
from twiplab.config import load_experiment
from twiplab.device.server import build_board
from twiplab.device.simstm32 import PITCH_FILTER_TIME_S, SimulatedStm32
from twiplab.log import read_log

F = p.StatusFlags
SIL = EXPERIMENTS / "paper_sil.yaml"
TILTED = ("plant.x0=[0.02, 0.0, 0.9, 0.0]", "device.tilt_cutoff_rad=0.7")  # held at 0.9 rad, cut-off 0.7


def is_event(code: int):
    return lambda m: isinstance(m, p.Event) and m.code == code


def is_telemetry(m) -> bool:
    return isinstance(m, p.Telemetry)


def served(*overrides: str) -> Iterator[Board]:
    """``twiplab simdevice`` on a pty (lockstep), the test as its host."""
    sets = [a for o in overrides for a in ("--set", o)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "twiplab", "simdevice", str(SIL), "--pty", "--clock", "lockstep", *sets],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()  # "simdevice: serving on /dev/pts/N (lockstep)": waits for it, no sleep
    assert line.startswith("simdevice: serving on "), line
    board = Board.attach(line.split(" serving on ")[1].split(" (")[0])
    try:
        yield board
    finally:
        board.close()
        proc.terminate()
        proc.wait(10)


@pytest.fixture
def tilted_board() -> Iterator[Board]:
    yield from served(*TILTED)


@pytest.fixture
def upright_board() -> Iterator[Board]:
    yield from served()


def _first_sample(board: Board) -> p.Telemetry:
    """A matching handshake and a DISARMED Command (which starts the lockstep clock): the board has
    read its IMU at least once, as in every host session."""
    assert board.hello().handshake == p.Handshake.MATCH
    board.command(p.Mode.DISARMED)
    return board.wait(is_telemetry)


def test_arming_is_refused_while_tilted_beyond_the_cutoff_over_a_pty(tilted_board):
    board = tilted_board
    _first_sample(board)
    board.command(p.Mode.ARMED, 2000, 2000)
    refused = board.wait(is_event(p.EventCode.ARM_REFUSED))
    assert refused.detail == F.TILT_CUTOFF  # tilted: the only reason in the way
    tel = board.wait(is_telemetry)
    # a block, not a latched fault: the flag is not set, the motors stay off
    assert tel.device_mode == p.Mode.DISARMED and not tel.status_flags & F.TILT_CUTOFF
    assert tel.applied_duty_left_bp == 0 and not tel.status_flags & F.ARMED


def test_twiplab_run_on_a_tilted_board_stops_with_the_boards_reason(tmp_path):
    """The host's own check lets 0.9 rad pass (safety.tilt_limit_rad 1.4); the board's cut-off (0.7) does
    not: it refuses, and the host names the board's flag and never reports armed."""
    out = tmp_path / "tilted.mcap"
    sets = [a for o in (*TILTED, "safety.tilt_limit_rad=1.4") for a in ("--set", o)]
    done = run_cli("run", str(SIL), "-o", str(out), *sets)
    assert done.returncode == 1, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert "did not arm within safety.arm_timeout_ms" in last and "forbidden by TILT_CUTOFF" in last
    assert "Traceback" not in done.stderr
    log = read_log(out)
    assert not log.topic("/twip/actuator")["armed"].any()
    events = log.topic("/wire/event")
    refusals = [int(d) for c, d in zip(events["code"], events["detail"], strict=True) if c == 8]
    assert refusals and set(refusals) == {int(F.TILT_CUTOFF)}
    assert log.summary["stop_reason"] == "arm_refused"


def test_a_mismatching_hello_while_armed_disarms_at_once_over_a_pty(upright_board):
    board = upright_board
    _first_sample(board)
    board.command(p.Mode.ARMED, 1000, 1000)
    board.wait(is_event(p.EventCode.ARMED))
    board.wait(lambda m: is_telemetry(m) and m.device_mode == p.Mode.ARMED)
    received = len(board.received)
    assert board.hello(p.PROTOCOL_HASH ^ 1).handshake == p.Handshake.MISMATCH
    disarmed = [m for m in board.received[received:] if is_event(p.EventCode.DISARMED)(m)]
    assert len(disarmed) == 1 and disarmed[0].detail == 1  # before its DeviceInfo: at once
    tel = board.wait(is_telemetry)
    assert tel.device_mode == p.Mode.DISARMED and not tel.status_flags & (F.HANDSHAKE_OK | F.ARMED)
    assert tel.applied_duty_left_bp == 0 and tel.applied_duty_right_bp == 0
    # no latched fault (nothing to clear): arming is refused for the handshake alone
    board.command(p.Mode.ARMED, 1000, 1000)
    assert board.wait(is_event(p.EventCode.ARM_REFUSED)).detail == F.HANDSHAKE_OK


# -- the board's own pitch estimate (in-process board) -------------------------------------------------------


def _board(*overrides: str) -> SimulatedStm32:
    b = SimulatedStm32(load_experiment(SIL, list(overrides)))
    b.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    b.take_outbox()
    return b


def _step(b: SimulatedStm32, mode: int, seq: int) -> tuple[p.Telemetry, list[p.Event]]:
    b.handle(p.Command(0, 0, int(mode), seq & 0xFF), seq & 0xFF)
    b.advance()
    out = b.take_outbox()
    tel = [m for m in out if isinstance(m, p.Telemetry)]
    assert len(tel) == 1
    return tel[0], [m for m in out if isinstance(m, p.Event)]


def test_the_pitch_estimate_is_the_firmwares_filter_of_the_boards_own_imu():
    """The estimate follows the C firmware's complementary filter of the raw counts the board sent (here
    recomputed from the Telemetry alone), not the plant: with an accelerometer bias it sits off the truth."""
    b = _board("device.sim.sensors.accel_bias_m_s2=[3.0, 0.0, 0.0]", "plant.x0=[0, 0, 0.4, 0]")
    gyro_lsb = 2000 * math.pi / 180 / 32768
    pitch, dt = None, b.period_s
    for k in range(600):
        tel, _ = _step(b, p.Mode.DISARMED if k < 300 else p.Mode.ARMED, k)  # held, then falls unpowered
        accel_pitch = math.atan2(-tel.accel_x, tel.accel_z)
        if pitch is None:
            pitch = accel_pitch
        else:
            pitch += tel.gyro_y * gyro_lsb * dt
            pitch += dt / (PITCH_FILTER_TIME_S + dt) * (accel_pitch - pitch)
        assert b.pitch_rad == pytest.approx(pitch, abs=1e-9)
        if k == 299:
            # held at 0.4 rad: the biased accelerometer puts the estimate near 0.09 rad
            assert b.x[2] == 0.4 and b.pitch_rad == pytest.approx(
                math.atan2(9.81 * math.sin(0.4) - 3.0, 9.81 * math.cos(0.4)), abs=0.01
            )
        if not b.armed and k > 300:
            break


def test_the_tilt_cutoff_acts_on_the_boards_estimate_not_on_the_true_pitch():
    b = _board(
        "device.sim.sensors.accel_bias_m_s2=[3.0, 0.0, 0.0]",
        "plant.x0=[0, 0, 0.4, 0]",
        "device.tilt_cutoff_rad=0.7",
    )
    for k in range(300):  # held at 0.4 rad: the estimate settles near 0.09 rad
        _step(b, p.Mode.DISARMED, k)
    true_pitch, estimate = [], []
    trip = None
    for k in range(300, 2000):  # armed at zero duty: the robot falls
        tel, events = _step(b, p.Mode.ARMED, k)
        true_pitch.append(b.x[2])
        estimate.append(b.pitch_rad)
        trips = [e for e in events if e.code == p.EventCode.TILT_LIMIT]
        if trips:
            trip = (trips[0], tel)
            break
    assert trip is not None, "the board never cut off"
    event, tel = trip
    # the cut-off fired on the estimate crossing 0.7 rad, with the true pitch already far beyond it
    assert estimate[-1] > 0.7 and max(estimate[:-1]) <= 0.7
    assert event.detail == round(estimate[-1] * 1e3)
    assert true_pitch[-1] > 0.9 and np.count_nonzero(np.array(true_pitch) > 0.7) > 10
    # the Telemetry of the very sample that crossed reports it (the firmware reads its IMU, then checks)
    assert tel.device_mode == p.Mode.DISARMED and tel.status_flags & F.TILT_CUTOFF
    assert not tel.status_flags & F.ARMED and tel.applied_duty_left_bp == 0


def test_an_estimate_beyond_the_cutoff_refuses_arming_on_a_truly_upright_robot():
    """A biased accelerometer puts the estimate of an upright robot at about −0.8 rad: refused."""
    b = _board(
        "device.sim.sensors.accel_bias_m_s2=[10.0, 0.0, 0.0]",
        "plant.x0=[0, 0, 0, 0]",
        "device.tilt_cutoff_rad=0.7",
    )
    for k in range(5):
        _step(b, p.Mode.DISARMED, k)
    assert b.x[2] == 0.0 and b.pitch_rad < -0.7
    _, events = _step(b, p.Mode.ARMED, 5)
    assert [(e.code, e.detail) for e in events] == [(p.EventCode.ARM_REFUSED, F.TILT_CUTOFF)]
    assert not b.armed


def test_no_attitude_yet_refuses_arming_and_the_estimate_lags_a_robot_set_upright():
    """Right after a reset the board has read no IMU sample: refused (TILT_CUTOFF), as the firmware. A robot
    set upright after being refused is armed only once its filter has followed (τ = 0.5 s)."""
    b = _board("plant.x0=[0, 0, 0.9, 0]", "device.tilt_cutoff_rad=0.7")
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 0), 0)
    assert [(e.code, e.detail) for e in b.take_outbox() if isinstance(e, p.Event)] == [
        (p.EventCode.ARM_REFUSED, F.TILT_CUTOFF)
    ]
    for k in range(1, 50):
        _step(b, p.Mode.DISARMED, k)
    b.x = [0.0, 0.0, 0.0, 0.0]  # the lab sets the held robot upright
    _step(b, p.Mode.ARMED, 50)
    assert not b.armed and b.pitch_rad > 0.7  # the estimate has not followed yet
    refusal_times = []
    k = 51
    while not b.armed:
        _, events = _step(b, p.Mode.ARMED, k)
        refusal_times += [e.time_us for e in events if e.code == p.EventCode.ARM_REFUSED]
        k += 1
        assert k < 1000
    t_needed = (k - 50) * b.period_s
    # the filter's time to bring 0.9 rad under 0.7 rad with the accelerometer reading upright: τ·ln(0.9/0.7)
    assert t_needed == pytest.approx(PITCH_FILTER_TIME_S * math.log(0.9 / 0.7), rel=0.15)
    # the same reason all along: repeated at most every 100 ms
    assert all(t2 - t1 >= 100_000 for t1, t2 in itertools.pairwise(refusal_times))


def test_arm_refused_is_sent_at_once_when_its_reason_changes_and_armed_onboard_switches_are_refused():
    b = _board()
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 1), 1)  # no IMU sample yet: no attitude
    b.advance()  # 1 ms later: an attitude, and within the 100 ms of repetition
    b.handle(p.Command(0, 0, int(p.Mode.ESTOP), 2), 2)
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 3), 3)  # now ESTOP is in the way: at once
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 4), 4)  # the same reason again: not repeated
    refusals = [
        e.detail for e in b.take_outbox() if isinstance(e, p.Event) and e.code == p.EventCode.ARM_REFUSED
    ]
    assert refusals == [F.TILT_CUTOFF, F.ESTOP]
    b.handle(p.Command(0, 0, int(p.Mode.DISARMED), 5), 5)
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 6), 6)
    assert b.mode == p.Mode.ARMED
    b.take_outbox()
    b.handle(p.Command(0, 0, int(p.Mode.ONBOARD), 7), 7)  # straight to ONBOARD: disarm first
    assert b.mode == p.Mode.ARMED
    assert [(e.code, e.detail) for e in b.take_outbox() if isinstance(e, p.Event)] == [
        (p.EventCode.ARM_REFUSED, F.ARMED)
    ]


def test_a_new_session_starts_with_the_stored_parameters_not_the_previous_hosts():
    b = _board()
    b.handle(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 250.0), 1)
    b.handle(p.Command(0, 0, int(p.Mode.DISARMED), 2), 2)  # a host has been here
    b.take_outbox()
    b.handle(p.HostHello(p.PROTOCOL_HASH), 3)  # ... and left: the next one is a new session
    infos = [m for m in b.take_outbox() if isinstance(m, p.DeviceInfo)]
    assert [(i.handshake, i.reset_cause) for i in infos] == [
        (p.Handshake.NO_HELLO, p.ResetCause.SOFTWARE),
        (p.Handshake.MATCH, p.ResetCause.SOFTWARE),
    ]
    assert infos[-1].watchdog_timeout_ms == 100  # the experiment's device.watchdog_ms, not 250
    b.handle(p.ParamGet(p.Param.WATCHDOG_TIMEOUT_MS), 4)
    assert [m for m in b.take_outbox() if isinstance(m, p.ParamValue)] == [
        p.ParamValue(p.Param.WATCHDOG_TIMEOUT_MS, 100.0, p.ParamStatus.OK)
    ]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_parameter_set_to_a_non_finite_value_is_refused_and_keeps_its_value(bad):
    """A NaN tilt limit would switch the cut-off off: each parameter refuses NaN and ±inf, as in C."""
    b = _board()
    for info in p.PARAMS:
        b.handle(p.ParamGet(info.id), 1)
        (before,) = [m for m in b.take_outbox() if isinstance(m, p.ParamValue)]
        b.handle(p.ParamSet(info.id, bad), 2)
        (reply,) = [m for m in b.take_outbox() if isinstance(m, p.ParamValue)]
        if info.writable == "never":
            assert reply.status == p.ParamStatus.READ_ONLY, info.name
        else:
            assert reply.status == p.ParamStatus.OUT_OF_RANGE, info.name
        assert reply.value == before.value and b.params[info.id] == before.value, info.name


def test_an_integer_parameter_refuses_a_fraction():
    b = _board()
    b.handle(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 100.5), 1)
    (reply,) = [m for m in b.take_outbox() if isinstance(m, p.ParamValue)]
    assert reply.status == p.ParamStatus.OUT_OF_RANGE and reply.value == 100.0


def test_onboard_duties_are_clipped_to_the_duty_limit_and_flagged():
    """Spec §14 item 11: the on-board controller's duty is clipped to duty_limit_pct, like a Command's, and
    the sample that reports the clipped duty carries DUTY_SATURATED."""
    b = build_board(load_experiment(SIL, ["controller.type=none", "plant.x0=[0, 0, 0.3, 0]"]))
    b.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    b.handle(p.ParamSet(p.Param.DUTY_LIMIT_PCT, 10.0), 1)
    _step(b, p.Mode.DISARMED, 2)  # the board's first IMU sample: its pitch estimate exists
    b.take_outbox()
    saturated = 0
    for k in range(3, 40):
        tel, _ = _step(b, p.Mode.ONBOARD, k)
        assert abs(tel.applied_duty_left_bp) <= 1000 and abs(tel.applied_duty_right_bp) <= 1000
        if tel.device_mode == p.Mode.ONBOARD and abs(tel.applied_duty_left_bp) == 1000:
            assert tel.status_flags & int(p.StatusFlags.DUTY_SATURATED)
            saturated += 1
    assert saturated > 10  # tilted 0.3 rad, the SMC asks for more than 10 % duty


def test_an_injected_reset_restores_the_stored_parameters():
    """A firmware restart (device.sim.faults.reset_at_s) forgets what the host set, as a power cycle does."""
    b = _board("device.sim.faults.reset_at_s=0.01")
    b.handle(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 250.0), 1)
    assert b.params[p.Param.WATCHDOG_TIMEOUT_MS] == 250.0
    for k in range(2, 20):
        b.handle(p.Command(0, 0, int(p.Mode.DISARMED), k), k)
        b.advance()
    assert b.resets == 1 and b.params[p.Param.WATCHDOG_TIMEOUT_MS] == 100.0  # device.watchdog_ms


def test_heartbeat_reports_mode_counters_and_no_made_up_load_as_the_firmware_does(upright_board):
    """As test_firmware_posix's heartbeat test: the mode, the ARMED flag and the receive counters; and the
    control loop's CPU load as the reference firmware reports it (0: not measured), not a made-up figure."""
    board = upright_board
    _first_sample(board)

    def answer() -> None:  # each answered sample moves the lockstep clock one period
        board.command(p.Mode.ARMED, 0, 0, telemetry_seq_echo=board.telemetry_seq)

    hb = board.wait(lambda m: isinstance(m, p.Heartbeat) and m.device_mode == p.Mode.ARMED, feed=answer)
    assert hb.status_flags & F.ARMED and hb.rx_frames_ok >= 2 and hb.rx_frames_rejected == 0
    assert hb.cpu_load_pct == 0
