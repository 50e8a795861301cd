"""The simulated STM32 behaves as the firmware spec says (protocols/README.md), without any I/O."""

from __future__ import annotations

import math

import pytest

from tests.conftest import EXPERIMENTS, run_cli
from twiplab import protocol as p
from twiplab.config import load_experiment
from twiplab.device.simstm32 import SimulatedStm32
from twiplab.sensors import SensorModel, SensorParams


def board(*overrides: str) -> SimulatedStm32:
    return SimulatedStm32(load_experiment(EXPERIMENTS / "paper_sil.yaml", list(overrides)))


def of_type(msgs, kind):
    return [m for m in msgs if isinstance(m, kind)]


def armed_board(*overrides: str) -> SimulatedStm32:
    b = board(*overrides)
    b.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 0), 1)
    b.take_outbox()
    return b


def test_boot_announces_itself_and_answers_the_handshake():
    b = board()
    out = b.take_outbox()
    info = of_type(out, p.DeviceInfo)[0]
    assert info.handshake == p.Handshake.NO_HELLO and info.protocol_hash == p.PROTOCOL_HASH
    assert of_type(out, p.Event)[0].code == p.EventCode.RESET
    b.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    answer = of_type(b.take_outbox(), p.DeviceInfo)[0]
    assert answer.handshake == p.Handshake.MATCH
    assert answer.encoder_counts_per_rev == 1920 and answer.telemetry_rate_Hz == 1000


def test_arming_is_refused_without_a_matching_handshake():
    b = board()
    b.take_outbox()
    b.handle(p.HostHello(p.PROTOCOL_HASH ^ 1), 0)
    assert of_type(b.take_outbox(), p.DeviceInfo)[0].handshake == p.Handshake.MISMATCH
    b.handle(p.Command(5000, 5000, int(p.Mode.ARMED), 0), 1)
    events = of_type(b.take_outbox(), p.Event)
    assert events[0].code == p.EventCode.ARM_REFUSED
    assert not b.armed and b.duty == (0.0, 0.0)


def test_watchdog_disarms_when_commands_stop():
    b = armed_board()
    for _ in range(99):
        b.advance()
    assert b.armed
    for _ in range(3):
        b.advance()
    out = b.take_outbox()
    assert not b.armed
    assert p.EventCode.WATCHDOG_TRIP in [e.code for e in of_type(out, p.Event)]
    assert of_type(out, p.Telemetry)[-1].status_flags & p.StatusFlags.WATCHDOG_TRIPPED
    # latched: arming again needs a DISARMED command first
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 5), 5)
    assert not b.armed
    b.handle(p.Command(0, 0, int(p.Mode.DISARMED), 6), 6)
    b.handle(p.Command(0, 0, int(p.Mode.ARMED), 7), 7)
    assert b.armed


def test_tilt_cutoff_disarms_a_falling_robot():
    b = armed_board("device.tilt_cutoff_rad=0.6")
    for k in range(400):  # no torque: it falls
        b.handle(p.Command(0, 0, int(p.Mode.ARMED), k & 0xFF), k & 0xFF)
        b.advance()
        if not b.armed:
            break
    assert not b.armed and abs(b.x[2]) > 0.6
    assert p.EventCode.TILT_LIMIT in [e.code for e in of_type(b.take_outbox(), p.Event)]


def test_duties_drive_the_wheels_forward():
    b = armed_board("plant.x0=[0, 0, 0, 0]")
    for k in range(50):
        b.handle(p.Command(3000, 3000, int(p.Mode.ARMED), k), k)
        b.advance()
    tel = of_type(b.take_outbox(), p.Telemetry)[-1]
    assert tel.applied_duty_left_bp == 3000 and tel.applied_duty_right_bp == 3000
    assert b.x[1] > 0  # wheels accelerate forward
    assert tel.encoder_left > 0 and tel.encoder_right > 0  # relative to the body, which pitches back
    assert b.x[2] < 0


