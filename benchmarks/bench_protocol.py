"""Wire protocol throughput: streaming decode, encode, and what the links allow.

    python benchmarks/bench_protocol.py [--frames 20000] [--repeat 5]

Prints figures; not a test. Compares the streaming decoder on Telemetry frames, fed in 4 KiB chunks,
with pymavlink's MAVLink 2 parser (``parse_buffer``) on HIGHRES_IMU frames of similar size, in the same
process; target: >= 6x pymavlink's frames/s. The numpy bulk decoder (what replay uses on a recorded
stream) on the same frames, against the streaming decoder. Encoding a Command: target < 5 us per call.
"""

from __future__ import annotations

import argparse
import math
import platform
import random
import time
import timeit
from collections.abc import Callable
from importlib.metadata import version

from twiplab import protocol
from twiplab.protocol import Command, Mode, StreamDecoder, Telemetry, encode_frame
from twiplab.protocol.bulk import decode_stream_bulk
from twiplab.protocol.can import CanReassembler, to_can_frames

CHUNK = 4096
UART_BAUD = 921_600
UART_BITS_PER_BYTE = 10  # start + 8 data + stop
CAN_BITRATE = 1_000_000


def realistic_telemetry(count: int, seed: int = 1) -> list[tuple[Telemetry, int]]:
    """A balancing robot at 500 Hz: small wheel motion, IMU noise around 1 g, a 12 V battery."""
    rng = random.Random(seed)
    out = []
    for k in range(count):
        t = k * 2000
        wobble = math.sin(k / 50)
        out.append(
            (
                Telemetry(
                    time_us=t & 0xFFFFFFFF,
                    status_flags=int(protocol.StatusFlags.ARMED | protocol.StatusFlags.HANDSHAKE_OK),
                    device_mode=int(Mode.ARMED),
                    encoder_left=int(2000 * wobble) + k,
                    applied_duty_left_bp=int(3000 * wobble) + rng.randint(-50, 50),
                    last_command_seq=(k - 1) & 0xFF,
                    encoder_right=int(2000 * wobble) - k // 2,
                    applied_duty_right_bp=int(3000 * wobble) + rng.randint(-50, 50),
                    gyro_x=rng.randint(-300, 300),
                    gyro_y=int(900 * wobble) + rng.randint(-40, 40),
                    gyro_z=rng.randint(-100, 100),
                    accel_x=int(1500 * wobble) + rng.randint(-80, 80),
                    accel_y=rng.randint(-80, 80),
                    accel_z=8192 + rng.randint(-120, 120),
                    mag_x=rng.randint(150, 250),
                    mag_y=rng.randint(-60, 60),
                    mag_z=rng.randint(-400, -300),
                    battery_voltage_mV=12150 - k // 100,
                    imu_temperature_cdegC=3150 + rng.randint(-5, 5),
                ),
                k & 0xFF,
            )
        )
    return out


def best_rate(run: Callable[[], int], repeat: int) -> float:
    """Best items per second over ``repeat`` runs of ``run`` (which returns the item count)."""
    best = 0.0
    for _ in range(repeat):
        start = time.perf_counter()
        items = run()
        best = max(best, items / (time.perf_counter() - start))
    return best


def chunks(data: bytes) -> list[bytes]:
    return [data[i : i + CHUNK] for i in range(0, len(data), CHUNK)]


def bench_twip(count: int, repeat: int) -> tuple[float, float, int]:
    samples = realistic_telemetry(count)
    stream = b"".join(encode_frame(m, s) for m, s in samples)
    pieces = chunks(stream)

    def run() -> int:
        decoder = StreamDecoder()
        n = 0
        for piece in pieces:
            n += len(decoder.feed(piece))
        assert n == count and decoder.stats.errors == 0
        return n

    fps = best_rate(run, repeat)
    return fps, fps * len(stream) / count / 1e6, len(stream) // count


