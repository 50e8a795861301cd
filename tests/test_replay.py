"""``twiplab replay``: recorded sessions fed back through this version, offline.

Every ``replay/*.yaml`` is a test: its recording is replayed in the modes it names and its expectations
are checked. A recording dropped into replay/ with a YAML becomes a test with no code change.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from tests.conftest import EXPERIMENTS, ROOT, run_cli
from twiplab import protocol as p
from twiplab import replay as r
from twiplab.config import load_experiment
from twiplab.device.server import can_server
from twiplab.log import read_log
from twiplab.transport import CanTransport

REPLAY = ROOT / "replay"
SPECS = sorted(REPLAY.glob("*.yaml"))
NOMINAL = REPLAY / "sil_nominal.mcap"
SIL = EXPERIMENTS / "paper_sil.yaml"


def test_replay_directory_holds_the_reference_recordings():
    names = {s.stem for s in SPECS}
    assert {"sil_nominal", "sil_corrupted", "sil_reset", "sil_watchdog"} <= names
    for spec in SPECS:
        assert (REPLAY / f"{spec.stem}.mcap").stat().st_size < 1_000_000  # small enough to keep in git


@pytest.mark.parametrize("spec", SPECS, ids=[s.stem for s in SPECS])
def test_reference_recording_replays_as_its_yaml_says(spec: Path):
    failures, results = r.run_check(spec)
    assert failures == [], failures
    if "controller" in results:
        assert results["controller"]["samples"] == results["recording"]["samples"] > 0


def test_faulted_recordings_hold_their_faults():
    corrupted = r.recording_facts(r.load_recording(REPLAY / "sil_corrupted.mcap"))
    assert corrupted["rx_errors"] > 0 and corrupted["outcome"] == "end"
    reset = r.load_recording(REPLAY / "sil_reset.mcap")
    assert reset.device_resets == 1
    watchdog = r.load_recording(REPLAY / "sil_watchdog.mcap")
    codes = {code for _, code, _ in watchdog.events}
    assert int(p.EventCode.WATCHDOG_TRIP) in codes


def test_controller_mode_reads_only_what_it_uses_and_replays_the_same():
    """Without the simulated plant's truth (controller mode does not compare with it): the same replay,
    the same processed Telemetry and Commands as the message objects the stream decoder gives."""
    full = r.load_recording(NOMINAL)
    rec = r.load_recording(NOMINAL, need_truth=False)
    assert "/sim/truth" in full.log.topics and "/sim/truth" not in rec.log.topics
    assert r.replay_controller(rec).to_json() == r.replay_controller(full).to_json()
    assert r.replay_controller(rec).exact
    raw = read_log(NOMINAL, ["/link/rx", "/link/tx"])  # one object per message: the plain columns
    assert full.log.topic("/link/rx").joined["data"].split() == raw.topic("/link/rx")["data"].tolist()
    received = p.StreamDecoder().feed(b"".join(raw.topic("/link/rx")["data"]))
    tels = [d.message for d in received if isinstance(d.message, p.Telemetry)]
    assert rec.telemetry == tels[len(tels) - len(rec.telemetry) :] and len(rec.telemetry) >= rec.samples
    sent = p.StreamDecoder().feed(b"".join(raw.topic("/link/tx")["data"]))
    cmds = [d.message for d in sent if isinstance(d.message, p.Command)]
    assert [rec.start_command, *rec.commands] == cmds


def test_a_changed_controller_is_caught_at_the_first_sample_it_changes():
    rec = r.load_recording(NOMINAL)
    res = r.replay_controller(rec, ["controller.rho=3.0"])
    assert not res.exact
    first = res.first_difference
    assert first is not None and first[0] < 5  # the switching gain acts from the first sample on
    duty = next(d for d in res.differences if d.name == "duty_left_bp")
    assert duty.max_abs > 0
    # the estimator is untouched by a controller setting: the estimated states still agree exactly
    for name in r.STATE_NAMES[2:]:  # pitch does not depend on the commands already sent
        assert next(d for d in res.differences if d.name == name).max_abs == 0.0


def test_expectations_that_do_not_hold_are_reported():
    _, results = r.run_check(REPLAY / "sil_nominal.yaml")
    failures = r.check_expectations(
        {
            "controller": {"exact": False},
            "plant": {"rms_below": {"pitch_rad": 1e-9}},
            "recording": {"outcome": "device_reset", "events": ["WATCHDOG_TRIP"]},
            "closed_loop": {"outcome": "device_reset", "rms_below": {"pitch_rad": 1e-9}},
        },
        results,
    )
    assert len(failures) == 6, failures


def test_plant_mode_sees_a_robot_unlike_the_model(tmp_path):
    """The lab's question: how far is the model from the robot? A board whose motors are stronger than the
    host's model (``device.sim.motor``) must show a larger prediction error than one that matches it."""
    common = ["--set", "device.telemetry_rate_hz=500", "--set", "run.duration_s=1.5"]
    runs = {}
    for name, extra in (
        ("same", []),
        ("stronger", ["--set", "device.sim.motor.torque_constant_Nm_per_A=0.014"]),
    ):
        out = tmp_path / f"{name}.mcap"
        done = run_cli("run", str(SIL), *common, *extra, "-o", str(out))
        assert done.returncode == 0, done.stderr
        runs[name] = r.replay_plant(r.load_recording(out), horizon_s=0.1)
    base = load_experiment(SIL).motor_params().torque_constant_Nm_per_A
    assert base < 0.014 / 1.3  # the override really is a stronger motor
    for name in ("encoder_left_rad", "pitch_rad"):  # what a real robot's log has: sensors and estimates
        assert runs["stronger"].get(name).rms > 2.0 * runs["same"].get(name).rms, name


