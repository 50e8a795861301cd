"""The generated C codec: compiles strictly, matches the test vectors, and agrees with the Python codec
byte for byte in both directions; optionally builds for the Cortex-M4."""

from __future__ import annotations

import json
import random
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from twiplab import protocol
from twiplab.protocol.can import to_can_frames
from twiplab.protocol.definition import WRITABLE, Definition, MessageDef, load_definition

ROOT = Path(__file__).resolve().parents[1]
C_DIR = ROOT / "protocols" / "c"
C_SOURCES = [str(C_DIR / "twip_protocol.c"), str(C_DIR / "twip_runtime.c")]  # generated part, fixed runtime
VECTORS = json.loads((ROOT / "protocols/vectors/vectors.json").read_text())
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
GCC = shutil.which("gcc")
ARM_GCC = shutil.which("arm-none-eabi-gcc")
STATUS = {"ok": "TWIP_OK", "pending": "TWIP_PENDING", "crc": "TWIP_ERR_CRC", "length": "TWIP_ERR_LENGTH",
          "unknown_id": "TWIP_ERR_UNKNOWN_ID", "version": "TWIP_ERR_VERSION", "framing": "TWIP_ERR_FRAMING",
          "oversize": "TWIP_ERR_OVERSIZE", "torn": "TWIP_ERR_TORN"}  # fmt: skip
STATUS_CODE = {"0": "ok", "-1": "oversize", "-2": "framing", "-3": "unknown_id", "-4": "crc", "-5": "version",
               "-6": "length", "-7": "torn", "1": "pending"}  # fmt: skip

needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc not installed")


def _bytes(data: bytes) -> str:
    return "{" + ", ".join(f"0x{b:02X}" for b in data) + "}"


def _c_value(value: float, ftype: str) -> str:
    if ftype == "f32":
        return f"f32_from_bits(0x{struct.unpack('<I', struct.pack('<f', value))[0]:08X}ul)"
    if ftype == "i32" and value == -(2**31):
        return "(-2147483647L - 1)"
    return f"{int(value)}{'ul' if ftype.startswith('u') else 'L'}"


def _message_helpers(m: MessageDef) -> str:
    t = f"twip_{m.snake_name}_t"
    prints, equals, parses = [], [], []
    for f in m.fields:
        if f.is_float:
            prints.append(f'    printf(" 0x%08lx", (unsigned long)f32_bits(m->{f.name}));')
            equals.append(f"f32_bits(a->{f.name}) == f32_bits(b->{f.name})")
            parses.append(f"    m.{f.name} = f32_from_bits((uint32_t)strtoul(next_token(), NULL, 16));")
        elif f.is_signed:
            prints.append(f'    printf(" %ld", (long)m->{f.name});')
            equals.append(f"a->{f.name} == b->{f.name}")
            parses.append(f"    m.{f.name} = ({f.c_type})strtol(next_token(), NULL, 10);")
        else:
            prints.append(f'    printf(" %lu", (unsigned long)m->{f.name});')
            equals.append(f"a->{f.name} == b->{f.name}")
            parses.append(f"    m.{f.name} = ({f.c_type})strtoul(next_token(), NULL, 10);")
    n = m.snake_name
    return "\n".join(
        [
            f"static void print_{n}(const {t} *m)\n{{",
            *prints,
            "}",
            f"static int equal_{n}(const {t} *a, const {t} *b)\n{{\n    return "
            + " && ".join(equals)
            + ";\n}",
            f"static size_t parse_encode_{n}(uint8_t seq, uint8_t *wire, uint8_t *payload)\n{{\n    {t} m;",
            *parses,
            f"    twip_{n}_pack(&m, payload);",
            f"    return twip_{n}_encode(&m, seq, wire, TWIP_MAX_WIRE_LEN);\n}}",
            "",
        ]
    )


