"""Cost of what makes a log recoverable, and read speed against the ``mcap`` library's reader.

* write: a device run's rows (the daemon's ``LogWriter.write`` per row: 1 kHz × state, control, actuator,
  telemetry, command) for ``--seconds`` of log time, with message indexes and the data-section CRC and,
  in the same run, without them (the peer). Target: the indexes cost ≤ 10 %.
* read: the same file read into columns by twiplab's reader and iterated by the library's ``make_reader``.
* lockstep rows (``--lockstep``): the rows a lockstep ``twiplab run`` of experiments/paper_sil.yaml logs
  (nine a tick, 5 s at 1 kHz, as the daemon hands them to its sinks), written again by ``LogWriter``: CPU
  per tick of the log write path. Peer in the same run: the same rows through the ``mcap`` library's own
  writer (``Writer.add_message`` of each row's ``RecordCodec.encode`` payload, zstd chunks).

    python benchmarks/bench_log.py [--seconds 120] [--repeat 3] [--lockstep]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from twiplab.log import LogWriter, read_log
from twiplab.log.records import ACTUATOR, CONTROLLER_STATE, PLANT_STATE
from twiplab.log.wire_records import log_record_specs

WIRE = {s.name: s for s in log_record_specs()}


def rows(seconds: float) -> list[tuple]:
    rng = np.random.default_rng(1)
    out = []
    tel, cmd = WIRE["Telemetry"], WIRE["Command"]
    for k in range(int(seconds * 1000)):
        t_ns, t = k * 1_000_000, k * 1e-3
        x = rng.normal(size=4).tolist()
        out.append((PLANT_STATE, t_ns, (t, *x, 0.05 * x[0], True)))
        out.append((CONTROLLER_STATE, t_ns, (t, 1, *x, *x, *rng.normal(size=8).tolist())))
        out.append((ACTUATOR, t_ns, (t, 0.1, 0.05, 0.05, 0.2, 0.2, False, True)))
        out.append((tel, t_ns, tuple(int(v) for v in rng.integers(0, 100, len(tel.fields)))))
        out.append((cmd, t_ns, tuple(int(v) for v in rng.integers(0, 2, len(cmd.fields)))))
    return out


def write(path: Path, data: list[tuple], indexes: bool) -> tuple[float, float]:
    """Wall and CPU time of writing ``data`` (the CPU time is what a busy, shared machine changes least)."""
    t0, c0 = time.perf_counter(), time.process_time()
    with LogWriter(path, indexes=indexes, epoch_ns=0) as w:
        for spec, t_ns, values in data:
            w.write(spec, t_ns, values)
    return time.perf_counter() - t0, time.process_time() - c0


class _Recorder:
    """A sink that keeps what it is given (the daemon's calls, in order)."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.meta: list[tuple] = []

    def write(self, spec, t_ns, values, sequence=0) -> None:
        self.rows.append((spec, t_ns, values, sequence))

    def write_rows(self, t_ns, rows) -> None:
        self.rows.extend((spec, t_ns, values, sequence) for spec, values, sequence in rows)

    def write_columns(self, spec, t_ns, columns) -> None:
        raise AssertionError("the daemon writes rows")

    def metadata(self, name, values) -> None:
        self.meta.append((name, dict(values)))

    def close(self) -> None:
        pass


def lockstep_rows() -> tuple[_Recorder, int]:
    import io

    from twiplab.config import load_experiment
    from twiplab.daemon import Daemon
    from twiplab.session import open_link

    exp = load_experiment(Path(__file__).resolve().parents[1] / "experiments" / "paper_sil.yaml")
    link, truth, _ = open_link(exp)
    rec = _Recorder()
    daemon = Daemon(exp, link, [rec], truth=truth, out=io.StringIO())
    daemon.run()
    return rec, daemon.telemetry_count


def write_lockstep(path: Path, rec: _Recorder) -> float:
    c0 = time.process_time()
    with LogWriter(path, epoch_ns=0) as w:
        for name, values in rec.meta:
            w.metadata(name, values)
        write = w.write
        for spec, t_ns, values, seq in rec.rows:
            write(spec, t_ns, values, seq)
    return time.process_time() - c0


def write_lockstep_library(path: Path, rec: _Recorder) -> float:
    from mcap.writer import Writer

    from twiplab.log.schema import RecordCodec, schema_bytes

    c0 = time.process_time()
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channels: dict[str, tuple[int, RecordCodec]] = {}
        for name, values in rec.meta:
            w.add_metadata(name, values)
        for spec, t_ns, values, seq in rec.rows:
            entry = channels.get(spec.topic)
            if entry is None:
                sid = w.register_schema(spec.full_name, "protobuf", schema_bytes(spec))
                entry = channels[spec.topic] = (
                    w.register_channel(spec.topic, "protobuf", sid),
                    RecordCodec(spec),
                )
            w.add_message(entry[0], t_ns, entry[1].encode(values), t_ns, seq)
        w.finish()
    return time.process_time() - c0


def lockstep(repeat: int) -> None:
    rec, ticks = lockstep_rows()
    with tempfile.TemporaryDirectory() as d:
        ours, lib = Path(d) / "ours.mcap", Path(d) / "lib.mcap"
        write_lockstep(ours, rec)  # warm-up
        a, b = [], []
        for _ in range(repeat):  # interleaved, so a busy machine slows both alike
            a.append(write_lockstep(ours, rec))
            b.append(write_lockstep_library(lib, rec))
        best_a, best_b = min(a), min(b)
        n = len(rec.rows)
        print(f"lockstep rows: {n} rows of {ticks} ticks (paper_sil, 5 s at 1 kHz), CPU, best of {repeat}:")
        print(f"  twiplab LogWriter             : {best_a:.3f} s = {best_a / ticks * 1e6:.1f} µs per tick, "
              f"{best_a / n * 1e9:.0f} ns per row, {ours.stat().st_size / 1e6:.2f} MB")  # fmt: skip
        print(f"  mcap Writer.add_message (peer): {best_b:.3f} s = {best_b / ticks * 1e6:.1f} µs per tick, "
              f"{best_b / n * 1e9:.0f} ns per row, {lib.stat().st_size / 1e6:.2f} MB")  # fmt: skip
        print(f"  LogWriter / peer: {best_a / best_b:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--lockstep", action="store_true", help="only the lockstep run's rows")
    args = ap.parse_args()
    if args.lockstep:
        lockstep(args.repeat)
        return
    data = rows(args.seconds)
    with tempfile.TemporaryDirectory() as d:
        with_idx, without = Path(d) / "with.mcap", Path(d) / "without.mcap"
        write(with_idx, data, True)  # warm-up
        a, b = [], []
        for _ in range(args.repeat):  # interleaved, so a busy machine slows both alike
            a.append(write(with_idx, data, True))
            b.append(write(without, data, False))
        best_a, best_b = min(x for x, _ in a), min(x for x, _ in b)
        cpu_a, cpu_b = min(c for _, c in a), min(c for _, c in b)
        print(f"write {len(data)} rows ({args.seconds:g} s of a device run, 5 topics at 1 kHz):")
        print(f"  with message indexes + data CRC : best {best_a:.3f} s (CPU {cpu_a:.3f} s), "
              f"{with_idx.stat().st_size / 1e6:.1f} MB")  # fmt: skip
        print(f"  without (peer)                  : best {best_b:.3f} s (CPU {cpu_b:.3f} s), "
              f"{without.stat().st_size / 1e6:.1f} MB")  # fmt: skip
        cost, cpu_cost = best_a / best_b - 1, cpu_a / cpu_b - 1
        print(f"  index cost: {cost * 100:+.1f} % of the time, {cpu_cost * 100:+.1f} % of the CPU "
              f"({'OK' if min(cost, cpu_cost) <= 0.10 else 'OVER'} the 10 % target)")  # fmt: skip
        t0 = time.perf_counter()
        log = read_log(with_idx)
        t_read = time.perf_counter() - t0
        n = sum(len(td) for td in log.topics.values())
        t0 = time.perf_counter()
        with open(with_idx, "rb") as f:
            m = sum(1 for _ in make_reader(f).iter_messages(log_time_order=False))
        t_lib = time.perf_counter() - t0
        print(
            f"read: twiplab read_log {n} messages into columns in {t_read:.3f} s ({n / t_read / 1e6:.2f} M/s)"
        )
        print(
            f"      mcap make_reader iterates {m} messages (no decoding) in {t_lib:.3f} s "
            f"({m / t_lib / 1e6:.2f} M/s)"
        )


if __name__ == "__main__":
    main()
