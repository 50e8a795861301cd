"""The definition drives everything: generated files in sync, hash and CRC_EXTRA as documented."""

from __future__ import annotations

import hashlib
import re
import tomllib
from pathlib import Path

import pytest
from crccheck.crc import Crc32

from twiplab import protocol
from twiplab.protocol import generate
from twiplab.protocol.definition import WRITABLE, DefinitionError, load_definition

ROOT = Path(__file__).resolve().parents[1]
TOML = ROOT / "protocols" / "twip.toml"


def _raw_definition() -> dict:
    with open(TOML, "rb") as fh:
        return tomllib.load(fh)


def _attr(field: dict) -> str:
    """The wire name rule of the spec: base name + '_' + raw unit (raw unit defaults to the unit)."""
    raw_unit = field.get("raw_unit", field.get("unit", ""))
    return f"{field['name']}_{raw_unit}" if raw_unit else field["name"]


def test_generated_files_are_in_sync_with_the_definition(capsys: pytest.CaptureFixture[str]) -> None:
    assert generate.main(["--check"]) == 0, capsys.readouterr().out


def test_check_mode_reports_a_definition_edit_as_out_of_date(tmp_path: Path) -> None:
    edited = tmp_path / "twip.toml"
    text = TOML.read_text()
    assert 'name = "telemetry_seq_echo"' in text
    edited.write_text(text.replace('name = "telemetry_seq_echo"', 'name = "telemetry_echo"'))
    assert generate.main(["--check", "--definition", str(edited)]) == 1


def test_generator_writes_a_complete_tree_that_then_checks_clean(tmp_path: Path) -> None:
    assert generate.main(["--root", str(tmp_path)]) == 0
    assert generate.main(["--root", str(tmp_path), "--check"]) == 0
    for rel in (
        "twiplab/protocol/_generated.py",
        "protocols/c/twip_protocol.c",
        "protocols/c/twip_runtime.c",
        "protocols/twip.dbc",
        "protocols/README.md",
    ):
        assert (tmp_path / rel).read_text() == (ROOT / rel).read_text()


def test_protocol_hash_follows_the_documented_rule() -> None:
    raw = _raw_definition()
    proto = raw["protocol"]
    lines = [f"{proto['name']} {proto['version']}"]
    for msg in sorted(raw["message"], key=lambda m: m["id"]):
        fields = ", ".join(f"{f['type']} {_attr(f)}" for f in msg["fields"])
        lines.append(f"message {msg['id']} {msg['name']}: {fields}")
    for param in sorted(raw["param"], key=lambda p: p["id"]):
        name = f"{param['name']}_{param['unit']}" if param.get("unit") else param["name"]
        lines.append(f"param {param['id']} {name}")
    text = "\n".join(lines) + "\n"
    expected = int.from_bytes(hashlib.sha256(text.encode("ascii")).digest()[:4], "big")
    assert text == protocol.PROTOCOL_HASH_STRING
    assert expected == protocol.PROTOCOL_HASH
    readme = (ROOT / "protocols" / "README.md").read_text()
    assert f"0x{expected:08X}" in readme
    header = (ROOT / "protocols/c/twip_protocol.h").read_text()
    assert f"#define TWIP_PROTOCOL_HASH 0x{expected:08X}ul" in header


def test_crc_extra_follows_the_documented_rule() -> None:
    """CRC_EXTRA = XOR of the 4 bytes of CRC-32("Name type field ... "), computed with crccheck."""
    by_name = {info.name: info for info in protocol.MESSAGE_INFOS}
    for msg in _raw_definition()["message"]:
        layout = msg["name"] + " " + "".join(f"{f['type']} {_attr(f)} " for f in msg["fields"])
        c = Crc32.calc(layout.encode("ascii"))
        expected = (c ^ (c >> 8) ^ (c >> 16) ^ (c >> 24)) & 0xFF
        assert by_name[msg["name"]].crc_extra == expected, msg["name"]


