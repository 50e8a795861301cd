"""``twiplab export`` as a user meets it: ``--topics`` (names, globs, ``all``) writes one CSV / Parquet file
per topic holding exactly the log's columns and types; without ``--topics`` the state table; bad input is one
line on stderr and exit code 2, and what a truncated or foreign file holds is still exported."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.conftest import EXPERIMENTS, run_cli
from tests.test_view import one_error_line, write_foreign_mcap
from twiplab.log import read_log

SIL = EXPERIMENTS / "paper_sil.yaml"
STATE_TABLE = ("t", "psi", "psi_dot", "theta", "theta_dot", "u", "sigma")


@pytest.fixture(scope="module")
def device_log(tmp_path_factory) -> Path:
    """A device run: float, integer, boolean, string and bytes fields on a dozen topics."""
    log = tmp_path_factory.mktemp("export") / "device.mcap"
    r = run_cli("run", str(SIL), "-o", str(log), "--set", "run.duration_s=1.0")
    assert r.returncode == 0, r.stderr
    return log


def stem(topic: str) -> str:
    return topic.strip("/").replace("/", ".")


def assert_parquet_is_the_topic(path: Path, data) -> None:
    table = pq.read_table(path)
    assert table.column_names == ["log_time_ns", *data.columns]
    assert table.column("log_time_ns").to_pylist() == data.log_time_ns.tolist()
    for name, values in data.columns.items():
        arr = np.asarray(values)
        col = table.column(name)
        if arr.dtype.kind == "O":  # strings and bytes, as logged
            assert col.to_pylist() == list(arr), name
            kind = type(arr[0])
            assert col.type == (pa.string() if kind is str else pa.binary()), name
        else:
            assert col.type == pa.from_numpy_dtype(arr.dtype), name  # float64, int32, uint32, bool kept
            np.testing.assert_array_equal(col.to_numpy(), arr, err_msg=name)


def csv_column(cells: list[str], values: np.ndarray) -> list | np.ndarray:
    """CSV text back to the logged type: floats and integers as written, booleans true/false, bytes in hex."""
    if values.dtype.kind == "b":
        assert set(cells) <= {"true", "false"}
        return np.array([c == "true" for c in cells])
    if values.dtype.kind in "iu":
        return np.array([int(c) for c in cells], dtype=values.dtype)
    if values.dtype.kind == "f":
        # shortest round-trip text of the logged type (an f32 as f32): exactly the logged value
        return np.array([float(c) for c in cells]).astype(values.dtype)
    return [bytes.fromhex(c) if isinstance(v, bytes) else c for c, v in zip(cells, values, strict=True)]


def assert_csv_is_the_topic(path: Path, data) -> None:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["log_time_ns", *data.columns]
    assert len(rows) - 1 == len(data)
    assert [int(r[0]) for r in rows[1:]] == data.log_time_ns.tolist()
    for j, (name, values) in enumerate(data.columns.items(), start=1):
        arr = np.asarray(values)
        got = csv_column([r[j] for r in rows[1:]], arr)
        if arr.dtype.kind == "O":
            assert got == list(arr), name
        else:
            np.testing.assert_array_equal(got, arr, err_msg=name)


def test_topics_all_writes_one_parquet_and_one_csv_per_topic_equal_to_the_log(device_log, tmp_path):
    r = run_cli(
        "export",
        str(device_log),
        "--topics",
        "all",
        "--csv",
        str(tmp_path / "c"),
        "--parquet",
        str(tmp_path / "p"),
    )
    assert r.returncode == 0 and r.stderr == "", r.stderr
    log = read_log(device_log)
    assert len(log.topics) > 10
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == sorted(f"{stem(t)}.csv" for t in log.topics)
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == sorted(
        f"{stem(t)}.parquet" for t in log.topics
    )
    kinds = set()
    for topic, data in log.topics.items():
        assert_parquet_is_the_topic(tmp_path / "p" / f"{stem(topic)}.parquet", data)
        assert_csv_is_the_topic(tmp_path / "c" / f"{stem(topic)}.csv", data)
        kinds |= {np.asarray(c).dtype.kind for c in data.columns.values()}
    assert {"f", "i", "u", "b", "O"} <= kinds  # every kind of field was compared


def test_topics_take_names_globs_and_lists(device_log, tmp_path):
    out = tmp_path / "p"
    r = run_cli(
        "export",
        str(device_log),
        "--topics",
        "/twip/*",
        "--topics",
        "/link/stats,/wire/tele*",
        "--parquet",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    log = read_log(device_log)
    want = {t for t in log.topics if t.startswith("/twip/")} | {"/link/stats", "/wire/telemetry"}
    assert len(want) >= 6
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{stem(t)}.parquet" for t in want)
    assert_parquet_is_the_topic(out / "wire.telemetry.parquet", log.topic("/wire/telemetry"))


def test_a_topic_pattern_matching_nothing_is_one_line_naming_the_topics(device_log, tmp_path):
    line = one_error_line(
        run_cli("export", str(device_log), "--topics", "/nope/*", "--csv", str(tmp_path / "c"))
    )
    assert "/nope/*" in line and "/twip/state" in line
    assert not (tmp_path / "c").exists()


def expected_state_table(log) -> dict[str, np.ndarray]:
    """A row per state sample; u and σ of the control record of the same log time, NaN where the log
    holds none (a cut file: each topic has its own chunks, so their last complete ones may end apart)."""
    state, ctrl = log.topic("/twip/state"), log.topic("/twip/control")
    u_sigma_of = zip(ctrl["u_applied_Nm"].tolist(), ctrl["sigma"].tolist(), strict=True)
    by_time = dict(zip(ctrl.log_time_ns.tolist(), u_sigma_of, strict=True))
    u_sigma = [by_time.get(t, (np.nan, np.nan)) for t in state.log_time_ns.tolist()]
    if log.complete:
        assert np.array_equal(state.log_time_ns, ctrl.log_time_ns)
    return {
        "t": state.log_time_ns * 1e-9,
        "psi": state["wheel_angle_rad"],
        "psi_dot": state["wheel_rate_rad_s"],
        "theta": state["pitch_rad"],
        "theta_dot": state["pitch_rate_rad_s"],
        "u": np.array([u for u, _ in u_sigma]),
        "sigma": np.array([s for _, s in u_sigma]),
    }


def assert_state_table(csv_path: Path, parquet_path: Path, log) -> None:
    want = expected_state_table(log)
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(STATE_TABLE) and len(rows) == len(want["t"])
    table = pq.read_table(parquet_path)
    assert table.column_names == list(STATE_TABLE)
    for name in STATE_TABLE:
        np.testing.assert_array_equal([float(r[name]) for r in rows], want[name], err_msg=name)
        np.testing.assert_array_equal(table.column(name).to_numpy(), want[name], err_msg=name)


def test_without_topics_the_state_table_has_one_row_per_state_sample(device_log, tmp_path):
    out_csv, out_pq = tmp_path / "state.csv", tmp_path / "state.parquet"
    r = run_cli("export", str(device_log), "--csv", str(out_csv), "--parquet", str(out_pq))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert_state_table(out_csv, out_pq, read_log(device_log))


# -- bad input --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def truncated(device_log, tmp_path_factory) -> Path:
    data = device_log.read_bytes()
    cut = tmp_path_factory.mktemp("cut") / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    return cut


@pytest.mark.parametrize("form", ["state table", "topics"])
def test_export_of_a_file_that_is_not_mcap(tmp_path, form):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log\n")
    args = (
        ["--topics", "all", "--csv", str(tmp_path / "c")]
        if form == "topics"
        else ["--csv", str(tmp_path / "s.csv")]
    )
    line = one_error_line(run_cli("export", str(bad), *args))
    assert str(bad) in line and "not an MCAP file" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.mcap"]


def test_export_of_a_truncated_log_writes_what_it_holds_and_says_where_it_ends(truncated, tmp_path):
    held = read_log(truncated)
    assert not held.complete
    out_csv, out_pq = tmp_path / "state.csv", tmp_path / "state.parquet"
    line = one_error_line(run_cli("export", str(truncated), "--csv", str(out_csv), "--parquet", str(out_pq)))
    end = held.topic("/twip/state").log_time_ns[-1] * 1e-9
    assert str(truncated) in line and f"of {truncated.stat().st_size}" in line and f"t = {end:.3f} s" in line
    assert_state_table(out_csv, out_pq, held)
    line = one_error_line(
        run_cli("export", str(truncated), "--topics", "all", "--parquet", str(tmp_path / "p"))
    )
    assert str(truncated) in line and f"of {truncated.stat().st_size}" in line
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == sorted(
        f"{stem(t)}.parquet" for t in held.topics
    )
    for topic, data in held.topics.items():
        assert_parquet_is_the_topic(tmp_path / "p" / f"{stem(topic)}.parquet", data)


def test_export_of_an_mcap_from_another_tool(tmp_path):
    foreign = tmp_path / "foreign.mcap"
    write_foreign_mcap(foreign, n=20)
    line = one_error_line(run_cli("export", str(foreign), "--csv", str(tmp_path / "s.csv")))
    assert str(foreign) in line and "not a twiplab log" in line and "/twip/state" in line
    assert not (tmp_path / "s.csv").exists()
    line = one_error_line(run_cli("export", str(foreign), "--topics", "all", "--csv", str(tmp_path / "c")))
    assert str(foreign) in line and "not a twiplab log" in line and "/other/pose" in line
    with open(tmp_path / "c" / "other.pose.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["log_time_ns"]) for r in rows] == [i * 10_000_000 for i in range(20)]
    assert [float(r["x"]) for r in rows] == [0.5 * i for i in range(20)]
    assert [float(r["nested.y"]) for r in rows] == [-float(i) for i in range(20)]
