"""Controller replay of a log file in two processes from its reading on (``replay_controller_log``): the
same replay, the same recording and the same errors as reading it whole and replaying it in one process;
and wherever the second process cannot give its part (no fork, an error, its death, a stop, a damaged
file, a busy machine), the one-process path."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, ROOT, run_cli
from twiplab import pipe_blocks
from twiplab import replay as r
from twiplab.errors import ConfigError, ExpressionError
from twiplab.log.inspect import read_summary
from twiplab.replay import controller as controller_mode
from twiplab.replay import second_process
from twiplab.replay.recording import ReplayError

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the second process is a fork (POSIX only)")

REPLAY = ROOT / "replay"
RECORDINGS = sorted(REPLAY.glob("*.mcap"))


@pytest.fixture(scope="module")
def device_log(tmp_path_factory) -> Path:
    """A device session written by this version's log writer (a chunk stream per topic)."""
    log = tmp_path_factory.mktemp("apart") / "device.mcap"
    done = run_cli("run", str(EXPERIMENTS / "paper_sil.yaml"), "-o", str(log), "--set", "run.duration_s=1.5")
    assert done.returncode == 0, done.stderr
    return log


def _in_one_process(path: Path, overrides: list[str] | None = None) -> r.ControllerReplay:
    return r.replay_controller(r.load_recording(path, need_truth=False), overrides, split=False)


def _same_recording(a: r.Recording, b: r.Recording) -> None:
    """Every part of two recordings equal: the log's topics column by column (bytes joined), its state,
    and what was re-decoded from the frames."""
    assert a.log.topics.keys() == b.log.topics.keys()
    for topic, ta in a.log.topics.items():
        tb = b.log.topics[topic]
        assert np.array_equal(ta.log_time_ns, tb.log_time_ns), topic
        assert ta.columns.keys() == tb.columns.keys(), topic
        for name, column in ta.columns.items():
            assert np.array_equal(column, tb.columns[name]), (topic, name)
        assert {k: (j.data, j.lengths.tolist()) for k, j in ta.joined.items()} == {
            k: (j.data, j.lengths.tolist()) for k, j in tb.joined.items()
        }, topic
    for name in ("complete", "problem", "damage", "undecodable", "metadata", "channels", "chunks_read"):
        assert getattr(a.log, name) == getattr(b.log, name), name
    for name in ("kind", "link_kind", "info", "start_command", "rx_stats", "device_resets", "events"):
        assert getattr(a, name) == getattr(b, name), name
    assert np.array_equal(a.telemetry_array, b.telemetry_array)
    assert np.array_equal(a.command_array, b.command_array)


@pytest.mark.parametrize("path", RECORDINGS, ids=[p.stem for p in RECORDINGS])
def test_two_processes_from_the_reading_on_give_the_replay_of_one(path):
    apart = r.replay_controller_log(path, split=True)
    here = _in_one_process(path)
    assert apart.processes == 2
    assert apart.to_json() == here.to_json()
    assert np.array_equal(apart.duty_replayed_bp, here.duty_replayed_bp)
    assert np.array_equal(apart.duty_recorded_bp, here.duty_recorded_bp)
    _same_recording(apart.recording, here.recording)
    # its arrays are the caller's to change, as those of a recording read in one process
    assert apart.recording.log.topic("/twip/state")["pitch_rad"].flags.writeable


@pytest.mark.parametrize("overrides", [["controller.rho=3.0"], ["controller.type=lqr"]])
def test_two_processes_replay_with_overrides_as_one(device_log, overrides):
    apart = r.replay_controller_log(device_log, overrides, split=True)
    here = _in_one_process(device_log, overrides)
    assert apart.processes == 2 and not here.exact
    assert apart.to_json() == here.to_json()
    assert np.array_equal(apart.duty_replayed_bp, here.duty_replayed_bp)


def test_a_log_of_this_writer_replays_exactly_in_two_processes(device_log):
    apart = r.replay_controller_log(device_log, split=True)
    here = _in_one_process(device_log)
    assert apart.processes == 2 and apart.exact and apart.samples >= 1400
    assert apart.to_json() == here.to_json()
    _same_recording(apart.recording, here.recording)


