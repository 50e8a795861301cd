"""ThreadedSink: the log writer's thread loses nothing, raises a full disk in the caller's thread, and
drains at once when woken."""

from __future__ import annotations

import errno
import os
import threading
from collections.abc import Sequence
from typing import Any

import pytest

from twiplab.log.reader import read_log
from twiplab.log.records import PLANT_STATE
from twiplab.log.threaded import ThreadedSink
from twiplab.log.writer import LogWriter


def _state(k: int) -> tuple:
    return (k * 1e-3, 0.5 * k, -0.25 * k, k * 1e-6, 0.0, 1.0, k % 2 == 0)


def _calls(sink: Any, wake: bool) -> None:
    sink.metadata("twiplab.experiment", {"name": "threaded", "resolved": "{}"})
    for k in range(3000):
        sink.write(PLANT_STATE, k * 1_000_000, _state(k))
        if wake and k % 500 == 0:
            sink.wake()
    ks = range(3000, 3100)
    columns = [list(c) for c in zip(*(_state(k) for k in ks), strict=True)]
    sink.write_columns(PLANT_STATE, [k * 1_000_000 for k in ks], columns)


def test_the_file_is_the_one_the_writer_makes_alone_nothing_lost(tmp_path):
    direct = LogWriter(tmp_path / "direct.mcap", epoch_ns=0)
    _calls(direct, wake=False)
    direct.close()
    sink = ThreadedSink(LogWriter(tmp_path / "threaded.mcap", epoch_ns=0), interval_s=0.001)
    _calls(sink, wake=True)
    sink.close()  # drains what the thread had not taken yet
    got, want = read_log(tmp_path / "threaded.mcap"), read_log(tmp_path / "direct.mcap")
    state = got.topic("/twip/state")
    for name in ("t_s", "wheel_angle_rad", "wheel_rate_rad_s", "pitch_rad", "is_estimate"):
        assert state[name].tolist() == want.topic("/twip/state")[name].tolist()
    assert state["t_s"].tolist() == [k * 1e-3 for k in range(3100)]  # every row, in the order written
    assert state["wheel_rate_rad_s"].tolist() == [-0.25 * k for k in range(3100)]
    assert got.metadata["twiplab.experiment"]["name"] == "threaded"


class _Recorder:
    """An inner sink that says when the thread handed it a record."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, Sequence[Any]]] = []
        self.arrived = threading.Event()
        self.closed = False

    def write(self, spec: Any, t_ns: int, values: Sequence[Any], sequence: int = 0) -> None:
        self.rows.append((t_ns, values))
        self.arrived.set()

    def metadata(self, name: str, values: dict[str, str]) -> None:
        pass

    def close(self) -> None:
        self.closed = True


def test_wake_drains_now_not_at_the_next_interval():
    inner = _Recorder()
    sink = ThreadedSink(inner, interval_s=3600.0)  # its own timer would wait an hour
    try:
        sink.write(PLANT_STATE, 1, _state(1))
        sink.wake()
        assert inner.arrived.wait(30.0)
        assert inner.rows == [(1, _state(1))]
        inner.arrived.clear()
        sink.write(PLANT_STATE, 2, _state(2))  # a later wake drains the rows queued after the first
        sink.wake()
        assert inner.arrived.wait(30.0)
        assert inner.rows[-1] == (2, _state(2))
    finally:
        sink.close()
    assert inner.closed


def test_a_disk_that_fills_mid_run_is_raised_by_the_next_write_and_by_close(tmp_path):
    file = open(tmp_path / "full.mcap", "wb")  # noqa: SIM115 (the writer owns it)
    sink = ThreadedSink(LogWriter(file, flush_interval_s=0.01, epoch_ns=0), interval_s=3600.0)
    full = os.open("/dev/full", os.O_WRONLY)
    os.dup2(full, file.fileno())  # from now on every write to the log's file is the kernel's ENOSPC
    os.close(full)
    raised: OSError | None = None
    for k in range(1_000_000):
        try:
            sink.write(PLANT_STATE, k * 1_000_000, _state(k))
        except OSError as exc:
            raised = exc
            break
        if k % 50 == 0:
            sink.wake()
    assert raised is not None and raised.errno == errno.ENOSPC
    with pytest.raises(OSError) as again:
        sink.metadata("late", {})
    assert again.value.errno == errno.ENOSPC
    with pytest.raises(OSError) as closing:
        sink.close()
    assert closing.value.errno == errno.ENOSPC
