"""Emitter: the C99 codec for the firmware, ``protocols/c/``.

Two parts, in the style of pymavlink's C generator:

* generated from the definition: ``twip_protocol.h`` (constants, enums, parameters, one struct and
  pack/unpack/encode per message) and ``twip_protocol.c`` (those functions and the message table);
* the fixed runtime, real C files kept in ``c_runtime/`` beside this module and copied verbatim:
  ``twip_runtime.h`` / ``twip_runtime.c`` (CRC-32, COBS, frames, byte receiver, CAN parts, driven by the
  generated message table) and ``twip_bytes.h`` (little-endian access, internal).

A firmware build compiles ``twip_protocol.c`` and ``twip_runtime.c`` with ``-I protocols/c``.
"""

from __future__ import annotations

from pathlib import Path

from ..definition import CAN_DATA_LEN, CRC_LEN, HEADER_LEN, Definition, FieldDef, MessageDef, ParamDef
from .common import GENERATED_NOTE, field_summary, num, snake_upper

OUT_DIR = Path("protocols/c")
RUNTIME_DIR = Path(__file__).with_name("c_runtime")
RUNTIME_FILES = ("twip_runtime.h", "twip_runtime.c", "twip_bytes.h")


def emit(d: Definition) -> dict[Path, str]:
    files = {OUT_DIR / "twip_protocol.h": render_header(d), OUT_DIR / "twip_protocol.c": render_source(d)}
    for name in RUNTIME_FILES:
        files[OUT_DIR / name] = (RUNTIME_DIR / name).read_text(encoding="utf-8")
    return files


def _comment(text: str) -> str:
    return text.replace("*/", "* /")


def _float(value: float) -> str:
    return f"{num(value)}f"


def _msg_prefix(m: MessageDef) -> str:
    return f"TWIP_{m.snake_name.upper()}"


def _param_prefix(p: ParamDef) -> str:
    return f"TWIP_PARAM_{p.name.upper()}"


def render_header(d: Definition) -> str:
    out: list[str] = []
    w = out.append
    total_can_buffer = sum(m.payload_len for m in d.messages)
    w(f"/* twip_protocol.h - TWIP wire protocol codec (C99). {GENERATED_NOTE}\n")
    w(" *\n")
    w(" * Frame (before COBS): version u8 | msg_id u8 | seq u8 | payload | CRC-32 (u32, little-endian).\n")
    w(" * CRC-32/ISO-HDLC over [CRC_EXTRA(msg_id)] followed by version..payload.\n")
    w(" * On the wire: COBS(frame) followed by one 0x00 delimiter. All multi-byte fields little-endian.\n")
    w(" * No dynamic allocation; depends only on <stdint.h>, <stddef.h> and <string.h>.\n")
    w(" * Build: compile twip_protocol.c and twip_runtime.c (the fixed runtime: CRC, COBS, frames, CAN).\n")
    w(" * See protocols/README.md for the specification. */\n")
    w("#ifndef TWIP_PROTOCOL_H\n#define TWIP_PROTOCOL_H\n\n")
    w("#include <stddef.h>\n#include <stdint.h>\n\n")
    w(f"#define TWIP_PROTOCOL_VERSION {d.version}u\n")
    w(f"#define TWIP_PROTOCOL_HASH 0x{d.protocol_hash:08X}ul\n")
    w(f"#define TWIP_HEADER_LEN {HEADER_LEN}u\n")
    w(f"#define TWIP_CRC_LEN {CRC_LEN}u\n")
    w(f"#define TWIP_MAX_PAYLOAD_LEN {d.max_payload_len}u\n")
    w(f"#define TWIP_MAX_FRAME_LEN {d.max_frame_len}u   /* header + payload + CRC, before COBS */\n")
    w(f"#define TWIP_MAX_ENCODED_LEN {d.max_encoded_len}u /* after COBS, without the 0x00 delimiter */\n")
    w(f"#define TWIP_MAX_WIRE_LEN {d.max_encoded_len + 1}u    /* after COBS, with the 0x00 delimiter */\n")
    w(f"#define TWIP_MESSAGE_COUNT {len(d.messages)}u\n")
    w(f"#define TWIP_CAN_DATA_LEN {CAN_DATA_LEN}u\n")
    w(f"#define TWIP_CAN_MAX_PARTS {max(len(m.can_parts) for m in d.messages)}u\n")
    w(f"#define TWIP_CAN_BUFFER_LEN {total_can_buffer}u\n")
    w("#define TWIP_PARAM_ALL 0xFFFFu\n")
    w(f"#define TWIP_PARAM_COUNT {len(d.params)}u\n")
    max_id = max((p.id for p in d.params), default=0)
    w(f"#define TWIP_PARAM_ID_MAX {max_id}u /* the largest parameter id */\n\n")
    w('#include "twip_runtime.h" /* status codes, CRC, COBS, frames, receiver, CAN */\n\n')
    w('#ifdef __cplusplus\nextern "C" {\n#endif\n\n')

    for e in d.enums:
        w(f"/* {e.name} ({e.kind}): {_comment(e.doc)} */\n")
        prefix = f"TWIP_{snake_upper(e.name)}"
        for v in e.values:
            literal = f"0x{v.value:04X}u" if e.kind == "flags" else f"{v.value}u"
            doc = f"{v.severity}: {v.doc}" if v.severity else v.doc
            w(f"#define {prefix}_{v.name} {literal} /* {_comment(doc)} */\n")
        w("\n")

    w("/* Parameters: id, default, range (the whole table, writability included: twip_params[]).\n")
    w(" * Values travel as f32. */\n")
    for p in d.params:
        pre = _param_prefix(p)
        w(f"#define {pre} {p.id}u /* {_comment(p.doc)} [{p.unit}], writable {p.writable} */\n")
        w(f"#define {pre}_DEFAULT {_float(p.default)}\n")
        w(f"#define {pre}_MIN {_float(p.minimum)}\n")
        w(f"#define {pre}_MAX {_float(p.maximum)}\n")
    w("\n")

    for m in d.messages:
        pre = _msg_prefix(m)
        w(f"/* {m.name}: {_comment(m.doc)} ({m.direction}) */\n")
        w(f"#define {pre}_ID 0x{m.id:02X}u\n")
        w(f"#define {pre}_LEN {m.payload_len}u\n")
        w(f"#define {pre}_CRC_EXTRA 0x{m.crc_extra:02X}u\n")
        w(f"#define {pre}_CAN_ID 0x{m.can_id:03X}u\n")
        w(f"#define {pre}_CAN_PARTS {len(m.can_parts)}u\n")
        w("typedef struct {\n")
        for f in m.fields:
            w(f"    {f.c_type} {f.name}; /* {_comment(field_summary(f))} */\n")
        w(f"}} twip_{m.snake_name}_t;\n\n")

    w("/* ---- Messages ----------------------------------------------------------------------------- */\n\n")
    for m in d.messages:
        t = f"twip_{m.snake_name}_t"
        w(f"void twip_{m.snake_name}_pack(const {t} *msg, uint8_t *payload);\n")
        w(f"void twip_{m.snake_name}_unpack(const uint8_t *payload, {t} *msg);\n")
        w(f"size_t twip_{m.snake_name}_encode(const {t} *msg, uint8_t seq, uint8_t *out, size_t out_size);\n")
    w("\n#ifdef __cplusplus\n}\n#endif\n\n#endif /* TWIP_PROTOCOL_H */\n")
    return "".join(out)


