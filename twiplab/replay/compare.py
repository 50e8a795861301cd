"""|replayed − recorded| per quantity: the comparison every replay mode reports."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Difference:
    """|replayed − recorded| for one quantity over the compared samples."""

    name: str
    unit: str
    max_abs: float
    rms: float
    first_index: int | None  # first sample where it differs (controller: ≠ 0; plant: beyond the threshold)
    first_t: float | None
    threshold: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "unit": self.unit,
            "max_abs": self.max_abs,
            "rms": self.rms,
            "first_index": self.first_index,
            "first_t_s": self.first_t,
            "threshold": self.threshold,
        }


def difference(
    name: str, unit: str, a: np.ndarray, b: np.ndarray, t: np.ndarray, threshold: float = 0.0
) -> Difference:
    d = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    if not len(d):
        return Difference(name, unit, 0.0, 0.0, None, None, threshold)
    bad = np.flatnonzero(~(d <= threshold))  # NaN counts as differing
    first = int(bad[0]) if len(bad) else None
    finite = d[np.isfinite(d)]
    return Difference(
        name,
        unit,
        float(np.max(d)) if np.all(np.isfinite(d)) else math.inf,
        float(np.sqrt(np.mean(finite**2))) if len(finite) else math.nan,
        first,
        float(t[first]) if first is not None else None,
        threshold,
    )
