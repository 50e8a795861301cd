"""An in-process byte pipe pair (``transport: sim``): the host and the simulated STM32 in one process."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable


class PipeTransport:
    """One end of an in-process byte pipe.

    ``on_idle`` (optional) is called when a read finds nothing buffered: the lockstep simulated device
    uses it to run its firmware step in the caller's thread, so no wall-clock time passes and no thread
    is needed. While nothing arrives it is called up to ``idle_steps`` times (each may advance the device
    one period: a Telemetry the link dropped costs a period of device time, not a wall-clock timeout);
    only a device that stays silent that long makes the read wait on the wall clock.

    The bytes written are queued as they came (a deque: its append and popleft are atomic, so a writer in
    another thread needs no lock); the condition is taken only by a reader that waits and by a writer
    that finds one waiting.
    """

    idle_steps = 20

    def __init__(self, name: str = "pipe") -> None:
        self.name = name
        self._rx: deque[bytes] = deque()
        self._cond = threading.Condition()
        self.peer: PipeTransport | None = None
        self.on_idle: Callable[[], None] | None = None
        self.closed = False
        self._waiting = 0  # readers blocked in read() (the lockstep device never blocks: no notify)

    def read(self, timeout: float) -> bytes:
        rx = self._rx
        if not rx and self.on_idle is not None:
            for _ in range(self.idle_steps):
                self.on_idle()
                if rx:
                    break
        if not rx and timeout > 0 and not self.closed:
            with self._cond:
                self._waiting += 1
                try:
                    if not rx and not self.closed:
                        self._cond.wait(timeout)
                finally:
                    self._waiting -= 1
        if not rx:
            return b""
        data = rx.popleft()
        if rx:  # more than one write: everything queued, in order
            parts = [data]
            while rx:
                parts.append(rx.popleft())
            data = b"".join(parts)
        return data

    def write(self, data: bytes) -> None:
        peer = self.peer
        if peer is not None and not peer.closed and data:  # onto the peer's queue
            peer._rx.append(data if type(data) is bytes else bytes(data))
            if peer._waiting:  # (set under the condition before the reader's last look at the queue)
                with peer._cond:
                    peer._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


def pipe_pair(host_name: str = "sim") -> tuple[PipeTransport, PipeTransport]:
    """(host end, device end), connected to each other."""
    host, device = PipeTransport(host_name), PipeTransport("sim-device")
    host.peer, device.peer = device, host
    return host, device
