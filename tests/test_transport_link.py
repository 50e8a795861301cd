"""Transports and links: real pyserial (loop://, ptys) and python-can (virtual) under the protocol."""

from __future__ import annotations

import os
import threading

import can
import pytest

from twiplab import protocol as p
from twiplab.device.faults import FaultInjector, FaultyByteTransport
from twiplab.link import CanLink, SerialLink, split_can_raw
from twiplab.transport import CanTransport, PtyTransport, SerialTransport, TransportError, open_pty, pipe_pair

TEL = p.Telemetry(
    123456, 0x21, 1, -42, 1500, 7, 43, -1500, 1, -2, 3, 4, -5, 8195, 100, -200, 300, 12000, 3150
)


def test_serial_link_over_pyserial_loop_url_round_trips_messages():
    link = SerialLink(SerialTransport("loop://", 921600))
    try:
        sent = [link.send(TEL), link.send(p.Command(100, -100, int(p.Mode.ARMED), 9))]
        got = []
        while len(got) < 2:
            got.extend(link.receive(0.5))
        assert [g.message for g in got] == [TEL, p.Command(100, -100, int(p.Mode.ARMED), 9)]
        assert [g.seq for g in got] == [0, 1]
        assert [g.frame for g in got] == sent  # the raw bytes logged are the bytes on the wire
    finally:
        link.close()


def test_serial_link_over_a_pty():
    master, path, slave = open_pty()
    host = SerialLink(SerialTransport(path, 921600))
    device = SerialLink(master)
    try:
        host.send(p.HostHello(p.PROTOCOL_HASH))
        got = []
        while not got:
            got = device.receive(1.0)
        assert got[0].message == p.HostHello(p.PROTOCOL_HASH)
        device.send(TEL)
        back = []
        while not back:
            back = host.receive(1.0)
        assert back[0].message == TEL
    finally:
        host.close()
        master.close()
        os.close(slave)


def test_can_link_over_python_can_virtual_bus():
    channel = f"twiplab-test-{os.getpid()}"
    a = CanLink(CanTransport("virtual", channel))
    b = CanLink(CanTransport("virtual", channel))
    try:
        raw = a.send(TEL)
        frames = split_can_raw(raw)
        assert len(frames) > 1 and all(len(data) <= 8 for _, data in frames)
        got = []
        while not got:
            got = b.receive(1.0)
        assert got[0].message == TEL
    finally:
        a.close()
        b.close()


def test_missing_serial_port_is_one_clear_line():
    with pytest.raises(TransportError) as err:
        SerialTransport("/dev/ttyNOPE_twiplab", 921600)
    assert str(err.value) == "/dev/ttyNOPE_twiplab: no such device"


def test_busy_serial_port_is_refused():
    master, path, slave = open_pty()
    first = SerialTransport(path, 921600)
    try:
        with pytest.raises(TransportError) as err:
            SerialTransport(path, 921600)
        assert path in str(err.value) and "busy" in str(err.value)
    finally:
        first.close()
        master.close()
        os.close(slave)


def test_missing_can_interface_is_one_clear_line():
    with pytest.raises(TransportError) as err:
        CanTransport("socketcan", "twipnope0")
    msg = str(err.value)
    assert msg.startswith("CAN socketcan:twipnope0: cannot open") and "\n" not in msg


def test_pipe_pair_delivers_both_ways():
    host, dev = pipe_pair()
    host.write(b"abc")
    assert dev.read(0.0) == b"abc"
    dev.write(b"xyz")
    assert host.read(0.0) == b"xyz"
    assert host.read(0.0) == b""


def test_pipe_keeps_writes_in_order_and_wakes_a_waiting_reader():
    """The in-process pipe of a realtime simulated board: writes from another thread arrive whole and in
    order, and a reader waiting for the first byte is woken by it (it does not sit out its timeout)."""
    host, dev = pipe_pair()
    host.write(b"a")
    host.write(bytearray(b"bc"))  # (a mutable buffer: what was written is what arrives)
    host.write(b"")
    assert dev.read(0.0) == b"abc"
    got: list[bytes] = []
    thread = threading.Thread(target=lambda: got.append(dev.read(600.0)), daemon=True)
    thread.start()
    while not dev._waiting:  # until the reader waits for its first byte
        pass
    host.write(b"xyz")
    thread.join(60.0)
    assert not thread.is_alive() and got == [b"xyz"]  # woken by the write, not by its timeout
    chunks = [bytes([k]) * 3 for k in range(1, 200)]
    writer = threading.Thread(target=lambda: [host.write(c) for c in chunks])
    writer.start()
    received = b""
    while len(received) < 3 * len(chunks):
        received += dev.read(1.0)
    writer.join()
    assert received == b"".join(chunks)