def _chunk_of(path: Path, topic: str) -> tuple[int, int]:
    """(offset, length) of a chunk holding only ``topic``'s messages, past its first (the session has
    begun: what precedes it is read)."""
    with open(path, "rb") as fh:
        summary = read_summary(fh)
    assert summary is not None
    cid = next(c for c, ch in summary.channels.items() if ch.topic == topic)
    chunks = [c for c in summary.chunks if set(c.message_index_offsets) == {cid}]
    assert len(chunks) >= 3
    return chunks[len(chunks) // 2].offset, chunks[len(chunks) // 2].length


@pytest.mark.parametrize("topic", ["/link/rx", "/twip/state", "/twip/control"])
def test_a_damaged_file_is_read_whole_and_said_to_be_damaged_as_before(device_log, tmp_path, topic):
    """A flipped bit in a chunk of what this process reads, of what the second one reads, or of neither:
    the replay, the damage named and the recording are those of one process reading the file whole."""
    offset, length = _chunk_of(device_log, topic)
    data = bytearray(device_log.read_bytes())
    data[offset + length // 2] ^= 0x10
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    apart = r.replay_controller_log(damaged, split=True)
    here = _in_one_process(damaged)
    assert apart.processes == 1  # (read and replayed in this process)
    assert apart.recording.log.damage and apart.recording.log.damage == here.recording.log.damage
    assert apart.to_json() == here.to_json()
    _same_recording(apart.recording, here.recording)


def test_a_cut_file_is_read_whole_as_before(device_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(device_log.read_bytes()[: device_log.stat().st_size * 2 // 3])
    apart = r.replay_controller_log(cut, split=True)
    here = _in_one_process(cut)
    assert apart.processes == 1 and not apart.recording.log.complete
    assert apart.to_json() == here.to_json()
    assert apart.recording.end_note == here.recording.end_note and "cut short" in here.recording.end_note


def _error(call) -> str:
    with pytest.raises(Exception) as caught:  # whichever error: the same in both
        call()
    return f"{type(caught.value).__name__}: {caught.value}"


@pytest.mark.parametrize(
    ("what", "overrides"),
    [
        ("a missing file", None),
        ("a simulation's log (no device session)", None),
        ("a bad override", ["controller.rho=abc"]),
        ("a controller error from t = 0.3 s on", ["controller.beta=log(0.3 - t)"]),
    ],
)
def test_errors_are_raised_as_in_one_process(device_log, tmp_path, what, overrides):
    path = device_log
    if what == "a missing file":
        path = tmp_path / "none.mcap"
    elif what.startswith("a simulation"):
        path = tmp_path / "sim.mcap"
        sim = run_cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=0.2",
                      "-o", str(path))  # fmt: skip
        assert sim.returncode == 0, sim.stderr
    apart = _error(lambda: r.replay_controller_log(path, overrides, split=True))
    here = _error(lambda: _in_one_process(path, overrides))
    assert apart == here
    kind = {"a bad override": ConfigError, "a controller error from t = 0.3 s on": ExpressionError}
    assert apart.startswith(kind.get(what, ReplayError).__name__)


def test_a_second_process_that_fails_or_dies_leaves_the_replay_to_this_one(device_log, monkeypatch):
    here = _in_one_process(device_log)

    def fails(*_args: object) -> None:
        raise RuntimeError("the second process fails")

    monkeypatch.setattr(controller_mode, "_sent_part_process", fails)
    failed = r.replay_controller_log(device_log, split=True)
    assert failed.processes == 1 and failed.to_json() == here.to_json()
    monkeypatch.undo()

    def dies(*_args: object) -> None:
        os._exit(9)  # killed mid-way: no answer, no status 0

    monkeypatch.setattr(controller_mode, "_controlled", dies)
    died = r.replay_controller_log(device_log, split=True)
    assert died.processes == 1 and died.to_json() == here.to_json()


def test_a_refused_fork_leaves_the_replay_to_this_one(device_log, monkeypatch):
    def no_fork() -> int:
        raise BlockingIOError(11, "Resource temporarily unavailable")  # what a limit on processes gives

    monkeypatch.setattr(os, "fork", no_fork)
    res = r.replay_controller_log(device_log, split=True)
    assert res.processes == 1 and res.to_json() == _in_one_process(device_log).to_json()


@pytest.mark.timeout(60)  # a process left behind would hang the wait
def test_a_replay_stopped_midway_ends_its_second_process(device_log, monkeypatch):
    """Ctrl-C in the estimator while the second process reads or controls: it comes through, and the
    second process has ended and been waited for."""
    monkeypatch.setattr(controller_mode, "_BLOCK", 100)  # several blocks sent before the stop
    sent = []
    block = controller_mode._estimates_block

    def stopped(*args: np.ndarray) -> bytes:
        if len(sent) == 5:
            raise KeyboardInterrupt
        sent.append(1)
        return block(*args)

    monkeypatch.setattr(controller_mode, "_estimates_block", stopped)
    with pytest.raises(KeyboardInterrupt):
        r.replay_controller_log(device_log, split=True)
    with pytest.raises(ChildProcessError):
        os.waitpid(-1, os.WNOHANG)  # no child of this process is left


def test_the_split_is_chosen_for_a_big_log_on_an_idle_machine(device_log, monkeypatch):
    monkeypatch.setattr(controller_mode, "SPLIT_BYTES", device_log.stat().st_size)
    monkeypatch.setattr(second_process, "others_running", lambda: 0.0)
    monkeypatch.setattr(second_process.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(second_process.os, "sched_getaffinity", lambda _pid: {0, 1}, raising=False)
    assert r.replay_controller_log(device_log).processes == 2
    monkeypatch.setattr(second_process, "others_running", lambda: 1.0)  # the other core is busy
    assert r.replay_controller_log(device_log).processes == 1
    monkeypatch.setattr(second_process, "others_running", lambda: 0.0)
    monkeypatch.setattr(controller_mode, "SPLIT_BYTES", device_log.stat().st_size + 1)  # a smaller log
    assert r.replay_controller_log(device_log).processes == 1
    monkeypatch.setattr(controller_mode, "SPLIT_BYTES", 0)
    monkeypatch.setattr(controller_mode, "SPLIT_SAMPLES", 0)  # (the controller's own split too)
    assert r.replay_controller_log(device_log, split=False).processes == 1  # asked for one process


def test_others_running_counts_the_tasks_runnable_now_less_this_one(tmp_path, monkeypatch):
    loadavg = tmp_path / "loadavg"
    loadavg.write_text("0.52 0.58 0.59 3/467 12345\n")
    assert second_process.others_running(str(loadavg)) == 2.0
    # where the system does not say: the 1-minute load average
    monkeypatch.setattr(second_process.os, "getloadavg", lambda: (1.25, 1.0, 0.5))
    assert second_process.others_running(str(tmp_path / "none")) == 1.25
    loadavg.write_text("garbled\n")
    assert second_process.others_running(str(loadavg)) == 1.25


def test_an_object_through_the_side_file_comes_back_whole_and_writable(tmp_path):
    columns = {"pitch_rad": np.linspace(-1.0, 1.0, 1001), "mode": np.arange(7, dtype=np.int8)}
    obj = ("a text", columns, [1, 2.5, None])
    fd = os.open(tmp_path / "side", os.O_RDWR | os.O_CREAT)
    try:
        with open(fd, "wb", closefd=False) as side:
            second_process.write_object(side, obj)
        got = second_process.mapped_object(fd)
        assert got is not None
        text, back, rest = got[0]
        assert (text, rest) == ("a text", [1, 2.5, None])
        for name, column in columns.items():
            assert back[name].dtype == column.dtype and np.array_equal(back[name], column)
            assert back[name].flags.writeable and back[name].flags.aligned
        back["pitch_rad"][0] = 5.0  # copy-on-write: the file is not changed
        assert second_process.mapped_object(fd)[0][1]["pitch_rad"][0] == -1.0  # type: ignore[index]
        os.truncate(fd, os.fstat(fd).st_size - 100)  # a second process that died while writing it
        assert second_process.mapped_object(fd) is None
        os.truncate(fd, 0)
        assert second_process.mapped_object(fd) is None
    finally:
        os.close(fd)


def test_a_second_process_reports_how_it_ended():
    def echo(src, out, _side) -> None:
        while block := pipe_blocks.read_block(src):
            pipe_blocks.write_block(out, block[::-1])

    with second_process.SecondProcess(echo) as second:
        assert second.send(b"abc") and second.receive() == b"cba"
        assert second.end()
    assert second.close()

    def raises(src, _out, _side) -> None:
        pipe_blocks.read_block(src)
        raise ValueError("no")

    with second_process.SecondProcess(raises) as failing:
        failing.send(pickle.dumps(1))
    assert not failing.close()  # status 1
    with pytest.raises(ChildProcessError):
        os.waitpid(-1, os.WNOHANG)


@pytest.mark.timeout(60)  # a send that waited for the second process would hang here
def test_sending_never_waits_for_a_busy_second_process_and_loses_nothing():
    """While the second process does something else (here: waits to be let go), every block is sent
    at once, beyond what its pipe holds; it gets all of them, in order, when it reads."""
    let_go, go = os.pipe()

    def busy_then_reads(src, out, _side) -> None:
        os.read(let_go, 1)
        got = []
        while block := pipe_blocks.read_block(src):
            got.append(block)
        pipe_blocks.write_block(out, pickle.dumps(got))

    blocks = [bytes([k]) * 100_000 for k in range(40)]  # 4 MB: more than the pipe holds
    with second_process.SecondProcess(busy_then_reads) as second:
        assert all(second.send(b) for b in blocks)
        os.write(go, b"!")
        assert second.end()
        answer = second.receive()
    assert second.close()
    os.close(let_go)
    os.close(go)
    assert answer is not None and pickle.loads(answer) == blocks