def test_cli_controller_mode_json_and_exit_code():
    done = run_cli("replay", str(NOMINAL), "--json", "--expect-exact")
    assert done.returncode == 0, done.stderr
    res = json.loads(done.stdout)
    assert res["exact"] is True and res["samples"] == len(read_log(NOMINAL).topic("/twip/state"))
    changed = run_cli("replay", str(NOMINAL), "--expect-exact", "--set", "controller.rho=3.0")
    assert changed.returncode == 1
    assert "DIFFERS" in changed.stdout


def test_a_log_cut_short_replays_what_it_holds_and_says_where_it_ends(tmp_path):
    data = NOMINAL.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    rec = r.load_recording(cut)
    full = r.load_recording(NOMINAL)
    assert 0 < rec.samples < full.samples
    res = r.replay_controller(rec)
    assert res.exact
    done = run_cli("replay", str(cut))
    assert done.returncode == 2, (
        done.stderr
    )  # the one rule for a damaged file: what it holds is shown, exit 2
    end = read_log(cut).topic("/twip/state").t[rec.samples - 1]
    assert "cut short" in done.stdout and f"t = {end:.3f} s" in done.stdout
    assert "cut short" in done.stderr and "Traceback" not in done.stderr


def _copy_with_metadata(src: Path, dst: Path, name: str, values: dict[str, str]) -> None:
    """Rewrite an MCAP with one metadata record replaced (as a log of another twiplab would have it)."""
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        reader = make_reader(f_in)
        w = Writer(f_out)
        w.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, values if meta.name == name else dict(meta.metadata))
        w.finish()


def test_a_log_of_another_protocol_version_names_both_hashes(tmp_path):
    meta = dict(read_log(NOMINAL).metadata["twiplab.run"])
    meta["protocol_hash"] = "0x12345678"
    other = tmp_path / "other.mcap"
    _copy_with_metadata(NOMINAL, other, "twiplab.run", meta)
    done = run_cli("replay", str(other))
    assert done.returncode == 2
    line = done.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert "0x12345678" in line and f"0x{p.PROTOCOL_HASH:08x}" in line and str(other) in line


def test_a_session_refused_for_a_hash_mismatch_names_both_hashes(tmp_path):
    out = tmp_path / "refused.mcap"
    done = run_cli("run", str(SIL), "--set", "device.sim.protocol_hash=0x0badf00d", "-o", str(out))
    assert done.returncode == 2
    replayed = run_cli("replay", str(out))
    assert replayed.returncode == 2
    assert "0x0badf00d" in replayed.stderr and f"0x{p.PROTOCOL_HASH:08x}" in replayed.stderr


