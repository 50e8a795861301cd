"""The C firmware (firmware/core on the generated codec, native POSIX port) obeys protocols/README.md:
the same contract the simulated board follows, tested through a real pty."""

from __future__ import annotations

import itertools
import signal
import subprocess

import pytest

from tests.firmware_support import Board, build_posix
from twiplab import protocol as p

F = p.StatusFlags


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    return build_posix(tmp_path_factory.mktemp("fw"))


@pytest.fixture
def board(exe):
    b = Board(exe)
    yield b
    b.close()


def is_event(code):
    return lambda m: isinstance(m, p.Event) and m.code == code


def start_clock(board: Board) -> None:
    """Start as a host does (spec section 15): a DISARMED Command, which starts a lockstep clock, and the
    first sample (arming before it is refused: the board has no pitch estimate yet)."""
    board.command(p.Mode.DISARMED)
    board.wait(lambda m: isinstance(m, p.Telemetry))


def test_boot_announces_itself_and_answers_every_hello(board):
    # (the boot DeviceInfo went out before this host opened the port: see the reset test)
    tel = board.wait(lambda m: isinstance(m, p.Telemetry))  # Telemetry runs from reset, before any hello
    assert tel.device_mode == p.Mode.DISARMED and not tel.status_flags & F.HANDSHAKE_OK
    info = board.hello()
    assert info.handshake == p.Handshake.MATCH and info.protocol_hash == p.PROTOCOL_HASH
    assert info.reset_cause == p.ResetCause.POWER_ON
    assert (info.encoder_counts_per_rev, info.telemetry_rate_Hz, info.watchdog_timeout_ms) == (1920, 500, 100)
    tel = board.wait(lambda m: isinstance(m, p.Telemetry) and m.status_flags & F.HANDSHAKE_OK)
    # a later mismatching hello withdraws the handshake
    assert board.hello(p.PROTOCOL_HASH ^ 1).handshake == p.Handshake.MISMATCH
    board.wait(lambda m: isinstance(m, p.Telemetry) and not m.status_flags & F.HANDSHAKE_OK)


@pytest.mark.parametrize("hello", [None, p.PROTOCOL_HASH ^ 0x100])
def test_arming_is_refused_without_a_matching_handshake(board, hello):
    if hello is not None:
        assert board.hello(hello).handshake == p.Handshake.MISMATCH
    board.command(p.Mode.ARMED, 3000, 3000)
    refused = board.wait(is_event(p.EventCode.ARM_REFUSED))
    assert refused.detail & F.HANDSHAKE_OK
    tel = board.wait(lambda m: isinstance(m, p.Telemetry))
    assert tel.device_mode == p.Mode.DISARMED and tel.applied_duty_left_bp == 0


def test_arms_applies_clipped_duties_and_disarms(board):
    board.hello()
    board.command(p.Mode.ARMED, 9900, -2500)
    armed = board.wait(is_event(p.EventCode.ARMED))
    assert armed.detail == p.Mode.ARMED
    tel = board.wait(lambda m: isinstance(m, p.Telemetry) and m.device_mode == p.Mode.ARMED)
    assert tel.status_flags & F.ARMED
    assert (tel.applied_duty_left_bp, tel.applied_duty_right_bp) == (9500, -2500)  # duty_limit_pct 95
    board.command(p.Mode.DISARMED)
    board.wait(is_event(p.EventCode.DISARMED))
    tel = board.wait(lambda m: isinstance(m, p.Telemetry) and m.device_mode == p.Mode.DISARMED)
    assert tel.applied_duty_left_bp == 0 and not tel.status_flags & F.ARMED


