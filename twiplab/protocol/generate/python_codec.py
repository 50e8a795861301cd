"""Emitter: the Python codec tables, ``twiplab/protocol/_generated.py``.

Message classes (NamedTuples of the raw wire values), enums, parameters, constants and the message table
that :mod:`twiplab.protocol.codec` and :mod:`twiplab.protocol.can` run on.
"""

from __future__ import annotations

from pathlib import Path

from ..definition import CRC_LEN, HEADER_LEN, Definition
from .common import GENERATED_NOTE, field_summary, num, snake_upper

PATH = Path("twiplab/protocol/_generated.py")


def emit(d: Definition) -> dict[Path, str]:
    return {PATH: render(d)}


def _py_docstring(text: str, indent: str) -> str:
    text = text.replace("\\", "\\\\").replace('"""', '\\"\\"\\"')
    return f'{indent}"""{text}"""\n'


def render(d: Definition) -> str:
    """The text of ``twiplab/protocol/_generated.py``."""
    out: list[str] = []
    w = out.append
    w(f'"""Wire protocol tables and message classes. {GENERATED_NOTE}\n\n')
    w("Message classes are NamedTuples of the RAW wire values (ints; floats for f32 fields), so a decoded\n")
    w("message re-encodes bit-exactly. ``physical()`` gives the scaled values keyed by name and physical\n")
    w(
        "unit; ``from_physical(...)`` quantises physical values (round to nearest, clamp to the type's "
        "range).\n"
    )
    w('"""\n\n')
    w("# fmt: off\n")
    w("# (generated code: its layout is the generator's, `ruff format` must leave it alone)\n\n")
    w("from __future__ import annotations\n\n")
    w("from enum import IntEnum, IntFlag\n")
    w("from typing import NamedTuple, TypeAlias\n\n")
    w("from .info import CanPartInfo, FieldInfo, MessageInfo, ParamInfo\n")
    w("from .quantize import quantize_f32, quantize_int\n\n")
    w(f'PROTOCOL_NAME = "{d.name}"\n')
    w(f"PROTOCOL_VERSION = {d.version}\n")
    w(f"PROTOCOL_HASH = 0x{d.protocol_hash:08X}\n")
    w("PROTOCOL_HASH_STRING = (\n")
    for line in d.hash_string.splitlines(keepends=True):
        w(f"    {line!r}\n")
    w(")\n")
    w(f"HEADER_LEN = {HEADER_LEN}\n")
    w(f"CRC_LEN = {CRC_LEN}\n")
    w(f"MAX_PAYLOAD_LEN = {d.max_payload_len}\n")
    w(f"MAX_FRAME_LEN = {d.max_frame_len}  # header + payload + CRC, before COBS\n")
    w(f"MAX_ENCODED_LEN = {d.max_encoded_len}  # after COBS, without the 0x00 delimiter\n")
    w(f"CAN_BITRATE = {d.can_bitrate}\n\n")

    for e in d.enums:
        base = "IntFlag" if e.kind == "flags" else "IntEnum"
        w(f"\nclass {e.name}({base}):\n")
        w(_py_docstring(e.doc, "    "))
        for v in e.values:
            literal = f"0x{v.value:04X}" if e.kind == "flags" else str(v.value)
            w(f"\n    {v.name} = {literal}\n")
            w(_py_docstring(v.doc, "    "))
        w("\n")
        if e.has_severity:
            table = f"{snake_upper(e.name)}_SEVERITY"
            w(f"\n{table}: dict[int, str] = {{  # {e.name} value -> info, warning or error\n")
            for v in e.values:
                w(f"    {e.name}.{v.name}: {v.severity!r},\n")
            w("}\n\n")

    w("\nclass Param(IntEnum):\n")
    w('    """Parameter ids (ParamGet / ParamSet / ParamValue.param_id)."""\n\n')
    for p in d.params:
        w(f"    {p.name.upper()} = {p.id}\n")
    w("\n\nPARAM_ALL = 0xFFFF  # ParamGet.param_id asking for every parameter\n\n")
    w("PARAMS: tuple[ParamInfo, ...] = (\n")
    for p in d.params:
        allowed = "(" + "".join(f"{num(a)}, " for a in p.allowed) + ")"
        w(
            f"    ParamInfo({p.id}, {p.name!r}, {p.unit!r}, {num(p.default)}, {num(p.minimum)}, "
            f"{num(p.maximum)}, {allowed}, {p.integer}, {p.writable!r}, {p.doc!r}),\n"
        )
    w(")\n")
    w("PARAM_BY_ID: dict[int, ParamInfo] = {info.id: info for info in PARAMS}\n\n")

    for m in d.messages:
        w(f"\nclass {m.name}(NamedTuple):\n")
        can = ", ".join(f"0x{p.can_id:03X}" for p in m.can_parts)
        w(
            _py_docstring(
                f"{m.doc}\n\n    Serial id 0x{m.id:02X}, {m.direction}, {m.payload_len}-byte payload, "
                f"CRC_EXTRA 0x{m.crc_extra:02X}; CAN {can}.\n    ",
                "    ",
            )
        )
        w("\n")
        for f in m.fields:
            w(f"    {f.name}: {'float' if f.is_float else 'int'}\n")
            w(_py_docstring(field_summary(f), "    "))
        w("\n    def physical(self) -> dict[str, float]:\n")
        w('        """The values in physical units, keyed by name + physical unit."""\n')
        w("        return {\n")
        for f in m.fields:
            expr = f"self.{f.name}" if f.scale == 1 else f"self.{f.name} * {num(f.scale)}"
            w(f'            "{f.physical_name}": {expr},\n')
        w("        }\n")
        w("\n    @classmethod\n")
        args = ", ".join(f"{f.physical_name}: float" for f in m.fields)
        w(f"    def from_physical(cls, *, {args}) -> {m.name}:\n")
        w('        """Quantise physical values: round to nearest, clamp to the wire type\'s range."""\n')
        w("        return cls(\n")
        for f in m.fields:
            if f.is_float:
                w(f"            quantize_f32({f.physical_name}),\n")
            else:
                w(
                    f"            quantize_int({f.physical_name}, {num(f.scale)}, "
                    f"{int(f.minimum)}, {int(f.maximum)}),\n"
                )
        w("        )\n\n")

    w("\nMessage: TypeAlias = " + " | ".join(m.name for m in d.messages) + "\n\n")
    w("MESSAGE_INFOS: tuple[MessageInfo, ...] = (\n")
    for m in d.messages:
        w("    MessageInfo(\n")
        w(f"        name={m.name!r},\n")
        w(f"        snake_name={m.snake_name!r},\n")
        w(f"        message_class={m.name},\n")
        w(f"        msg_id=0x{m.id:02X},\n")
        w(f"        direction={m.direction!r},\n")
        w(f"        payload_format={m.struct_format!r},\n")
        w(f"        payload_len={m.payload_len},\n")
        w(f"        crc_extra=0x{m.crc_extra:02X},\n")
        w("        can_parts=(\n")
        for part in m.can_parts:
            w(f"            CanPartInfo(0x{part.can_id:03X}, {part.offset}, {part.length}),\n")
        w("        ),\n")
        w("        fields=(\n")
        for f in m.fields:
            w(
                f"            FieldInfo({f.name!r}, {f.physical_name!r}, {f.type!r}, {f.raw_unit!r}, "
                f"{f.unit!r}, {num(f.scale)}, {f.enum!r}, {f.offset}, {f.doc!r}),\n"
            )
        w("        ),\n")
        w(f"        doc={m.doc!r},\n")
        w("    ),\n")
    w(")\n")
    return "".join(out)