def test_a_can_session_replays_exactly(tmp_path):
    channel = f"twiplab-replay-{os.getpid()}"
    overrides = [
        "run.duration_s=0.5",
        "transport.kind=can",
        "transport.can.interface=virtual",
        f"transport.can.channel={channel}",
        "safety.silence_timeout_ms=500",  # not a test of the silence timeout: a stall must not end it early
    ]
    exp = load_experiment(SIL, overrides)
    server = can_server(exp, CanTransport("virtual", channel), "lockstep")
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        out = tmp_path / "can.mcap"
        message = r.rerun_experiment(exp, out, "device")
    finally:
        server.stop_event.set()
        thread.join(5)
    assert "done" in message
    rec = r.load_recording(out)
    assert rec.link_kind == "can" and rec.samples >= 490
    assert r.replay_controller(rec).exact
    if hasattr(os, "fork"):  # in two processes from the reading on: the same
        apart = r.replay_controller_log(out, split=True)
        assert apart.processes == 2 and apart.to_json() == r.replay_controller(rec, split=False).to_json()


def test_closed_loop_of_a_simulation_without_overrides_reproduces_it(tmp_path):
    src = tmp_path / "sim.mcap"
    assert run_cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=1.0",
                   "-o", str(src)).returncode == 0  # fmt: skip
    res = r.replay_closed_loop(src, [], tmp_path / "again.mcap")
    a, b = read_log(src).topic("/twip/state"), read_log(res.output).topic("/twip/state")
    assert len(a) == len(b)
    for name in r.STATE_NAMES:
        np.testing.assert_array_equal(a[name], b[name])


def test_closed_loop_with_overrides_writes_a_log_and_an_overlay_report(tmp_path):
    out = tmp_path / "lqr.mcap"
    report = tmp_path / "report"
    done = run_cli(
        "replay", str(NOMINAL), "--mode", "closed-loop", "--set", "controller.type=lqr",
        "-o", str(out), "--report", str(report),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    new = read_log(out)
    assert new.experiment()["controller"]["type"] == "lqr"
    rec0 = read_log(NOMINAL).topic("/twip/state")
    assert new.experiment()["plant"]["x0"] == pytest.approx([rec0[n][0] for n in r.STATE_NAMES])
    assert np.max(np.abs(new.topic("/sim/truth")["pitch_rad"][new.topic("/sim/truth").t > 1.5])) < 0.05
    summary = json.loads((report / "summary.json").read_text())
    text = json.dumps(summary)
    assert "recorded" in text and "replayed" in text and "lqr" in text
    assert (report / "fig2_states.png").stat().st_size > 10_000


def test_bad_input_is_one_line_exit_2(tmp_path):
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not a log")
    sim = tmp_path / "sim.mcap"
    assert run_cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=0.2",
                   "-o", str(sim)).returncode == 0  # fmt: skip
    cases = [
        (["replay", str(not_mcap)], str(not_mcap)),
        (["replay", str(tmp_path / "missing.mcap")], "no such file"),
        (["replay", str(sim), "--mode", "plant"], "no raw frames"),
        (["replay", str(NOMINAL), "--mode", "plant", "--threshold", "pitch=1"], "--threshold pitch=1"),
        (["replay", "--check", str(tmp_path / "none.yaml")], "none.yaml: no such file"),
    ]
    for args, needle in cases:
        done = run_cli(*args)
        assert done.returncode == 2, (args, done.stdout, done.stderr)
        line = done.stderr.strip()
        assert len(line.splitlines()) == 1 and "Traceback" not in line, line
        assert needle in line, line


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (
            ("rms_below: {pitch_rad: 0.04, pitch_rate", "rms_bellow: {pitch_rad: 0.04, pitch_rate"),
            "expect.plant.rms_bellow",
        ),
        (
            ("rms_below: {pitch_rad: 0.04, pitch_rate", "rms_below: {pich_rad: 0.04, pitch_rate"),
            "expect.plant: rms_below.pich_rad",
        ),
        (("exact: true", "exact: yes please"), "expect.controller.exact"),
        (("expect:", "expects:"), "expects"),
    ],
)
def test_a_misspelled_expectation_is_refused_not_ignored(tmp_path, edit, key):
    """A typo in replay/*.yaml must not turn into "all expectations hold": one line naming the key, exit 2."""
    text = (REPLAY / "sil_nominal.yaml").read_text(encoding="utf-8")
    assert edit[0] in text
    spec = tmp_path / "typo.yaml"
    spec.write_text(text.replace(edit[0], edit[1], 1), encoding="utf-8")
    (tmp_path / "sil_nominal.mcap").write_bytes(NOMINAL.read_bytes())
    done = run_cli("replay", "--check", str(spec))
    assert done.returncode == 2
    assert "all expectations hold" not in done.stdout
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{spec}: {key}" in lines[0], done.stderr
