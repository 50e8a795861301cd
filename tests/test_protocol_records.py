"""Log schemas of the wire messages, built from the same definition."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from twiplab import protocol
from twiplab.log.schema import RecordCodec, RecordSpec, message_class_from_schema, schema_bytes
from twiplab.log.wire_records import log_record_specs, to_log_values

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "protocols/vectors/vectors.json").read_text())
CLASSES = {info.name: info.message_class for info in protocol.MESSAGE_INFOS}
SPECS = {spec.name: spec for spec in log_record_specs()}


def test_one_spec_per_message_on_its_wire_topic() -> None:
    assert len(SPECS) == len(protocol.MESSAGE_INFOS)
    topics = {spec.topic for spec in SPECS.values()}
    assert len(topics) == len(SPECS)
    assert SPECS["Telemetry"].topic == "/wire/telemetry"
    assert SPECS["DeviceInfo"].topic == "/wire/device_info"
    assert SPECS["ParamValue"].topic == "/wire/param_value"
    for info in protocol.MESSAGE_INFOS:
        spec = SPECS[info.name]
        assert isinstance(spec, RecordSpec)
        assert spec.field_names == info.message_class._fields
        assert [f.type for f in spec.fields] == [f.type for f in info.fields]


def test_fields_carry_raw_unit_and_the_scale_in_their_doc() -> None:
    fields = {f.name: f for f in SPECS["Telemetry"].fields}
    battery = fields["battery_voltage_mV"]
    assert battery.unit == "mV" and battery.type == "u16"
    assert "battery_voltage_V" in battery.doc and "0.001" in battery.doc
    assert fields["time_us"].unit == "us"
    assert "StatusFlags" in fields["status_flags"].doc


@pytest.mark.parametrize("vector", VECTORS["messages"], ids=lambda v: v["name"])
def test_records_round_trip_raw_values(vector: dict) -> None:
    message = CLASSES[vector["message"]](**vector["values"])
    spec = SPECS[vector["message"]]
    codec = RecordCodec(spec)
    values = to_log_values(message)
    assert list(values) == [vector["values"][name] for name in spec.field_names]
    data = codec.encode(values)
    assert codec.decode(data) == vector["values"]
    # and the protobuf runtime, from the schema stored in MCAP, reads the same values
    parsed = message_class_from_schema(spec.full_name, schema_bytes(spec)).FromString(data)
    for name in spec.field_names:
        assert getattr(parsed, name) == vector["values"][name]
