"""The Rerun view as a user meets it: ``twiplab view --save`` and the live view (``--view save``) write .rrd
files that ``rerun rrd verify`` accepts, holding every sample of the log under the shipped blueprint's
panels, the same entities live and from the file; bad input is one line on stderr and exit code 2, with
whatever the file holds still shown.

The .rrd files are read back with the Rerun SDK's ``rerun.chunk.RrdReader`` (rerun-sdk 0.41: the older
``rerun.recording.load_recording`` / dataframe API is gone): ``store().schema().entity_paths()`` for the
entities, the chunks for the values, and the blueprint stores for what the viewer's panels show.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from mcap.writer import Writer
from rerun.chunk import RrdReader

from tests.conftest import EXPERIMENTS, run_cli
from twiplab.config import ViewConfig, load_experiment
from twiplab.log import read_log
from twiplab.log.records import EVENT, PLANT_STATE
from twiplab.sim import simulate
from twiplab.view.blueprint import layout
from twiplab.view.live import RerunSink, make_live_sink

SIM = EXPERIMENTS / "paper_sim.yaml"
SIL = EXPERIMENTS / "paper_sil.yaml"
STATE = ("wheel_angle_rad", "wheel_rate_rad_s", "pitch_rad", "pitch_rate_rad_s")
ERRORS = ("e1_rad", "e2_rad_s", "e3_rad", "e4_rad_s")


# -- reading an .rrd back ----------------------------------------------------------------------------------


def rrd_entities(path: Path) -> set[str]:
    """Entity paths holding data in the (only) recording of ``path``."""
    reader = RrdReader(str(path))
    assert len(reader.recordings()) == 1
    return set(reader.store().schema().entity_paths())


def rrd_series(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(time in ns, value) of the Scalars logged at ``entity``, in time order."""
    times, values = [], []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        times.append(batch.column("time").cast(pa.int64()).to_numpy())
        values.append(np.array([v[0] for v in batch.column("Scalars:scalars").to_pylist()]))
    t, v = np.concatenate(times), np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def rrd_component(path: Path, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(time in ns, values) of one component of ``entity`` over time (static rows left out)."""
    times, values = [], []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if component in batch.schema.names:
            times.append(batch.column("time").cast(pa.int64()).to_numpy())
            values.extend(batch.column(component).to_pylist())
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    return t[order], [values[i] for i in order]


def _read_blueprint(reader: RrdReader, store) -> tuple[int, dict]:
    """(when it was sent, its panels and tabs) of one blueprint store."""
    views: dict[str, set[str]] = {}
    titles: dict[str, tuple[str, str]] = {}
    containers: dict[str, tuple[str | None, list[str]]] = {}
    sent = 0
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "log_time" in names:
            sent = max(sent, int(batch.column("log_time").cast(pa.int64()).to_numpy().max()))
        last = {n: batch.column(n).to_pylist()[-1] for n in names if n.startswith(("View", "Container"))}
        key = chunk.entity_path.strip("/")
        if "ViewContents:query" in last:
            views[key.removesuffix("/ViewContents")] = {
                q.removeprefix("+ ") for q in last["ViewContents:query"]
            }
        if "ViewBlueprint:class_identifier" in last:
            name = (last.get("ViewBlueprint:display_name") or [""])[0]
            titles[key] = (name, last["ViewBlueprint:class_identifier"][0])
        if "ContainerBlueprint:contents" in last:
            name = (last.get("ContainerBlueprint:display_name") or [None])[0]
            containers[key] = (name, last["ContainerBlueprint:contents"])

    def shown(item: str) -> set[str]:
        if item in views:
            return views[item]
        return set().union(*(shown(c) for c in containers.get(item, (None, []))[1]))

    panels = {titles[v][0]: {"kind": titles[v][1], "paths": p} for v, p in views.items() if v in titles}
    tabs = {name: shown(c) for c, (name, _) in containers.items() if name}
    return sent, {"panels": panels, "tabs": tabs}


def rrd_blueprint(path: Path) -> dict[str, dict]:
    """The blueprint the viewer opens ``path`` with (of several sent, the last): its panels and tabs.

    ``{"panels": {title: {"kind", "paths"}}, "tabs": {title: set of entity paths its panels show}}``.
    """
    reader = RrdReader(str(path))
    stores = reader.blueprints()
    assert stores, f"{path}: no blueprint"
    return max((_read_blueprint(reader, s) for s in stores), key=lambda sent_bp: sent_bp[0])[1]


def verify(rerun_cli: str, path: Path) -> None:
    r = subprocess.run([rerun_cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def numeric_fields(log) -> set[str]:
    """``<topic>/<field>`` of every numeric or boolean field with a finite value (``t_s`` is the timeline)."""
    out = set()
    for topic, data in log.topics.items():
        for name, col in data.columns.items():
            arr = np.asarray(col)
            if name != "t_s" and arr.dtype.kind in "fiub" and np.isfinite(arr.astype(float)).any():
                out.add(f"{topic}/{name}")
    return out


def one_error_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


# -- logs made once for this module -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict[str, Path]]:
    """A simulation log and a device log (simulated STM32), each with its live .rrd and its `view --save`.

    The simulation's live view is chosen in the experiment (``view.mode``), the device run's by the flag.
    """
    d = tmp_path_factory.mktemp("view")
    made = {}
    for kind, cmd, exp, duration, choice in (
        ("sim", "sim", SIM, "simulation.duration_s=1.0", ("--set", "view.mode=save")),
        ("device", "run", SIL, "run.duration_s=1.0", ("--view", "save")),
    ):
        log = d / f"{kind}.mcap"
        r = run_cli(cmd, str(exp), "-o", str(log), "--set", duration, *choice)
        assert r.returncode == 0, r.stderr
        saved = d / f"{kind}_view.rrd"
        v = run_cli("view", str(log), "--save", str(saved))
        assert v.returncode == 0 and v.stderr == "", v.stderr
        made[kind] = {"log": log, "live": log.with_suffix(".rrd"), "saved": saved}
    return made


# -- twiplab view --save ----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["sim", "device"])
def test_view_save_verifies_and_holds_every_field_under_the_shipped_blueprint(runs, rerun_cli, kind):
    saved = runs[kind]["saved"]
    verify(rerun_cli, saved)
    data = rrd_entities(saved)
    log = read_log(runs[kind]["log"])
    assert numeric_fields(log) <= data  # every numeric field of every topic is a series
    bp = rrd_blueprint(saved)
    shown = set().union(*(p["paths"] for p in bp["panels"].values()))
    assert shown == layout(data).entity_paths()  # the blueprint the module declares for these entities
    assert shown <= data  # no panel shows an entity the file does not hold
    assert data - shown <= {"/scene"}  # and every entity is on a panel (/scene is the 3D view's origin)


def test_blueprint_panels_are_the_papers_figures_and_the_device_data(runs):
    bp = rrd_blueprint(runs["device"]["saved"])
    tabs, panels = bp["tabs"], bp["panels"]
    assert {f"/twip/state/{f}" for f in STATE} <= tabs["Fig. 2 states"]
    assert {f"/twip/control/{f}" for f in ERRORS} <= tabs["Fig. 3 errors"]
    per_wheel = {
        f"/twip/actuator/{f}" for f in ("torque_left_Nm", "torque_right_Nm", "duty_left", "duty_right")
    }
    assert per_wheel <= tabs["Fig. 4 control"]
    imu = {f"/wire/telemetry/{s}_{a}" for s in ("gyro", "accel", "mag") for a in "xyz"}
    assert imu <= tabs["IMU (raw)"]
    assert {"/wire/telemetry/encoder_left", "/wire/telemetry/encoder_right"} <= tabs["Encoders"]
    link = {"/link/stats/telemetry_lost", "/link/stats/crc_errors", "/link/stats/latency_p99_us"}
    assert link <= tabs["Link"]
    sigma = [p for p in panels.values() if "/twip/control/sigma" in p["paths"]]
    assert sigma and sigma[0]["kind"] == "TimeSeries"
    robot = [p for p in panels.values() if p["kind"] == "3D"]
    assert len(robot) == 1 and {"/scene/robot", "/scene/robot/body"} <= robot[0]["paths"]


def test_view_save_series_hold_every_sample_of_the_log(runs):
    log = read_log(runs["device"]["log"])
    for topic, field in (
        ("/twip/state", "pitch_rad"),
        ("/twip/control", "sigma"),
        ("/wire/telemetry", "gyro_y"),
    ):
        t, v = rrd_series(runs["device"]["saved"], f"{topic}/{field}")
        data = log.topic(topic)
        np.testing.assert_array_equal(t, data.log_time_ns)
        np.testing.assert_array_equal(v, np.asarray(data[field], dtype=float))


def _scalar_chunks(path: Path) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Entity → [(time in ns, value)] of each temporal chunk of Scalars in ``path``."""
    out: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        values = batch.column("Scalars:scalars")
        assert (np.diff(values.offsets.to_numpy()) == 1).all()  # one value a row
        t = batch.column("time").cast(pa.int64()).to_numpy()
        out.setdefault(chunk.entity_path, []).append((t, values.flatten().to_numpy()))
    return out


def test_view_save_of_a_log_longer_than_a_chunk_holds_every_sample_of_every_field(tmp_path):
    """40 s at 1 kHz: every series is sent to Rerun in several chunks of at most CHUNK_ROWS rows (what the
    SDK holds at once per entity); read back, each field's samples are the log's, at the log's times (a
    stretch of constant value keeps its ends: the value at every log time is still the log's)."""
    from twiplab.view.convert import CHUNK_ROWS

    log_path, saved = tmp_path / "long.mcap", tmp_path / "long.rrd"
    seconds = 40.0
    assert seconds * 1000 > CHUNK_ROWS  # the test is about more than one chunk per series
    r = run_cli("sim", str(SIM), "-o", str(log_path), "--set", f"simulation.duration_s={seconds:g}")
    assert r.returncode == 0, r.stderr
    v = run_cli("view", str(log_path), "--save", str(saved))
    assert v.returncode == 0 and v.stderr == "", v.stderr
    chunks = _scalar_chunks(saved)
    log = read_log(log_path)
    fields = numeric_fields(log)
    assert fields <= set(chunks)
    for path in sorted(fields):
        topic, name = path.rsplit("/", 1)
        data = log.topic(topic)
        want = np.asarray(data[name], dtype=float)
        assert all(len(t) <= CHUNK_ROWS for t, _ in chunks[path]), path
        t = np.concatenate([t for t, _ in chunks[path]])
        got = np.concatenate([v for _, v in chunks[path]])
        order = np.argsort(t, kind="stable")
        t, got = t[order], got[order]
        assert np.all(np.diff(t) > 0), path  # no sample twice
        assert np.isin(t, data.log_time_ns).all(), path  # only the log's times
        if len(t) == len(data):
            assert len(chunks[path]) > 1, path  # a dense series came in several chunks
        at = np.searchsorted(t, data.log_time_ns, side="right") - 1  # the value shown at each log time
        assert at[0] == 0, path
        np.testing.assert_array_equal(got[at], want, err_msg=path)
    dense = [p for p in fields if sum(len(t) for t, _ in chunks[p]) == len(log.topic(p.rsplit("/", 1)[0]))]
    assert "/twip/state/pitch_rad" in dense and "/twip/control/sigma" in dense


def test_the_view_command_turns_off_numpys_huge_pages_for_its_process():
    from numpy._core.multiarray import _set_madvise_hugepage

    from twiplab.commands.view import without_huge_pages

    before = _set_madvise_hugepage(True)
    try:
        without_huge_pages()
        assert _set_madvise_hugepage(True) is False  # it was off
    finally:
        _set_madvise_hugepage(before)


def test_the_3d_robot_moves_with_psi_and_theta_and_its_colour_follows_the_sign_of_sigma(runs):
    saved, log = runs["sim"]["saved"], read_log(runs["sim"]["log"])
    state, ctrl = log.topic("/twip/state"), log.topic("/twip/control")
    R = log.experiment()["plant"]["params"]["R"]
    t, moves = rrd_component(saved, "/scene/robot", "Transform3D:translation")
    assert 40 <= t.size <= 60  # about 50 Hz over 1 s: decimated, not one pose per 1 kHz sample
    i = np.searchsorted(state.log_time_ns, t)
    assert np.array_equal(state.log_time_ns[i], t)
    np.testing.assert_allclose(
        [m[0][0] for m in moves], R * state["wheel_angle_rad"][i], rtol=1e-6, atol=1e-7
    )
    t, tilt = rrd_component(saved, "/scene/robot/body", "Transform3D:quaternion")
    theta = state["pitch_rad"][np.searchsorted(state.log_time_ns, t)]
    q = np.array([row[0] for row in tilt])  # (x, y, z, w): a rotation by θ about the wheel axis (y)
    np.testing.assert_allclose(
        q, np.column_stack([0 * theta, np.sin(theta / 2), 0 * theta, np.cos(theta / 2)]), atol=1e-6
    )
    t, colours = rrd_component(saved, "/scene/robot/body", "Boxes3D:colors")
    sigma = ctrl["sigma"][np.searchsorted(ctrl.log_time_ns, t)]
    positive = {c[0] for c, s in zip(colours, sigma, strict=True) if s > 0}
    negative = {c[0] for c, s in zip(colours, sigma, strict=True) if s < 0}
    assert len(positive) == 1 and len(negative) == 1 and positive != negative


# -- the live view ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["sim", "device"])
def test_live_save_holds_the_same_entities_and_panels_as_view_save_of_its_log(runs, rerun_cli, kind):
    live, saved = runs[kind]["live"], runs[kind]["saved"]
    verify(rerun_cli, live)
    assert rrd_entities(live) == rrd_entities(saved)
    assert rrd_blueprint(live) == rrd_blueprint(saved)
    log = read_log(runs[kind]["log"])
    t, v = rrd_series(live, "/twip/state/pitch_rad")  # nothing dropped on the way
    np.testing.assert_array_equal(t, log.topic("/twip/state").log_time_ns)
    np.testing.assert_array_equal(v, log.topic("/twip/state")["pitch_rad"])


@pytest.mark.parametrize(
    "cmd, exp, duration",
    [
        ("sim", SIM, "simulation.duration_s=0.3"),
        ("run", SIL, "run.duration_s=0.3"),
    ],
)
def test_live_save_with_a_boundary_layer_shows_the_band_like_view_save(tmp_path, cmd, exp, duration):
    log = tmp_path / "sat.mcap"
    sets = ("--set", duration, "--set", "controller.switching=sat")
    r = run_cli(cmd, str(exp), "-o", str(log), *sets, "--view", "save")
    assert r.returncode == 0, r.stderr
    saved = tmp_path / "saved.rrd"
    assert run_cli("view", str(log), "--save", str(saved)).returncode == 0
    band = {"/derived/sigma_band/upper", "/derived/sigma_band/lower"}
    assert band <= rrd_entities(saved)
    assert rrd_entities(log.with_suffix(".rrd")) == rrd_entities(saved)


def test_live_sink_in_save_mode_receives_every_row_the_loop_writes(tmp_path, rerun_cli):
    exp = load_experiment(SIM, ["simulation.duration_s=0.3"])
    result = simulate(exp)
    log_path = tmp_path / "run.mcap"
    sink = make_live_sink(ViewConfig(mode="save"), log_path, experiment=exp)
    assert isinstance(sink, RerunSink)
    assert sink.target.mode == "save" and sink.target.rrd_path == tmp_path / "run.rrd"
    t_ns = np.round(result.t * 1e9).astype(np.int64)
    for k in range(t_ns.size):  # one row per tick, as the daemon writes
        sink.write(PLANT_STATE, int(t_ns[k]), (float(result.t[k]), *map(float, result.x[k]), 0.0, False))
    sink.write(EVENT, int(t_ns[-1]), (float(result.t[-1]), "warning", "probe", "the end"))
    sink.close()
    assert sink.rows_in == t_ns.size + 1 and sink.dropped_rows == 0 and sink.shed_rows == 0
    rrd = tmp_path / "run.rrd"
    verify(rerun_cli, rrd)
    t, v = rrd_series(rrd, "/twip/state/pitch_rad")
    np.testing.assert_array_equal(t, t_ns)
    np.testing.assert_array_equal(v, result.x[:, 2])
    _, text = rrd_component(rrd, "/twip/event", "TextLog:text")
    assert text == [["[probe] the end"]]
    assert "/scene/robot/body" in rrd_entities(rrd)


def _env_without_display() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


@pytest.mark.parametrize("command", ["sim", "view"])
def test_spawn_without_a_display_says_so_and_saves_beside_the_log(runs, tmp_path, rerun_cli, command):
    log = tmp_path / "run.mcap"
    if command == "sim":
        argv = ["sim", str(SIM), "-o", str(log), "--set", "simulation.duration_s=0.3", "--view", "spawn"]
    else:  # `twiplab view LOG` spawns a viewer by default
        log.write_bytes(runs["sim"]["log"].read_bytes())
        argv = ["view", str(log)]
    r = subprocess.run(
        [sys.executable, "-m", "twiplab", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env_without_display(),
    )
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "run.rrd"
    assert "no display" in r.stderr and f"saving the view to {rrd}" in r.stderr
    assert f"view: Rerun recording: {rrd}" in r.stdout
    verify(rerun_cli, rrd)
    assert "/twip/state/pitch_rad" in rrd_entities(rrd)


def test_view_off_adds_no_sink_whatever_the_experiment_file_says(tmp_path, monkeypatch):
    def no_worker(*args, **kwargs):
        raise AssertionError("a Rerun worker was started")

    monkeypatch.setattr("twiplab.view.live.subprocess.Popen", no_worker)
    assert make_live_sink(ViewConfig(mode="off"), tmp_path / "a.mcap") is None
    assert make_live_sink(ViewConfig(mode="save"), tmp_path / "a.mcap", mode="off") is None
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "cmd, exp, duration", [("sim", SIM, "simulation.duration_s=0.2"), ("run", SIL, "run.duration_s=0.2")]
)
def test_view_off_flag_overrides_the_experiment_file(tmp_path, cmd, exp, duration):
    # (the experiment file choosing `save` on its own: the `runs` fixture's simulation)
    off = tmp_path / "off.mcap"
    r = run_cli(cmd, str(exp), "-o", str(off), "--set", duration, "--set", "view.mode=save", "--view", "off")
    assert r.returncode == 0, r.stderr
    assert off.is_file() and not off.with_suffix(".rrd").exists()
    assert "view:" not in r.stdout


# -- bad input --------------------------------------------------------------------------------------------


def write_foreign_mcap(path: Path, n: int = 100) -> None:
    """An MCAP from another tool: a JSON channel with a JSON schema twiplab does not know."""
    schema = {"type": "object", "properties": {"x": {"type": "number"}, "nested": {"type": "object"}}}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="some-other-tool 1.0")
        sid = w.register_schema(name="other.Pose", encoding="jsonschema", data=json.dumps(schema).encode())
        cid = w.register_channel(topic="/other/pose", message_encoding="json", schema_id=sid)
        for i in range(n):
            msg = {"x": 0.5 * i, "nested": {"y": -i}, "label": "not a number"}
            w.add_message(
                cid, log_time=i * 10_000_000, publish_time=i * 10_000_000, data=json.dumps(msg).encode()
            )
        w.finish()


