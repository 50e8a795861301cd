"""Damaged, cut and crafted logs: every CRC is checked, damaged chunks are named and skipped, nothing hangs.

The expected message counts come from the ``mcap`` library reading the intact file (its summary's chunk
indexes and its own chunk decoder), and cut files are read back with the library's reader and with
``rerun mcap info --recover`` too, so twiplab's reader is not the judge of itself.
"""

from __future__ import annotations

import io
import os
import random
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader, breakup_chunk

from tests.conftest import EXPERIMENTS, Unseekable, children, gone, run_cli
from twiplab.errors import LogFormatError
from twiplab.log import LogWriter, read_log
from twiplab.log.foxglove import TOPICS as FOXGLOVE_TOPICS
from twiplab.log.records import PLANT_STATE
from twiplab.log.recover import recover_log

SIL = EXPERIMENTS / "paper_sil.yaml"


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> Path:
    """A real 2 s simulation log (4 topics at 1 kHz, a chunk every 0.25 s)."""
    path = tmp_path_factory.mktemp("damage") / "sim.mcap"
    r = run_cli(
        "sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=2", "-o", str(path)
    )
    assert r.returncode == 0, r.stderr
    return path


def chunk_ends_and_counts(data: bytes, every_channel: bool = False) -> list[tuple[int, int]]:
    """(end offset of the chunk record, twiplab records in it) of every chunk, by the ``mcap`` library.

    The Foxglove channels beside the records (``twiplab.log.foxglove``) are not counted: twiplab's reader
    leaves them to Foxglove, unless ``every_channel``."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    records = {
        cid for cid, ch in summary.channels.items() if every_channel or ch.topic not in FOXGLOVE_TOPICS
    }
    out = []
    for ci in summary.chunk_indexes:
        body = data[ci.chunk_start_offset : ci.chunk_start_offset + ci.chunk_length]
        chunk = next(StreamReader(io.BytesIO(body), skip_magic=True, emit_chunks=True).records)
        out.append(
            (
                ci.chunk_start_offset + ci.chunk_length,
                sum(isinstance(r, Message) and r.channel_id in records for r in breakup_chunk(chunk)),
            )
        )
    return out


def library_messages(data: bytes, every_channel: bool = False) -> int:
    """twiplab records the ``mcap`` library's ``make_reader`` yields before it meets the end of a cut file."""
    reader = make_reader(io.BufferedReader(Unseekable(data)))
    n = 0
    try:
        for _, channel, _ in reader.iter_messages(log_time_order=False):
            n += every_channel or channel.topic not in FOXGLOVE_TOPICS
    except (McapError, EOFError, struct.error):
        pass
    return n


def total_messages(path: Path) -> int:
    return sum(len(td) for td in read_log(path, need_messages=False).topics.values())


# -- cut short ----------------------------------------------------------------------------------------------


def test_a_log_cut_anywhere_keeps_every_complete_chunk_for_the_library_and_for_twiplab(small_log, tmp_path):
    data = small_log.read_bytes()
    chunks = chunk_ends_and_counts(data)
    assert len(chunks) >= 4
    rng = random.Random(7)
    cuts = sorted(
        {end + d for end, _ in chunks for d in (-1, 0, 1, 57)} | {rng.randrange(len(data)) for _ in range(20)}
    )
    cut = tmp_path / "cut.mcap"
    for at in cuts:
        if at <= 100 or at >= len(data):
            continue
        expected = sum(n for end, n in chunks if end <= at)
        cut.write_bytes(data[:at])
        assert library_messages(data[:at]) == expected, at
        assert total_messages(cut) == expected, at


