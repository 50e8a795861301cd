"""Enums of the log schemas are real protobuf enums, so viewers show names; logs written before stay readable.

Expected names come from the protocol's own enum classes (``twiplab.protocol``) and from
``CONTROLLER_CODES``; decoding is checked with the protobuf runtime and the ``mcap`` library's reader,
independent of twiplab's reader.
"""

from __future__ import annotations

import csv
import io
import struct
from enum import IntFlag

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from tests.conftest import ROOT, run_cli
from twiplab import protocol
from twiplab.log import read_log
from twiplab.log.catalog import all_specs, spec_for_topic
from twiplab.log.records import CONTROLLER_CODES, CONTROLLER_STATE
from twiplab.log.schema import EnumSpec, FieldSpec, RecordCodec, RecordSpec, schema_bytes
from twiplab.log.writer import LogWriter

REPLAY_LOG = ROOT / "replay" / "sil_nominal.mcap"
_FDP = descriptor_pb2.FieldDescriptorProto


def _protocol_enum_fields() -> list[tuple[str, str, type]]:
    """(message, field, enum class) of every field the protocol declares an enum or flag set."""
    return [
        (info.name, f.name, getattr(protocol, f.enum))
        for info in protocol.MESSAGE_INFOS
        for f in info.fields
        if f.enum
    ]


def _descriptor(spec: RecordSpec):
    pool = descriptor_pool.DescriptorPool()
    for fdp in descriptor_pb2.FileDescriptorSet.FromString(schema_bytes(spec)).file:
        pool.Add(fdp)
    return pool.FindMessageTypeByName(spec.full_name)


def test_protocol_enums_are_protobuf_enums_and_flags_stay_fixed_width():
    for message, name, cls in _protocol_enum_fields():
        spec = spec_for_topic(
            f"/wire/{next(i for i in protocol.MESSAGE_INFOS if i.name == message).snake_name}"
        )
        fd = _descriptor(spec).fields_by_name[name]
        if issubclass(cls, IntFlag):  # a set of bits is not one enum value: the bit names are in the comment
            assert fd.type == _FDP.TYPE_FIXED32, (message, name)
            continue
        assert fd.type == _FDP.TYPE_ENUM, (message, name)
        names = {v.number: v.name for v in fd.enum_type.values}
        assert {int(m): m.name for m in cls}.items() <= names.items(), (message, name)
        assert fd.enum_type.values[0].number == 0  # proto3: the first value is zero
        assert fd.enum_type.full_name == f"{spec.full_name}.{cls.__name__}"  # scoped in its message


def test_the_controller_field_is_an_enum_with_the_configuration_names():
    fd = _descriptor(CONTROLLER_STATE).fields_by_name["controller"]
    assert fd.type == _FDP.TYPE_ENUM
    assert {v.name.lower(): v.number for v in fd.enum_type.values} == CONTROLLER_CODES


def test_every_schema_loads_into_one_pool_as_a_viewer_loads_them():
    """A viewer may load every channel's schema into one pool: no two may define a symbol differently
    (two channels of one record, e.g. /twip/state and /sim/truth, differ only in their comments)."""
    pool = descriptor_pool.DescriptorPool()
    seen: dict[str, bytes] = {}
    for spec in all_specs():
        for fdp in descriptor_pb2.FileDescriptorSet.FromString(schema_bytes(spec)).file:
            fdp.ClearField("source_code_info")
            if fdp.name in seen:
                assert seen[fdp.name] == fdp.SerializeToString(), fdp.name
                continue
            seen[fdp.name] = fdp.SerializeToString()
            pool.Add(fdp)
    for spec in all_specs():
        message_factory.GetMessageClass(pool.FindMessageTypeByName(spec.full_name))