@pytest.fixture(scope="module")
def bad_inputs(runs, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    not_mcap = d / "notes.mcap"
    not_mcap.write_text("this is a text file, not a log\n")
    data = runs["device"]["log"].read_bytes()
    truncated = d / "cut.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    foreign = d / "foreign.mcap"
    write_foreign_mcap(foreign)
    return {"not_mcap": not_mcap, "truncated": truncated, "foreign": foreign}


def test_view_of_a_file_that_is_not_mcap_is_one_line_exit_2_and_writes_nothing(bad_inputs, tmp_path):
    out = tmp_path / "out.rrd"
    line = one_error_line(run_cli("view", str(bad_inputs["not_mcap"]), "--save", str(out)))
    assert str(bad_inputs["not_mcap"]) in line and "not an MCAP file" in line
    assert not out.exists()


def test_view_of_a_truncated_log_shows_what_it_holds_and_says_where_it_ends(
    runs, bad_inputs, tmp_path, rerun_cli
):
    cut = bad_inputs["truncated"]
    out = tmp_path / "out.rrd"
    line = one_error_line(run_cli("view", str(cut), "--save", str(out)))
    held = read_log(cut)  # the reference reader: what the file holds up to its last complete record
    assert not held.complete
    end_ns = max(int(d.log_time_ns.max()) for d in held.topics.values())
    size = cut.stat().st_size
    assert str(cut) in line and f"of {size}" in line and f"t = {end_ns * 1e-9:.3f} s" in line
    verify(rerun_cli, out)
    state = held.topic("/twip/state")
    assert 0 < len(state) < len(read_log(runs["device"]["log"]).topic("/twip/state"))
    t, v = rrd_series(out, "/twip/state/pitch_rad")
    np.testing.assert_array_equal(t, state.log_time_ns)
    np.testing.assert_array_equal(v, state["pitch_rad"])
    assert {f"/twip/control/{f}" for f in ERRORS} <= rrd_entities(out)


def test_view_of_an_mcap_from_another_tool_shows_its_numbers_and_says_what_it_is(
    bad_inputs, tmp_path, rerun_cli
):
    foreign = bad_inputs["foreign"]
    out = tmp_path / "out.rrd"
    line = one_error_line(run_cli("view", str(foreign), "--save", str(out)))
    assert str(foreign) in line and "not a twiplab log" in line and "/other/pose" in line
    verify(rerun_cli, out)
    t, x = rrd_series(out, "/other/pose/x")
    np.testing.assert_array_equal(t, np.arange(100) * 10_000_000)
    np.testing.assert_array_equal(x, 0.5 * np.arange(100))
    _, y = rrd_series(out, "/other/pose/nested.y")
    np.testing.assert_array_equal(y, -np.arange(100.0))


# -- serve ------------------------------------------------------------------------------------------------


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp writes them) listening on ``port``."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, _, hexport = local.rpartition(":")
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                out.add(addr)
    return out


