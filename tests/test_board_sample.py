"""The simulated board's sample of a period is taken under the command that holds at its instant: the
period's own held command, or none (wheels coasting) when the watchdog disarmed the board in that period."""

from __future__ import annotations

import copy

from tests.conftest import EXPERIMENTS
from twiplab import protocol as p
from twiplab.config import load_experiment
from twiplab.device.simstm32 import SimulatedStm32

SIL = EXPERIMENTS / "paper_sil.yaml"
DUTY_BP = 3000  # a torque large enough to show in the accelerometer


def _armed_board() -> SimulatedStm32:
    b = SimulatedStm32(load_experiment(SIL))
    b.handle(p.HostHello(p.PROTOCOL_HASH), 0)
    for seq in range(5):  # disarmed samples first: the board's pitch estimate, then arming
        b.handle(p.Command(0, 0, int(p.Mode.DISARMED), seq), seq)
        b.advance()
    b.handle(p.Command(DUTY_BP, DUTY_BP, int(p.Mode.ARMED), 5), 5)
    b.advance()
    b.take_outbox()
    assert b.armed
    return b


def _sample_after(board: SimulatedStm32) -> p.Telemetry:
    board.advance()
    return next(m for m in board.take_outbox() if isinstance(m, p.Telemetry))


def _sample_under(board: SimulatedStm32, mode: p.Mode, duty: tuple[float, float]) -> p.Telemetry:
    """The next period integrated as the board does, then sampled with ``mode`` and ``duty`` holding."""
    period = board.period_s
    board._integrate(period)
    board.t += period
    board.mode, board.duty = mode, duty
    return board.telemetry()


def test_an_armed_period_is_sampled_under_its_own_command():
    board = _armed_board()
    twin = copy.deepcopy(board)
    tel = _sample_after(board)
    assert tel.device_mode == p.Mode.ARMED
    want = _sample_under(twin, p.Mode.ARMED, twin.duty)
    assert tel[8:17] == want[8:17]  # gyro, accelerometer, magnetometer counts


def test_the_period_the_watchdog_disarms_in_is_sampled_with_the_wheels_coasting():
    board = _armed_board()
    silent_s = board.params[p.Param.WATCHDOG_TIMEOUT_MS] * 1e-3
    while board.t - board.last_command_t + board.period_s <= silent_s:  # no Command: up to the trip
        _sample_after(board)
    twin = copy.deepcopy(board)
    tel = _sample_after(board)
    assert tel.device_mode == p.Mode.DISARMED and tel.status_flags & p.StatusFlags.WATCHDOG_TRIPPED
    coasting = _sample_under(copy.deepcopy(twin), p.Mode.DISARMED, (0.0, 0.0))
    driven = _sample_under(copy.deepcopy(twin), p.Mode.ARMED, twin.duty)
    accel = slice(11, 14)
    assert tel[accel] == coasting[accel]
    assert driven[accel] != coasting[accel]  # (the command shows in the accelerometer)