@pytest.mark.parametrize("spec", [s for s in all_specs() if s.enums], ids=lambda s: s.name)
def test_records_with_enums_keep_the_fixed_layout(spec):
    codec = RecordCodec(spec)
    assert codec.fixed_layout
    values = [0 if f.type not in ("f64", "f32") else 0.5 for f in spec.fields]
    sizes = set()
    for k in range(128):
        row = [k if f.enum is not None else v for f, v in zip(spec.fields, values, strict=True)]
        data = codec.encode(row)
        sizes.add(len(data))
        msg = codec.message_class.FromString(data)
        assert [getattr(msg, f.name) for f in spec.fields if f.enum] == [k] * len(spec.enums)
    assert sizes == {codec.numpy_dtype.itemsize}


def test_an_enum_value_beyond_one_byte_is_logged_as_it_is(tmp_path):
    """A device may send a value the enum does not declare (proto3 enums are open): nothing is lost."""
    spec = spec_for_topic("/wire/telemetry")
    codec = RecordCodec(spec)
    at = spec.field_names.index("device_mode")
    cols = [np.zeros(5, dtype=np.int64) for _ in spec.fields]
    cols[spec.field_names.index("time_us")] = np.arange(5)
    cols[at] = np.array([1, 200, 3, 128, 255])
    payloads = codec.encode_columns(cols)
    runtime = [codec.message_class.FromString(p).device_mode for p in payloads]
    assert runtime == [1, 200, 3, 128, 255]
    assert [codec.decode(p)["device_mode"] for p in payloads] == runtime
    row = [0] * len(spec.fields)
    row[at] = 200
    assert codec.message_class.FromString(codec.encode(row)).device_mode == 200
    for bad in (-1, 256):
        row[at] = bad
        with pytest.raises(ValueError, match=f"Telemetry.device_mode: {bad} is not a u8 value"):
            codec.encode(row)
    path = tmp_path / "odd.mcap"
    with LogWriter(path, epoch_ns=0) as log:
        for k, mode in enumerate([1, 200, 3, 128, 255]):
            row = [0] * len(spec.fields)
            row[0], row[at] = k, mode
            log.write(spec, k * 1_000_000, row)
    assert read_log(path).topic("/wire/telemetry")["device_mode"].tolist() == [1, 200, 3, 128, 255]
    r = run_cli("log", "cat", str(path), "/wire/telemetry", "--fields", "device_mode", "--format", "csv")
    assert r.returncode == 0, r.stderr
    modes = [row[1] for row in list(csv.reader(io.StringIO(r.stdout)))[1:]]
    assert modes == ["ARMED", "200", "ONBOARD", "128", "255"]


def test_an_enum_needs_zero_and_values_of_one_byte():
    with pytest.raises(ValueError, match="needs a value 0"):
        EnumSpec("E", (("A", 1),))
    with pytest.raises(ValueError, match=r"outside 0\.\.127"):
        EnumSpec("E", (("A", 0), ("B", 128)))
    with pytest.raises(ValueError, match="an enum must be one of"):
        FieldSpec("x", "f64", enum=EnumSpec("E", (("A", 0),)))


def test_a_sim_log_names_its_controller_through_the_mcap_library(tmp_path):
    path = tmp_path / "sim.mcap"
    sim = ROOT / "experiments" / "paper_sim.yaml"
    r = run_cli("sim", str(sim), "--set", "simulation.duration_s=0.2", "-o", str(path), "--view", "off")
    assert r.returncode == 0, r.stderr
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        schema, _ch, m = next(reader.iter_messages(topics=["/twip/control"]))
        pool = descriptor_pool.DescriptorPool()
        for fdp in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(fdp)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        msg = cls.FromString(m.data)
    assert (
        cls.DESCRIPTOR.fields_by_name["controller"].enum_type.values_by_number[msg.controller].name == "SMC"
    )
    out = run_cli("log", "cat", str(path), "/twip/control", "--fields", "controller", "--format", "jsonl")
    assert out.returncode == 0 and '"controller": "SMC"' in out.stdout.splitlines()[0]


