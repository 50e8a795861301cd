"""CRC-32 and COBS against independent references."""

from __future__ import annotations

import json
from pathlib import Path

from crccheck.crc import Crc32
from hypothesis import given, settings
from hypothesis import strategies as st

from twiplab.protocol.cobs import CobsError, cobs_decode, cobs_encode
from twiplab.protocol.crc import CRC32_CHECK, crc32, crc32_table_driven

VECTORS = json.loads((Path(__file__).resolve().parents[1] / "protocols/vectors/vectors.json").read_text())


def reference_crc32(data: bytes) -> int:
    """Bit-at-a-time CRC-32/ISO-HDLC straight from its parameters (no table)."""
    reg = 0xFFFFFFFF
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = (reg >> 1) ^ 0xEDB88320 if reg & 1 else reg >> 1
    return reg ^ 0xFFFFFFFF


def reference_cobs_encode(data: bytes) -> bytes:
    """COBS as in Cheshire & Baker's paper, byte at a time."""
    out = bytearray([0])
    code_index, code = 0, 1
    for byte in data:
        if byte == 0:
            out[code_index] = code
            code_index, code = len(out), 1
            out.append(0)
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_index] = code
                code_index, code = len(out), 1
                out.append(0)
    out[code_index] = code
    return bytes(out)


def test_check_value_of_123456789() -> None:
    assert CRC32_CHECK == 0xCBF43926
    assert crc32_table_driven(b"123456789") == 0xCBF43926
    assert crc32(b"123456789") == 0xCBF43926
    assert Crc32.calc(b"123456789") == 0xCBF43926


@settings(max_examples=200)
@given(st.binary(max_size=300), st.binary(max_size=50))
def test_table_driven_crc_matches_crccheck_bitwise_and_binascii(data: bytes, more: bytes) -> None:
    expected = Crc32.calc(data)
    assert crc32_table_driven(data) == expected == reference_crc32(data) == crc32(data)
    # Continuing from a previous result is the same as the CRC of the concatenation.
    assert crc32_table_driven(more, crc32_table_driven(data)) == Crc32.calc(data + more)


def test_crc_vectors() -> None:
    for case in VECTORS["crc"]["cases"]:
        data = bytes.fromhex(case["data_hex"])
        assert Crc32.calc(data) == int(case["crc"], 16) == crc32_table_driven(data)


@settings(max_examples=300)
@given(st.binary(max_size=700))
def test_cobs_matches_the_reference_and_round_trips(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert encoded == reference_cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(encoded) == data


@given(st.binary(min_size=1, max_size=60).filter(lambda b: 0 not in b))
def test_cobs_decoder_rejects_or_decodes_without_raising_anything_else(encoded: bytes) -> None:
    try:
        decoded = cobs_decode(encoded)
    except CobsError:
        return
    assert cobs_encode(decoded) in (encoded, encoded + b"\x01")


def test_cobs_vectors() -> None:
    for case in VECTORS["cobs"]:
        decoded, encoded = bytes.fromhex(case["decoded_hex"]), bytes.fromhex(case["encoded_hex"])
        assert reference_cobs_encode(decoded) == encoded
        assert cobs_decode(encoded) == decoded