def bench_bulk(count: int, repeat: int) -> float:
    """Frames/s of :func:`decode_stream_bulk` over the whole recorded stream (arrays, no objects)."""
    stream = b"".join(encode_frame(m, s) for m, s in realistic_telemetry(count))

    def run() -> int:
        bulk = decode_stream_bulk(stream)
        assert len(bulk.fields["Telemetry"]) == count and bulk.stats.errors == 0
        return count

    return best_rate(run, repeat)


def bench_pymavlink(count: int, repeat: int) -> tuple[float, float, int] | None:
    try:
        from pymavlink.dialects.v20 import common as mavlink
    except ImportError:
        return None
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    rng = random.Random(2)
    for k in range(count):
        msg = mavlink.MAVLink_highres_imu_message(
            k * 2000, rng.gauss(0, 0.5), rng.gauss(0, 0.5), 9.81 + rng.gauss(0, 0.1), rng.gauss(0, 0.1),
            rng.gauss(0, 0.1), rng.gauss(0, 0.05), 0.2, -0.05, 0.4, 1013.2, 0.01, 120.0, 31.5, 0x1FFF, 0,
        )  # fmt: skip
        frames.append(msg.pack(sender))
    stream = b"".join(frames)
    pieces = chunks(stream)

    def run() -> int:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        n = 0
        for piece in pieces:
            got = parser.parse_buffer(piece)
            if got:
                n += len(got)
        assert n == count
        return n

    fps = best_rate(run, repeat)
    return fps, fps * len(stream) / count / 1e6, len(stream) // count


def bench_can(count: int, repeat: int) -> float:
    frames = [f for m, s in realistic_telemetry(count) for f in to_can_frames(m, s)]

    def run() -> int:
        reassembler = CanReassembler()
        n = 0
        for arbitration_id, data in frames:
            n += len(reassembler.feed(arbitration_id, data))
        return n

    return best_rate(run, repeat)


def us_per_call(stmt: Callable[[], object], number: int = 20000, repeat: int = 7) -> float:
    return min(timeit.repeat(stmt, number=number, repeat=repeat)) / number * 1e6


def _can_crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def can_frame_bits(arbitration_id: int, data: bytes) -> int:
    """Exact length in bits of a classic base-format data frame, stuff bits included, plus 3 bits of
    interframe space: SOF, 11-bit id, RTR, IDE, r0, DLC, data, CRC-15 (stuffed region), then CRC delimiter,
    ACK slot + delimiter, 7-bit EOF and the interframe space."""
    bits = [0]  # SOF
    bits += [(arbitration_id >> (10 - i)) & 1 for i in range(11)]
    bits += [0, 0, 0]  # RTR (data frame), IDE (base format), r0
    bits += [(len(data) >> (3 - i)) & 1 for i in range(4)]
    for byte in data:
        bits += [(byte >> (7 - i)) & 1 for i in range(8)]
    crc = _can_crc15(bits)
    bits += [(crc >> (14 - i)) & 1 for i in range(15)]
    stuffed, run, last = 0, 0, None
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:  # a complementary stuff bit follows, and starts a new run
            stuffed += 1
            last, run = 1 - bit, 1
    return len(bits) + stuffed + 1 + 2 + 7 + 3


