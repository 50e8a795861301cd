"""Logs are real MCAP files: the mcap library, protobuf and the Rerun CLI read them; fields are typed."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from tests.conftest import EXPERIMENTS
from twiplab.config import load_experiment
from twiplab.log import LogWriter, read_log
from twiplab.log.records import CONTROLLER_STATE, CORE_RECORDS, EVENT, PLANT_STATE
from twiplab.log.schema import (
    FieldSpec,
    RecordCodec,
    RecordSpec,
    file_descriptor_proto,
    message_class_from_schema,
)
from twiplab.log.sim_log import write_sim_log
from twiplab.log.wire_records import log_record_specs
from twiplab.sim import simulate


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    exp = load_experiment(EXPERIMENTS / "paper_sim.yaml")
    result = simulate(exp)
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_sim_log(result, exp, path)
    return path, result


def test_mcap_library_reads_every_message_with_its_protobuf_schema(sim_log):
    path, result = sim_log
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        twip = [cid for cid, ch in summary.channels.items() if ch.topic.startswith("/twip/")]
        assert sum(counts[cid] for cid in twip) == 4 * len(result.t)
        seen: dict[str, list] = {}
        for schema, channel, message in reader.iter_messages(topics=["/twip/state"]):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            cls = message_class_from_schema(schema.name, schema.data)
            seen.setdefault(channel.topic, []).append((message.log_time, cls.FromString(message.data)))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        state = seen["/twip/state"]
        assert len(state) == len(result.t)
        # log_time is wall-clock ns since the Unix epoch: the stated epoch of t = 0, plus experiment time
        epoch = int(meta["twiplab.clock"]["log_time_epoch_ns"])
        assert abs(epoch - int(meta["twiplab.run"]["start_unix_ns"])) < 60e9
        t0, first = state[0]
        assert t0 == epoch and first.pitch_rad == pytest.approx(0.4363) and first.t_s == 0.0
        t_last, last = state[-1]
        assert t_last == epoch + round(result.t[-1] * 1e9) and last.t_s == result.t[-1]
        assert last.wheel_angle_rad == pytest.approx(result.x[-1, 0])
        chunks = list(summary.chunk_indexes)
        assert all(c.compression == "zstd" for c in chunks)
        assert max(c.message_end_time - c.message_start_time for c in chunks) <= 500_000_000


def test_metadata_carries_the_experiment_and_summary(sim_log):
    path, result = sim_log
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    exp = meta["twiplab.experiment"]
    assert "tau_W" in exp["yaml"]
    resolved = json.loads(exp["resolved"])
    assert resolved["controller"]["delta"] == [6.9, 2.2, 13.7]
    assert resolved["plant"]["params"]["M_B"] == 1.008
    assert json.loads(meta["twiplab.summary"]["json"])["samples"] == len(result.t)
    assert meta["twiplab.run"]["kind"] == "sim"


def test_rerun_mcap_check_reports_no_issue(sim_log, rerun_cli):
    path, _ = sim_log
    r = subprocess.run([rerun_cli, "mcap", "check", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    table = [line for line in r.stdout.splitlines() if line.startswith(("ok", "warn", "error", "fail"))]
    topics = {line.split()[-2] for line in table}
    assert {"/twip/state", "/twip/control", "/twip/actuator", "/twip/disturbance", "/tf"} <= topics, r.stdout
    assert all(line.startswith("ok") for line in table), r.stdout


def test_reader_returns_what_was_simulated(sim_log):
    path, result = sim_log
    log = read_log(path)
    assert log.complete and log.problem is None
    np.testing.assert_array_equal(log.topic("/twip/state")["pitch_rad"], result.x[:, 2])
    np.testing.assert_array_equal(log.topic("/twip/control")["sigma"], result.control["sigma"])
    np.testing.assert_array_equal(log.topic("/twip/control")["u_applied_Nm"], result.u_applied)


def test_truncated_log_is_read_up_to_its_last_complete_chunk(sim_log, tmp_path):
    path, result = sim_log
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut)
    assert not log.complete and "byte" in (log.problem or "")
    n = len(log.topic("/twip/state"))
    assert 0 < n < len(result.t)
    np.testing.assert_array_equal(log.topic("/twip/state")["pitch_rad"], result.x[:n, 2])


_values = {
    "f64": st.floats(allow_nan=False, width=64),
    "f32": st.floats(allow_nan=False, width=32),
    "i32": st.integers(-(2**31), 2**31 - 1),
    "u32": st.integers(0, 2**32 - 1),
    "u8": st.integers(0, 255),
    "i16": st.integers(-(2**15), 2**15 - 1),
    "bool": st.booleans(),
    "u64": st.integers(0, 2**64 - 1),
    "i64": st.integers(-(2**63), 2**63 - 1),
}


@st.composite
def spec_and_values(draw):
    types = draw(st.lists(st.sampled_from(sorted(_values)), min_size=1, max_size=20))
    spec = RecordSpec("Probe", "/probe", tuple(FieldSpec(f"f{i}", t) for i, t in enumerate(types)))
    return spec, [draw(_values[t]) for t in types]


@given(spec_and_values())
def test_fast_encoder_is_valid_protobuf(sv):
    """The struct-based encoder's bytes parse with the protobuf runtime to the same values."""
    spec, values = sv
    codec = RecordCodec(spec)
    assert codec.fixed_layout
    msg = codec.message_class.FromString(codec.encode(values))
    for f, v in zip(spec.fields, values, strict=True):
        assert getattr(msg, f.name) == v
    assert codec.decode(codec.encode(values)) == dict(zip(spec.field_names, values, strict=True))
    cols = codec.decode_columns(codec.encode_columns([[v] for v in values]))
    assert cols is not None and [cols[n][0] for n in spec.field_names] == values


