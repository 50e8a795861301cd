"""Chunks per topic: a log's chunks each hold one channel, so `twiplab log cat` of one topic reads only that
topic's chunks; the crash-loss and memory bounds hold for every topic; old logs (one stream of chunks
holding every topic, as the replay recordings are) still read exactly.

Expected values come from the ``mcap`` library's reader and the protobuf runtime (independent of twiplab's
reader), or from what was written.
"""

from __future__ import annotations

import csv
import io
import struct
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from tests.conftest import EXPERIMENTS, ROOT, Unseekable, ok, run_cli
from twiplab.log import LogWriter
from twiplab.log.records import EVENT, PLANT_STATE
from twiplab.log.schema import message_class_from_schema

REPLAY_LOG = ROOT / "replay" / "sil_nominal.mcap"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("groups")
    sim, run = d / "sim.mcap", d / "run.mcap"
    ok(run_cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=3",
                "-o", str(sim), "--view", "off"))  # fmt: skip
    ok(run_cli("run", str(EXPERIMENTS / "paper_sil.yaml"), "--set", "run.duration_s=1", "-o", str(run),
                "--view", "off"))  # fmt: skip
    return {"sim": sim, "run": run}


def _summary(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _rows(path: Path, topic: str, fields: list[str]) -> list[list[str]]:
    """CSV rows of t_s and fields as the mcap library and the protobuf runtime decode them (floats by
    value: the text is compared as numbers)."""
    out = []
    with open(path, "rb") as f:
        for schema, _ch, m in make_reader(f).iter_messages(topics=[topic]):
            msg = message_class_from_schema(schema.name, schema.data).FromString(m.data)
            out.append([msg.t_s, *(getattr(msg, name) for name in fields)])
    return out


@pytest.mark.parametrize("kind", ["sim", "run"])
def test_every_chunk_of_a_new_log_holds_one_topic(logs, kind):
    summary = _summary(logs[kind])
    chunks = summary.chunk_indexes
    assert chunks and all(len(c.message_index_offsets) == 1 for c in chunks)
    held: dict[int, int] = {}
    for c in chunks:
        (cid,) = c.message_index_offsets
        held[cid] = held.get(cid, 0) + 1
    with_messages = {cid for cid, n in summary.statistics.channel_message_counts.items() if n}
    assert set(held) == with_messages  # every channel's messages are in chunks of its own
    state = next(c.id for c in summary.channels.values() if c.topic == "/twip/state")
    assert held[state] >= 3  # (3 s of a simulation, 1 s of a run: a chunk per flush interval at most)


def test_log_cat_reads_only_the_chunks_of_its_topic(logs, tmp_path):
    """Every chunk of the other topics damaged (a byte of its compressed data flipped): `log cat` of
    /twip/state still prints all its rows and finds nothing wrong (it checks the CRC of each chunk it
    reads), while `log info --verify` names the damage."""
    path = logs["sim"]
    summary = _summary(path)
    state = next(c.id for c in summary.channels.values() if c.topic == "/twip/state")
    data = bytearray(path.read_bytes())
    others = [c for c in summary.chunk_indexes if state not in c.message_index_offsets]
    assert len(others) >= 4
    for c in others:
        data[c.chunk_start_offset + c.chunk_length - 3] ^= 0x40  # inside the compressed records
    bad = tmp_path / "others_damaged.mcap"
    bad.write_bytes(bytes(data))
    r = ok(run_cli("log", "cat", str(bad), "/twip/state", "--fields", "pitch_rad,pitch_rate_rad_s",
                    "--format", "csv"))  # fmt: skip
    assert r.stderr == ""
    rows = list(csv.reader(io.StringIO(r.stdout)))
    assert rows[0] == ["t_s", "pitch_rad", "pitch_rate_rad_s"]
    want = _rows(path, "/twip/state", ["pitch_rad", "pitch_rate_rad_s"])
    assert [[float(x) for x in row] for row in rows[1:]] == want
    v = run_cli("log", "info", "--verify", str(bad))
    assert v.returncode == 2 and "chunk" in v.stderr + v.stdout


def test_log_cat_of_an_old_log_with_every_topic_in_each_chunk(tmp_path):
    """The replay recordings were written before chunks per topic (one chunk stream of every topic)."""
    summary = _summary(REPLAY_LOG)
    assert any(len(c.message_index_offsets) > 1 for c in summary.chunk_indexes)  # the old layout
    fields = ["pitch_rad", "wheel_rate_rad_s", "pitch_rate_rad_s"]
    r = ok(run_cli("log", "cat", str(REPLAY_LOG), "/twip/state", "--fields", ",".join(fields), "--format",
                    "csv"))  # fmt: skip
    rows = list(csv.reader(io.StringIO(r.stdout)))
    assert rows[0] == ["t_s", *fields]
    want = _rows(REPLAY_LOG, "/twip/state", fields)
    assert len(want) > 1000 and [[float(x) for x in row] for row in rows[1:]] == want


def test_log_cat_names_enums_in_every_format(logs):
    want_modes = []
    with open(logs["run"], "rb") as f:
        for schema, _ch, m in make_reader(f).iter_messages(topics=["/wire/telemetry"]):
            cls = message_class_from_schema(schema.name, schema.data)
            msg = cls.FromString(m.data)
            want_modes.append(cls.DESCRIPTOR.fields_by_name["device_mode"].enum_type.values_by_number[
                msg.device_mode].name)  # fmt: skip
    assert {"DISARMED", "ARMED"} <= set(want_modes)
    args = ("log", "cat", str(logs["run"]), "/wire/telemetry", "--fields", "device_mode")
    csv_rows = list(csv.reader(io.StringIO(ok(run_cli(*args, "--format", "csv")).stdout)))[1:]
    table = ok(run_cli(*args, "--format", "table")).stdout.splitlines()[1:]
    assert [row[1] for row in csv_rows] == want_modes
    assert [line.split()[1] for line in table] == want_modes


# -- the writer's bounds, per topic -----------------------------------------------------------------------


def _on_file(data: bytes) -> dict[str, list[float]]:
    """t_s of each topic's messages the mcap library reads from a file as it is now (cut anywhere)."""
    out: dict[str, list[float]] = {}
    try:
        for schema, channel, m in make_reader(io.BufferedReader(Unseekable(data))).iter_messages(
            log_time_order=False
        ):
            if channel.topic in (PLANT_STATE.topic, EVENT.topic):
                msg = message_class_from_schema(schema.name, schema.data).FromString(m.data)
                out.setdefault(channel.topic, []).append(msg.t_s)
    except (McapError, EOFError, struct.error):
        pass
    return out


def test_every_topic_is_on_the_file_within_the_flush_interval(tmp_path):
    """A fast topic and a slow one (each in chunks of its own): at any moment, every row written more than
    flush_interval_s of log time ago is on the file for any reader, the slow topic's too."""
    path = tmp_path / "bound.mcap"
    flush_s = 0.3
    with LogWriter(path, flush_interval_s=flush_s, epoch_ns=0) as w:
        for k in range(3000):  # 3 s at 1 kHz; an event every 0.45 s
            t = k * 1e-3
            w.write(PLANT_STATE, k * 1_000_000, (t, 0.0, 0.0, 0.0, 0.0, 0.0, True))
            if k % 450 == 0:
                w.write(EVENT, k * 1_000_000, (t, "info", "test", f"event {k}"))
            if k % 89 == 0 and t > flush_s:
                on_file = _on_file(path.read_bytes())
                state = on_file.get(PLANT_STATE.topic, [])
                events = on_file.get(EVENT.topic, [])
                assert state and t - state[-1] < flush_s, (t, state[-1:])
                written_long_ago = [j * 1e-3 for j in range(0, k + 1, 450) if t - j * 1e-3 >= flush_s]
                assert events[: len(written_long_ago)] == written_long_ago, (t, events)


def test_a_topic_chunk_stays_within_max_chunk_bytes(tmp_path):
    path = tmp_path / "sizes.mcap"
    limit = 16 << 10
    with LogWriter(path, max_chunk_bytes=limit, flush_interval_s=5.0, epoch_ns=0) as w:
        for k in range(4000):
            t = k * 1e-3
            w.write(PLANT_STATE, k * 1_000_000, (t, t, 0.0, 0.0, 0.0, 0.0, True))
            if k % 10 == 0:
                w.write(EVENT, k * 1_000_000, (t, "info", "test", "x" * 40))
    summary = _summary(path)
    assert len(summary.chunk_indexes) > 8
    assert all(c.uncompressed_size <= limit for c in summary.chunk_indexes)
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages(topics=[PLANT_STATE.topic]))
    assert n == 4000