def test_fault_injector_is_seeded_and_counts():
    a, b = FaultInjector(0.1, 0.1, seed=3), FaultInjector(0.1, 0.1, seed=3)
    frame = p.encode_frame(TEL, 1)
    outs_a = [a.apply(frame) for _ in range(500)]
    outs_b = [b.apply(frame) for _ in range(500)]
    assert outs_a == outs_b
    assert a.dropped + a.corrupted > 50
    assert sum(o is None for o in outs_a) == a.dropped
    assert all(o is None or (len(o) == len(frame) and o.endswith(b"\x00")) for o in outs_a)


def test_corrupted_frames_are_counted_by_the_receiver():
    host, dev = pipe_pair()
    faults = FaultInjector(0.0, 0.3, seed=5)
    tx = SerialLink(FaultyByteTransport(dev, faults))
    rx = SerialLink(host)
    for _ in range(200):
        tx.send(TEL)
    got = rx.receive(0.0)
    assert all(g.message == TEL for g in got)  # nothing that was not sent
    assert len(got) == 200 - faults.corrupted  # every intact frame is decoded
    # a flipped bit that makes a 0x00 splits a frame in two rejected pieces: at least one count each
    assert faults.corrupted <= rx.rejected() <= 2 * faults.corrupted


def test_virtual_bus_is_python_can():
    """The CAN tests use python-can's own virtual interface, not a stand-in."""
    bus = can.Bus(interface="virtual", channel="probe")
    assert type(bus).__module__.startswith("can.interfaces.virtual")
    bus.shutdown()


def test_fd_transport_reads_what_the_host_writes():
    master, path, slave = open_pty()
    assert isinstance(master, PtyTransport)
    host = SerialTransport(path, 115200)
    try:
        host.write(b"\x01\x02\x00")
        data = b""
        while len(data) < 3:
            data += master.read(1.0)
        assert data == b"\x01\x02\x00"
    finally:
        host.close()
        master.close()
        os.close(slave)


def test_a_port_nobody_reads_fails_the_write_with_one_line():
    master, path, slave = open_pty()  # nobody ever reads the master side
    host = SerialTransport(path, 921600, write_timeout=0.05)
    try:
        with pytest.raises(TransportError) as err:
            for _ in range(10_000):  # far more than any pty buffer holds
                host.write(bytes(4096))
        assert str(err.value) == f"{path}: write timed out (device not reading?)"
    finally:
        host.close()
        master.close()
        os.close(slave)


def test_a_burst_arrives_whole_and_in_order_over_a_pty():
    master, path, slave = open_pty()
    host = SerialLink(SerialTransport(path, 921600))
    device = SerialLink(master)
    try:
        for _ in range(50):
            device.send(TEL)
        got = []
        while len(got) < 50:
            got += host.receive(1.0)
        assert [d.message for d in got] == [TEL] * 50
        assert [d.seq for d in got] == list(range(50))
        assert host.rx_stats()["sequence_gaps"] == 0
    finally:
        host.close()
        master.close()
        os.close(slave)


def test_a_long_wait_in_short_selects_still_waits_the_whole_timeout_and_returns_what_came():
    """A read longer than wait_slice_s is several short selects (to keep the core out of deep idle): a
    silent port still waits the full timeout before saying nothing came, and bytes written while the
    reader waits are returned whole."""
    import queue
    import time

    master, path, slave = open_pty()
    host = SerialTransport(path, 921600, wait_slice_s=1e-4)
    try:
        t0 = time.monotonic()
        assert host.read(0.03) == b""
        assert time.monotonic() - t0 >= 0.03  # not one slice: the silence rule counts on the whole wait
        got: queue.Queue[bytes] = queue.Queue()
        reader = threading.Thread(target=lambda: got.put(host.read(10.0)))
        reader.start()
        master.write(b"\x05\x06\x00")
        reader.join(10.0)
        data = got.get(timeout=10.0)
        while len(data) < 3:
            data += host.read(1.0)
        assert data == b"\x05\x06\x00"
        assert host.read(5e-5) == b""  # a timeout within one slice: one select
    finally:
        host.close()
        master.close()
        os.close(slave)
