"""ProcessSink: the MCAP log written by a process of its own. The file is the one a LogWriter in this
process makes from the same calls; the rows handed off survive this process's SIGKILL; the writer's
failures (a full disk, its death, a hang) are raised here and stop the daemon, disarmed."""

from __future__ import annotations

import errno
import io
import os
import signal
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from tests.conftest import EXPERIMENTS, gone
from tests.test_log_writer_rows import TELEMETRY
from tests.test_log_writer_rows import rows as any_row
from twiplab import protocol
from twiplab.config import load_experiment
from twiplab.daemon import WIRE_SPECS, Daemon
from twiplab.log.process import BACKGROUND_NICE, PIPE_BYTES, ProcessSink
from twiplab.log.reader import read_log
from twiplab.log.records import EVENT, PLANT_STATE
from twiplab.log.writer import MAX_PENDING_ROWS, LogWriter
from twiplab.realtime import apply as apply_realtime
from twiplab.session import open_link, place_log_writer, write_run_header

SIL = EXPERIMENTS / "paper_sil.yaml"


def _state(k: int) -> tuple:
    return (k * 1e-3, 0.5 * k, -0.25 * k, k * 1e-6, 0.0, 1.0, k % 2 == 0)


def _calls(sink, rows: int = 3000) -> None:
    """Rows, namedtuples, bytes rows, a block of columns and metadata, mixed on one topic."""
    sink.metadata("twiplab.experiment", {"name": "process", "resolved": "{}"})
    command = WIRE_SPECS[protocol.Command]
    for k in range(rows):
        sink.write(PLANT_STATE, k * 1_000_000, _state(k))
        sink.write(command, k * 1_000_000, protocol.Command(k % 100, -(k % 100), 1, k % 65536), k)
        if k % 700 == 0:
            sink.write(EVENT, k * 1_000_000, (k * 1e-3, "info", "mark", f"row {k}"))
    ks = range(rows, rows + 100)
    columns = [list(c) for c in zip(*(_state(k) for k in ks), strict=True)]
    sink.write_columns(PLANT_STATE, [k * 1_000_000 for k in ks], columns)
    sink.write(PLANT_STATE, (rows + 100) * 1_000_000, _state(rows + 100))
    sink.metadata("late", {"a": "b"})


def test_the_file_is_byte_for_byte_the_one_a_writer_in_this_process_makes(tmp_path):
    direct = LogWriter(tmp_path / "direct.mcap", epoch_ns=0, flush_interval_s=0.2)
    _calls(direct)
    direct.close()
    sink = ProcessSink(tmp_path / "process.mcap", epoch_ns=0, flush_interval_s=0.2)
    _calls(sink)
    sink.close()
    assert (tmp_path / "process.mcap").read_bytes() == (tmp_path / "direct.mcap").read_bytes()
    state = read_log(tmp_path / "process.mcap").topic("/twip/state")
    assert state["t_s"].tolist() == [k * 1e-3 for k in range(3101)]  # every row, in the order written


# what a loop does with its log: rows (log time steps of 0-3 × 5 ms: bursts at one time too), wakes,
# metadata and columns between them
_STEP_NS = 5_000_000
calls = st.lists(
    st.one_of(
        st.tuples(st.just("row"), any_row, st.integers(0, 255), st.integers(0, 3)),
        st.tuples(
            st.just("rows"), st.lists(st.tuples(any_row, st.integers(0, 255)), max_size=12), st.integers(0, 3)
        ),
        st.tuples(st.just("wake")),
        st.tuples(st.just("metadata"), st.integers(0, 9)),
        st.tuples(st.just("columns"), st.integers(1, 4)),
    ),
    min_size=1,
    max_size=400,
)


def _make(sink, made: list) -> None:
    t_ns = 0
    for call in made:
        if call[0] == "row":
            (spec, row), sequence, step = call[1:]
            t_ns += step * _STEP_NS
            sink.write(spec, t_ns, row, sequence)
        elif call[0] == "rows":  # a tick's rows at one time in one call (the daemon's way)
            t_ns += call[2] * _STEP_NS
            sink.write_rows(t_ns, [(spec, row, sequence) for (spec, row), sequence in call[1]])
        elif call[0] == "wake":
            getattr(sink, "wake", lambda: None)()
        elif call[0] == "metadata":
            sink.metadata(f"note{call[1]}", {"at_ns": str(t_ns)})
        else:
            ks = range(call[1])
            columns = [list(c) for c in zip(*(_state(k) for k in ks), strict=True)]
            sink.write_columns(PLANT_STATE, [t_ns] * call[1], columns)