def test_every_parameter_of_the_definition(board):
    board.send(p.ParamGet(p.PARAM_ALL))
    values = {}
    while len(values) < len(p.PARAMS):
        v = board.wait(lambda m: isinstance(m, p.ParamValue))
        values[v.param_id] = v
    for info in p.PARAMS:
        got = values[info.id]
        assert got.status == p.ParamStatus.OK and got.value == pytest.approx(info.default, rel=1e-6), (
            info.name
        )
        # out of range is refused with the current value
        board.send(p.ParamSet(info.id, float(info.maximum) * 2 + 1))
        v = board.wait(lambda m, i=info.id: isinstance(m, p.ParamValue) and m.param_id == i)
        assert v.status == p.ParamStatus.OUT_OF_RANGE and v.value == pytest.approx(info.default, rel=1e-6)
        new = float(info.allowed[0]) if info.allowed else float(info.minimum)
        board.send(p.ParamSet(info.id, new))
        v = board.wait(lambda m, i=info.id: isinstance(m, p.ParamValue) and m.param_id == i)
        assert v.status == p.ParamStatus.OK and v.value == pytest.approx(new, rel=1e-6), info.name
        assert board.wait(is_event(p.EventCode.PARAM_CHANGED)).detail == info.id
        board.send(p.ParamGet(info.id))
        v = board.wait(lambda m, i=info.id: isinstance(m, p.ParamValue) and m.param_id == i)
        assert v.value == pytest.approx(new, rel=1e-6)
    board.send(p.ParamGet(999))
    assert board.wait(lambda m: isinstance(m, p.ParamValue)).status == p.ParamStatus.UNKNOWN_PARAM
    board.send(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, float("nan")))
    assert board.wait(lambda m: isinstance(m, p.ParamValue)).status == p.ParamStatus.OUT_OF_RANGE
    board.send(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 100.5))  # an integer parameter
    assert board.wait(lambda m: isinstance(m, p.ParamValue)).status == p.ParamStatus.OUT_OF_RANGE


def test_parameters_that_need_a_disarmed_board_are_refused_while_armed(board):
    board.hello()
    board.command(p.Mode.ARMED)
    board.wait(is_event(p.EventCode.ARMED))
    board.send(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 200.0))
    board.command(p.Mode.ARMED)
    v = board.wait(lambda m: isinstance(m, p.ParamValue))
    assert v.status == p.ParamStatus.REJECTED_WHILE_ARMED and v.value == 100.0
    board.send(p.ParamSet(p.Param.DUTY_LIMIT_PCT, 50.0))  # writable always
    board.command(p.Mode.ARMED)
    assert board.wait(lambda m: isinstance(m, p.ParamValue)).status == p.ParamStatus.OK
    # every parameter as twip.toml says (its default value, so nothing changes while armed)
    expected = {"always": p.ParamStatus.OK, "disarmed": p.ParamStatus.REJECTED_WHILE_ARMED}
    for info in p.PARAMS:
        board.send(p.ParamSet(info.id, info.default))
        board.command(p.Mode.ARMED)
        v = board.wait(lambda m, i=info.id: isinstance(m, p.ParamValue) and m.param_id == i)
        assert v.status == expected.get(info.writable, p.ParamStatus.READ_ONLY), info.name


def test_watchdog_disarms_a_silent_host_within_its_timeout_and_latches(exe):
    # on the lockstep clock device time is exact (a stall of this shared machine is not a late watchdog)
    b = Board(exe, "--clock", "lockstep")
    try:
        watchdog_case(b)
    finally:
        b.close()


def watchdog_case(board: Board) -> None:
    board.hello()
    board.send(p.ParamSet(p.Param.WATCHDOG_TIMEOUT_MS, 40.0))
    board.wait(lambda m: isinstance(m, p.ParamValue))
    start_clock(board)
    board.command(p.Mode.ARMED, 1000, 1000)
    board.wait(is_event(p.EventCode.ARMED))
    trip = board.wait(is_event(p.EventCode.WATCHDOG_TRIP))  # the host says nothing more
    assert 40 <= trip.detail <= 40 + 2  # ms since the last Command, at most one 2 ms period late
    tel = board.wait(lambda m: isinstance(m, p.Telemetry))
    assert tel.device_mode == p.Mode.DISARMED and tel.status_flags & F.WATCHDOG_TRIPPED
    assert tel.applied_duty_left_bp == 0
    board.command(p.Mode.ARMED)  # straight from the fault to ARMED: refused
    assert board.wait(is_event(p.EventCode.ARM_REFUSED)).detail & F.WATCHDOG_TRIPPED
    board.command(p.Mode.DISARMED)
    board.command(p.Mode.ARMED)
    board.wait(is_event(p.EventCode.ARMED))