def test_serve_starts_a_web_viewer_bound_to_loopback_only(runs):
    import re
    import signal

    grpc, web = _free_port(), _free_port()
    r = run_cli("view", str(runs["sim"]["log"]), "--serve", "--grpc-port", str(grpc), "--web-port", str(web))
    group = re.search(r"kill -- -(\d+)", r.stderr)
    try:
        assert r.returncode == 0, r.stderr
        assert f"http://127.0.0.1:{web}/" in r.stderr and "bound to 127.0.0.1" in r.stderr
        for port in (grpc, web):
            assert _listening(port) == {"0100007F"}, port  # 127.0.0.1, and no other interface
    finally:
        if group is not None:
            os.killpg(int(group.group(1)), signal.SIGTERM)


def test_view_without_a_display_keeps_the_live_recording_beside_the_log(runs, tmp_path, rerun_cli):
    log = tmp_path / "run.mcap"
    log.write_bytes(runs["device"]["log"].read_bytes())
    live = tmp_path / "run.rrd"
    live.write_bytes(runs["device"]["live"].read_bytes())  # what `twiplab run --view save` left there
    r = subprocess.run(
        [sys.executable, "-m", "twiplab", "view", str(log)],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env_without_display(),
    )
    assert r.returncode == 0, r.stderr
    assert live.read_bytes() == runs["device"]["live"].read_bytes()
    other = tmp_path / "run.view.rrd"
    assert f"saving the view to {other}" in r.stderr
    verify(rerun_cli, other)


