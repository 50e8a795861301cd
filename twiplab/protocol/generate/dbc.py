"""Emitter: the CAN database ``protocols/twip.dbc`` (one DBC message per CAN part, physical signals)."""

from __future__ import annotations

from pathlib import Path

from ..definition import Definition, MessageDef
from .common import GENERATED_NOTE, short_number

PATH = Path("protocols/twip.dbc")


def emit(d: Definition) -> dict[Path, str]:
    return {PATH: render(d)}


def _dbc_text(text: str) -> str:
    return text.replace('"', "'")


def _can_message_name(m: MessageDef, index: int) -> str:
    return m.name if len(m.can_parts) == 1 else f"{m.name}_{index}"


def render(d: Definition) -> str:
    """The text of ``protocols/twip.dbc``."""
    out: list[str] = []
    w = out.append
    w('VERSION ""\n\n\nNS_ :\n\tCM_\n\tVAL_\n\tSIG_VALTYPE_\n\nBS_:\n\nBU_: Host Device\n\n\n')
    comments: list[str] = []
    values: list[str] = []
    valtypes: list[str] = []
    comments.append(f'CM_ "TWIP wire protocol 0x{d.protocol_hash:08X}. {GENERATED_NOTE}";\n')
    for m in d.messages:
        sender, receiver = ("Device", "Host") if m.direction == "device_to_host" else ("Host", "Device")
        for part in m.can_parts:
            name = _can_message_name(m, part.index)
            w(f"BO_ {part.can_id} {name}: {part.length + 1} {sender}\n")
            w(f' SG_ seq : 0|8@1+ (1,0) [0|255] "" {receiver}\n')
            comments.append(
                f'CM_ BO_ {part.can_id} "{_dbc_text(m.doc)} Part {part.index + 1} of {len(m.can_parts)}.";\n'
            )
            comments.append(f'CM_ SG_ {part.can_id} seq "sender sequence number (same in every part)";\n')
            for f in part.fields:
                start = 8 * (1 + f.offset - part.offset)
                sign = "-" if f.is_signed else "+"
                lo, hi = f.minimum * f.scale, f.maximum * f.scale
                w(
                    f" SG_ {f.physical_name} : {start}|{f.size * 8}@1{sign} ({short_number(f.scale)},0) "
                    f'[{short_number(lo)}|{short_number(hi)}] "{f.unit}" {receiver}\n'
                )
                comments.append(f'CM_ SG_ {part.can_id} {f.physical_name} "{_dbc_text(f.doc)}";\n')
                if f.is_float:
                    valtypes.append(f"SIG_VALTYPE_ {part.can_id} {f.physical_name} : 1;\n")
                if f.enum and d.enum(f.enum).kind == "enum":
                    choices = " ".join(f'{v.value} "{v.name}"' for v in d.enum(f.enum).values)
                    values.append(f"VAL_ {part.can_id} {f.physical_name} {choices} ;\n")
            w("\n")
    w("\n")
    out.extend(comments)
    out.extend(values)
    out.extend(valtypes)
    return "".join(out)
