"""Links: wire messages over a transport — framing, sequence numbers, counters, and the raw bytes.

A :class:`Link` is what both ends of the protocol use (the host daemon and the simulated STM32):
``send(message)`` frames and writes one message and returns the bytes it put on the wire;
``receive(timeout)`` returns the messages decoded from whatever arrived, each with its raw bytes, so a
session can be logged and re-decoded bit for bit.

* :class:`SerialLink` — COBS frames on a :class:`~twiplab.transport.ByteTransport` (serial, pty, TCP, pipe).
* :class:`CanLink` — the CAN mapping on a :class:`~twiplab.transport.FrameTransport`. Its raw bytes are
  the CAN frames as ``id (u16 little-endian) | dlc (u8) | data``, concatenated.
"""

from __future__ import annotations

import random
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from twiplab.protocol import Decoded, StreamDecoder, encode_frame
from twiplab.protocol.can import CanReassembler, to_can_frames
from twiplab.transport import ByteTransport, FrameTransport

_CAN_RAW = struct.Struct("<HB")


@dataclass
class LinkCounters:
    frames_sent: int = 0
    bytes_sent: int = 0
    frames_received: int = 0
    bytes_received: int = 0


class Link(Protocol):
    name: str
    kind: str  # "serial" | "can"

    def send(self, message: Any) -> bytes: ...

    def receive(self, timeout: float) -> list[Decoded]: ...

    def rx_stats(self) -> dict[str, int]: ...

    def rejected(self) -> int: ...

    def close(self) -> None: ...


class SerialLink:
    """Messages as COBS frames on a byte stream."""

    kind = "serial"

    def __init__(self, transport: ByteTransport) -> None:
        self.transport = transport
        self.name = transport.name
        self.decoder = StreamDecoder()
        self.tx_seq = 0
        self.counters = LinkCounters()
        self.last_rx_raw = b""  # the bytes behind the latest receive()

    def send(self, message: Any) -> bytes:
        frame = encode_frame(message, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFF
        self.transport.write(frame)
        self.counters.frames_sent += 1
        self.counters.bytes_sent += len(frame)
        return frame

    def receive(self, timeout: float) -> list[Decoded]:
        data = self.transport.read(timeout)
        self.last_rx_raw = data
        if not data:
            return []
        self.counters.bytes_received += len(data)
        out = self.decoder.feed(data)
        self.counters.frames_received += len(out)
        return out

    def rx_stats(self) -> dict[str, int]:
        return self.decoder.stats.as_dict()

    def rejected(self) -> int:
        """Frames rejected so far, all kinds (cheap: called every loop)."""
        return self.decoder.stats.errors

    def close(self) -> None:
        self.transport.close()


class CanLink:
    """Messages mapped onto classic CAN frames."""

    kind = "can"

    def __init__(self, transport: FrameTransport) -> None:
        self.transport = transport
        self.name = transport.name
        self.reassembler = CanReassembler()
        self.tx_seq = 0
        self.counters = LinkCounters()
        self.last_rx_raw = b""

    def send(self, message: Any) -> bytes:
        raw = bytearray()
        for can_id, data in to_can_frames(message, self.tx_seq):
            self.transport.send(can_id, data)
            raw += _CAN_RAW.pack(can_id, len(data)) + data
            self.counters.frames_sent += 1
        self.tx_seq = (self.tx_seq + 1) & 0xFF
        self.counters.bytes_sent += len(raw)
        return bytes(raw)

    def receive(self, timeout: float) -> list[Decoded]:
        frames = self.transport.recv(timeout)
        raw = bytearray()
        out: list[Decoded] = []
        for can_id, data in frames:
            raw += _CAN_RAW.pack(can_id, len(data)) + data
            out.extend(self.reassembler.feed(can_id, data))
        self.last_rx_raw = bytes(raw)
        self.counters.bytes_received += len(raw)
        self.counters.frames_received += len(out)
        return out

    def rx_stats(self) -> dict[str, int]:
        return self.reassembler.stats.as_dict()

    def rejected(self) -> int:
        st = self.reassembler.stats
        return st.torn_samples + st.unknown_ids + st.length_errors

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


# -- fault injection (the simulated device's outgoing side) ----------------------------------------------


@dataclass
class FaultInjector:
    """Drops or corrupts whole outgoing frames with a seeded generator (deterministic for a seed)."""

    drop_fraction: float = 0.0
    corrupt_fraction: float = 0.0
    seed: int = 1
    rng: random.Random = field(init=False)
    dropped: int = 0
    corrupted: int = 0

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    @property
    def active(self) -> bool:
        return self.drop_fraction > 0 or self.corrupt_fraction > 0

    def apply(self, frame: bytes) -> bytes | None:
        """The frame to send (possibly with one bit flipped), or None to drop it."""
        r = self.rng.random()
        if r < self.drop_fraction:
            self.dropped += 1
            return None
        if r < self.drop_fraction + self.corrupt_fraction and len(frame) > 1:
            b = bytearray(frame)
            i = self.rng.randrange(len(b) - 1)  # never the delimiter: a corrupted frame, not a merged one
            b[i] ^= 1 << self.rng.randrange(8)
            self.corrupted += 1
            return bytes(b)
        return frame


class FaultyByteTransport:
    """A :class:`ByteTransport` whose writes pass through a :class:`FaultInjector` (one frame per write)."""

    def __init__(self, inner: ByteTransport, faults: FaultInjector) -> None:
        self.inner = inner
        self.faults = faults
        self.name = inner.name

    def read(self, timeout: float) -> bytes:
        return self.inner.read(timeout)

    def write(self, data: bytes) -> None:
        out = self.faults.apply(data)
        if out is not None:
            self.inner.write(out)

    def close(self) -> None:
        self.inner.close()


class FaultyFrameTransport:
    """A :class:`FrameTransport` whose sends pass through a :class:`FaultInjector` (per CAN frame)."""

    def __init__(self, inner: FrameTransport, faults: FaultInjector) -> None:
        self.inner = inner
        self.faults = faults
        self.name = inner.name

    def recv(self, timeout: float) -> list[tuple[int, bytes]]:
        return self.inner.recv(timeout)

    def send(self, can_id: int, data: bytes) -> None:
        r = self.faults.rng.random()
        if r < self.faults.drop_fraction:
            self.faults.dropped += 1
            return
        if r < self.faults.drop_fraction + self.faults.corrupt_fraction and data:
            b = bytearray(data)
            b[self.faults.rng.randrange(len(b))] ^= 1 << self.faults.rng.randrange(8)
            self.faults.corrupted += 1
            data = bytes(b)
        self.inner.send(can_id, data)

    def close(self) -> None:
        self.inner.close()


Clock = Callable[[], float]
monotonic: Clock = time.perf_counter
