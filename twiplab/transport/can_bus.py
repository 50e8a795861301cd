"""CAN buses through python-can (any interface it supports: socketcan, pcan, slcan, virtual, ...)."""

from __future__ import annotations

from typing import Any

import can

from twiplab.transport.base import TransportError


class CanTransport:
    """A python-can bus as a :class:`FrameTransport` (classic CAN, 11-bit identifiers)."""

    def __init__(self, interface: str, channel: str, bitrate: int = 1_000_000, **kwargs: object) -> None:
        self.name = f"{interface}:{channel}"
        options: dict[str, Any] = dict(kwargs)
        if interface not in ("virtual",):
            options["bitrate"] = bitrate
        try:
            self._bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False, **options)
        except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if "No such device" in text or "[Errno 19]" in text:
                text = "no such CAN interface (is it up? `ip link set can0 up type can bitrate 1000000`)"
            raise TransportError(f"CAN {self.name}: cannot open: {text}") from None

    def recv(self, timeout: float) -> list[tuple[int, bytes]]:
        try:
            msg = self._bus.recv(timeout=max(0.0, timeout))
            out = []
            while msg is not None:
                if not msg.is_error_frame and not msg.is_remote_frame and not msg.is_extended_id:
                    out.append((msg.arbitration_id, bytes(msg.data)))
                msg = self._bus.recv(timeout=0.0)
            return out
        except (can.CanError, OSError) as exc:
            raise TransportError(f"CAN {self.name}: receive failed: {exc}") from None

    def send(self, can_id: int, data: bytes) -> None:
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            raise TransportError(f"CAN {self.name}: send failed: {exc}") from None

    def close(self) -> None:
        try:
            self._bus.shutdown()
        except (can.CanError, OSError):
            pass