def _vector_check(index: int, v: dict, m: MessageDef) -> str:
    n = m.snake_name
    wire = bytes.fromhex(v["wire_hex"])
    payload = bytes.fromhex(v["payload_hex"])
    can = [(c["id"], bytes.fromhex(c["data_hex"])) for c in v["can"]]
    lines = [
        f"static void vector_{index}(void)\n{{",
        f"    static const uint8_t wire[] = {_bytes(wire)};",
        f"    static const uint8_t payload[] = {_bytes(payload)};",
        "    static const uint16_t can_id[] = {" + ", ".join(f"0x{i:03X}u" for i, _ in can) + "};",
        "    static const uint8_t can_dlc[] = {" + ", ".join(str(len(d)) for _, d in can) + "};",
        "    static const uint8_t can_data[][8] = {" + ", ".join(_bytes(d) for _, d in can) + "};",
        f"    twip_{n}_t m;\n    twip_{n}_t back;\n    uint8_t out[TWIP_MAX_WIRE_LEN];\n    size_t len;",
        "    twip_frame_t frame;",
        "    memset(&m, 0, sizeof m);",
    ]
    for f in m.fields:
        lines.append(f"    m.{f.name} = {_c_value(v['values'][f.name], f.type)};")
    lines += [
        f"    len = twip_{n}_encode(&m, {v['seq']}u, out, sizeof out);",
        f'    check(len == sizeof wire && memcmp(out, wire, len) == 0, "{v["name"]}: encode");',
        f'    check_frame("{v["name"]}", wire, sizeof wire, 0x{m.id:02X}u, {v["seq"]}u,',
        f"                payload, sizeof payload, can_id, can_dlc, can_data, {len(can)}u, &frame);",
        f"    twip_{n}_unpack(frame.payload, &back);",
        f'    check(equal_{n}(&m, &back), "{v["name"]}: unpack");',
        "}",
        "",
    ]
    return "\n".join(lines)


HARNESS_HEAD = r"""
#include "twip_protocol.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int checks;
static int failures;

static void check(int ok, const char *what)
{
    checks++;
    if (!ok) {
        failures++;
        printf("FAIL %s\n", what);
    }
}

static float f32_from_bits(uint32_t bits)
{
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

static uint32_t f32_bits(float f)
{
    uint32_t bits;
    memcpy(&bits, &f, sizeof bits);
    return bits;
}

static size_t from_hex(const char *hex, uint8_t *out, size_t cap)
{
    size_t n = 0;
    unsigned int byte;
    while (n < cap && sscanf(hex, "%2x", &byte) == 1) {
        out[n++] = (uint8_t)byte;
        hex += 2;
    }
    return n;
}

static void print_hex(const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        printf("%02x", p[i]);
    }
}

static char *next_token(void)
{
    char *token = strtok(NULL, " \n");
    return token != NULL ? token : (char *)"0";
}

/* Decode the wire bytes with the byte-wise receiver, the frame decoder and the CAN path. */
static void check_frame(const char *name, const uint8_t *wire, size_t wire_len, uint8_t id,
                        uint8_t seq, const uint8_t *payload, size_t payload_len,
                        const uint16_t *can_id, const uint8_t *can_dlc, const uint8_t (*can_data)[8],
                        size_t parts, twip_frame_t *frame)
{
    twip_receiver_t rx;
    twip_can_reassembler_t reassembler;
    twip_can_frame_t can[TWIP_CAN_MAX_PARTS];
    twip_frame_t from_can;
    twip_status_t status = TWIP_PENDING;
    size_t i;
    char what[160];
    sprintf(what, "%s: frame decode", name);
    check(twip_frame_decode(wire, wire_len - 1u, frame) == TWIP_OK && frame->msg_id == id &&
              frame->seq == seq && frame->payload_len == payload_len &&
              memcmp(frame->payload, payload, payload_len) == 0,
          what);
    twip_receiver_init(&rx);
    for (i = 0; i < wire_len; i++) {
        status = twip_receiver_push(&rx, wire[i], &from_can);
        if (i + 1u < wire_len && status != TWIP_PENDING) {
            break;
        }
    }
    sprintf(what, "%s: receiver", name);
    check(i == wire_len && status == TWIP_OK && memcmp(from_can.payload, payload, payload_len) == 0, what);
    sprintf(what, "%s: can pack", name);
    check(twip_can_pack(id, seq, payload, can, TWIP_CAN_MAX_PARTS) == parts, what);
    for (i = 0; i < parts; i++) {
        check(can[i].id == can_id[i] && can[i].dlc == can_dlc[i] &&
                  memcmp(can[i].data, can_data[i], can_dlc[i]) == 0,
              what);
    }
    twip_can_reassembler_init(&reassembler);
    sprintf(what, "%s: can receive", name);
    for (i = 0; i < parts; i++) {
        status = twip_can_receive(&reassembler, can_id[i], can_data[i], can_dlc[i], &from_can);
        check(status == (i + 1u < parts ? TWIP_PENDING : TWIP_OK), what);
    }
    check(from_can.msg_id == id && from_can.seq == seq &&
              memcmp(from_can.payload, payload, payload_len) == 0,
          what);
}
"""