def test_logs_written_before_enums_decode_in_bulk_and_name_their_values(tmp_path):
    """The replay recordings hold the older layout (enum fields as fixed32): read in bulk, names shown."""
    with open(REPLAY_LOG, "rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    old = descriptor_pb2.FileDescriptorSet.FromString(schemas["twiplab.wire.Telemetry"].data)
    field = next(f for f in old.file[0].message_type[0].field if f.name == "device_mode")
    assert field.type == _FDP.TYPE_FIXED32  # the recording's own schema: the older layout
    log = read_log(REPLAY_LOG)
    assert log.what_is_wrong() is None  # its records are twiplab's, not "channels twiplab does not know"
    modes = log.topic("/wire/telemetry")["device_mode"]
    assert modes.dtype == np.uint32  # the bulk decoder of the older layout, not the generic one
    r = run_cli("log", "cat", str(REPLAY_LOG), "/twip/control", "--fields", "controller", "--every", "1000")
    assert r.returncode == 0 and r.stdout.split()[2:4] == ["0.0", "SMC"]
    # and a record written today with the older layout's schema still reads the same values
    legacy = CONTROLLER_STATE.without_enums()
    path = tmp_path / "legacy.mcap"
    with LogWriter(path, epoch_ns=0) as w:
        for k in range(3):
            w.write(legacy, k * 1000, (k * 1e-6, 2, *([0.25] * 16)))
    ctl = read_log(path).topic("/twip/control")
    assert ctl["controller"].tolist() == [2, 2, 2] and ctl["controller"].dtype == np.uint32


def test_log_cat_names_a_damaged_chunk_and_prints_the_others(tmp_path):
    sim = ROOT / "experiments" / "paper_sim.yaml"
    good = tmp_path / "sim.mcap"
    r = run_cli("sim", str(sim), "--set", "simulation.duration_s=2", "-o", str(good), "--view", "off")
    assert r.returncode == 0, r.stderr
    data = good.read_bytes()
    with open(good, "rb") as f:
        summary = make_reader(f).get_summary()
    state_id = next(c.id for c in summary.channels.values() if c.topic == "/twip/state")
    holding = [c for c in summary.chunk_indexes if state_id in c.message_index_offsets]
    second = sorted(holding, key=lambda c: c.chunk_start_offset)[1]  # the topic's second chunk
    bad = tmp_path / "bad.mcap"
    b = bytearray(data)
    b[second.chunk_start_offset + second.chunk_length - 200] ^= 0x10
    bad.write_bytes(b)
    r = run_cli("log", "cat", str(bad), "/twip/state", "--fields", "pitch_rad", "--format", "csv")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert (
        f"(bytes {second.chunk_start_offset}-{second.chunk_start_offset + second.chunk_length})" in r.stderr
    )
    with open(good, "rb") as f:
        in_second = sum(
            1
            for _s, ch, m in make_reader(f).iter_messages(topics=["/twip/state"])
            if second.message_start_time <= m.log_time <= second.message_end_time
        )
    want = summary.statistics.channel_message_counts[state_id]
    assert len(r.stdout.splitlines()) - 1 == want - in_second and in_second > 0


def test_log_info_says_whether_it_verified(tmp_path):
    sim = ROOT / "experiments" / "paper_sim.yaml"
    path = tmp_path / "sim.mcap"
    assert (
        run_cli(
            "sim", str(sim), "--set", "simulation.duration_s=0.2", "-o", str(path), "--view", "off"
        ).returncode
        == 0
    )
    quick = run_cli("log", "info", str(path), "--json")
    full = run_cli("log", "info", str(path), "--json", "--verify")
    assert quick.returncode == 0 and full.returncode == 0
    assert '"verified": false' in quick.stdout and '"verified": true' in full.stdout
    text = run_cli("log", "info", "--verify", str(path)).stdout
    assert "every CRC checked" in text
    # a damaged summary is no summary: described from a scan, and the command says the file is damaged
    data = bytearray(path.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    data[summary_start + 20] ^= 0x01
    bad = tmp_path / "bad_summary.mcap"
    bad.write_bytes(data)
    r = run_cli("log", "info", str(bad))
    assert r.returncode == 2 and "a scan of every record" in r.stdout and "summary" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