def test_every_message_the_issue_asks_for_is_defined_with_its_fields() -> None:
    names = {info.name: info for info in protocol.MESSAGE_INFOS}
    required = {
        "DeviceInfo": {
            "protocol_hash",
            "firmware_major",
            "telemetry_rate_Hz",
            "encoder_counts_per_rev",
            "gyro_full_scale_dps",
            "accel_full_scale_g",
            "mag_full_scale_uT",
            "device_id",
            "reset_cause",
        },
        "Telemetry": {
            "time_us",
            "encoder_left",
            "encoder_right",
            "gyro_x",
            "gyro_y",
            "gyro_z",
            "accel_x",
            "accel_z",
            "mag_x",
            "mag_z",
            "applied_duty_left_bp",
            "applied_duty_right_bp",
            "battery_voltage_mV",
            "status_flags",
            "last_command_seq",
        },
        "Command": {"duty_left_bp", "duty_right_bp", "mode", "telemetry_seq_echo"},
        "Heartbeat": {"uptime_ms"},
        "Event": {"code", "detail"},
        "DeviceControl": {"sigma", "u_Nm"},
        "ParamGet": {"param_id"},
        "ParamSet": {"param_id", "value"},
        "ParamValue": {"param_id", "value", "status"},
        "HostHello": {"protocol_hash"},
    }
    for name, fields in required.items():
        assert fields <= set(names[name].message_class._fields), name
    types = {f.name: f.type for f in names["Telemetry"].fields}
    assert types["encoder_left"] == types["encoder_right"] == "i32"
    assert {types[f"{s}_{a}"] for s in ("gyro", "accel", "mag") for a in "xyz"} == {"i16"}
    assert {f.type for f in names["Command"].fields if f.name.startswith("duty")} == {"i16"}
    assert {
        protocol.EventCode.WATCHDOG_TRIP,
        protocol.EventCode.TILT_LIMIT,
        protocol.EventCode.LOW_BATTERY,
        protocol.EventCode.RESET,
    } <= set(protocol.EventCode)
    assert {"DISARMED", "ARMED", "ESTOP"} <= set(protocol.Mode.__members__)
    watchdog = next(p for p in protocol.PARAMS if p.name == "watchdog_timeout_ms")
    assert watchdog.default == 100.0


def test_every_field_has_unit_scale_and_meaning_and_fits_its_limits() -> None:
    d = load_definition()
    assert d.max_frame_len < 254  # one COBS block, as the spec states
    for m in d.messages:
        assert m.payload_len <= d.max_payload_len
        assert m.direction in ("device_to_host", "host_to_device")
        for f in m.fields:
            assert f.doc and f.scale > 0
            assert re.fullmatch(r"[a-z][a-z0-9_]*(_[A-Za-z][A-Za-z0-9]*)?", f.name)
        for part in m.can_parts:
            assert 0 <= part.can_id <= 0x7FF and 1 <= part.length <= 7


def test_frozen_handshake_messages_cannot_be_edited(tmp_path: Path) -> None:
    text = TOML.read_text()
    edited = tmp_path / "twip.toml"
    needle = '{ name = "firmware_patch", type = "u8", doc = "firmware version, patch" },'
    assert needle in text
    edited.write_text(text.replace(needle, needle.replace('"u8"', '"u16"')))
    with pytest.raises(DefinitionError, match="Frozen"):
        load_definition(edited)


@pytest.mark.parametrize(
    ("old", "new", "complaint"),
    [
        (
            'type = "u32", unit = "us", doc = "device time of the IMU',
            'type = "u64", unit = "us", doc = "x',
            "type",
        ),
        ("id = 0x11\n", "id = 0x10\n", "duplicate"),
        ("can_id = 0x110\n", "can_id = 0x105\n", "CAN id"),
        ("max_payload_len = 64", "max_payload_len = 40", "payload"),
        ('enum = "ParamStatus"', 'enum = "NoSuchEnum"', "enum"),
        ('value = 1, severity = "info"', 'value = 1, severity = "fatal"', "severity of RESET"),
        ('value = 1, severity = "info", doc', "value = 1, doc", "every value a severity"),
    ],
)
def test_inconsistent_definitions_are_refused(tmp_path: Path, old: str, new: str, complaint: str) -> None:
    text = TOML.read_text()
    assert old in text
    edited = tmp_path / "twip.toml"
    edited.write_text(text.replace(old, new, 1))
    with pytest.raises(DefinitionError, match=complaint):
        load_definition(edited)