@settings(max_examples=12, deadline=None)
@given(calls)
def test_any_mix_of_rows_wakes_metadata_and_columns_gives_a_writers_bytes(tmp_path_factory, made):
    """Fixed-layout rows go packed, rows that do not pack (an enum value beyond one byte) and LinkBytes
    rows go as values, one by one or a tick's at a time (``write_rows``: LogWriter's is its ``write`` of
    each), between blocks, wakes (a batch each), metadata and columns: the same file."""
    tmp_path = tmp_path_factory.mktemp("mix")
    direct = LogWriter(tmp_path / "direct.mcap", epoch_ns=0, flush_interval_s=0.2)
    _make(direct, made)
    direct.close()
    sink = ProcessSink(tmp_path / "process.mcap", epoch_ns=0, flush_interval_s=0.2)
    _make(sink, made)
    sink.close()
    assert (tmp_path / "process.mcap").read_bytes() == (tmp_path / "direct.mcap").read_bytes()


def test_a_block_full_of_rows_at_one_time_is_written_where_a_writer_writes_it(tmp_path):
    """More rows at one log time than a writer holds a channel (MAX_PENDING_ROWS): the block ends at the
    same row, with metadata and wakes in between (metadata ships what was packed so far) and rows that do
    not pack (an enum value beyond one byte: the block's rows of the topic go as values, and count)."""
    odd = [1] * len(TELEMETRY.fields)
    odd[TELEMETRY.field_names.index("device_mode")] = 200
    odd_at = {MAX_PENDING_ROWS + 15000, 2 * MAX_PENDING_ROWS + 1000}  # in the second and third block

    def burst(sink) -> None:
        for k in range(2 * MAX_PENDING_ROWS + MAX_PENDING_ROWS // 10):  # (blocks: 20000, 20000, 2000)
            sink.write(TELEMETRY, 1_000_000, odd if k in odd_at else [k % 100] * len(odd), k)
            if k % 2 == 0:  # (this topic's block is never the full one)
                sink.write(PLANT_STATE, 1_000_000, _state(k))
            if k % 7001 == 0 and k < MAX_PENDING_ROWS:
                sink.metadata("mark", {"k": str(k)})
            if k % 3001 == 0:
                getattr(sink, "wake", lambda: None)()
        sink.write(PLANT_STATE, 2_000_000, _state(0))

    small = 1 << 16  # (each block in chunks of its own: where a block ends shows on the file)
    direct = LogWriter(tmp_path / "direct.mcap", epoch_ns=0, max_chunk_bytes=small)
    burst(direct)
    direct.close()
    sink = ProcessSink(tmp_path / "process.mcap", epoch_ns=0, max_chunk_bytes=small)
    burst(sink)
    sink.close()
    assert (tmp_path / "process.mcap").read_bytes() == (tmp_path / "direct.mcap").read_bytes()
    telemetry = read_log(tmp_path / "process.mcap").topic(TELEMETRY.topic)
    assert telemetry["device_mode"].tolist().count(200) == 2


class _Both:
    def __init__(self, *sinks) -> None:
        self.sinks = sinks

    def metadata(self, name: str, values: dict[str, str]) -> None:
        for s in self.sinks:
            s.metadata(name, values)


def test_a_lockstep_run_logs_the_same_bytes_through_the_process_as_in_it(tmp_path):
    """The daemon's own calls, to both sinks in one run; the wall-clock epoch is the parent's."""
    exp = load_experiment(SIL, ["run.duration_s=0.5"])
    link, truth, _server = open_link(exp)
    sink = ProcessSink(tmp_path / "process.mcap")  # the wall clock, as twiplab run opens it
    direct = LogWriter(tmp_path / "direct.mcap", epoch_ns=sink.epoch_ns, clock="wall")
    try:
        write_run_header(_Both(sink, direct), exp, link)  # (one header: it holds the time it was made)
        daemon = Daemon(exp, link, [sink, direct], truth=truth, out=io.StringIO())
        assert daemon.run().reason == "end"
    finally:
        sink.close()
        direct.close()
        link.close()
    got = (tmp_path / "process.mcap").read_bytes()
    assert got == (tmp_path / "direct.mcap").read_bytes()
    log = read_log(tmp_path / "process.mcap")
    assert log.metadata["twiplab.clock"]["clock"] == "wall"
    assert len(log.topic("/wire/telemetry")) == daemon.telemetry_count
    # shipped at the first wake after each block (0.1 s of log time) ended, not in the loop's writes
    assert 5 <= sink.batches <= 5 + 4  # (and the header's two metadata, the last rows, the summary)


def test_a_writer_that_falls_behind_costs_memory_not_a_blocked_loop_and_loses_nothing(tmp_path):
    direct = LogWriter(tmp_path / "direct.mcap", epoch_ns=0)
    sink = ProcessSink(tmp_path / "process.mcap", epoch_ns=0)
    os.kill(sink.pid, signal.SIGSTOP)  # the writer takes nothing for now
    try:
        k = 0
        while sink.backlog_bytes <= PIPE_BYTES:  # more than the pipe holds: the rest waits here
            for s in (sink, direct):
                s.write(PLANT_STATE, k * 1_000_000, _state(k))
                s.write(EVENT, k * 1_000_000, (k * 1e-3, "info", "filler", "x" * 200))
            sink.wake()
            k += 1
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    sink.close()
    direct.close()
    assert sink.backlog_bytes == 0
    assert (tmp_path / "process.mcap").read_bytes() == (tmp_path / "direct.mcap").read_bytes()


HANDED_OFF_THEN_KILLED = """
import os, signal, sys
from twiplab.log.process import ProcessSink
from twiplab.log.records import PLANT_STATE
sink = ProcessSink(sys.argv[1], flush_interval_s=3600.0)  # its own chunks would wait an hour
print(sink.pid, flush=True)
for k in range(int(sys.argv[2])):
    sink.write(PLANT_STATE, k * 1_000_000, (k * 1e-3, 0.5 * k, -0.25 * k, k * 1e-6, 0.0, 1.0, True))
sink.wake()
assert sink.backlog_bytes == 0  # all in the pipe
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_rows_handed_off_survive_a_sigkill_of_the_loops_process_in_a_complete_file(tmp_path):
    out = tmp_path / "killed.mcap"
    n = 5000
    helper = subprocess.Popen(
        [sys.executable, "-c", HANDED_OFF_THEN_KILLED, str(out), str(n)], stdout=subprocess.PIPE, text=True
    )
    assert helper.stdout is not None
    writer_pid = int(helper.stdout.readline())
    assert helper.wait(60) == -signal.SIGKILL
    assert gone(writer_pid)  # it saw the end of its pipe and finished the file
    log = read_log(out)
    assert log.complete and not log.damage  # its summary and footer written, every CRC right
    assert log.topic("/twip/state")["t_s"].tolist() == [k * 1e-3 for k in range(n)]
    with open(out, "rb") as f:  # the mcap library's reader agrees, from the summary's chunk indexes
        reader = make_reader(f)
        assert reader.get_summary() is not None
        assert sum(1 for _ in reader.iter_messages(topics=["/twip/state"])) == n


def test_a_disk_full_for_the_writer_is_raised_here_with_its_errno(tmp_path):
    with open("/dev/full", "wb") as full:  # every write of the writer's is the kernel's ENOSPC
        sink = ProcessSink(full, epoch_ns=0)
    raised: OSError | None = None
    for k in range(1_000_000):
        try:
            sink.write(PLANT_STATE, k * 1_000_000, _state(k))
        except OSError as exc:
            raised = exc
            break
        sink.wake()
    assert raised is not None and raised.errno == errno.ENOSPC, raised
    sink.wake()  # (never raises: the daemon wakes its sinks outside its error handling)
    for late in (
        lambda: sink.metadata("late", {}),
        lambda: sink.write(PLANT_STATE, 0, _state(0)),
        sink.close,
    ):
        with pytest.raises(OSError) as again:
            late()
        assert again.value.errno == errno.ENOSPC


FILE_SIZE_LIMITED = """
import errno, resource, signal, sys
from twiplab.log.process import ProcessSink
from twiplab.log.records import PLANT_STATE
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # past the limit a write fails (EFBIG), for the writer too
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
sink = ProcessSink(sys.argv[1], flush_interval_s=0.05)
got = []
for k in range(10_000_000):
    try:
        sink.write(PLANT_STATE, k * 1_000_000, (k * 1e-3, 0.5 * k, -0.25 * k, k * 1e-6, 0.0, 1.0, True))
    except OSError as exc:
        got.append(exc.errno)
        break
for late in (lambda: sink.metadata("late", {}), sink.close):
    try:
        late()
    except OSError as exc:
        got.append(exc.errno)
print(got == [errno.EFBIG] * 3, got)
"""


def test_a_write_that_fails_mid_run_in_the_writer_is_raised_by_write_metadata_and_close(tmp_path):
    out = tmp_path / "limited.mcap"
    done = subprocess.run(
        [sys.executable, "-c", FILE_SIZE_LIMITED, str(out)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("True"), done.stdout
    assert 100_000 < out.stat().st_size <= 200_000  # it failed mid-run, not at the start


class _KillsItsWriter:
    """A ProcessSink whose writer process is killed (SIGKILL, by its PID) after ``after`` rows."""

    def __init__(self, sink: ProcessSink, after: int) -> None:
        self.sink, self.after, self.rows = sink, after, 0
        self.metadata, self.write_columns, self.wake = sink.metadata, sink.write_columns, sink.wake

    def write(self, spec, t_ns, values, sequence=0) -> None:
        self.rows += 1
        if self.rows == self.after:
            os.kill(self.sink.pid, signal.SIGKILL)
            assert gone(self.sink.pid)
        self.sink.write(spec, t_ns, values, sequence)

    def write_rows(self, t_ns, rows) -> None:
        for spec, values, sequence in rows:
            self.write(spec, t_ns, values, sequence)

    def close(self) -> None:
        self.sink.close()


def test_a_writer_killed_mid_run_stops_the_daemon_disarmed_with_its_pid_and_signal(tmp_path):
    exp = load_experiment(SIL, ["run.duration_s=30"])
    link, truth, _server = open_link(exp)
    sink = ProcessSink(tmp_path / "killed.mcap")
    try:
        daemon = Daemon(exp, link, [_KillsItsWriter(sink, after=9 * 500)], truth=truth, out=io.StringIO())
        outcome = daemon.run()
    finally:
        link.close()
    assert outcome.reason == "log_write" and outcome.exit_code == 1
    assert f"the log writer process (pid {sink.pid}) was killed by SIGKILL" in outcome.message
    assert outcome.message.endswith("disarmed, stopped")
    assert daemon.disarm_written and daemon.t < 1.0  # stopped at once, the board told to disarm
    with pytest.raises(OSError, match="killed by SIGKILL"):
        sink.close()


def test_a_stop_signal_sent_to_the_writer_finishes_its_file_and_is_raised_here(tmp_path):
    out = tmp_path / "stopped.mcap"
    sink = ProcessSink(out, epoch_ns=0)
    for k in range(1000):
        sink.write(PLANT_STATE, k * 1_000_000, _state(k))
    sink.wake()
    assert sink.backlog_bytes == 0  # all in the pipe before the signal
    os.kill(sink.pid, signal.SIGTERM)
    assert gone(sink.pid)
    with pytest.raises(OSError, match=f"pid {sink.pid}.*stopped by SIGTERM"):
        for k in range(1000, 1_000_000):  # (raised once the writer's end of the pipe is gone)
            sink.write(PLANT_STATE, k * 1_000_000, _state(k))
            sink.wake()
    with pytest.raises(OSError, match="SIGTERM"):
        sink.close()
    log = read_log(out)
    assert log.complete
    assert log.topic("/twip/state")["t_s"].tolist()[:1000] == [k * 1e-3 for k in range(1000)]


def test_close_of_a_sink_whose_writer_hangs_gives_up_with_a_clear_error(tmp_path):
    sink = ProcessSink(tmp_path / "hung.mcap", close_timeout_s=0.5)
    sink.write(PLANT_STATE, 0, _state(0))
    os.kill(sink.pid, signal.SIGSTOP)  # it never finishes the file
    with pytest.raises(OSError) as closing:
        sink.close()
    assert closing.value.errno == errno.ETIMEDOUT
    assert f"log writer process (pid {sink.pid}) did not finish the log within 0.5 s" in str(closing.value)
    assert gone(sink.pid, 0)  # stopped and reaped: nothing is left behind


def test_the_writer_does_not_get_the_terminals_ctrl_c(tmp_path):
    sink = ProcessSink(tmp_path / "session.mcap")
    try:
        assert os.getsid(sink.pid) == sink.pid != os.getsid(0)  # a session (and process group) of its own
    finally:
        sink.close()


def test_a_background_writer_yields_the_cpu_to_the_loop_a_default_one_runs_as_we_do(tmp_path):
    """Lockstep's writer (background=True) is SCHED_BATCH at nice +10: on a busy machine its wake-ups do
    not preempt the loop; the real-time one keeps the scheduling it was started with."""
    background = ProcessSink(tmp_path / "background.mcap", background=True)
    default = ProcessSink(tmp_path / "default.mcap")
    try:
        assert background.background
        assert os.sched_getscheduler(background.pid) == os.SCHED_BATCH
        assert os.getpriority(os.PRIO_PROCESS, background.pid) == BACKGROUND_NICE
        assert not default.background
        assert os.sched_getscheduler(default.pid) == os.sched_getscheduler(0)
        assert os.getpriority(os.PRIO_PROCESS, default.pid) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        background.close()
        default.close()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs a CPU besides the loop's")
def test_the_writer_runs_at_normal_priority_off_the_loops_cpu_and_says_so(tmp_path):
    sink = ProcessSink(tmp_path / "placed.mcap")
    try:
        shared = apply_realtime(priority=None, cpu=None, lock_memory=False)
        answer = place_log_writer(sink.pid, shared)
        assert not answer.granted and "run.realtime.cpu" in answer.reason
        loop_cpu = min(os.sched_getaffinity(0))
        pinned = apply_realtime(priority=None, cpu=loop_cpu, lock_memory=False)
        try:
            answer = place_log_writer(sink.pid, pinned)
        finally:
            pinned.restore()
        assert answer.granted, answer
        assert answer.line() == "realtime: log writer process at normal priority, off the loop's CPU: granted"
        assert loop_cpu not in os.sched_getaffinity(sink.pid)
        assert os.sched_getscheduler(sink.pid) == os.SCHED_OTHER
    finally:
        sink.close()


@pytest.mark.parametrize(
    ("how", "signum"), [("group", signal.SIGINT), ("process", signal.SIGTERM), ("process", signal.SIGINT)]
)
def test_signals_reach_twiplab_run_not_its_writer_and_the_log_is_complete(tmp_path, how, signum):
    """Ctrl-C goes to the terminal's process group: the daemon's (the writer has a session of its own);
    SIGTERM or SIGINT to the daemon's PID. It disarms, then closes the log: complete, with its summary."""
    out = tmp_path / "stopped.mcap"
    run = subprocess.Popen(
        [
            sys.executable, "-m", "twiplab", "run", str(SIL), "-o", str(out),
            "--set", "run.duration_s=600", "--set", "run.status_rate_hz=20",
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    assert run.stderr is not None
    for _ in range(2):  # status lines: the loop is running
        assert run.stderr.readline()
    if how == "group":
        os.killpg(run.pid, signum)  # what the terminal does on Ctrl-C
    else:
        os.kill(run.pid, signum)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 128 + signum, err
    assert "Traceback" not in err and "cannot write the log" not in err
    log = read_log(out)
    assert log.complete and not log.damage and log.summary is not None
    assert log.summary["stop_reason"] == ("interrupted" if signum == signal.SIGINT else "terminated")
    assert int(log.topic("/wire/command")["mode"][-1]) == protocol.Mode.DISARMED
