"""Emitter: the specification ``protocols/README.md``.

The prose is the template ``spec_template.md`` beside this module; every number in it that the definition
holds is a ``{{placeholder}}`` filled from the definition, and ``{{reference_tables}}`` is replaced by
the generated tables of every message, enum and parameter.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

from ..cobs import cobs_encode
from ..crc import crc32
from ..definition import CRC_LEN, HEADER_LEN, Definition, EnumDef, ParamDef
from ..handshake import HASH_MISMATCH_FORMAT, HELLO_INTERVAL_S, HELLO_TIMEOUT_S
from .common import GENERATED_NOTE, num, short_number

PATH = Path("protocols/README.md")
TEMPLATE = Path(__file__).with_name("spec_template.md")
_PLACEHOLDER = re.compile(r"\{\{\s*([A-Za-z0-9_.]+)\s*\}\}")


def emit(d: Definition) -> dict[Path, str]:
    return {PATH: render(d)}


def render(d: Definition, template: str | None = None) -> str:
    """The spec: the template with its placeholders filled from the definition."""
    text = TEMPLATE.read_text(encoding="utf-8") if template is None else template
    values = placeholders(d)

    def fill(match: re.Match[str]) -> str:
        key = match.group(1)
        if key not in values:
            raise KeyError(f"{TEMPLATE.name}: unknown placeholder {{{{{key}}}}}")
        return values[key]

    return _PLACEHOLDER.sub(fill, text)


def placeholders(d: Definition) -> dict[str, str]:
    """Every value the template may use, as text."""
    values = {
        "generated_note": GENERATED_NOTE,
        "reference_tables": reference_tables(d),
        "version": str(d.version),
        "header_len": str(HEADER_LEN),
        "crc_len": str(CRC_LEN),
        "max_payload_len": str(d.max_payload_len),
        "max_frame_len": str(d.max_frame_len),
        "max_encoded_len": str(d.max_encoded_len),
        "max_wire_len": str(d.max_encoded_len + 1),
        "min_frame_len": str(HEADER_LEN + CRC_LEN),
        "can_kbit": str(d.can_bitrate // 1000),
        "protocol_hash": f"0x{d.protocol_hash:08X}",
        "hello_interval_ms": short_number(HELLO_INTERVAL_S * 1e3),
        "hello_timeout_s": short_number(HELLO_TIMEOUT_S),
        "hash_mismatch_example": HASH_MISMATCH_FORMAT.format(host=d.protocol_hash, device=0x0BADF00D),
    }
    for p in d.params:
        values[f"param.{p.name}.id"] = str(p.id)
        values[f"param.{p.name}.default"] = short_number(p.default)
        values[f"param.{p.name}.min"] = short_number(p.minimum)
        values[f"param.{p.name}.max"] = short_number(p.maximum)
    for e in d.enums:
        for v in e.values:
            values[f"enum.{e.name}.{v.name}"] = f"0x{v.value:04X}" if e.kind == "flags" else str(v.value)
    for m in d.messages:
        values[f"message.{m.name}.id"] = f"0x{m.id:02X}"
        values[f"message.{m.name}.can_id"] = f"0x{m.can_id:03X}"
        values[f"message.{m.name}.payload_len"] = str(m.payload_len)
    return values


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def _enum_table(e: EnumDef) -> str:
    rows = [f"**{e.name}** ({e.kind}) - {_md(e.doc)}\n\n"]
    if e.has_severity:
        rows.append("| Value | Name | Severity | Meaning |\n|---|---|---|---|\n")
    else:
        rows.append("| Value | Name | Meaning |\n|---|---|---|\n")
    for v in e.values:
        literal = f"0x{v.value:04X}" if e.kind == "flags" else str(v.value)
        severity = f" {v.severity} |" if e.has_severity else ""
        rows.append(f"| {literal} | `{v.name}` |{severity} {_md(v.doc)} |\n")
    return "".join(rows) + "\n"


def _param_row(p: ParamDef) -> str:
    if p.allowed:
        rng = ", ".join(short_number(a) for a in p.allowed)
    else:
        rng = f"{short_number(p.minimum)} .. {short_number(p.maximum)}"
    kind = "integer" if p.integer else "real"
    return (
        f"| {p.id} | `{p.name}` | {p.unit} | {short_number(p.default)} | {rng} | {kind} | {p.writable} "
        f"| {_md(p.doc)} |\n"
    )


def reference_tables(d: Definition) -> str:
    """Section 13 of the spec: constants, hash string, every message, enum and parameter."""
    out: list[str] = []
    w = out.append
    w("### Constants\n\n| Name | Value |\n|---|---|\n")
    w(f"| protocol version byte | {d.version} |\n")
    w(f"| PROTOCOL_HASH | `0x{d.protocol_hash:08X}` |\n")
    w(f"| header | {HEADER_LEN} bytes (version, message id, sequence) |\n")
    w(f"| CRC | {CRC_LEN} bytes, CRC-32/ISO-HDLC, little-endian |\n")
    w(f"| maximum payload | {d.max_payload_len} bytes |\n")
    w(f"| maximum frame before COBS | {d.max_frame_len} bytes |\n")
    w(f"| maximum frame after COBS | {d.max_encoded_len} bytes + one 0x00 delimiter |\n")
    w(f"| CAN | classic, 11-bit ids, {d.can_bitrate // 1000} kbit/s |\n\n")
    w(
        "The hash string (SHA-256 of these exact bytes, ASCII, `\\n` line ends, first four bytes "
        "big-endian):\n\n"
    )
    w("```text\n" + d.hash_string + "```\n\n")

    w("### Messages\n\n")
    w("| Id | Message | Direction | Payload | Frame | On the wire | CRC_EXTRA | CAN ids |\n")
    w("|---|---|---|---|---|---|---|---|\n")
    for m in d.messages:
        frame = HEADER_LEN + m.payload_len + CRC_LEN
        wire = frame + 2  # + one COBS code byte (frames < 254 bytes) + the 0x00 delimiter
        ids = ", ".join(f"0x{p.can_id:03X}" for p in m.can_parts)
        w(
            f"| 0x{m.id:02X} | [{m.name}](#{m.name.lower()}) | {m.direction.replace('_', ' ')} | "
            f"{m.payload_len} | {frame} | {wire} | 0x{m.crc_extra:02X} | {ids} |\n"
        )
    w("\n")
    for m in d.messages:
        arrow = "device -> host" if m.direction == "device_to_host" else "host -> device"
        w(f"#### {m.name}\n\n")
        w(f"Id 0x{m.id:02X}, {arrow}, payload {m.payload_len} bytes, CRC_EXTRA 0x{m.crc_extra:02X}")
        w(" (frozen: never changes)" if m.frozen else "")
        w(f". {_md(m.doc)}\n\n")
        w(f"CRC_EXTRA layout string: `{m.layout_string}`\n\n")
        w("| Offset | Type | Field | Raw unit | Scale -> physical | Meaning |\n|---|---|---|---|---|---|\n")
        for f in m.fields:
            scaled = f"x {num(f.scale)} -> `{f.physical_name}` [{f.unit}]" if f.scale != 1 else ""
            meaning = _md(f.doc) + (f" ({f.enum})" if f.enum else "")
            w(f"| {f.offset} | {f.type} | `{f.name}` | {f.raw_unit} | {scaled} | {meaning} |\n")
        w("\n| CAN id | DLC | Data bytes |\n|---|---|---|\n")
        for part in m.can_parts:
            cells = ["0: `seq`"]
            for f in part.fields:
                first = 1 + f.offset - part.offset
                last = first + f.size - 1
                cells.append(f"{first}-{last}: `{f.name}`" if last > first else f"{first}: `{f.name}`")
            w(f"| 0x{part.can_id:03X} | {part.length + 1} | {', '.join(cells)} |\n")
        w("\n")

    w(_worked_example(d))
    w("### Enumerations and flags\n\n")
    for e in d.enums:
        w(_enum_table(e))
    w("### Parameters\n\n")
    w(
        "| Id | Name | Unit | Default | Range | Kind | Writable | Meaning |\n"
        "|---|---|---|---|---|---|---|---|\n"
    )
    for p in d.params:
        w(_param_row(p))
    return "".join(out)


def _worked_example(d: Definition) -> str:
    m = d.message("Command")
    examples = {"duty_left_bp": 1000, "duty_right_bp": -256, "mode": 1, "telemetry_seq_echo": 0}
    values = {f.name: examples.get(f.name, 0) for f in m.fields}
    seq = 7
    payload = struct.pack(m.struct_format, *(values[f.name] for f in m.fields))
    body = bytes([d.version, m.id, seq]) + payload
    crc = crc32(body, crc32(bytes([m.crc_extra])))
    frame = body + struct.pack("<I", crc)
    wire = cobs_encode(frame) + b"\x00"
    spaced = " ".join
    rows = [
        "### Worked example: one Command frame\n\n",
        "Command with "
        + ", ".join(f"`{k}` = {v}" for k, v in values.items())
        + f", sequence number {seq}:\n\n",
        "| Step | Bytes (hex) |\n|---|---|\n",
        f"| payload (`<{m.struct_format[1:]}`, little-endian) | `{spaced(f'{b:02x}' for b in payload)}` |\n",
        f"| header: version, id, seq | `{spaced(f'{b:02x}' for b in body[:HEADER_LEN])}` |\n",
        f"| CRC input: CRC_EXTRA 0x{m.crc_extra:02X}, then header and payload "
        f"| `{spaced(f'{b:02x}' for b in bytes([m.crc_extra]) + body)}` |\n",
        f"| CRC-32 = 0x{crc:08X}, sent little-endian | `{spaced(f'{b:02x}' for b in frame[-CRC_LEN:])}` |\n",
        f"| frame before COBS ({len(frame)} bytes) | `{spaced(f'{b:02x}' for b in frame)}` |\n",
        f"| on the wire: COBS + 0x00 ({len(wire)} bytes) | `{spaced(f'{b:02x}' for b in wire)}` |\n\n",
    ]
    return "".join(rows)
