"""Link faults the simulated board injects on its outgoing side (``device.sim.faults``).

A real UART or CAN bus loses and corrupts frames on the way to the host; the simulated board reproduces
that on what it sends, with a seeded generator (deterministic for a seed), so the host's loss counting and
CRC-burst rule are tested against the same bytes a faulty line would give them. The host's links know
nothing of this.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from twiplab.transport import ByteTransport, FrameTransport


@dataclass
class FaultInjector:
    """Drops or corrupts whole outgoing frames (one bit flipped) with a seeded generator."""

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

    def apply(self, frame: bytes, keep_last: bool = True) -> bytes | None:
        """The frame to send (possibly with one bit flipped), or None to drop it.

        ``keep_last``: never flip the last byte (a COBS frame's delimiter: a corrupted frame, not two
        frames merged into one).
        """
        r = self.rng.random()
        if r < self.drop_fraction:
            self.dropped += 1
            return None
        span = len(frame) - 1 if keep_last else len(frame)
        if r < self.drop_fraction + self.corrupt_fraction and span > 0:
            b = bytearray(frame)
            b[self.rng.randrange(span)] ^= 1 << self.rng.randrange(8)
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
        out = self.faults.apply(data, keep_last=True)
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
        out = self.faults.apply(data, keep_last=False)
        if out is not None:
            self.inner.send(can_id, out)

    def close(self) -> None:
        self.inner.close()
