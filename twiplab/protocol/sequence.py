"""Sequence numbers: one tracker for every link (serial frames, CAN messages, a recorded stream in bulk).

Each direction (the device's frames, the host's frames) carries its own u8 counter, +1 per frame
(``protocols/README.md``). Against the latest number seen in that direction, a frame's number is

* one ahead: in order;
* 2..127 ahead: ``delta − 1`` frames are missing (``sequence_gaps``, and per direction);
* the same: a duplicate (``duplicate_frames``);
* behind (128..255 ahead, modulo 256): late, reordered (``late_frames``); the latest number is kept.

The first frame of a direction only starts the count.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from .info import DEVICE_TO_HOST, HOST_TO_DEVICE

DIRECTIONS = (DEVICE_TO_HOST, HOST_TO_DEVICE)  # direction index → direction name


class SequenceCounters(Protocol):
    """The counters a tracker adds to (the serial decoder's and the CAN reassembler's statistics)."""

    sequence_gaps: int
    duplicate_frames: int
    late_frames: int
    gaps_by_direction: dict[str, int]


class SequenceTracker:
    """Counts gaps, duplicates and late frames of both directions into ``counters``."""

    __slots__ = ("counters", "last")

    def __init__(self, counters: SequenceCounters) -> None:
        self.counters = counters
        self.last = [-1, -1]  # the latest sequence number per direction index, -1: none yet

    def track(self, direction: int, seq: int) -> None:
        """One frame of direction index ``direction`` with sequence number ``seq``."""
        last = self.last
        previous = last[direction]
        if previous < 0:
            last[direction] = seq
            return
        delta = (seq - previous) & 0xFF
        if delta == 1:  # in order: the usual case
            last[direction] = seq
        elif delta == 0:
            self.counters.duplicate_frames += 1
        elif delta < 128:
            counters = self.counters
            counters.sequence_gaps += delta - 1
            counters.gaps_by_direction[DIRECTIONS[direction]] += delta - 1
            last[direction] = seq
        else:
            self.counters.late_frames += 1

    def track_many(self, direction: int, seqs: Sequence[int]) -> None:
        """Many frames of one direction, in order (a recorded stream): the same counts as :meth:`track`
        frame by frame, with numpy when every step is forward (no duplicate, no late frame)."""
        if not len(seqs):
            return
        previous = self.last[direction]
        s = np.asarray(seqs, dtype=np.int64)
        if previous >= 0:
            s = np.concatenate(([previous], s))
        delta = (s[1:] - s[:-1]) & 0xFF
        if ((delta >= 1) & (delta < 128)).all():
            gaps = int((delta - 1).sum())
            if gaps:
                self.counters.sequence_gaps += gaps
                self.counters.gaps_by_direction[DIRECTIONS[direction]] += gaps
            self.last[direction] = int(s[-1])
            return
        for seq in seqs:
            self.track(direction, int(seq))
