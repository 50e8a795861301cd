"""Links: wire messages over a transport — framing, sequence numbers, counters, and the raw bytes.

A :class:`Link` is what both ends of the protocol use (the host daemon and the simulated STM32):
``send(message)`` frames and writes one message and returns the bytes it put on the wire;
``receive(timeout)`` returns the messages decoded from whatever arrived, each with its raw bytes, so a
session can be logged and re-decoded bit for bit.

* :class:`SerialLink` — COBS frames on a :class:`~twiplab.transport.ByteTransport` (serial, pty, TCP, pipe).
* :class:`CanLink` — the CAN mapping on a :class:`~twiplab.transport.FrameTransport`. Its raw bytes are
  the CAN frames as ``id (u16 little-endian) | dlc (u8) | data``, concatenated.

Faults (lost and corrupted frames) are the device's business: :mod:`twiplab.device.faults`.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from typing import Any, Literal, Protocol

from twiplab.protocol import MAX_ENCODED_LEN, Decoded, StreamDecoder, encode_frame
from twiplab.protocol.can import CanReassembler, to_can_frames
from twiplab.transport import ByteTransport, FrameTransport

_CAN_RAW = struct.Struct("<HB")

# The counters of a decoder's statistics that are frames the receiver threw away.
REJECTED_FRAME_COUNTERS = (
    "crc_errors",
    "framing_errors",
    "unknown_ids",
    "oversize_frames",
    "version_errors",
    "length_errors",
    "torn_samples",
)
_ZEROS = (0,) * len(REJECTED_FRAME_COUNTERS)


def rejected_frames(stats: Mapping[str, Any]) -> int:
    """Frames rejected so far, all kinds — the one definition (the CRC-burst rule counts these).

    Garbage with no frame delimiter in it is one oversize "frame" however long it is; it counts as the
    number of maximum-length frames that would fit in the bytes thrown away, so a 4 kB burst of noise
    weighs like the ~50 frames it displaced, not like one.
    """
    frames = sum(map(stats.get, REJECTED_FRAME_COUNTERS, _ZEROS))  # (this runs every loop: no generator)
    return max(frames, stats.get("bytes_discarded", 0) // (MAX_ENCODED_LEN + 1))


class Link(Protocol):
    """What the daemon and the simulated board need of a link (serial or CAN)."""

    name: str  # the port or bus, as the user named it
    kind: Literal["serial", "can"]
    tx_seq: int  # sequence number of the next frame sent (u8)
    last_rx_raw: bytes  # the bytes behind the latest receive()
    # the device's own clock (s) when the device runs in this process in lockstep, else None
    device_time: Callable[[], float] | None

    def send(self, message: Any) -> bytes: ...

    def receive(self, timeout: float) -> list[Decoded]: ...

    def rx_stats(self) -> dict[str, int]: ...

    def rejected(self) -> int: ...

    def close(self) -> None: ...


class SerialLink:
    """Messages as COBS frames on a byte stream."""

    kind: Literal["serial", "can"] = "serial"

    def __init__(self, transport: ByteTransport, device_time: Callable[[], float] | None = None) -> None:
        self.transport = transport
        self.name = transport.name
        self.decoder = StreamDecoder()
        self.tx_seq = 0
        self.last_rx_raw = b""
        self.device_time = device_time
        self._rejected = (0, 0)  # (bytes discarded, rejected frames) when last counted

    def send(self, message: Any) -> bytes:
        frame = encode_frame(message, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFF
        self.transport.write(frame)
        return frame

    def receive(self, timeout: float) -> list[Decoded]:
        data = self.transport.read(timeout)
        self.last_rx_raw = data
        if not data:
            return []
        return self.decoder.feed(data)

    def rx_stats(self) -> dict[str, int]:
        return self.decoder.stats.as_dict()

    def rejected(self) -> int:
        # Every rejected frame adds its bytes to bytes_discarded: unchanged, nothing new was rejected (this
        # runs every loop, on both ends).
        stats = self.decoder.stats
        discarded, frames = self._rejected
        if stats.bytes_discarded != discarded:
            frames = rejected_frames(vars(stats))
            self._rejected = (stats.bytes_discarded, frames)
        return frames

    def close(self) -> None:
        self.transport.close()


class CanLink:
    """Messages mapped onto classic CAN frames."""

    kind: Literal["serial", "can"] = "can"

    def __init__(self, transport: FrameTransport, device_time: Callable[[], float] | None = None) -> None:
        self.transport = transport
        self.name = transport.name
        self.reassembler = CanReassembler()
        self.tx_seq = 0
        self.last_rx_raw = b""
        self.device_time = device_time

    def send(self, message: Any) -> bytes:
        raw = bytearray()
        for can_id, data in to_can_frames(message, self.tx_seq):
            self.transport.send(can_id, data)
            raw += _CAN_RAW.pack(can_id, len(data)) + data
        self.tx_seq = (self.tx_seq + 1) & 0xFF
        return bytes(raw)

    def receive(self, timeout: float) -> list[Decoded]:
        frames = self.transport.recv(timeout)
        raw = bytearray()
        out: list[Decoded] = []
        for can_id, data in frames:
            raw += _CAN_RAW.pack(can_id, len(data)) + data
            out.extend(self.reassembler.feed(can_id, data))
        self.last_rx_raw = bytes(raw)
        return out

    def rx_stats(self) -> dict[str, int]:
        return self.reassembler.stats.as_dict()

    def rejected(self) -> int:
        return rejected_frames(vars(self.reassembler.stats))

    def close(self) -> None:
        self.transport.close()


def split_can_raw(raw: bytes) -> list[tuple[int, bytes]]:
    """Inverse of the CAN raw-bytes layout: [(can_id, data), ...]."""
    out = []
    pos = 0
    while pos + 3 <= len(raw):
        can_id, dlc = _CAN_RAW.unpack_from(raw, pos)
        pos += 3
        out.append((can_id, raw[pos : pos + dlc]))
        pos += dlc
    return out
