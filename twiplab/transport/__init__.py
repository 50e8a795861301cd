"""Transports: how bytes or CAN frames reach the robot, behind two small interfaces.

Like python-can's ``BusABC`` and pyserial's URL handlers, the daemon never knows which backend it talks to:

* :class:`ByteTransport` — a byte stream: a serial port through pyserial (a device path such as
  ``/dev/ttyACM0``, or any pyserial URL: ``loop://``, ``socket://127.0.0.1:PORT``, a pty path), or an
  in-process pipe (:class:`PipeTransport`); where a simulated board listens, the master side of a pty
  (:class:`PtyTransport`) or an accepted TCP connection (:class:`SocketTransport`).
* :class:`FrameTransport` — classic CAN frames through python-can (socketcan, pcan, slcan, virtual, ...).

Opening a transport that is not there, is busy or is not permitted raises :class:`TransportError` with one
line naming the port or interface, which the CLI prints with exit code 2.
"""

from __future__ import annotations

from twiplab.transport.base import ByteTransport, FrameTransport, TransportError
from twiplab.transport.can_bus import CanTransport
from twiplab.transport.pipe import PipeTransport, pipe_pair
from twiplab.transport.pty import PtyTransport, open_pty
from twiplab.transport.serial_port import SerialTransport
from twiplab.transport.tcp import SocketTransport

__all__ = [
    "ByteTransport",
    "CanTransport",
    "FrameTransport",
    "PipeTransport",
    "PtyTransport",
    "SerialTransport",
    "SocketTransport",
    "TransportError",
    "open_pty",
    "pipe_pair",
]