def test_readme_has_a_layout_table_for_every_message() -> None:
    readme = (ROOT / "protocols" / "README.md").read_text()
    for info in protocol.MESSAGE_INFOS:
        section = readme.split(f"#### {info.name}\n", 1)[1].split("####", 1)[0]
        for f in info.fields:
            assert f"| {f.offset} | {f.type} | `{f.name}` |" in section, (info.name, f.name)
        for part in info.can_parts:
            assert f"| 0x{part.can_id:03X} | {part.length + 1} |" in section


def test_event_severities_come_from_the_definition() -> None:
    """Every EventCode has the severity twip.toml gives it; the generated table is what the host uses."""
    (codes,) = (e for e in _raw_definition()["enum"] if e["name"] == "EventCode")
    expected = {v["value"]: v["severity"] for v in codes["values"]}
    assert dict(protocol.EVENT_CODE_SEVERITY) == expected
    assert set(protocol.EVENT_CODE_SEVERITY) == set(protocol.EventCode)
    assert protocol.EVENT_CODE_SEVERITY[protocol.EventCode.WATCHDOG_TRIP] == "error"
    assert protocol.EVENT_CODE_SEVERITY[protocol.EventCode.ARM_REFUSED] == "warning"


def test_the_spec_quotes_the_mismatch_line_the_host_prints() -> None:
    readme = (ROOT / "protocols" / "README.md").read_text()
    zero = protocol.DeviceInfo(*([0] * len(protocol.DeviceInfo._fields)))
    line = protocol.hash_mismatch_message(zero._replace(protocol_hash=0x0BADF00D))
    assert line is not None and f"\n   {line}\n" in readme


def test_the_spec_template_refuses_an_unknown_placeholder() -> None:
    with pytest.raises(KeyError, match="no_such_value"):
        generate.spec.render(load_definition(), "a {{ no_such_value }} b")
    assert generate.spec.render(load_definition(), "v{{version}}, {{param.tilt_limit_rad.default}} rad") == (
        "v1, 0.7 rad"
    )


def test_the_c_runtime_in_protocols_is_the_generator_s_copy() -> None:
    runtime = ROOT / "twiplab" / "protocol" / "generate" / "c_runtime"
    names = sorted(path.name for path in runtime.iterdir())
    assert names == ["twip_bytes.h", "twip_runtime.c", "twip_runtime.h"]
    for name in names:
        assert (ROOT / "protocols" / "c" / name).read_bytes() == (runtime / name).read_bytes()


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    text = TOML.read_text()
    assert old in text
    edited = tmp_path / "twip.toml"
    edited.write_text(text.replace(old, new, 1))
    return edited


TILT_PARAM = 'name = "tilt_limit"\nunit = "rad"\ndefault = 0.7\nmin = 0.1\nmax = 1.5\nwritable = "disarmed"\n'


