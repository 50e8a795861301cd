"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999), the serial framing of the protocol.

A frame is COBS-encoded so it contains no 0x00, then terminated by one 0x00 delimiter. These are the
general encoder/decoder (any length, 254-byte blocks); the codec inlines a faster special case for
frames shorter than 254 bytes (every TWIP frame), which needs neither 0xFF blocks nor a byte loop.
"""

from __future__ import annotations

_CODE = [bytes([n]) for n in range(256)]


class CobsError(ValueError):
    """The bytes are not a valid COBS encoding."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (the result contains no 0x00 and has no delimiter)."""
    out: list[bytes] = []
    for piece in data.split(b"\x00"):
        # A piece of 254 or more non-zero bytes is sent as 0xFF blocks of 254 bytes (no implied zero).
        while len(piece) >= 254:
            out.append(b"\xff")
            out.append(piece[:254])
            piece = piece[254:]
        out.append(_CODE[len(piece) + 1])
        out.append(piece)
    return b"".join(out)


def cobs_decode(encoded: bytes) -> bytes:
    """Decode one COBS block sequence (without its delimiter); raises :class:`CobsError`."""
    out = bytearray()
    n = len(encoded)
    i = 0
    while i < n:
        code = encoded[i]
        if code == 0:
            raise CobsError(f"zero byte at offset {i}")
        end = i + code
        if end > n:
            raise CobsError(f"code byte at offset {i} points past the end")
        block = encoded[i + 1 : end]
        if 0 in block:
            raise CobsError("zero byte inside a block")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
