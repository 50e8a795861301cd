"""Physical value -> raw wire value, used by the generated ``from_physical`` constructors."""

from __future__ import annotations

import math
import struct

FLT_MAX = 3.4028234663852886e38
_F32 = struct.Struct("<f")


def quantize_int(value: float, scale: float, minimum: int, maximum: int) -> int:
    """``value / scale`` rounded to the nearest integer (ties to even), clamped to ``minimum..maximum``.

    Raises ``ValueError`` for NaN (there is no integer to send for it).
    """
    if scale == 1 and type(value) is int:
        raw: float = value
    else:
        raw = value / scale
        if math.isnan(raw):
            raise ValueError("cannot quantise NaN to an integer field")
    if raw <= minimum:
        return minimum
    if raw >= maximum:
        return maximum
    return round(raw)


def quantize_f32(value: float) -> float:
    """``value`` rounded to the nearest float32, finite values clamped to +-FLT_MAX (inf and NaN kept)."""
    value = float(value)
    if math.isfinite(value):
        value = min(max(value, -FLT_MAX), FLT_MAX)
    return _F32.unpack(_F32.pack(value))[0]
