"""An accepted TCP connection as a byte transport: where a simulated board listens with ``--tcp``.

The host connects with pyserial's ``socket://HOST:PORT`` URL (:class:`~twiplab.transport.SerialTransport`).
"""

from __future__ import annotations

import select
import socket

from twiplab.transport.base import TransportError


class SocketTransport:
    """One accepted TCP connection (Nagle off: a frame goes out when written)."""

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
        except OSError as exc:
            raise TransportError(f"{self.name}: receive failed: {exc.strerror}") from None
        if not data:
            raise TransportError(f"{self.name}: the host closed the connection")
        return data

    def write(self, data: bytes) -> None:
        self.conn.setblocking(True)
        try:
            self.conn.sendall(data)
        except OSError as exc:
            raise TransportError(f"{self.name}: send failed: {exc.strerror}") from None
        finally:
            self.conn.setblocking(False)

    def close(self) -> None:
        self.conn.close()