def test_arming_is_refused_while_the_board_is_tilted_beyond_the_limit(exe):
    b = Board(exe, "--bench-pitch-rad", "0.9")  # tilt_limit_rad 0.7
    try:
        b.hello()
        b.command(p.Mode.ARMED, 2000, 2000)
        refused = b.wait(is_event(p.EventCode.ARM_REFUSED))
        assert refused.detail == F.TILT_CUTOFF  # tilted: a block, not a latched fault
        tel = b.wait(lambda m: isinstance(m, p.Telemetry))
        assert tel.device_mode == p.Mode.DISARMED and not tel.status_flags & F.TILT_CUTOFF
        assert tel.applied_duty_left_bp == 0
    finally:
        b.close()


def test_arm_refused_is_repeated_at_most_every_100_ms_and_at_once_when_its_reason_changes(exe):
    b = Board(exe, "--clock", "lockstep")  # device time: one 2 ms period per Command
    try:
        start_clock(b)
        for _ in range(150):  # 300 ms of a host asking to arm without a handshake
            b.command(p.Mode.ARMED)
            b.wait(lambda m: isinstance(m, p.Telemetry))
        b.hello()
        b.send(p.HostHello(p.PROTOCOL_HASH ^ 1))  # the reason stays the same: no new Event
        b.command(p.Mode.ESTOP)
        b.command(p.Mode.ARMED)  # now an ESTOP is in the way too: at once
        b.wait(is_event(p.EventCode.ESTOP))
        last = b.wait(lambda m: isinstance(m, p.Event) and m.detail & F.ESTOP)
        refusals = [m for m in b.received if isinstance(m, p.Event) and m.code == p.EventCode.ARM_REFUSED]
        times = [m.time_us for m in refusals[:-1]]
        assert len(times) in (3, 4) and all(t2 - t1 >= 100_000 for t1, t2 in itertools.pairwise(times))
        assert last.code == p.EventCode.ARM_REFUSED and last.detail == F.HANDSHAKE_OK | F.ESTOP
    finally:
        b.close()


def test_a_mismatching_hello_while_armed_disarms_at_once(exe):
    board = Board(
        exe, "--clock", "lockstep", "--lockstep-silence-ms", "1000"
    )  # (no watchdog trip while it thinks)
    try:
        board.hello()
        start_clock(board)
        board.command(p.Mode.ARMED, 1000, 1000)
        board.wait(is_event(p.EventCode.ARMED))
        assert board.hello(p.PROTOCOL_HASH ^ 1).handshake == p.Handshake.MISMATCH
        tel = board.wait(lambda m: isinstance(m, p.Telemetry))
        disarmed = [m for m in board.received if is_event(p.EventCode.DISARMED)(m)]  # Event DISARMED at once
        assert [m.detail for m in disarmed] == [1]  # detail 1: by a mismatching HostHello
        tel = board.wait(lambda m: isinstance(m, p.Telemetry))
        assert tel.device_mode == p.Mode.DISARMED and not tel.status_flags & F.HANDSHAKE_OK
        assert tel.applied_duty_left_bp == 0
    finally:
        board.close()