def test_every_record_field_has_a_unit_or_meaning():
    for spec in CORE_RECORDS:
        for f in spec.fields:
            assert f.doc, f"{spec.name}.{f.name} has no description"


def test_variable_length_records_round_trip(tmp_path):
    path = tmp_path / "e.mcap"
    with LogWriter(path) as log:
        log.write(EVENT, 5, (0.0, "warning", "tilt_limit", "θ beyond 0.6 rad"))
        log.write(PLANT_STATE, 5, (0.0, 1.0, 2.0, 3.0, 4.0, 0.06, True))
        log.write(CONTROLLER_STATE, 6, (0.0, 1, *([0.5] * 16)))
    log = read_log(path)
    assert list(log.topic("/twip/event")["code"]) == ["tilt_limit"]
    assert bool(log.topic("/twip/state")["is_estimate"][0]) is True


def test_a_schema_whose_comments_changed_still_decodes_as_twiplab_records(tmp_path):
    """Logs written before a field's documentation changed keep their bulk decoding and their standing."""
    fdp = file_descriptor_proto(PLANT_STATE)
    fdp.source_code_info.location[0].leading_comments = " an older wording of the first field"
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(fdp)
    codec = RecordCodec(PLANT_STATE)
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(PLANT_STATE.full_name, "protobuf", fds.SerializeToString())
        cid = w.register_channel(PLANT_STATE.topic, "protobuf", sid)
        for k in range(10):
            w.add_message(
                cid, k * 1000, codec.encode((k * 1e-6, 0.0, 0.0, 0.1 * k, 0.0, 0.0, True)), k * 1000
            )
        w.finish()
    log = read_log(path)
    assert log.what_is_wrong() is None  # not "channels twiplab does not know"
    state = log.topic("/twip/state")
    np.testing.assert_array_equal(state["pitch_rad"], 0.1 * np.arange(10))
    assert state["is_estimate"].dtype == np.bool_  # the record's own types, not the generic decoder's


def test_enum_and_flag_names_are_in_the_wire_schema_comments():
    specs = {s.name: s for s in log_record_specs()}
    fdp = file_descriptor_proto(specs["Telemetry"])
    comments = [loc.leading_comments for loc in fdp.source_code_info.location]
    assert any("bit 0x0001 ARMED" in c for c in comments)  # status_flags: the bit names
    assert any("0 DISARMED" in c and "1 ARMED" in c for c in comments)  # device_mode: the values
    reset = specs["DeviceInfo"].field("reset_cause").doc
    assert "POWER_ON" in reset and "BROWNOUT" in reset
