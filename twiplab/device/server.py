"""Serving the simulated STM32: its clock, its link, and where it listens (pty, TCP, CAN, in-process)."""

from __future__ import annotations

import threading
import time
from typing import Any

from twiplab import protocol
from twiplab.config import Experiment
from twiplab.device.faults import FaultInjector, FaultyByteTransport, FaultyFrameTransport
from twiplab.device.simstm32 import SimulatedStm32, onboard_controller
from twiplab.errors import TwiplabError
from twiplab.link import CanLink, Link, SerialLink
from twiplab.transport import ByteTransport, CanTransport, pipe_pair

_Command = protocol.Command  # (the 1 kHz path: no module attribute look-ups)
_Telemetry = protocol.Telemetry
LOST_FRAME_WAIT_S = 0.005  # lockstep across processes: how long an unanswered Telemetry holds the clock


class DeviceServer:
    """A :class:`SimulatedStm32` behind a link, driven by its clock (``lockstep`` or ``realtime``)."""

    def __init__(self, board: SimulatedStm32, link: Link, clock: str = "lockstep") -> None:
        self.board = board
        self.link = link
        self.clock = clock
        self._resets_seen = board.resets
        self._rejected_seen = 0
        self._awaiting: int | None = None  # lockstep: sequence number of the Telemetry awaiting its Command
        self.clock_started = False  # lockstep: set by the first Command
        self.stop_event = threading.Event()
        self.error: BaseException | None = None

    def flush(self) -> None:
        """Send everything the board has queued."""
        board = self.board
        if board.resets != self._resets_seen:  # the firmware restarted: its sequence numbers too
            self._resets_seen = board.resets
            self.link.tx_seq = 0
        if not board.outbox:  # (most calls: nothing queued)
            return
        link = self.link
        for msg in board.take_outbox():
            seq = link.tx_seq
            link.send(msg)
            if type(msg) is _Telemetry:
                board.last_telemetry_sent_t[seq & 0xFF] = board.t  # board.mark_sent(seq)
                self._awaiting = seq & 0xFF

    def handle_received(self, timeout: float) -> int:
        """Receive and handle host messages; returns how many Commands advanced the lockstep clock.

        In lockstep a Command answering the latest Telemetry (echoing its sequence number) advances the
        board one period; one answering an older sample (its answer came late) is applied but does not, so
        the board never runs ahead of the host.
        """
        advanced = 0
        board = self.board
        for msg, seq, _frame in self.link.receive(timeout):
            board.handle(msg, seq)
            if type(msg) is _Command:
                self.clock_started = True
                if self.clock == "lockstep" and (
                    self._awaiting is None or msg.telemetry_seq_echo == self._awaiting
                ):
                    advanced += 1
                    self._awaiting = -1  # answered
                    if board.outbox:  # (what handling it queued goes out first)
                        self.flush()
                    board.advance()
            if board.outbox:  # (a firmware restart queues its DeviceInfo and Event: flush sees it)
                self.flush()
        rejected = self.link.rejected()
        if rejected != self._rejected_seen:
            self.board.note_rejected_frames(rejected - self._rejected_seen)
            self._rejected_seen = rejected
        return advanced

    def service(self) -> None:
        """Lockstep step in the caller's thread, called when the host waits for bytes.

        Whatever the host sent is handled (a Command answering the latest Telemetry advances one period).
        If the host is waiting but answered nothing since the last period — it lost that Telemetry — the
        clock advances anyway, as the real board's would: a lost frame is a lost sample, never a deadlock.
        """
        board = self.board
        if board.outbox:
            self.flush()
        if self.handle_received(0.0) == 0 and self.clock_started:
            board.advance()
            self.flush()

    def run(self, duration_s: float | None = None) -> None:
        """Serve until :attr:`stop_event` is set (or ``duration_s`` of wall time has passed)."""
        start = time.perf_counter()
        board = self.board
        self.flush()
        next_tick = time.perf_counter()
        try:
            while not self.stop_event.is_set():
                now = time.perf_counter()
                if duration_s is not None and now - start >= duration_s:
                    break
                if self.clock == "lockstep":
                    # One period per answered Telemetry. No answer within LOST_FRAME_WAIT_S after the clock
                    # started: the host lost that Telemetry (or stopped), so the clock advances anyway — a
                    # lost frame costs one device period and a short wait the host's silence timeout
                    # (50 ms by default) never notices.
                    wait = LOST_FRAME_WAIT_S if self.clock_started else 0.05
                    if self.handle_received(wait) == 0 and self.clock_started:
                        board.advance()
                        self.flush()
                    continue
                self.handle_received(max(0.0, next_tick - now))
                now = time.perf_counter()
                if now >= next_tick:
                    board.advance()
                    self.flush()
                    next_tick += board.period_s
                    if now - next_tick > 0.1:  # fell far behind (suspended?): resynchronise
                        next_tick = now + board.period_s
        except (TwiplabError, OSError) as exc:  # a link that failed, an expression of the plant that did
            self.error = exc


def build_board(exp: Experiment) -> SimulatedStm32:
    board = SimulatedStm32(exp)
    if exp.controller.type == "none":
        board.onboard = onboard_controller(exp, board)
    return board


def _injector(exp: Experiment) -> FaultInjector:
    f = exp.device.sim.faults
    return FaultInjector(f.drop_fraction, f.corrupt_fraction, f.seed)


def serial_server(exp: Experiment, transport: ByteTransport, clock: str | None = None) -> DeviceServer:
    faults = _injector(exp)
    wire: Any = FaultyByteTransport(transport, faults) if faults.active else transport
    return DeviceServer(build_board(exp), SerialLink(wire), clock or exp.device.sim.clock)


def can_server(exp: Experiment, transport: CanTransport, clock: str | None = None) -> DeviceServer:
    faults = _injector(exp)
    wire: Any = FaultyFrameTransport(transport, faults) if faults.active else transport
    return DeviceServer(build_board(exp), CanLink(wire), clock or exp.device.sim.clock)


def in_process(exp: Experiment) -> tuple[ByteTransport, DeviceServer]:
    """``transport: sim``: the host's end of a pipe to a board served in this process.

    In lockstep the board runs in the host's thread whenever the host waits for bytes (no wall-clock time
    passes); in realtime it runs in a background thread.
    """
    host_end, device_end = pipe_pair("sim")
    server = serial_server(exp, device_end)
    if server.clock == "lockstep":
        host_end.on_idle = server.service
    else:
        threading.Thread(target=server.run, name="simdevice", daemon=True).start()
    return host_end, server