def _put(f: FieldDef, dst: str, src: str) -> str:
    size = f.size * 8
    if f.type == "f32":
        return f"twip_put_f32({dst}, {src});"
    if size == 8:
        return f"{dst.lstrip('&')} = (uint8_t){src};"
    return f"twip_put_u{size}({dst}, (uint{size}_t){src});"


def _get(f: FieldDef, src: str) -> str:
    if f.type == "f32":
        return f"twip_get_f32({src})"
    kind = "i" if f.is_signed else "u"
    return f"twip_get_{kind}{f.size * 8}({src})"


def render_source(d: Definition) -> str:
    out: list[str] = []
    w = out.append
    w(f"/* twip_protocol.c - TWIP wire protocol codec (C99), the message-specific part. {GENERATED_NOTE}\n")
    w(" * The fixed part (CRC, COBS, frames, receiver, CAN) is twip_runtime.c. */\n")
    w('#include "twip_protocol.h"\n\n#include "twip_bytes.h"\n\n')
    w("/* ---- message table ------------------------------------------------------------------------ */\n\n")
    for m in d.messages:
        lens = ", ".join(str(p.length) for p in m.can_parts)
        w(f"static const uint8_t twip_{m.snake_name}_can_part_len[{len(m.can_parts)}] = {{{lens}}};\n")
    w("\nconst twip_message_desc_t twip_messages[TWIP_MESSAGE_COUNT] = {\n")
    offset = 0
    for m in d.messages:
        pre = _msg_prefix(m)
        w(
            f"    {{{pre}_ID, {pre}_LEN, {pre}_CRC_EXTRA, {pre}_CAN_PARTS, {pre}_CAN_ID, {offset}u, "
            f"twip_{m.snake_name}_can_part_len}},\n"
        )
        offset += m.payload_len
    w("};\n\n")
    w("/* ---- parameter table ---------------------------------------------------------------------- */\n\n")
    for p in d.params:
        if p.allowed:
            values = ", ".join(_float(a) for a in p.allowed)
            w(f"static const float twip_param_{p.name.lower()}_allowed[{len(p.allowed)}] = {{{values}}};\n")
    w("\nconst twip_param_desc_t twip_params[TWIP_PARAM_COUNT] = {\n")
    for p in d.params:
        pre = _param_prefix(p)
        allowed = f"{len(p.allowed)}u, twip_param_{p.name.lower()}_allowed" if p.allowed else "0u, NULL"
        w(
            f"    {{{pre}, TWIP_PARAM_WRITABLE_{p.writable.upper()}, {int(p.integer)}u, {pre}_DEFAULT, "
            f"{pre}_MIN, {pre}_MAX, {allowed}}},\n"
        )
    w("};\n\n")
    w("/* ---- messages " + "-" * 83 + " */\n\n")
    for m in d.messages:
        t = f"twip_{m.snake_name}_t"
        w(f"void twip_{m.snake_name}_pack(const {t} *msg, uint8_t *payload)\n{{\n")
        for f in m.fields:
            w(f"    {_put(f, f'&payload[{f.offset}]', f'msg->{f.name}')}\n")
        w("}\n\n")
        w(f"void twip_{m.snake_name}_unpack(const uint8_t *payload, {t} *msg)\n{{\n")
        for f in m.fields:
            w(f"    msg->{f.name} = {_get(f, f'&payload[{f.offset}]')};\n")
        w("}\n\n")
        pre = _msg_prefix(m)
        w(
            f"size_t twip_{m.snake_name}_encode(const {t} *msg, uint8_t seq, uint8_t *out, "
            "size_t out_size)\n{\n"
        )
        w(f"    uint8_t payload[{pre}_LEN];\n")
        w(f"    twip_{m.snake_name}_pack(msg, payload);\n")
        w(f"    return twip_frame_encode({pre}_ID, seq, payload, {pre}_LEN, out, out_size);\n}}\n\n")
    return "".join(out).rstrip("\n") + "\n"
