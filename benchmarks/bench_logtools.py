"""Speed of the log toolbox on a 10-minute, 1 kHz log (targets: ``twiplab log info`` within 3x of
``rerun mcap info`` on the same file; ``twiplab log cat`` of one field >= 1 M rows/s).

The log is made once with ``twiplab sim experiments/paper_sim.yaml --set simulation.duration_s=600``
(four topics at 1 kHz, 2.4 M messages; kept in ``--workdir``; ``--log FILE`` measures another log instead,
e.g. one of ``twiplab run``). Every figure is the best of ``--repeat`` runs of the command in a fresh
process, as a user runs it, with its bytecode cached as an installed package has it
(``PYTHONPYCACHEPREFIX`` in the work directory, warmed up once):

* ``twiplab log info LOG`` beside its peer ``rerun mcap info LOG`` (the Rerun CLI, native code), and the
  ratio;
* ``twiplab log cat LOG /twip/state --fields pitch_rad --format csv``: rows per second, beside its peer
  (``rerun mcap`` has no ``cat``): what ``mcap cat --json`` does, the ``mcap`` library's reader with the
  protobuf runtime decoding each message and writing the same CSV rows (over the first ``--peer-seconds``
  of the log; in this process, so without its start-up time), and the ratio of the two rates.

``log info`` reads only the summary (the data is not read: ``log info --verify`` checks every CRC and is
timed too, for the record, without a target). The machine's load average is printed with the figures:
on a shared machine they vary with it.

    python benchmarks/bench_logtools.py [--repeat 3] [--workdir DIR] [--log FILE]
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "experiments" / "paper_sim.yaml"


def timed(cmd: list[str], env: dict[str, str], repeat: int) -> tuple[float, str]:
    best, out = float("inf"), ""
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = subprocess.run(cmd, env=env, capture_output=True, text=True)
        dt = time.perf_counter() - t0
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}")
        best, out = min(best, dt), r.stdout
    return best, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workdir", type=Path)
    ap.add_argument("--log", type=Path, help="measure this log instead of the 10-minute simulation")
    ap.add_argument("--peer-seconds", type=float, default=60.0)
    args = ap.parse_args()
    work = args.workdir or Path(tempfile.gettempdir()) / "twiplab-bench-logtools"
    work.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    twiplab = [sys.executable, "-m", "twiplab"]
    log = args.log
    if log is None:
        from twiplab import __version__

        log = work / f"sim_600s_{__version__}.mcap"
        if not log.exists():
            t0 = time.perf_counter()
            tmp = work / "making.mcap"
            tmp.unlink(missing_ok=True)
            subprocess.run([*twiplab, "sim", str(SIM), "--set", "simulation.duration_s=600", "-o", str(tmp),
                            "--view", "off"], env=env, check=True, capture_output=True)  # fmt: skip
            tmp.rename(log)
            print(f"made {log.name} in {time.perf_counter() - t0:.1f} s")
    rerun = shutil.which("rerun")
    if rerun is None:
        raise SystemExit("the rerun CLI (rerun-sdk) is not on PATH: it is the peer of `log info`")
    size = log.stat().st_size
    warm = [*twiplab, "log", "info", str(log)]
    subprocess.run(warm, env=env, capture_output=True)  # compiles the bytecode cache once
    t_info, text = timed([*twiplab, "log", "info", str(log)], env, args.repeat)
    t_rerun, _ = timed([rerun, "mcap", "info", str(log)], env, args.repeat)
    t_verify, _ = timed([*twiplab, "log", "info", "--verify", str(log)], env, 1)
    messages = next((line.split()[-1] for line in text.splitlines() if "messages:" in line), "?")
    print(f"log: {log} ({size / 2**20:.1f} MiB, {messages} messages); load average {_load()}")
    ratio = t_info / t_rerun
    print(f"  twiplab log info        {t_info:7.3f} s")
    print(f"  rerun mcap info (peer)  {t_rerun:7.3f} s")
    print(f"  ratio                   {ratio:7.2f}x  (target <= 3x: {'met' if ratio <= 3 else 'NOT met'})")
    print(f"  twiplab log info --verify (every CRC, whole file)  {t_verify:7.3f} s")

    cat = [*twiplab, "log", "cat", str(log), "/twip/state", "--fields", "pitch_rad", "--format", "csv"]
    t_cat, out = timed(cat, env, args.repeat)
    rows = out.count("\n") - 1
    rate = rows / t_cat
    print(f"  twiplab log cat (1 field, csv)  {rows} rows in {t_cat:.3f} s: {rate / 1e6:.2f} M rows/s "
          f"(target >= 1 M rows/s: {'met' if rate >= 1e6 else 'NOT met'})")  # fmt: skip

    # peer: the mcap library's reader + the protobuf runtime, on the first --peer-seconds
    from mcap.reader import make_reader

    from twiplab.log.schema import message_class_from_schema

    t0 = time.perf_counter()
    n = 0
    sink = io.StringIO()
    with open(log, "rb") as f:
        reader = make_reader(f, validate_crcs=True)  # as twiplab checks every chunk's CRC
        first = reader.get_summary().statistics.message_start_time
        end = first + int(args.peer_seconds * 1e9)
        cls = None
        sink.write("t_s,pitch_rad\n")
        for schema, _ch, m in reader.iter_messages(topics=["/twip/state"], ending_at=end):
            if cls is None:
                cls = message_class_from_schema(schema.name, schema.data)
            msg = cls.FromString(m.data)
            sink.write(f"{msg.t_s!r},{msg.pitch_rad!r}\n")
            n += 1
    t_peer = time.perf_counter() - t0
    peer_rate = n / t_peer
    print(f"  peer: mcap reader + protobuf + csv  {n} rows in {t_peer:.3f} s: {peer_rate / 1e6:.3f} M rows/s")
    print(f"  ratio (log cat rows/s over the peer's)  {rate / peer_rate:.1f}x")
    return 0


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover - not on Linux
        return "?"


if __name__ == "__main__":
    sys.exit(main())
