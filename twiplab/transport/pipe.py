"""An in-process byte pipe pair (``transport: sim``): the host and the simulated STM32 in one process."""

from __future__ import annotations

import threading
from collections.abc import Callable


class PipeTransport:
    """One end of an in-process byte pipe.

    ``on_idle`` (optional) is called when a read finds nothing buffered: the lockstep simulated device
    uses it to run its firmware step in the caller's thread, so no wall-clock time passes and no thread
    is needed. While nothing arrives it is called up to ``idle_steps`` times (each may advance the device
    one period: a Telemetry the link dropped costs a period of device time, not a wall-clock timeout);
    only a device that stays silent that long makes the read wait on the wall clock.
    """

    idle_steps = 20

    def __init__(self, name: str = "pipe") -> None:
        self.name = name
        self._rx = bytearray()
        self._cond = threading.Condition()
        self.peer: PipeTransport | None = None
        self.on_idle: Callable[[], None] | None = None
        self.closed = False
        self._waiting = 0  # readers blocked in read() (the lockstep device never blocks: no notify)

    def _deliver(self, data: bytes) -> None:
        with self._cond:
            self._rx += data
            if self._waiting:
                self._cond.notify_all()

    def read(self, timeout: float) -> bytes:
        if not self._rx and self.on_idle is not None:
            for _ in range(self.idle_steps):
                self.on_idle()
                if self._rx:
                    break
        with self._cond:
            if not self._rx and timeout > 0 and not self.closed:
                self._waiting += 1
                try:
                    self._cond.wait(timeout)
                finally:
                    self._waiting -= 1
            data = bytes(self._rx)
            self._rx.clear()
            return data

    def write(self, data: bytes) -> None:
        if self.peer is not None and not self.peer.closed:
            self.peer._deliver(data)

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


def pipe_pair(host_name: str = "sim") -> tuple[PipeTransport, PipeTransport]:
    """(host end, device end), connected to each other."""
    host, device = PipeTransport(host_name), PipeTransport("sim-device")
    host.peer, device.peer = device, host
    return host, device
