"""The two transport interfaces."""

from __future__ import annotations

from typing import Protocol

from twiplab.errors import TwiplabError


class TransportError(TwiplabError):
    """A port or interface that cannot be opened or used: one line naming it and the reason."""


class ByteTransport(Protocol):
    """A byte stream to the device."""

    name: str  # what the user called it: "/dev/ttyACM0", "socket://127.0.0.1:5760", "pipe"

    def read(self, timeout: float) -> bytes:
        """Bytes available now, waiting at most ``timeout`` s for the first; b"" when none came."""
        ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class FrameTransport(Protocol):
    """Classic CAN frames to the device (11-bit identifiers, up to 8 data bytes)."""

    name: str

    def recv(self, timeout: float) -> list[tuple[int, bytes]]:
        """Frames received now, waiting at most ``timeout`` s for the first."""
        ...

    def send(self, can_id: int, data: bytes) -> None: ...

    def close(self) -> None: ...
