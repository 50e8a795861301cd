"""The master side of a pseudo-terminal as a byte transport: where a simulated board listens.

The host opens the slave's path (``/dev/pts/N``) like any serial port, through pyserial.
"""

from __future__ import annotations

import os
import select
import tty

from twiplab.transport.base import TransportError


class PtyTransport:
    """The master side of a pty (select + os.read/os.write, non-blocking)."""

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
            except OSError as exc:
                raise TransportError(f"{self.name}: write failed: {exc.strerror}") from None
            view = view[n:]

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def open_pty() -> tuple[PtyTransport, str, int]:
    """A new pty: (transport on the master side, the slave's path for the host, slave fd to keep open)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)
    return PtyTransport(master, path), path, slave
