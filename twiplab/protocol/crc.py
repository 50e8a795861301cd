"""CRC-32/ISO-HDLC, the frame check of the TWIP serial protocol.

Parameters (Rocksoft model / "CRC RevEng" catalogue name CRC-32/ISO-HDLC, the zlib/Ethernet CRC):
width 32, poly 0x04C11DB7, init 0xFFFFFFFF, refin true, refout true, xorout 0xFFFFFFFF,
check (CRC of b"123456789") 0xCBF43926.

:func:`crc32_table_driven` is the pure-Python, table-driven implementation (the reference the spec
describes, byte-for-byte what the C codec does). :func:`crc32` is the same function computed by the
standard library's ``binascii.crc32`` (C speed), used on the hot path; the tests prove both agree with
each other and with an independent implementation. Both take the previous *result* as the running
value, so ``crc32(b, crc32(a)) == crc32(a + b)``.
"""

from __future__ import annotations

import binascii

BytesLike = bytes | bytearray | memoryview

CRC32_POLY = 0x04C11DB7
CRC32_POLY_REFLECTED = 0xEDB88320
CRC32_INIT = 0xFFFFFFFF
CRC32_XOROUT = 0xFFFFFFFF
CRC32_CHECK = 0xCBF43926  # crc32(b"123456789")


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = (c >> 1) ^ CRC32_POLY_REFLECTED if c & 1 else c >> 1
        table.append(c)
    return tuple(table)


CRC32_TABLE: tuple[int, ...] = _make_table()


def crc32_table_driven(data: BytesLike, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC of ``data``, continuing from a previous result ``crc`` (0 to start)."""
    table = CRC32_TABLE
    register = crc ^ CRC32_XOROUT  # undo the previous final XOR: the running register
    for byte in memoryview(data).cast("B"):
        register = (register >> 8) ^ table[(register ^ byte) & 0xFF]
    return register ^ CRC32_XOROUT


def crc32(data: BytesLike, crc: int = 0) -> int:
    """Same as :func:`crc32_table_driven`, at C speed (``binascii.crc32``)."""
    return binascii.crc32(data, crc)