def link_capacity() -> None:
    samples = realistic_telemetry(2000)
    wire = len(encode_frame(*samples[0]))
    uart_bytes_per_s = UART_BAUD / UART_BITS_PER_BYTE
    print(f"\nSerial, {UART_BAUD} baud, {UART_BITS_PER_BYTE} bits per byte: {uart_bytes_per_s:.0f} B/s")
    print(
        f"  Telemetry frame on the wire: {wire} bytes -> {uart_bytes_per_s / wire:.0f} Telemetry frames/s max"
    )
    command = len(encode_frame(Command(duty_left_bp=0, duty_right_bp=0, mode=1, telemetry_seq_echo=0), 0))
    print(
        f"  Command frame: {command} bytes -> {uart_bytes_per_s / command:.0f} Commands/s max (full duplex)"
    )

    parts = to_can_frames(*samples[0])
    worst = sum(47 + 8 * len(d) + (34 + 8 * len(d) - 1) // 4 for _, d in parts)
    measured = sum(can_frame_bits(i, d) for m, s in samples for i, d in to_can_frames(m, s)) / len(samples)
    nominal = sum(47 + 8 * len(d) for _, d in parts)
    print(f"\nClassic CAN, {CAN_BITRATE / 1e6:g} Mbit/s, Telemetry = {len(parts)} frames, DLC "
          f"{'/'.join(str(len(d)) for _, d in parts)}")  # fmt: skip
    print(f"  bits per sample: {nominal} without stuffing, {measured:.0f} with the stuffing of "
          f"realistic data, {worst} worst case")  # fmt: skip
    print(f"  -> {CAN_BITRATE / measured:.0f} samples/s at 100 % bus load ({CAN_BITRATE / worst:.0f} "
          f"worst case); 500 Hz uses {500 * measured / CAN_BITRATE:.0%} of the bus")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    print(
        f"Python {platform.python_version()} on {platform.machine()}, protocol 0x{protocol.PROTOCOL_HASH:08X}"
    )

    fps, mbps, size = bench_twip(args.frames, args.repeat)
    print(f"\nStreaming decode, {args.frames} frames in {CHUNK} B chunks (best of {args.repeat}):")
    print(f"  twiplab StreamDecoder, Telemetry ({size} B/frame):   {fps:10,.0f} frames/s  {mbps:6.2f} MB/s")
    mav = bench_pymavlink(args.frames, args.repeat)
    if mav is None:
        print("  pymavlink not installed: no comparison")
    else:
        mfps, mmbps, msize = mav
        print(
            f"  pymavlink {version('pymavlink')} parse_buffer, HIGHRES_IMU ({msize} B/frame): "
            f"{mfps:10,.0f} frames/s  {mmbps:6.2f} MB/s"
        )
        verdict = "meets" if fps >= 6 * mfps else "MISSES"
        print(f"  ratio: {fps / mfps:.1f}x pymavlink frames/s ({verdict} the >= 6x target)")
    bulk_fps = bench_bulk(args.frames, args.repeat)
    print(
        f"  decode_stream_bulk (numpy arrays, whole stream): {bulk_fps:10,.0f} frames/s = "
        f"{bulk_fps / fps:.1f}x StreamDecoder"
    )
    can_rate = bench_can(args.frames // 4, args.repeat)
    print(f"  CanReassembler, Telemetry samples from 7 CAN frames each: {can_rate:,.0f} samples/s")

    command = Command.from_physical(
        duty_left_pct=12.5, duty_right_pct=-12.5, mode=Mode.ARMED, telemetry_seq_echo=41
    )
    telemetry = realistic_telemetry(1)[0][0]
    encode_us = us_per_call(lambda: encode_frame(command, 7))
    print("\nEncoding:")
    verdict = "meets" if encode_us < 5 else "MISSES"
    print(f"  encode_frame(Command):   {encode_us:5.2f} us/call ({verdict} the < 5 us target)")
    print(f"  encode_frame(Telemetry): {us_per_call(lambda: encode_frame(telemetry, 7)):5.2f} us/call")
    print(f"  to_can_frames(Command):  {us_per_call(lambda: to_can_frames(command, 7)):5.2f} us/call")

    def quantise_and_encode() -> bytes:
        cmd = Command.from_physical(duty_left_pct=12.5, duty_right_pct=-3.0, mode=1, telemetry_seq_echo=41)
        return encode_frame(cmd, 7)

    print(f"  Command.from_physical + encode_frame: {us_per_call(quantise_and_encode):5.2f} us/call")
    link_capacity()


if __name__ == "__main__":
    main()