def test_a_hello_after_the_previous_host_left_meets_a_freshly_reset_board(board):
    board.hello()
    board.send(p.ParamSet(p.Param.DUTY_LIMIT_PCT, 50.0))
    board.command(p.Mode.ARMED)
    board.wait(is_event(p.EventCode.ARMED))
    board.command(p.Mode.ESTOP)  # the previous host leaves the board latched in ESTOP
    board.wait(lambda m: isinstance(m, p.Telemetry) and m.device_mode == p.Mode.ESTOP)
    start = len(board.received)
    info = board.hello()  # the next host
    assert info.handshake == p.Handshake.MATCH and info.reset_cause == p.ResetCause.SOFTWARE
    restart = [m for m in board.received[start:] if isinstance(m, p.DeviceInfo | p.Event)]
    assert [type(m) for m in restart] == [p.DeviceInfo, p.Event, p.DeviceInfo]  # a reset, then the answer
    assert restart[0].handshake == p.Handshake.NO_HELLO and restart[1].code == p.EventCode.RESET
    assert restart[1].detail == p.ResetCause.SOFTWARE
    tel = board.wait(lambda m: isinstance(m, p.Telemetry))
    assert tel.device_mode == p.Mode.DISARMED and tel.status_flags & F.HANDSHAKE_OK
    assert not tel.status_flags & F.ESTOP and tel.time_us < 100_000  # nothing latched; device time restarted
    board.send(p.ParamGet(p.Param.DUTY_LIMIT_PCT))
    assert board.wait(lambda m: isinstance(m, p.ParamValue)).value == 95.0  # parameters at their defaults
    board.command(p.Mode.ARMED)  # the new host arms without a DISARMED Command first
    board.wait(is_event(p.EventCode.ARMED))
    start = len(board.received)
    board.hello(p.PROTOCOL_HASH ^ 1)  # a HostHello while armed is no new session (a mismatching one disarms)
    board.wait(lambda m: isinstance(m, p.Telemetry))
    assert not [m for m in board.received[start:] if isinstance(m, p.Event) and m.code == p.EventCode.RESET]


def test_low_battery_for_one_second_disarms(exe):
    b = Board(exe, "--battery-mV", "9000", "--clock", "lockstep")
    try:
        b.hello()
        start_clock(b)
        b.command(p.Mode.ARMED)
        b.wait(is_event(p.EventCode.ARMED))
        low = b.wait(is_event(p.EventCode.LOW_BATTERY), timeout_s=30, feed=lambda: b.command(p.Mode.ARMED))
        assert low.detail == 9000
        tels = [m for m in b.received if isinstance(m, p.Telemetry) and m.device_mode == p.Mode.ARMED]
        assert tels[-1].time_us - tels[0].time_us >= 998_000  # below the cut-off for 1 s of device time
    finally:
        b.close()


def test_estop_is_latched_until_disarmed(board):
    board.hello()
    board.command(p.Mode.ARMED)
    board.wait(is_event(p.EventCode.ARMED))
    board.command(p.Mode.ESTOP)
    board.wait(is_event(p.EventCode.ESTOP))
    board.command(p.Mode.ARMED)
    assert board.wait(is_event(p.EventCode.ARM_REFUSED)).detail & F.ESTOP
    tel = board.wait(lambda m: isinstance(m, p.Telemetry))
    assert tel.device_mode == p.Mode.ESTOP and tel.status_flags & F.ESTOP


def test_onboard_without_a_design_is_refused(board):
    board.hello()
    board.command(p.Mode.ONBOARD)
    board.wait(is_event(p.EventCode.ARM_REFUSED))
    assert board.wait(lambda m: isinstance(m, p.Telemetry)).device_mode == p.Mode.DISARMED


def test_corrupted_frames_are_counted_and_cost_only_themselves(board):
    good = p.encode_frame(p.HostHello(p.PROTOCOL_HASH), 0)
    bad_crc = bytearray(good)
    bad_crc[4] ^= 0x40
    board.link.transport.write(b"\x13\x37garbage\x00" + bytes(bad_crc) + b"\xff" * 100 + b"\x00" + good)
    assert board.wait(lambda m: isinstance(m, p.DeviceInfo) and m.handshake == p.Handshake.MATCH)
    board.wait(lambda m: isinstance(m, p.Telemetry) and m.status_flags & F.RX_ERRORS)
    hb = board.wait(lambda m: isinstance(m, p.Heartbeat), timeout_s=2)
    assert hb.rx_frames_rejected == 3 and hb.rx_frames_ok == 1
    board.wait(lambda m: isinstance(m, p.Telemetry) and not m.status_flags & F.RX_ERRORS)