INTEROP = r"""
/* Reads lines from stdin. "D <hex>": push the bytes through a receiver, print one line with each
 * outcome ("M id seq values..." or "X status"), separated by " ; ", or "N" for none.
 * "E id seq values...": build the message from the values, print "W <wire hex> <can id>:<hex> ...". */
static int interop(void)
{
    char line[4096];
    uint8_t bytes[1024];
    uint8_t wire[TWIP_MAX_WIRE_LEN];
    uint8_t payload[TWIP_MAX_PAYLOAD_LEN];
    while (fgets(line, sizeof line, stdin) != NULL) {
        char *kind = strtok(line, " \n");
        if (kind == NULL) {
            continue;
        }
        if (kind[0] == 'D') {
            twip_receiver_t rx;
            twip_frame_t frame;
            twip_status_t status;
            size_t i;
            size_t n = from_hex(next_token(), bytes, sizeof bytes);
            const char *separator = "";
            twip_receiver_init(&rx);
            for (i = 0; i < n; i++) {
                status = twip_receiver_push(&rx, bytes[i], &frame);
                if (status == TWIP_OK) {
                    printf("%sM %u %u", separator, frame.msg_id, frame.seq);
                    switch (frame.msg_id) {
@PRINT_CASES@                    default:
                        break;
                    }
                    separator = " ; ";
                } else if (status != TWIP_PENDING) {
                    printf("%sX %d", separator, (int)status);
                    separator = " ; ";
                }
            }
            printf("%s\n", separator[0] == 0 ? "N" : "");
        } else if (kind[0] == 'E') {
            unsigned long id = strtoul(next_token(), NULL, 10);
            uint8_t seq = (uint8_t)strtoul(next_token(), NULL, 10);
            size_t n = 0;
            size_t parts;
            size_t i;
            twip_can_frame_t can[TWIP_CAN_MAX_PARTS];
            switch (id) {
@ENCODE_CASES@            default:
                break;
            }
            printf("W ");
            print_hex(wire, n);
            parts = twip_can_pack((uint8_t)id, seq, payload, can, TWIP_CAN_MAX_PARTS);
            for (i = 0; i < parts; i++) {
                printf(" %u:", can[i].id);
                print_hex(can[i].data, can[i].dlc);
            }
            printf("\n");
        }
        fflush(stdout);
    }
    return 0;
}
"""