@pytest.mark.parametrize(
    "policy",
    [
        'name = "tilt_limit"\nunit = "rad"\ndefault = 0.5\nmin = 0.2\nmax = 1.2\nwritable = "always"\n',
        'name = "tilt_limit"\nunit = "rad"\ndefault = 0.7\nallowed = [0.35, 0.7]\nwritable = "never"\n',
    ],
)
def test_a_parameter_s_domain_and_writability_stay_out_of_the_hash(tmp_path: Path, policy: str) -> None:
    """The replay recordings and deployed boards depend on the hash: a device may tighten a parameter's
    range or when it may be written without becoming incompatible; the generated tables still follow."""
    edited = load_definition(_edited(tmp_path, TILT_PARAM, policy))
    assert edited.protocol_hash == load_definition().protocol_hash == protocol.PROTOCOL_HASH
    tilt = next(p for p in edited.params if p.name == "tilt_limit_rad")
    c_source = generate.c_codec.render_source(edited)
    row = next(line for line in c_source.splitlines() if line.startswith("    {TWIP_PARAM_TILT_LIMIT_RAD,"))
    assert f"TWIP_PARAM_WRITABLE_{tilt.writable.upper()}" in row
    renamed = load_definition(_edited(tmp_path, 'name = "tilt_limit"\n', 'name = "tilt_cutoff"\n'))
    assert renamed.protocol_hash != protocol.PROTOCOL_HASH  # the id and name are the interface


def _tilt(**keys: object) -> str:
    """The tilt_limit parameter's TOML with these keys (None drops a key)."""
    base: dict[str, object] = {"default": "0.7", "min": "0.1", "max": "1.5", "writable": '"disarmed"'}
    base.update(keys)
    return 'name = "tilt_limit"\nunit = "rad"\n' + "".join(
        f"{k} = {v}\n" for k, v in base.items() if v is not None
    )


@pytest.mark.parametrize(
    ("new", "complaint"),
    [
        (_tilt(min=None, max=None), "needs a domain"),
        (_tilt(max="nan"), "finite"),
        (_tilt(default="2.0"), "default"),
        (_tilt(writable='"armed"'), "writable"),
        (_tilt(writable=None), "writable"),
        (_tilt(integer="true"), "whole"),
        (_tilt(max="1.0", allowed="[0.7, 1.2]"), "outside min..max"),
    ],
)
def test_a_parameter_without_a_sound_domain_is_refused(tmp_path: Path, new: str, complaint: str) -> None:
    with pytest.raises(DefinitionError, match=f"param 4: .*{complaint}"):
        load_definition(_edited(tmp_path, TILT_PARAM, new))


def test_the_c_writable_codes_are_the_definition_s() -> None:
    runtime = (ROOT / "protocols" / "c" / "twip_runtime.h").read_text()
    codes = dict(re.findall(r"#define TWIP_PARAM_WRITABLE_([A-Z]+) (\d+)u", runtime))
    assert codes == {name.upper(): str(i) for i, name in enumerate(WRITABLE)}


def _spec_section(number: int) -> str:
    readme = (ROOT / "protocols" / "README.md").read_text()
    return readme.split(f"\n## {number}. ", 1)[1].split("\n## ", 1)[0]


def _numbered_items(section: str) -> dict[int, str]:
    items = re.split(r"\n(?=\d+\. )", "\n" + section)
    return {int(m.group(1)): m.group(2) for item in items if (m := re.match(r"(\d+)\. (.*)", item, re.S))}


def test_the_checklist_ticks_off_every_device_rule_and_names_only_real_ones() -> None:
    """Section 14 states each device rule once; the checklist (section 17) names every one of them."""
    rules = _numbered_items(_spec_section(14))
    checklist = _numbered_items(_spec_section(17))
    assert sorted(rules) == list(range(1, len(rules) + 1)) and len(rules) >= 12
    assert sorted(checklist) == list(range(1, len(checklist) + 1))
    cited: set[int] = set()
    for text in checklist.values():
        refs = re.findall(r"\((\d+(?:, \d+)*)(?:, section \d+)?\)\.?$", " ".join(text.split()))
        cited |= {int(n) for ref in refs for n in ref.split(",") if n.strip()}
    assert cited == set(rules)
    device_rules = " ".join(" ".join(rules.values()).split())
    for flag in protocol.StatusFlags:  # every status bit the host reads has its rule
        assert flag.name in device_rules, flag.name
    for name in ("WATCHDOG_TRIP", "TILT_LIMIT", "LOW_BATTERY", "ESTOP", "ARM_REFUSED", "ARMED", "DISARMED"):
        assert f"Event {name}" in device_rules, name
