"""Serial ports and pyserial URLs (``loop://``, ``socket://host:port``, ``/dev/ttyACM0``, a pty path)."""

from __future__ import annotations

import errno
import os
import select
import time

import serial

from twiplab.transport.base import TransportError

# With ``wait_slice_s`` set (``twiplab run`` sets it when the loop holds a CPU of its own, run.realtime.cpu:
# twiplab.session.short_waits), a wait for bytes is cut into selects no longer than that. A CPU left idle for
# longer (for most of a 1 kHz period) is put in a deep idle state — by the hypervisor (KVM's halt polling
# gives up after 200 µs by default) or by the idle governor on bare metal — and comes back with its caches
# empty: measured here, the loop's Python then runs 2-5x slower on the next frame
# (benchmarks/bench_daemon.py). Short waits keep the core in a shallow state; each wake-up costs a few µs
# of the loop's CPU, so a slice is as long as it can be: WAIT_SLICE_S is the longest a select may sleep,
# its timeout plus the thread's timer slack (twiplab.realtime.select_slack_s). Measured on a KVM guest
# (1 kHz, selects of 100 / 150 / 190 / 250 / 320 µs at SCHED_FIFO): the loop's process 116-128 / 100-103 /
# 88-98 / 221-239 / 246 µs of CPU a tick, a cliff past 200 µs; 180 µs keeps a margin below it.
WAIT_SLICE_S = 180e-6


def _reason(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if (
        code == errno.ENOENT
        or "No such file" in text
        or ("could not open port" in text and "[Errno 2]" in text)
    ):
        return "no such device"
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text or "[Errno 13]" in text:
        return "permission denied (is your user in the 'dialout' group?)"
    if code == errno.EBUSY or "busy" in text.lower() or "Could not exclusively lock" in text:
        return "busy: another program has it open"
    if "Connection refused" in text or "[Errno 111]" in text:
        return "connection refused: nothing is listening there"
    line = text.splitlines()[0] if text else type(exc).__name__
    for prefix in ("write failed: ", "read failed: "):  # pyserial's own words, said again by the caller
        line = line.removeprefix(prefix)
    return line


class SerialTransport:
    """A serial port (or pyserial URL) as a :class:`ByteTransport`.

    Reads wait for the first byte, then take everything that is already buffered, so one call returns
    whole bursts without per-byte overhead. On a POSIX serial device (a tty, a pty) that is one ``select``
    and one ``os.read`` on the port's descriptor: pyserial's own read would reconfigure the port (termios)
    whenever the timeout changes — every loop of the daemon — and read the first byte alone. A write is
    one ``os.write``; only when the port's buffer is full does pyserial wait (``write_timeout``) for room.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = 921600,
        write_timeout: float = 0.1,
        wait_slice_s: float | None = None,
    ) -> None:
        self.name = port
        self.wait_slice_s = wait_slice_s  # (POSIX serial devices; None: one select per read)
        if "://" not in port and not os.path.exists(port):
            raise TransportError(f"{port}: no such device")
        kwargs: dict = {"baudrate": baudrate, "timeout": 0.0, "write_timeout": write_timeout}
        if "://" not in port and os.name == "posix":
            kwargs["exclusive"] = True  # a second twiplab on the same port is refused, not interleaved
        try:
            self._port = serial.serial_for_url(port, **kwargs)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{port}: cannot open: {_reason(exc)}") from None
        self._timeout = 0.0
        fd = getattr(self._port, "fd", None) if "://" not in port else None
        self._fd: int | None = fd if isinstance(fd, int) else None

    def read(self, timeout: float) -> bytes:
        if self._fd is not None:
            return self._read_fd(self._fd, timeout)
        try:
            if timeout != self._timeout:
                self._port.timeout = max(0.0, timeout)
                self._timeout = timeout
            first = self._port.read(1)
            if not first:
                return b""
            waiting = self._port.in_waiting
            return first + self._port.read(waiting) if waiting else first
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.name}: read failed: {_reason(exc)}") from None

    def _read_fd(self, fd: int, timeout: float) -> bytes:
        try:
            slice_s = self.wait_slice_s
            if slice_s is None or timeout <= slice_s:
                if not select.select([fd], [], [], max(0.0, timeout))[0]:
                    return b""
            elif not select.select([fd], [], [], slice_s)[0]:
                end = time.monotonic() + timeout - slice_s
                while True:
                    left = end - time.monotonic()
                    if left <= 0:
                        return b""
                    if select.select([fd], [], [], min(left, slice_s))[0]:
                        break
            data = os.read(fd, 65536)
        except BlockingIOError:  # readable, then taken by no one else: nothing after all
            return b""
        except (OSError, ValueError) as exc:  # ValueError: the port was closed (fd -1)
            raise TransportError(f"{self.name}: read failed: {_reason(exc)}") from None
        if not data:  # what pyserial says of a port that reports data and has none: it is gone
            raise TransportError(f"{self.name}: read failed: device disconnected or multiple access on port?")
        return data

    def write(self, data: bytes) -> None:
        if self._fd is not None:  # one os.write; pyserial's write adds a select after every write
            try:
                n = os.write(self._fd, data)
            except BlockingIOError:
                n = 0
            except (OSError, ValueError) as exc:
                raise TransportError(f"{self.name}: write failed: {_reason(exc)}") from None
            if n == len(data):
                return
            data = data[n:]  # the port's buffer is full: pyserial waits up to write_timeout for room
        try:
            self._port.write(data)
        except serial.SerialTimeoutException:
            raise TransportError(f"{self.name}: write timed out (device not reading?)") from None
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.name}: write failed: {_reason(exc)}") from None

    def close(self) -> None:
        try:
            self._port.close()
        except (serial.SerialException, OSError):
            pass