def harness_source(d: Definition) -> str:
    parts = [HARNESS_HEAD]
    for m in d.messages:
        parts.append(_message_helpers(m))
    vectors = VECTORS["messages"]
    for index, v in enumerate(vectors):
        parts.append(_vector_check(index, v, d.message(v["message"])))

    parts.append(
        "static void check_tables(void)\n{\n    uint8_t buf[600];\n    uint8_t out[600];\n    size_t n;"
    )
    parts.append(
        "    twip_frame_t frame;\n    twip_receiver_t rx;\n    twip_can_reassembler_t r;\n    size_t i;"
    )
    parts.append("    int k = 0;\n    twip_status_t status;")
    for case in VECTORS["crc"]["cases"]:
        data = bytes.fromhex(case["data_hex"])
        parts.append(f'    n = from_hex("{case["data_hex"]}", buf, sizeof buf);')
        parts.append(
            f'    check(n == {len(data)}u && twip_crc32(0, buf, n) == {case["crc"]}ul, "crc {case["crc"]}");'
        )
    for case in VECTORS["cobs"]:
        dec, enc = bytes.fromhex(case["decoded_hex"]), bytes.fromhex(case["encoded_hex"])
        parts.append(f'    n = from_hex("{case["decoded_hex"]}", buf, sizeof buf);')
        parts.append(
            f'    check(twip_cobs_encode(buf, n, out, sizeof out) == {len(enc)}u, "cobs encode length");'
        )
        parts.append(
            f'    check(memcmp(out, (const uint8_t[]){_bytes(enc)}, {len(enc)}u) == 0, "cobs encode");'
        )
        parts.append(
            f"    n = twip_cobs_decode((const uint8_t[]){_bytes(enc)}, {len(enc)}u, out, sizeof out);"
        )
        if dec:
            parts.append(f'    check(n == {len(dec)}u && memcmp(out, buf, n) == 0, "cobs decode");')
        else:
            parts.append('    check(n == 0u, "cobs decode empty");')
    for bad in VECTORS["bad_frames"]:
        wire = bytes.fromhex(bad["wire_hex"])
        parts.append(
            f"    check(twip_frame_decode((const uint8_t[]){_bytes(wire[:-1])}, {len(wire) - 1}u, &frame) == "
            f'{STATUS[bad["error"]]}, "bad frame: {bad["name"]}");'
        )
    stream = bytes.fromhex(VECTORS["stream"]["wire_hex"])
    expect = ", ".join(STATUS[e] for e in VECTORS["stream"]["expect"])
    parts.append(f"    {{\n        static const uint8_t stream[] = {_bytes(stream)};")
    parts.append(f"        static const twip_status_t expect[] = {{{expect}}};")
    parts.append("        twip_receiver_init(&rx);\n        for (i = 0; i < sizeof stream; i++) {")
    parts.append("            status = twip_receiver_push(&rx, stream[i], &frame);")
    parts.append("            if (status != TWIP_PENDING) {")
    parts.append(
        '                check(k < (int)(sizeof expect / sizeof expect[0]) && status == expect[k], "stream");'
    )
    parts.append("                k++;\n            }\n        }")
    parts.append('        check(k == (int)(sizeof expect / sizeof expect[0]), "stream count");\n    }')
    parts.append("    twip_can_reassembler_init(&r);")
    for step in VECTORS["can_stream"]:
        data = bytes.fromhex(step["data_hex"])
        parts.append(
            f"    check(twip_can_receive(&r, 0x{step['id']:03X}u, (const uint8_t[]){_bytes(data)}, "
            f"{len(data)}u, &frame) == {STATUS[step['expect']]}, "
            f'"can stream 0x{step["id"]:03X} {step["expect"]}");'
        )
    parts.append("}\n")

    print_cases = "".join(
        f"                    case {m.id}u: {{\n"
        f"                        twip_{m.snake_name}_t m;\n"
        f"                        twip_{m.snake_name}_unpack(frame.payload, &m);\n"
        f"                        print_{m.snake_name}(&m);\n"
        f"                        break;\n"
        f"                    }}\n"
        for m in d.messages
    )
    encode_cases = "".join(
        f"            case {m.id}u:\n                n = parse_encode_{m.snake_name}(seq, wire, payload);\n"
        "                break;\n"
        for m in d.messages
    )
    parts.append(INTEROP.replace("@PRINT_CASES@", print_cases).replace("@ENCODE_CASES@", encode_cases))
    parts.append("int main(int argc, char **argv)\n{")
    parts.append('    if (argc > 1 && strcmp(argv[1], "interop") == 0) {\n        return interop();\n    }')
    for index in range(len(vectors)):
        parts.append(f"    vector_{index}();")
    parts.append("    check_tables();")
    parts.append('    printf("checks %d failures %d\\n", checks, failures);\n    return failures != 0;\n}')
    return "\n".join(parts) + "\n"


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if GCC is None:
        pytest.skip("gcc not installed")
    build = tmp_path_factory.mktemp("c_build")
    source = build / "harness.c"
    source.write_text(harness_source(load_definition()))
    exe = build / "harness"
    cmd = [
        GCC,
        *STRICT,
        "-O0",
        "-g",
        "-I",
        str(C_DIR),
        str(source),
        *C_SOURCES,
        "-o",
        str(exe),
    ]
    sanitized = [*cmd[:-2], "-fsanitize=address,undefined", "-fno-sanitize-recover=all", *cmd[-2:]]
    result = subprocess.run(sanitized, capture_output=True, text=True)
    if result.returncode != 0:  # no sanitizer runtime on this machine: build without
        result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