# -- what the viewer draws: aggregation, labels, colours ---------------------------------------------------


def rrd_series_styles(path: Path) -> dict[str, dict[str, list]]:
    """Entity → its static SeriesLines components (names, colors, aggregation_policy, ...)."""
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for n in batch.schema.names:
            if n.startswith("SeriesLines:"):
                out.setdefault(chunk.entity_path, {})[n.split(":", 1)[1]] = batch.column(n).to_pylist()[-1]
    return out


MIN_MAX = 5  # rerun.components.AggregationPolicy.MinMax (the Rerun 0.41 enum value)


@pytest.mark.parametrize("kind", ["sim", "device"])
def test_every_series_keeps_its_extremes_and_has_a_label_the_viewer_renders(runs, kind):
    import unicodedata

    saved = runs[kind]["saved"]
    styles = rrd_series_styles(saved)
    scalars = {e for e, comps in rrd_contents_of(saved).items() if "Scalars:scalars" in comps}
    assert scalars and scalars <= set(styles)  # every plotted series has its style
    for entity in scalars:
        assert styles[entity]["aggregation_policy"] == [MIN_MAX], entity  # chattering and peaks stay
    texts = [n for s in styles.values() for n in s.get("names", [])]
    texts += list(rrd_blueprint(saved)["panels"]) + list(rrd_blueprint(saved)["tabs"])
    combining = [t for t in texts if any(unicodedata.combining(ch) for ch in t)]
    assert not combining, combining
    labels = {e: styles[e]["names"][0] for e in scalars}
    assert labels["/twip/state/wheel_rate_rad_s"] != labels["/twip/state/wheel_angle_rad"]
    assert labels["/twip/state/pitch_rate_rad_s"] == "x4 = dθ_p/dt"