def test_held_robot_reads_gravity_at_its_tilt():
    """Held still at θ0 = 0.4363 before arming: the IMU reads gravity only, as the sensor model says."""
    b = board()
    b.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    b.handle(p.Command(0, 0, int(p.Mode.DISARMED), 0), 1)
    b.take_outbox()
    b.advance()
    tel = of_type(b.take_outbox(), p.Telemetry)[0]
    assert b.x == [0.02, 0.0, 0.4363, 0.0]  # held
    lsb = 4 * 9.80665 / 32768  # ±4 g
    assert tel.accel_x == pytest.approx(
        -9.81 * math.sin(0.4363) / lsb, abs=100
    )  # noise 0.025 m/s² ≈ 6 counts
    assert tel.accel_z == pytest.approx(9.81 * math.cos(0.4363) / lsb, abs=100)
    assert abs(tel.gyro_y) < 20
    same = SensorModel(SensorParams(seed=7, wheel_radius_m=0.06, gravity_m_s2=9.81))
    expected = same.imu_counts([0.02, 0.0, 0.4363, 0.0], [0.0, 0.0, 0.0, 0.0])
    assert (tel.accel_x, tel.accel_y, tel.accel_z) == expected.accel
    assert (tel.gyro_x, tel.gyro_y, tel.gyro_z) == expected.gyro


def test_parameters_get_and_set():
    b = board()
    b.take_outbox()
    b.handle(p.ParamGet(p.Param.WATCHDOG_TIMEOUT_MS), 0)
    assert of_type(b.take_outbox(), p.ParamValue)[0] == p.ParamValue(1, 100.0, p.ParamStatus.OK)
    b.handle(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 5000.0), 1)
    assert of_type(b.take_outbox(), p.ParamValue)[0].status == p.ParamStatus.OUT_OF_RANGE
    b.handle(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 200.0), 2)
    assert of_type(b.take_outbox(), p.ParamValue)[0] == p.ParamValue(1, 200.0, p.ParamStatus.OK)
    b.handle(p.ParamGet(p.PARAM_ALL), 3)
    assert len(of_type(b.take_outbox(), p.ParamValue)) == len(p.PARAMS)


def test_reset_fault_reboots_the_board():
    b = armed_board("device.sim.faults.reset_at_s=0.05")
    for k in range(100):
        b.handle(p.Command(0, 0, int(p.Mode.ARMED), k), k)
        b.advance()
    out = b.take_outbox()
    infos = of_type(out, p.DeviceInfo)
    assert (
        infos
        and infos[-1].reset_cause == p.ResetCause.SOFTWARE
        and infos[-1].handshake == p.Handshake.NO_HELLO
    )
    assert not b.armed and b.resets == 1


def test_silent_fault_stops_all_output():
    b = armed_board("device.sim.faults.silent_after_s=0.01")
    for k in range(30):
        b.handle(p.Command(0, 0, int(p.Mode.ARMED), k), k)
        b.advance()
    b.take_outbox()
    b.advance()
    assert b.take_outbox() == []


@pytest.mark.parametrize("seed", [1, 2])
def test_same_seed_same_readings(seed):
    a = armed_board(f"device.sim.seed={seed}")
    c = armed_board(f"device.sim.seed={seed}")
    for k in range(20):
        for x in (a, c):
            x.handle(p.Command(1000, 1000, int(p.Mode.ARMED), k), k)
            x.advance()
    assert of_type(a.take_outbox(), p.Telemetry) == of_type(c.take_outbox(), p.Telemetry)


def test_simdevice_with_no_host_attached_keeps_running_and_stops_at_its_duration():
    """Nobody reads the pty: like a UART, the board drops what it cannot send instead of blocking, so its
    clock, watchdog and --duration keep working (it used to block for good once the pty buffer filled)."""
    done = run_cli(
        "simdevice", str(EXPERIMENTS / "paper_sil.yaml"), "--pty", "--clock", "realtime", "--duration", "1.0",
        timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "serving on /dev/" in done.stdout
