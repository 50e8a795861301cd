"""The log toolbox through the CLI: logs are never overwritten; log info / cat / plot / trim / merge.

Expected values come from the ``mcap`` library's reader and the protobuf runtime (independent of twiplab's
reader), or from what the command was asked to do.
"""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.conftest import EXPERIMENTS, ROOT, ok, run_cli
from twiplab.log.schema import message_class_from_schema

SIM = EXPERIMENTS / "paper_sim.yaml"
SIL = EXPERIMENTS / "paper_sil.yaml"
REPLAY_LOG = ROOT / "replay" / "sil_nominal.mcap"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    sim = d / "sim.mcap"
    run = d / "run.mcap"
    ok(run_cli("sim", str(SIM), "--set", "simulation.duration_s=2", "-o", str(sim), "--view", "off"))
    ok(run_cli("run", str(SIL), "--set", "run.duration_s=1", "-o", str(run), "--view", "off"))
    return {"sim": sim, "run": run, "replay": REPLAY_LOG}


def _messages(path: Path, topic: str) -> list:
    """(log_time, decoded message) of a topic, by the mcap library and the protobuf runtime."""
    out = []
    with open(path, "rb") as f:
        for schema, _ch, m in make_reader(f).iter_messages(topics=[topic]):
            cls = message_class_from_schema(schema.name, schema.data)
            out.append((m.log_time, cls.FromString(m.data)))
    return out


# -- 12.1: no log is ever overwritten ---------------------------------------------------------------------