def rrd_contents_of(path: Path) -> dict[str, dict[str, int]]:
    from twiplab.view.rrd import rrd_contents

    return rrd_contents(path)


def test_a_quantity_has_one_colour_in_every_panel_and_the_truth_is_paler(runs):
    styles = rrd_series_styles(runs["device"]["saved"])
    colour = {e: s["colors"][0] for e, s in styles.items() if "colors" in s}
    states = [f"/twip/state/{f}" for f in STATE]
    errors = [f"/twip/control/{f}" for f in ERRORS]
    truth = [f"/sim/truth/{f}" for f in STATE]
    assert len({colour[e] for e in states}) == 4  # x1..x4 told apart
    for x, e, tr in zip(states, errors, truth, strict=True):
        assert colour[x] == colour[e]  # e_i is drawn in x_i's colour (Fig. 2 and Fig. 3 tabs)
        assert colour[tr] != colour[x]
        rgb = lambda c: np.array([(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255])  # noqa: E731
        assert (rgb(colour[tr]) >= rgb(colour[x])).all() and rgb(colour[tr]).sum() > rgb(colour[x]).sum()
    left, right = colour["/twip/actuator/duty_left"], colour["/twip/actuator/duty_right"]
    assert left != right and colour["/twip/actuator/torque_left_Nm"] == left
    # the blueprint overrides no colour: what the entity says is what every panel draws
    reader = RrdReader(str(runs["device"]["saved"]))
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            assert not any("colors" in n.lower() for n in chunk.to_record_batch().schema.names)


def test_panels_promise_only_what_they_show_and_group_by_unit(runs):
    bp = rrd_blueprint(runs["device"]["saved"])
    panels = bp["panels"]
    # paper_sil switches with sign: no boundary layer, and no title that promises one
    assert not any("φ" in title for title in panels)
    duty = [p["paths"] for p in panels.values() if "/twip/actuator/duty_left" in p["paths"]]
    assert len(duty) == 1 and not any(e.startswith("/wire/") for e in duty[0])  # −1..1 apart from ±10000 bp
    link = {title: p["paths"] for title, p in panels.items() if p["paths"] <= bp["tabs"]["Link"]}
    by_panel = {e: title for title, paths in link.items() for e in paths}
    assert by_panel["/link/stats/latency_p99_us"] == by_panel["/link/stats/round_trip_us"]
    assert by_panel["/link/stats/latency_p99_us"] != by_panel["/link/stats/loop_rate_Hz"]
    assert by_panel["/link/stats/crc_errors"] != by_panel["/link/stats/frames_ok"]  # 0..3 vs 0..5000
    est = {title: p["paths"] for title, p in panels.items() if p["paths"] <= bp["tabs"]["Estimator"]}
    quaternion = [p for p in est.values() if "/estimator/state/q_w" in p]
    assert quaternion == [{f"/estimator/state/q_{a}" for a in "wxyz"}]


def test_a_log_with_a_boundary_layer_shows_the_band_under_its_title(tmp_path):
    log, saved = tmp_path / "sat.mcap", tmp_path / "sat.rrd"
    r = run_cli("sim", str(SIM), "-o", str(log), "--set", "simulation.duration_s=0.3",
                "--set", "controller.switching=sat", "--set", "controller.boundary_layer=0.05")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert run_cli("view", str(log), "--save", str(saved)).returncode == 0
    panels = rrd_blueprint(saved)["panels"]
    band = panels["σ and boundary layer ±φ"]["paths"]
    assert {"/twip/control/sigma", "/derived/sigma_band/upper", "/derived/sigma_band/lower"} <= band
    _, upper = rrd_series(saved, "/derived/sigma_band/upper")
    assert set(upper) == {0.05}


# -- a log may not decide where the view goes (issue 11) ---------------------------------------------------


def test_a_log_recorded_with_bind_0000_still_serves_on_loopback_only(tmp_path):
    import re
    import signal

    recorded = [_free_port(), _free_port()]
    log = tmp_path / "wide.mcap"
    r = run_cli("sim", str(SIM), "-o", str(log), "--set", "simulation.duration_s=0.2",
                "--set", "view.bind=0.0.0.0", "--set", f"view.grpc_port={recorded[0]}",
                "--set", f"view.web_port={recorded[1]}")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert read_log(log).experiment()["view"]["bind"] == "0.0.0.0"  # the log does say so
    grpc, web = _free_port(), _free_port()
    r = run_cli("view", str(log), "--serve", "--grpc-port", str(grpc), "--web-port", str(web))
    group = re.search(r"kill -- -(\d+)", r.stderr)
    try:
        assert r.returncode == 0, r.stderr
        assert "bound to 127.0.0.1" in r.stderr
        for port in (grpc, web):
            assert _listening(port) == {"0100007F"}, port
        for port in recorded:
            assert _listening(port) == set(), port  # nor on the ports the log names
    finally:
        if group is not None:
            os.killpg(int(group.group(1)), signal.SIGTERM)


def test_connect_goes_where_the_command_line_says_not_where_the_log_says(tmp_path):
    import socket

    with socket.socket() as trap:  # what the log names: a listener that must never see a connection
        trap.bind(("127.0.0.1", 0))
        trap.listen()
        trap.setblocking(False)
        log = tmp_path / "elsewhere.mcap"
        url = f"rerun+http://127.0.0.1:{trap.getsockname()[1]}/proxy"
        r = run_cli("sim", str(SIM), "-o", str(log), "--set", "simulation.duration_s=0.2",
                    "--set", f"view.url={url}")  # fmt: skip
        assert r.returncode == 0, r.stderr
        free = _free_port()
        r = run_cli("view", str(log), "--connect", "--grpc-port", str(free))
        assert r.returncode == 0, r.stderr
        assert f"no Rerun viewer is listening at rerun+http://127.0.0.1:{free}/proxy" in r.stderr
        with pytest.raises(BlockingIOError):
            trap.accept()


def test_view_start_and_end_show_only_that_window(runs, tmp_path):
    saved = tmp_path / "window.rrd"
    r = run_cli("view", str(runs["sim"]["log"]), "--save", str(saved), "--start", "0.2", "--end", "0.5")
    assert r.returncode == 0, r.stderr
    t, v = rrd_series(saved, "/twip/state/pitch_rad")
    state = read_log(runs["sim"]["log"]).topic("/twip/state")
    inside = (state["t_s"] >= 0.2) & (state["t_s"] <= 0.5)
    np.testing.assert_array_equal(t, state.log_time_ns[inside])
    np.testing.assert_array_equal(v, state["pitch_rad"][inside])
    bad = run_cli("view", str(runs["sim"]["log"]), "--save", str(tmp_path / "no.rrd"), "--start", "nan")
    assert bad.returncode == 2 and "--start" in bad.stderr and not (tmp_path / "no.rrd").exists()