@needs_gcc
def test_codec_compiles_with_strict_c99_flags(tmp_path: Path) -> None:
    extra = ["-Wconversion", "-Wsign-conversion", "-Wshadow", "-Wcast-qual", "-Wstrict-prototypes"]
    for source in C_SOURCES:
        result = subprocess.run(
            [GCC, *STRICT, *extra, "-I", str(C_DIR), "-c", source, "-o", str(tmp_path / "twip.o")],
            capture_output=True,
            text=True,
        )
        assert result.returncode == 0, result.stderr


def test_codec_uses_only_the_allowed_headers_and_no_heap() -> None:
    codec = {"twip_protocol.h", "twip_runtime.h", "twip_bytes.h"}
    for path in sorted(C_DIR.glob("*.[ch]")):
        text = path.read_text()
        includes = set(re.findall(r"#include\s+[<\"]([^>\"]+)[>\"]", text))
        assert includes <= {"stdint.h", "stddef.h", "string.h", *codec}, path
        assert not re.search(r"\b(malloc|calloc|realloc|free|alloca)\s*\(", text), path


@needs_gcc
def test_c_codec_matches_every_vector(harness: Path) -> None:
    result = subprocess.run([str(harness)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    checks = int(re.search(r"checks (\d+) failures 0", result.stdout).group(1))  # type: ignore[union-attr]
    assert checks > 10 * len(VECTORS["messages"])


def _random_messages(count: int, seed: int) -> list[tuple[protocol.Message, int]]:
    rng = random.Random(seed)
    out = []
    for k in range(count):
        info = protocol.MESSAGE_INFOS[k % len(protocol.MESSAGE_INFOS)]
        values: list[float] = []
        for f in info.fields:
            if f.type == "f32":
                bits = rng.getrandbits(32)
                if (bits >> 23) & 0xFF == 0xFF:
                    bits &= ~(1 << 30)  # no NaN/inf: Python compares them differently
                values.append(struct.unpack("<f", struct.pack("<I", bits))[0])
            else:
                size = int(f.type[1:])
                lo, hi = (-(2 ** (size - 1)), 2 ** (size - 1) - 1) if f.type[0] == "i" else (0, 2**size - 1)
                values.append(rng.choice([lo, hi, 0, rng.randint(lo, hi), rng.randint(lo, hi)]))
        out.append((info.message_class(*values), rng.randrange(256)))
    return out


def _c_text(value: float, ftype: str) -> str:
    if ftype == "f32":
        return f"0x{struct.unpack('<I', struct.pack('<f', value))[0]:08x}"
    return str(value)


@needs_gcc
def test_c_and_python_codecs_agree_both_ways(harness: Path) -> None:
    sample = _random_messages(600, seed=20240611)
    lines = []
    for message, seq in sample:
        info = protocol.message_info(message)
        lines.append("D " + protocol.encode_frame(message, seq).hex())
        fields = " ".join(_c_text(v, f.type) for v, f in zip(message, info.fields, strict=True))
        lines.append(f"E {info.msg_id} {seq} {fields}")
    result = subprocess.run(
        [str(harness), "interop"], input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    replies = result.stdout.splitlines()
    assert len(replies) == 2 * len(sample)
    for k, (message, seq) in enumerate(sample):
        info = protocol.message_info(message)
        # Python -> C: the C decoder reads the Python frame back to the same field values.
        expected = " ".join(
            [
                "M",
                str(info.msg_id),
                str(seq),
                *(_c_text(v, f.type) for v, f in zip(message, info.fields, strict=True)),
            ]
        )
        assert replies[2 * k] == expected, (message, seq)
        # C -> Python: the C encoder produces the Python frame and CAN frames; Python decodes them.
        kind, wire_hex, *can = replies[2 * k + 1].split(" ")
        assert kind == "W"
        wire = bytes.fromhex(wire_hex)
        assert wire == protocol.encode_frame(message, seq)
        decoded = protocol.decode_frame(wire)
        assert (decoded.message, decoded.seq) == (message, seq)
        c_can = [(int(i), bytes.fromhex(h)) for i, h in (c.split(":") for c in can)]
        assert c_can == to_can_frames(message, seq)


@needs_gcc
def test_c_decoder_rejects_what_python_rejects(harness: Path) -> None:
    """Damaged frames (bit flips, cuts, spliced frames): the C receiver reports, candidate by candidate,
    exactly the outcome the Python decoder counts."""
    rng = random.Random(7)
    frames = [protocol.encode_frame(m, s) for m, s in _random_messages(200, seed=3)]
    streams = []
    for k, wire in enumerate(frames):
        damaged = bytearray(wire)
        if k % 3 == 0:
            for _ in range(1 + k % 4):
                damaged[rng.randrange(len(wire))] ^= 1 << rng.randrange(8)
        elif k % 3 == 1:
            damaged = damaged[: rng.randrange(1, len(wire) - 1)] + b"\x00"
        else:
            damaged = damaged[:-1] + frames[k - 1]
        streams.append(bytes(damaged))
    lines = ["D " + stream.hex() for stream in streams]
    result = subprocess.run(
        [str(harness), "interop"], input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60
    )
    replies = result.stdout.splitlines()
    assert len(replies) == len(streams)
    counters = {
        "ok": "frames_ok",
        "crc": "crc_errors",
        "framing": "framing_errors",
        "unknown_id": "unknown_ids",
        "length": "length_errors",
        "version": "version_errors",
        "oversize": "oversize_frames",
    }
    for stream, reply in zip(streams, replies, strict=True):
        decoder = protocol.StreamDecoder()
        decoder.feed(stream)
        outcomes = [] if reply == "N" else [r.split(" ")[0] for r in reply.split(" ; ")]
        c_counts = dict.fromkeys(counters.values(), 0)
        for item in reply.split(" ; ") if reply != "N" else []:
            kind = "ok" if item.startswith("M ") else STATUS_CODE[item.split(" ")[1]]
            c_counts[counters[kind]] += 1
        py_counts = {name: getattr(decoder.stats, name) for name in counters.values()}
        assert c_counts == py_counts, (stream.hex(), reply)
        assert len(outcomes) == sum(py_counts.values())


@pytest.mark.skipif(
    ARM_GCC is None, reason="gcc-arm-none-eabi not installed (apt-get install gcc-arm-none-eabi)"
)
def test_cortex_m4_build_and_code_size(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flags = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Os"]
    size_tool = shutil.which("arm-none-eabi-size")
    assert size_tool is not None
    objects = []
    for source in C_SOURCES:
        obj = tmp_path / (Path(source).stem + ".o")
        result = subprocess.run(
            [ARM_GCC, *STRICT, *flags, "-ffunction-sections", "-I", str(C_DIR), "-c", source, "-o", str(obj)],
            capture_output=True,
            text=True,
        )
        assert result.returncode == 0, result.stderr
        objects.append(str(obj))
    size = subprocess.run([size_tool, *objects], capture_output=True, text=True, check=True).stdout
    text_bytes = sum(int(line.split()[0]) for line in size.splitlines()[1:])
    with capsys.disabled():
        print(f"\nCortex-M4 -Os code size of the C codec (protocols/c/):\n{size}", end="")
    assert text_bytes < 8 * 1024  # the codec must stay small next to the firmware


def _f32_bits(value: float) -> int:
    return struct.unpack("<I", struct.pack("<f", value))[0]


def _bits_f32(bits: int) -> float:
    return struct.unpack("<f", struct.pack("<I", bits))[0]


def _param_cases(info: protocol.ParamInfo) -> list[float]:
    """Values around every edge of a parameter's domain, as f32 (what a ParamSet carries)."""
    edges = [info.minimum, info.maximum, info.default, *info.allowed]
    cases = [float("nan"), float("inf"), -float("inf"), 0.0, -0.0, -1.0, 1e30, 0.5, 1.5]
    for edge in edges:
        bits = _f32_bits(edge)
        cases += [_bits_f32(b) for b in (bits - 1, bits, bits + 1) if 0 <= b < 2**32]
        cases += [edge + 0.5, edge - 0.5, edge + 1, edge - 1, edge * 2]
    return [protocol.quantize.quantize_f32(v) for v in cases]


PARAM_HARNESS = r"""
#include <stdio.h>
#include <string.h>
#include "twip_protocol.h"

static unsigned long bits(float f) { uint32_t b; memcpy(&b, &f, sizeof b); return (unsigned long)b; }
static float from_bits(unsigned long b)
{
    uint32_t u = (uint32_t)b;
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

int main(void)
{
    unsigned int id;
    unsigned long value;
    size_t i;
    uint8_t k;
    for (i = 0; i < TWIP_PARAM_COUNT; ++i) {
        const twip_param_desc_t *p = &twip_params[i];
        printf("T %u %u %u %lx %lx %lx", (unsigned)p->id, (unsigned)p->writable, (unsigned)p->integer,
               bits(p->default_value), bits(p->min), bits(p->max));
        for (k = 0; k < p->n_allowed; ++k) {
            printf(" %lx", bits(p->allowed[k]));
        }
        printf("\n");
    }
    while (scanf("%u %lx", &id, &value) == 2) {
        const twip_param_desc_t *p = twip_param_find((uint16_t)id);
        if (p == NULL) {
            printf("V %u %lx unknown\n", id, value);
        } else {
            printf("V %u %lx %d %d %d\n", id, value, twip_param_value_allowed(p, from_bits(value)),
                   twip_param_writable_now(p, 1), twip_param_writable_now(p, 0));
        }
    }
    return 0;
}
"""


@needs_gcc
def test_c_parameter_table_and_rules_are_the_python_definition_s(tmp_path: Path) -> None:
    """The firmware's ParamSet rules (the generated twip_params[] and the runtime's checks) accept and
    refuse exactly what ParamInfo.accepts / writable_now do, on every edge of every domain."""
    source = tmp_path / "params.c"
    source.write_text(PARAM_HARNESS)
    exe = tmp_path / "params"
    build = [GCC, *STRICT, "-I", str(C_DIR), str(source), *C_SOURCES, "-o", str(exe)]
    result = subprocess.run(build, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    cases = [(info, value) for info in protocol.PARAMS for value in _param_cases(info)]
    stdin = "".join(f"{info.id} {_f32_bits(v):x}\n" for info, v in cases) + "999 0\n"
    out = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, timeout=60).stdout
    lines = out.splitlines()
    table = [line.split()[1:] for line in lines if line.startswith("T ")]
    f32 = protocol.quantize.quantize_f32
    assert [[int(t[0]), int(t[1]), int(t[2]), *(_bits_f32(int(x, 16)) for x in t[3:])] for t in table] == [
        [i.id, WRITABLE.index(i.writable), int(i.integer), f32(i.default), f32(i.minimum), f32(i.maximum),
         *(f32(a) for a in i.allowed)]
        for i in protocol.PARAMS
    ]  # fmt: skip
    verdicts = [line.split()[3:] for line in lines if line.startswith("V ")]
    assert len(verdicts) == len(cases) + 1 and verdicts[-1] == ["unknown"]
    for (info, value), verdict in zip(cases, verdicts, strict=False):
        expected = [int(info.accepts(value)), int(info.writable_now(True)), int(info.writable_now(False))]
        assert [int(v) for v in verdict] == expected, (info.name, value)
    # the rule itself, on the values a user would try
    watchdog = protocol.PARAM_BY_ID[protocol.Param.WATCHDOG_TIMEOUT_MS]
    tilt = protocol.PARAM_BY_ID[protocol.Param.TILT_LIMIT_RAD]
    gyro = protocol.PARAM_BY_ID[protocol.Param.GYRO_FULL_SCALE_DPS]
    assert watchdog.accepts(100.0) and not watchdog.accepts(100.5) and not watchdog.accepts(float("nan"))
    assert tilt.accepts(f32(0.1)) and tilt.accepts(1.5) and not tilt.accepts(float("nan"))
    assert not tilt.accepts(float("inf")) and gyro.accepts(500.0) and not gyro.accepts(750.0)
    assert not watchdog.writable_now(armed=True) and watchdog.writable_now(armed=False)