def test_default_names_are_unique_for_runs_in_the_same_second(tmp_path):
    for rho in (3.0, 4.0, 5.0):
        ok(run_cli("sim", str(SIM), "--set", "simulation.duration_s=0.05", "--set", f"controller.rho={rho}",
                    "--view", "off", cwd=tmp_path))  # fmt: skip
    logs = sorted((tmp_path / "runs").glob("paper_sim_*.mcap"))
    assert len(logs) == 3
    rhos = set()
    for p in logs:
        with open(p, "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        rhos.add(json.loads(meta["twiplab.experiment"]["resolved"])["controller"]["rho"])
    assert rhos == {3.0, 4.0, 5.0}


def test_two_processes_at_once_get_two_logs(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "twiplab",
        "sim",
        str(SIM),
        "--set",
        "simulation.duration_s=0.05",
        "--view",
        "off",
    ]
    procs = [
        subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert len(list((tmp_path / "runs").glob("paper_sim_*.mcap"))) == 2


def test_claimed_names_are_distinct_and_unused_claims_vanish(tmp_path):
    code = (
        "import sys; from twiplab.log.paths import default_log_path\n"
        "ps = [default_log_path('x', sys.argv[1]) for _ in range(5)]\n"
        "print(len(set(ps)))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert r.stdout.strip() == "5", r.stderr
    assert list(tmp_path.iterdir()) == []  # claimed, never written: removed when the process ended


def test_output_refuses_an_existing_file_unless_force(tmp_path):
    out = tmp_path / "run.mcap"
    out.write_bytes(b"precious")
    r = run_cli("sim", str(SIM), "--set", "simulation.duration_s=0.05", "-o", str(out), "--view", "off")
    assert (
        r.returncode == 2 and "exists" in r.stderr and "--force" in r.stderr and "Traceback" not in r.stderr
    )
    assert out.read_bytes() == b"precious"
    ok(
        run_cli(
            "sim", str(SIM), "--set", "simulation.duration_s=0.05", "-o", str(out), "--force", "--view", "off"
        )
    )
    assert out.read_bytes().startswith(b"\x89MCAP0\r\n")


def test_output_never_replaces_an_input_even_with_force(tmp_path, logs):
    exp = tmp_path / "exp.yaml"
    exp.write_text(SIM.read_text())
    before = exp.read_text()
    r = run_cli("sim", str(exp), "-o", str(exp), "--force", "--view", "off")
    assert r.returncode == 2 and "input" in r.stderr
    assert exp.read_text() == before
    log = tmp_path / "copy.mcap"
    log.write_bytes(logs["sim"].read_bytes())
    for args in (
        ("log", "trim", str(log), "-o", str(log), "--force"),
        ("export", str(log), "--csv", str(log), "--force"),
        ("log", "recover", str(log), "-o", str(log), "--force"),
    ):
        r = run_cli(*args)
        assert r.returncode == 2 and "input" in r.stderr, (args, r.stderr)
    assert log.read_bytes() == logs["sim"].read_bytes()


def test_recover_default_name_keeps_an_earlier_recovery(tmp_path, logs):
    log = tmp_path / "r.mcap"
    data = logs["sim"].read_bytes()
    log.write_bytes(data[: len(data) // 2])
    first = tmp_path / "r.recovered.mcap"
    first.write_bytes(b"earlier recovery")
    r = run_cli("log", "recover", str(log))
    assert "Traceback" not in r.stderr
    assert first.read_bytes() == b"earlier recovery"
    assert (tmp_path / "r.recovered_2.mcap").exists(), r.stdout


def test_report_refuses_to_replace_its_figures(tmp_path, logs):
    out = tmp_path / "rep"
    out.mkdir()
    (out / "fig2_states.png").write_bytes(b"keep")
    r = run_cli("report", str(logs["sim"]), "-o", str(out))
    assert r.returncode == 2 and "fig2_states.png" in r.stderr
    assert (out / "fig2_states.png").read_bytes() == b"keep"


# -- 12.4: log info ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["sim", "run", "replay"])
def test_log_info_counts_and_spans_agree_with_the_mcap_library(logs, which):
    path = logs[which]
    r = ok(run_cli("log", "info", str(path), "--json"))
    info = json.loads(r.stdout)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        spans: dict[str, list[int]] = {}
        for _s, ch, m in reader.iter_messages():
            s = spans.setdefault(ch.topic, [m.log_time, m.log_time, 0])
            s[0], s[1], s[2] = min(s[0], m.log_time), max(s[1], m.log_time), s[2] + 1
    assert info["complete"] is True and info["size_bytes"] == path.stat().st_size
    assert info["message_count"] == summary.statistics.message_count
    got = {t["topic"]: t for t in info["topics"]}
    assert set(got) == set(spans)
    for topic, (t0, t1, n) in spans.items():
        assert (got[topic]["count"], got[topic]["first_log_time_ns"], got[topic]["last_log_time_ns"]) == (
            n,
            t0,
            t1,
        )
    assert info["experiment"] and info["wall_clock_start"] is not None


def test_log_info_text_shows_device_settings_and_events(logs):
    r = ok(run_cli("log", "info", str(logs["run"])))
    out = r.stdout
    assert "complete" in out and "paper_sil" in out
    assert "reset cause POWER_ON" in out and "firmware 0.1.0" in out
    assert "run.duration_s = 1" in out  # --set run.duration_s=1 differs from the default
    assert "device event RESET" in out and "telemetry lost 0" in out
    assert "/wire/telemetry" in out and "1000.00 Hz" in out


def test_log_info_reads_the_summary_of_an_indexed_log(tmp_path, logs):
    out = tmp_path / "indexed.mcap"
    ok(run_cli("log", "trim", str(logs["run"]), "-o", str(out)))  # written by the mcap library's writer
    info = json.loads(ok(run_cli("log", "info", str(out), "--json")).stdout)
    assert info["read_from"] == "summary"
    scanned = json.loads(ok(run_cli("log", "info", str(logs["run"]), "--json")).stdout)
    strip = ("path", "size_bytes", "read_from", "library", "chunks", "compression", "compressed_bytes",
             "uncompressed_bytes", "metadata")  # fmt: skip
    a = {k: v for k, v in info.items() if k not in strip}
    b = {k: v for k, v in scanned.items() if k not in strip}
    assert a == b


def test_log_info_of_a_cut_short_log_shows_what_it_holds_and_exits_2(tmp_path, logs):
    cut = tmp_path / "cut.mcap"
    data = logs["sim"].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    r = run_cli("log", "info", str(cut))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "CUT SHORT" in r.stdout and "/twip/state" in r.stdout
    assert len(r.stderr.strip().splitlines()) == 1 and str(cut) in r.stderr


@pytest.mark.parametrize("fraction", [0.3, 0.77])
def test_log_info_of_a_cut_short_log_counts_every_message_of_its_complete_chunks(tmp_path, logs, fraction):
    from mcap.stream_reader import StreamReader

    cut = tmp_path / "cut.mcap"
    data = logs["run"].read_bytes()
    cut.write_bytes(data[: int(len(data) * fraction)])
    want: dict[str, int] = {}
    channels: dict[int, str] = {}
    with open(cut, "rb") as f:  # the mcap library's streaming reader, up to where the file ends
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                name = type(rec).__name__
                if name == "Channel":
                    channels[rec.id] = rec.topic
                elif name == "Message":
                    want[channels[rec.channel_id]] = want.get(channels[rec.channel_id], 0) + 1
        except Exception:  # the cut
            pass
    r = run_cli("log", "info", str(cut), "--json")
    assert r.returncode == 2
    got = {t["topic"]: t["count"] for t in json.loads(r.stdout)["topics"] if t["count"]}
    assert got == want and sum(want.values()) > 0


def test_log_info_of_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_text("hello")
    r = run_cli("log", "info", str(bad))
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and r.stdout == ""


# -- 12.5: log cat ----------------------------------------------------------------------------------------


def test_log_cat_csv_is_exactly_the_logged_values(logs):
    r = ok(run_cli("log", "cat", str(logs["sim"]), "/twip/state", "--fields", "pitch_rad", "--format", "csv"))
    lines = r.stdout.splitlines()
    assert lines[0] == "t_s,pitch_rad"
    want = _messages(logs["sim"], "/twip/state")
    assert len(lines) - 1 == len(want)
    for line, (_lt, m) in zip(lines[1:], want, strict=True):
        t, v = line.split(",")
        assert float(t) == m.t_s and float(v) == m.pitch_rad


def test_log_cat_window_and_every(logs):
    r = ok(run_cli("log", "cat", str(logs["sim"]), "/twip/control", "--fields", "sigma,u_applied_Nm",
                    "--start", "0.5", "--end", "0.6", "--every", "10", "--format", "jsonl"))  # fmt: skip
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    want = [m for _lt, m in _messages(logs["sim"], "/twip/control") if 5e8 <= round(m.t_s * 1e9) <= 6e8][::10]
    assert [(x["t_s"], x["sigma"], x["u_applied_Nm"]) for x in rows] == [
        (m.t_s, m.sigma, m.u_applied_Nm) for m in want
    ]


def test_log_cat_prints_enum_fields_by_name(logs):
    r = ok(run_cli("log", "cat", str(logs["run"]), "/wire/telemetry", "--fields", "device_mode,status_flags",
                    "--format", "csv"))  # fmt: skip
    rows = list(csv.reader(io.StringIO(r.stdout)))[1:]
    modes = {m for _t, m, _f in rows}
    assert "ARMED" in modes and modes <= {"DISARMED", "ARMED", "ESTOP", "ONBOARD"}
    assert any(f == "ARMED|HANDSHAKE_OK" for _t, _m, f in rows)
    raw = ok(run_cli("log", "cat", str(logs["run"]), "/wire/telemetry", "--fields", "device_mode",
                      "--format", "csv", "--raw-enums"))  # fmt: skip
    assert {row[1] for row in list(csv.reader(io.StringIO(raw.stdout)))[1:]} <= {"0", "1", "2", "3"}


def test_log_cat_variable_length_records_and_table(logs):
    r = ok(run_cli("log", "cat", str(logs["replay"]), "/twip/event"))
    want = _messages(logs["replay"], "/twip/event")
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["t_s", "severity", "code", "message"]
    assert len(lines) - 1 == len(want)
    assert all(m.code in line for line, (_t, m) in zip(lines[1:], want, strict=True))


def test_log_cat_bad_topic_or_field_is_one_line(logs):
    for args, what in (
        (("/twip/nope",), "no topic /twip/nope"),
        (("/twip/state", "--fields", "x"), "no field x"),
    ):
        r = run_cli("log", "cat", str(logs["sim"]), *args)
        assert r.returncode == 2 and what in r.stderr and r.stdout == ""
        assert len(r.stderr.strip().splitlines()) == 1


def test_log_cat_of_a_cut_short_log_prints_what_precedes_and_exits_2(tmp_path, logs):
    cut = tmp_path / "cut.mcap"
    data = logs["sim"].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    r = run_cli("log", "cat", str(cut), "/twip/state", "--fields", "pitch_rad", "--format", "csv")
    assert r.returncode == 2 and "cut short" in r.stderr
    rows = r.stdout.splitlines()[1:]
    want = _messages(logs["sim"], "/twip/state")
    assert 0 < len(rows) < len(want)
    assert [float(x.split(",")[1]) for x in rows] == [m.pitch_rad for _t, m in want[: len(rows)]]


# -- 12.6: log plot ---------------------------------------------------------------------------------------


def test_log_plot_writes_png_and_svg(tmp_path, logs):
    png, svg = tmp_path / "a.png", tmp_path / "a.svg"
    ok(
        run_cli(
            "log", "plot", str(logs["sim"]), "/twip/state.pitch_rad", "/twip/control.sigma", "-o", str(png)
        )
    )
    assert png.read_bytes().startswith(b"\x89PNG")
    ok(run_cli("log", "plot", str(logs["sim"]), "/twip/state.pitch_rad", "--start", "0", "--end", "1",
                "-o", str(svg)))  # fmt: skip
    assert "pitch_rad" in svg.read_text()
    r = run_cli("log", "plot", str(logs["sim"]), "/twip/state.pitch_rad", "-o", str(png))
    assert r.returncode == 2 and "exists" in r.stderr
    r = run_cli("log", "plot", str(logs["sim"]), "pitch_rad", "-o", str(tmp_path / "b.png"))
    assert r.returncode == 2 and "TOPIC.FIELD" in r.stderr


# -- 12.7: trim and merge ---------------------------------------------------------------------------------


def test_log_trim_window_and_topics_passes_rerun_check(tmp_path, logs, rerun_cli):
    out = tmp_path / "trim.mcap"
    ok(run_cli("log", "trim", str(logs["run"]), "-o", str(out), "--start", "0.2", "--end", "0.4",
                "--topics", "/twip/*,/wire/device_info"))  # fmt: skip
    r = subprocess.run([rerun_cli, "mcap", "check", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    with open(out, "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics == {"/twip/state", "/twip/control", "/twip/actuator", "/twip/event", "/wire/device_info"}
    assert {"twiplab.experiment", "twiplab.run", "twiplab.edit"} <= set(meta)
    state = _messages(out, "/twip/state")
    full = [m.t_s for _t, m in _messages(logs["run"], "/twip/state") if 2e8 <= round(m.t_s * 1e9) <= 4e8]
    assert [m.t_s for _t, m in state] == full


def test_log_merge_keeps_every_message(tmp_path, logs, rerun_cli):
    a, b, out = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "m.mcap"
    ok(run_cli("log", "trim", str(logs["sim"]), "-o", str(a), "--end", "1"))
    ok(run_cli("log", "trim", str(logs["sim"]), "-o", str(b), "--start", "1.001"))
    ok(run_cli("log", "merge", str(a), str(b), "-o", str(out)))
    r = subprocess.run([rerun_cli, "mcap", "check", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert [m.t_s for _t, m in _messages(out, "/twip/state")] == [
        m.t_s for _t, m in _messages(logs["sim"], "/twip/state")
    ]


def test_log_trim_of_a_cut_short_log_says_recover_first(tmp_path, logs):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(logs["sim"].read_bytes()[:20000])
    r = run_cli("log", "trim", str(cut), "-o", str(tmp_path / "o.mcap"), "--end", "1")
    assert r.returncode == 2 and "log recover" in r.stderr
    assert not (tmp_path / "o.mcap").exists()


# -- 12.13: one rule for a damaged file -------------------------------------------------------------------


def test_every_command_treats_a_cut_short_log_alike(tmp_path, logs):
    cut = tmp_path / "cut.mcap"
    data = logs["run"].read_bytes()
    cut.write_bytes(data[: len(data) * 7 // 10])
    commands = {
        "view": (("view", str(cut), "--save", str(tmp_path / "v.rrd")), tmp_path / "v.rrd"),
        "report": (("report", str(cut), "-o", str(tmp_path / "rep")), tmp_path / "rep" / "fig2_states.png"),
        "export": (("export", str(cut), "--csv", str(tmp_path / "s.csv")), tmp_path / "s.csv"),
        "replay": (("replay", str(cut)), None),
        "log info": (("log", "info", str(cut)), None),
        "log cat": (("log", "cat", str(cut), "/twip/state", "--fields", "pitch_rad"), None),
    }
    for name, (args, written) in commands.items():
        r = run_cli(*args)
        assert r.returncode == 2, (name, r.stderr)
        errors = [line for line in r.stderr.splitlines() if line.startswith("twiplab: error:")]
        assert len(errors) == 1 and str(cut) in errors[0], (name, r.stderr)
        assert "Traceback" not in r.stderr
        assert r.stdout.strip(), name  # what could be read is shown
        if written is not None:
            assert written.exists() and written.stat().st_size > 0, name