def test_rerun_recovers_every_complete_chunk_of_a_cut_log(small_log, tmp_path, rerun_cli):
    data = small_log.read_bytes()
    chunks = chunk_ends_and_counts(data, every_channel=True)
    # three complete chunks with their message indexes, and the start of the fourth
    at = make_reader(io.BytesIO(data)).get_summary().chunk_indexes[3].chunk_start_offset + 100
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:at])
    r = subprocess.run(
        [rerun_cli, "mcap", "info", "--recover", str(cut)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    messages = re.search(r"Messages\s+(\d+)", r.stdout)
    assert messages is not None, r.stdout
    assert int(messages.group(1)) == sum(n for _, n in chunks[:3])


def test_a_sigkilled_run_opens_with_the_library_and_rerun(tmp_path, rerun_cli):
    out = tmp_path / "kill.mcap"
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "twiplab",
            "run",
            str(SIL),
            "-o",
            str(out),
            "--set",
            "run.duration_s=60",
            "--set",
            "run.status_rate_hz=10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for _ in range(12):  # > 1 s of running: closed chunks are on disk
            assert run.stderr.readline()
        writers = children(run.pid)
    finally:
        run.kill()
        run.wait(10)
    # the log's writer process (twiplab.log.process) finishes the file with every row it was handed
    assert all(gone(pid) for pid in writers)
    data = out.read_bytes()
    n = library_messages(data)
    assert n > 1000
    assert total_messages(out) == n  # twiplab's reader finds exactly what the library finds
    r = subprocess.run(
        [rerun_cli, "mcap", "info", "--recover", str(out)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    messages = re.search(r"Messages\s+(\d+)", r.stdout)
    assert messages is not None and int(messages.group(1)) == library_messages(data, every_channel=True), (
        r.stdout
    )


def test_rows_older_than_the_flush_interval_are_always_on_the_file(tmp_path):
    """The crash loss bound: at any moment, what is not yet on the file spans < flush_interval_s."""
    path = tmp_path / "bound.mcap"
    flush_s = 0.3
    with LogWriter(path, flush_interval_s=flush_s, epoch_ns=0) as w:
        for k in range(3000):  # 3 s at 1 kHz
            t_ns = k * 1_000_000
            w.write(PLANT_STATE, t_ns, (k * 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, True))
            if k % 97 == 0 and k * 1e-3 > flush_s:
                on_file = library_messages(path.read_bytes())  # rows 0 .. on_file-1 are on the file
                assert on_file >= 1 and (k - (on_file - 1)) * 1e-3 < flush_s, (k, on_file)


def test_a_crash_in_the_first_chunk_keeps_the_metadata(tmp_path):
    path = tmp_path / "early.mcap"
    w = LogWriter(path, epoch_ns=0)
    w.metadata("twiplab.experiment", {"name": "early", "resolved": "{}"})
    w.write(PLANT_STATE, 0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True))  # buffered, not yet in a closed chunk
    # no close: what a SIGKILL leaves behind (the file object's own buffer is already flushed)
    log = read_log(path, need_messages=False)
    assert log.metadata["twiplab.experiment"]["name"] == "early" and not log.topics
    with pytest.raises(LogFormatError, match=str(path)):
        read_log(path)  # nothing to show: one line naming the file
    w.close()


# -- bit flips ----------------------------------------------------------------------------------------------


def test_every_bit_flip_is_detected_and_only_the_damaged_chunk_is_lost(small_log, tmp_path):
    data = small_log.read_bytes()
    chunks = chunk_ends_and_counts(data)
    total = sum(n for _, n in chunks)
    most = max(n for _, n in chunks)
    ref = read_log(small_log).topic("/twip/state")
    ref_pitch = dict(zip(ref["t_s"].tolist(), ref["pitch_rad"].tolist(), strict=True))
    rng = random.Random(11)
    flipped = tmp_path / "flip.mcap"
    undetected = []
    # 200 anywhere, and every byte of the header and of the footer (rare for a random flip to hit)
    places = [rng.randrange(len(data)) for _ in range(200)] + [
        *range(8, 48),
        *range(len(data) - 45, len(data)),
    ]
    for pos in places:
        b = bytearray(data)
        b[pos] ^= 1 << rng.randrange(8)
        flipped.write_bytes(b)
        try:
            log = read_log(flipped)
        except LogFormatError as exc:
            assert str(flipped) in str(exc) and "\n" not in str(exc)
            continue
        if log.what_is_wrong() is None:
            undetected.append(pos)
        kept = sum(len(td) for td in log.topics.values())
        assert kept >= total - most, (pos, log.what_is_wrong())  # at most the one damaged chunk is lost
        for d in log.damage:
            assert str(d.start) in str(log.what_is_wrong()) or len(log.damage) > 2
        state = log.topics.get("/twip/state")
        if state is not None:  # what is shown is what was written, never altered data
            for t, v in zip(state["t_s"].tolist(), state["pitch_rad"].tolist(), strict=True):
                assert ref_pitch.get(t) == v, (pos, t)
    assert undetected == []


def _statistics_counts(data: bytes) -> tuple[int, int, list[int]]:
    """Where the footer starts, where the summary's Statistics record's total message count is, and
    where each of its per-channel message counts is (MCAP spec: Footer = op, length, summary start,
    summary offset start, summary CRC; Statistics = message count, ..., then the map of channel counts)."""
    fpos = len(data) - 8 - 29
    (summary_start,) = struct.unpack_from("<Q", data, fpos + 9)
    pos = summary_start
    while pos < fpos:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x0B:  # Statistics: 42 bytes of counts and times, then the map of channel counts
            (size,) = struct.unpack_from("<I", data, pos + 9 + 42)
            pairs = pos + 9 + 46
            return fpos, pos + 9, [pairs + 10 * k + 2 for k in range(size // 10)]
        pos += 9 + length
    raise AssertionError("no Statistics record in the summary")


@pytest.mark.parametrize("crafted", [False, True])
def test_a_summary_claiming_billions_of_messages_costs_no_memory(small_log, tmp_path, crafted):
    """A flipped bit 32 in each channel's message count of the summary's Statistics (CI found it: the
    reader made room for 2^32 rows and failed allocating 32 GiB), the summary's CRC left wrong; or a
    crafted file, whose total count and CRC agree with the claim: the reader reads every row, as from
    the intact file."""
    data = bytearray(small_log.read_bytes())
    fpos, total_at, counts = _statistics_counts(bytes(data))
    assert len(counts) >= 4
    for at in counts:
        data[at + 4] ^= 1  # bit 32 of the little-endian u64
    if crafted:
        (total,) = struct.unpack_from("<Q", data, total_at)
        struct.pack_into("<Q", data, total_at, total + len(counts) * (1 << 32))
        (summary_start,) = struct.unpack_from("<Q", data, fpos + 9)
        struct.pack_into("<I", data, fpos + 25, zlib.crc32(data[summary_start : fpos + 25]))
    flipped = tmp_path / "claims.mcap"
    flipped.write_bytes(data)
    got, ref = read_log(flipped), read_log(small_log)
    assert sorted(got.topics) == sorted(ref.topics)
    for name, topic in ref.topics.items():
        assert np.array_equal(got.topic(name).log_time_ns, topic.log_time_ns), name
    assert np.array_equal(got.topic("/twip/state")["pitch_rad"], ref.topic("/twip/state")["pitch_rad"])


def test_a_flip_in_a_chunk_names_that_chunk_and_recover_skips_it(small_log, tmp_path):
    data = small_log.read_bytes()
    chunks = chunk_ends_and_counts(data, every_channel=True)  # recover keeps every channel
    summary = make_reader(io.BytesIO(data)).get_summary()
    second = summary.chunk_indexes[1]
    b = bytearray(data)
    b[second.chunk_start_offset + second.chunk_length - 200] ^= 0x10  # inside the compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b)
    quick = run_cli("log", "info", str(bad))  # the summary only, as `mcap info`: it says it did not verify
    assert quick.returncode == 0 and "verified:          no" in quick.stdout
    line = run_cli("log", "info", "--verify", str(bad))
    assert line.returncode == 2 and "Traceback" not in line.stderr and "DAMAGED" in line.stdout
    assert f"bytes {second.chunk_start_offset}-" in line.stderr and "chunk 2" in line.stderr
    assert len(line.stderr.strip().splitlines()) == 1
    rec = recover_log(bad, tmp_path / "rec.mcap")
    assert rec.messages == sum(n for _, n in chunks) - chunks[1][1]
    assert [d.start for d in rec.damage] == [second.chunk_start_offset]
    with open(tmp_path / "rec.mcap", "rb") as f:  # the output is valid and holds no altered data
        reader = make_reader(f, validate_crcs=True)
        assert sum(1 for _ in reader.iter_messages()) == rec.messages
    r = run_cli("log", "recover", str(bad), "-o", str(tmp_path / "rec2.mcap"))
    assert r.returncode == 2 and "chunk 2" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_flip_in_the_experiment_text_keeps_the_log_readable(small_log, tmp_path):
    data = small_log.read_bytes()
    at = data.index(b"paper_sim")  # inside the twiplab.experiment metadata record
    b = bytearray(data)
    b[at] ^= 0x01
    bad = tmp_path / "meta.mcap"
    bad.write_bytes(b)
    log = read_log(bad)
    assert total_messages(bad) == sum(n for _, n in chunk_ends_and_counts(data))
    assert "data section CRC" in (log.what_is_wrong() or "")


# -- crafted files ------------------------------------------------------------------------------------------

MAGIC = b"\x89MCAP0\r\n"


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _header() -> bytes:
    return _record(0x01, struct.pack("<I", 0) + struct.pack("<I", 4) + b"evil")


def _chunk(records: bytes, *, usize: int | None = None, crc: int | None = None) -> bytes:
    comp = b""
    size = len(records) if usize is None else usize
    body = struct.pack("<QQQI", 0, 0, size, zlib.crc32(records) if crc is None else crc)
    body += struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(records)) + records
    return _record(0x06, body)


def _s(text: str) -> bytes:
    return struct.pack("<I", len(text)) + text.encode()


def _b(blob: bytes) -> bytes:
    return struct.pack("<I", len(blob)) + blob


def _with_summary(data: bytes, summary: bytes) -> bytes:
    """``data`` (magic and data records) closed by a DataEnd, ``summary`` and a footer."""
    data += _record(0x0F, struct.pack("<I", 0))
    start = len(data)
    footer = _record(0x02, struct.pack("<QQI", start, 0, 0))
    return data + summary + footer + MAGIC


def crafted(tmp: Path) -> dict[str, Path]:
    rng = np.random.default_rng(3)
    # A schema named like twiplab's PlantState whose descriptor is junk, and a message that fits neither
    schema = _record(
        0x03, struct.pack("<H", 1) + _s("twiplab.PlantState") + _s("protobuf") + _b(b"\x0a\x04junk")
    )
    channel = _record(
        0x04, struct.pack("<HH", 1, 1) + _s("/twip/state") + _s("protobuf") + struct.pack("<I", 0)
    )
    message = _record(0x05, struct.pack("<HIQQ", 1, 0, 0, 0) + b"\x09" + b"\x00" * 8)
    statistics = _record(
        0x0B, struct.pack("<QHIIIIQQ", 2**63, 1, 1, 0, 0, 2**31, 0, 2**63) + struct.pack("<I", 0)
    )
    files = {
        "huge_record_length": MAGIC + _header() + struct.pack("<BQ", 0x06, 2**63) + b"\x00" * 64,
        "schema_that_lies": MAGIC + _header() + _chunk(schema + channel + message * 50),
        "absurd_uncompressed_size": MAGIC + _header() + _chunk(message, usize=2**60),
        "absurd_message_count": _with_summary(MAGIC + _header(), statistics),
        "magic_and_random_bytes": MAGIC + rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes(),
        "only_magic": MAGIC,
    }
    out = {}
    for name, blob in files.items():
        p = tmp / f"{name}.mcap"
        p.write_bytes(blob)
        out[name] = p
    return out


def test_crafted_files_give_one_line_never_a_traceback(tmp_path):
    for name, path in crafted(tmp_path).items():
        with pytest.raises(LogFormatError) as err:
            read_log(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value), name
        for args in (
            ("log", "info", str(path)),
            ("export", str(path), "--csv", str(tmp_path / f"{name}.csv")),
        ):
            r = run_cli(*args, timeout=60)
            lines = [line for line in r.stderr.splitlines() if line.strip()]
            assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1, (
                name,
                args,
                r.stderr,
            )
            assert str(path) in lines[0], (name, lines)


def test_a_file_that_cannot_be_read_is_one_line(tmp_path):
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)  # a reader that opened it would wait for a writer for ever
    with pytest.raises(LogFormatError, match="not a regular file"):
        read_log(fifo)
    with pytest.raises(LogFormatError, match="is a directory"):
        read_log(tmp_path)
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "absent.mcap")
    if os.geteuid() == 0:
        pytest.skip("root may read any file, so permission cannot be denied here")
    locked = tmp_path / "locked.mcap"
    locked.write_bytes(MAGIC)
    locked.chmod(0)
    with pytest.raises(LogFormatError, match="permission denied"):
        read_log(locked)
