"""Serving the simulated STM32: its clock, its link, and where it listens (pty, TCP, CAN, in-process)."""

from __future__ import annotations

import os
import select
import socket
import threading
import time
import tty
from typing import Any

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.device.simstm32 import SimulatedStm32, onboard_controller
from twiplab.link import (
    CanLink,
    FaultInjector,
    FaultyByteTransport,
    FaultyFrameTransport,
    SerialLink,
)
from twiplab.transport import ByteTransport, CanTransport, TransportError, pipe_pair


class DeviceServer:
    """A :class:`SimulatedStm32` behind a link, driven by its clock (``lockstep`` or ``realtime``)."""

    def __init__(self, board: SimulatedStm32, link: SerialLink | CanLink, clock: str = "lockstep") -> None:
        self.board = board
        self.link = link
        self.clock = clock
        self._resets_seen = board.resets
        self._rejected_seen = 0
        self.clock_started = False  # lockstep: set by the first Command
        self.stop_event = threading.Event()
        self.error: BaseException | None = None

    def _rejected(self) -> int:
        return self.link.rejected()

    def flush(self) -> None:
        """Send everything the board has queued."""
        board = self.board
        if board.resets != self._resets_seen:  # the firmware restarted: its sequence numbers too
            self._resets_seen = board.resets
            self.link.tx_seq = 0
        for msg in board.take_outbox():
            seq = self.link.tx_seq
            self.link.send(msg)
            if isinstance(msg, p.Telemetry):
                board.mark_sent(seq)

    def handle_received(self, timeout: float) -> int:
        """Receive and handle host messages; returns how many Commands arrived."""
        commands = 0
        for item in self.link.receive(timeout):
            self.board.handle(item.message, item.seq)
            if isinstance(item.message, p.Command):
                commands += 1
                self.clock_started = True
                if self.clock == "lockstep":
                    self.flush()
                    self.board.advance()
            self.flush()
        rejected = self._rejected()
        self.board.note_rejected_frames(rejected - self._rejected_seen)
        self._rejected_seen = rejected
        return commands

    def service(self) -> None:
        """Lockstep step in the caller's thread, called when the host waits for bytes.

        Whatever the host sent is handled (each Command advances one period). If the host is waiting but
        sent no Command since the last period — it lost that Telemetry — the clock advances anyway, as the
        real board's would: a lost frame is a lost sample, never a deadlock.
        """
        self.flush()
        if self.handle_received(0.0) == 0 and self.clock_started:
            self.board.advance()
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
                    # one period per Command; 50 ms without one after the clock started: the host lost
                    # a Telemetry (or stopped), so the clock advances anyway
                    if self.handle_received(0.05) == 0 and self.clock_started:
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
        except TransportError as exc:
            self.error = exc
        except OSError as exc:
            self.error = exc


def build_board(exp: Experiment) -> SimulatedStm32:
    board = SimulatedStm32(exp)
    if exp.controller.type == "none":
        board.onboard = onboard_controller(exp, board)
    return board


def _injector(exp: Experiment) -> FaultInjector:
    f = exp.device.faults
    return FaultInjector(f.drop_fraction, f.corrupt_fraction, f.seed)


def serial_server(exp: Experiment, transport: ByteTransport, clock: str | None = None) -> DeviceServer:
    faults = _injector(exp)
    wire: Any = FaultyByteTransport(transport, faults) if faults.active else transport
    return DeviceServer(build_board(exp), SerialLink(wire), clock or exp.device.clock)


def can_server(exp: Experiment, transport: CanTransport, clock: str | None = None) -> DeviceServer:
    faults = _injector(exp)
    wire: Any = FaultyFrameTransport(transport, faults) if faults.active else transport
    return DeviceServer(build_board(exp), CanLink(wire), clock or exp.device.clock)


def in_process(exp: Experiment) -> tuple[ByteTransport, DeviceServer]:
    """``transport: sim``: the host's end of a pipe to a board served in this process.

    In lockstep the board runs in the host's thread whenever the host waits for bytes (no wall-clock time
    passes); in realtime it runs in a background thread.
    """
    host_end, device_end = pipe_pair("sim")
    server = serial_server(exp, device_end)
    if server.clock == "lockstep":
        host_end.on_idle = server.service
        host_end.device_time = lambda: server.board.t
    else:
        threading.Thread(target=server.run, name="simdevice", daemon=True).start()
    return host_end, server


# -- byte transports the device listens on ------------------------------------------------------------------


class FdTransport:
    """The master side of a pty as a byte transport (select + os.read/os.write)."""

    def __init__(self, fd: int, name: str) -> None:
        self.fd = fd
        self.name = name
        self.dropped_bytes = 0

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        if not r:
            return b""
        try:
            return os.read(self.fd, 65536)
        except OSError:  # EIO on a pty whose other side is closed: nothing to read
            return b""

    def write(self, data: bytes) -> None:
        """Like a UART's transmitter, never blocks the firmware: when nobody reads the other side and the
        pty's buffer is full, the rest of the frame is lost (counted in ``dropped_bytes``)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                self.dropped_bytes += len(view)
                return
            view = view[n:]

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def open_pty() -> tuple[FdTransport, str, int]:
    """A new pty: (transport on the master side, the slave's path for the host, slave fd to keep open)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)
    return FdTransport(master, path), path, slave


class SocketTransport:
    """An accepted TCP connection as a byte transport (the host uses pyserial's ``socket://``)."""

    def __init__(self, conn: socket.socket, name: str) -> None:
        self.conn = conn
        self.name = name
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.conn], [], [], max(0.0, timeout))
        if not r:
            return b""
        try:
            data = self.conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:
            raise TransportError(f"{self.name}: the host closed the connection")
        return data

    def write(self, data: bytes) -> None:
        self.conn.setblocking(True)
        try:
            self.conn.sendall(data)
        finally:
            self.conn.setblocking(False)

    def close(self) -> None:
        self.conn.close()