def test_reset_restarts_the_contract(board):
    board.hello()
    board.command(p.Mode.ARMED)
    board.wait(is_event(p.EventCode.ARMED))
    assert board.proc is not None
    board.proc.send_signal(signal.SIGHUP)  # the port's reset button
    info = board.wait(lambda m: isinstance(m, p.DeviceInfo))
    assert info.handshake == p.Handshake.NO_HELLO and info.reset_cause == p.ResetCause.SOFTWARE
    assert board.wait(lambda m: isinstance(m, p.Event)).code == p.EventCode.RESET
    tel = board.wait(lambda m: isinstance(m, p.Telemetry))
    assert tel.device_mode == p.Mode.DISARMED and tel.time_us < 100_000  # device time restarts too
    board.command(p.Mode.ARMED)  # the handshake does not survive a reset
    assert board.wait(is_event(p.EventCode.ARM_REFUSED)).detail & F.HANDSHAKE_OK


def test_heartbeat_reports_mode_counters_and_round_trip(board):
    board.hello()
    tel_seq = None

    def echo() -> None:
        board.send(p.Command(0, 0, int(p.Mode.ARMED), tel_seq or 0))

    board.wait(lambda m: isinstance(m, p.Telemetry))
    hb = board.wait(lambda m: isinstance(m, p.Heartbeat) and m.device_mode == p.Mode.ARMED, feed=echo)
    assert hb.status_flags & F.ARMED and hb.rx_frames_ok >= 2 and hb.rx_frames_rejected == 0


def no_telemetry_within(board: Board, window_s: float) -> bool:
    """Nothing the board sends in ``window_s`` is Telemetry (its clock did not advance). The window only
    bounds how long a wrong board is given to show itself: a right one never sends Telemetry here."""
    try:
        board.wait(lambda m: isinstance(m, p.Telemetry), timeout_s=window_s)
    except AssertionError:
        return True
    return False


def test_lockstep_clock_starts_with_the_first_command_and_advances_on_answers_only(exe):
    # spec section 14, item 12 (a silence wait of a minute here, so only Commands move the clock)
    b = Board(exe, "--clock", "lockstep", "--lockstep-silence-ms", "60000")
    try:
        b.hello()
        assert no_telemetry_within(b, 0.3)  # the host's first Command starts the clock
        b.command(p.Mode.DISARMED)
        first = b.wait(lambda m: isinstance(m, p.Telemetry))
        b.command(p.Mode.DISARMED, telemetry_seq_echo=b.telemetry_seq)  # answers it: one period
        second = b.wait(lambda m: isinstance(m, p.Telemetry))
        assert second.time_us - first.time_us == 2000  # 500 Hz
        b.command(p.Mode.DISARMED, telemetry_seq_echo=(b.telemetry_seq - 1) & 0xFF)  # a late answer
        assert no_telemetry_within(b, 0.3)  # applied, but the device does not run ahead of the host
        b.command(p.Mode.DISARMED, telemetry_seq_echo=b.telemetry_seq)
        third = b.wait(lambda m: isinstance(m, p.Telemetry))
        assert third.time_us - second.time_us == 2000
    finally:
        b.close()


def test_lockstep_clock_advances_without_an_answer_so_a_lost_frame_costs_one_period(exe):
    b = Board(exe, "--clock", "lockstep")  # the spec's 5 ms wait
    try:
        b.command(p.Mode.DISARMED)
        times = [b.wait(lambda m: isinstance(m, p.Telemetry)).time_us for _ in range(10)]  # no more Commands
        assert [t2 - t1 for t1, t2 in itertools.pairwise(times)] == [2000] * 9
    finally:
        b.close()


def test_lockstep_silence_wait_is_checked(exe):
    r = subprocess.run(
        [str(exe), "--clock", "lockstep", "--lockstep-silence-ms", "nan"],
        capture_output=True,
        text=True,
        timeout=10,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == "twip_posix: --lockstep-silence-ms nan: expected a number of ms in [1, 60000]"
