"""Every command's --help has a description and an example and no reST markup; shell completion; the
progress display draws only on a terminal; --start/--end on view, report, export and replay."""

from __future__ import annotations

import csv
import io
import json
import os
import pty
import re
import select
import subprocess
import sys

import pytest

from tests.conftest import EXPERIMENTS, ROOT, run_cli
from twiplab.cli import COMMAND_MODULES, build_parser
from twiplab.progress import Progress, working

COMMANDS = [m.rsplit(".", 1)[1] for m in COMMAND_MODULES]
LOG_VERBS = ["info", "cat", "plot", "trim", "merge", "recover"]
REST = re.compile(r"``|:(mod|class|func|meth|attr):`|^\.\. |::$", re.M)


def _help(*words: str) -> str:
    parser = build_parser()
    buf = io.StringIO()
    target = parser
    for w in words:
        sub = next(a for a in target._actions if a.__class__.__name__ == "_SubParsersAction")
        target = sub.choices[w]
    target.print_help(buf)
    return buf.getvalue()


@pytest.mark.parametrize("words", [(c,) for c in COMMANDS] + [("log", v) for v in LOG_VERBS])
def test_every_help_has_a_description_and_an_example_without_rest_markup(words):
    text = _help(*words)
    usage, _, rest = text.partition("\n\n")
    assert f"twiplab {' '.join(words)}" in usage
    description = rest.split("\n\n")[0]
    assert len(description) > 20 and not description.startswith(("positional arguments", "options")), text
    assert re.search(r"^examples?:\n  twiplab ", text, re.M), text
    assert not REST.search(text), text


def test_help_through_the_cli_exits_0():
    r = run_cli("log", "cat", "--help")
    assert r.returncode == 0 and "--fields" in r.stdout and "example" in r.stdout


@pytest.mark.parametrize("shell", ["bash", "zsh"])
def test_completion_script_names_every_command_and_log_verb(shell):
    r = run_cli("completion", shell)
    assert r.returncode == 0, r.stderr
    for word in [*COMMANDS, *LOG_VERBS, "--force", "--start"]:
        assert word in r.stdout
    if shell == "bash":
        check = subprocess.run(["bash", "-n"], input=r.stdout, text=True, capture_output=True, timeout=60)
        assert check.returncode == 0, check.stderr


def test_progress_is_silent_when_not_a_terminal():
    buf = io.StringIO()
    with Progress(100, "work", stream=buf) as bar:
        for i in range(100):
            bar.update(i + 1)
    with working("more", stream=buf):
        pass
    assert buf.getvalue() == ""


def test_progress_draws_on_a_terminal_and_clears_its_line():
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            with Progress(10, "work", stream=tty) as bar:
                bar.update(10)  # the last update is always drawn
            tty.flush()
        out = ""
        while select.select([master], [], [], 10)[0]:  # everything written is readable at once
            out += os.read(master, 4096).decode()
            if out.endswith("\r\x1b[K") and out.count("\r") >= 2:
                break
    finally:
        os.close(master)
        os.close(slave)
    assert "work [" in out and "100%" in out and out.endswith("\r\x1b[K")


def test_sim_on_a_pipe_prints_no_progress(tmp_path):
    r = run_cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=0.2",
                "-o", str(tmp_path / "s.mcap"), "--view", "off")  # fmt: skip
    assert r.returncode == 0 and "\r" not in r.stderr and "\r" not in r.stdout


# -- time windows on view, report, export, replay -------------------------------------------------------


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("w") / "sim.mcap"
    r = run_cli("sim", str(EXPERIMENTS / "paper_sim.yaml"), "--set", "simulation.duration_s=2", "-o", str(p),
                "--view", "off")  # fmt: skip
    assert r.returncode == 0, r.stderr
    return p


def test_export_window(tmp_path, sim_log):
    out = tmp_path / "s.csv"
    r = run_cli("export", str(sim_log), "--csv", str(out), "--start", "0.5", "--end", "1.5")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    t = [float(x["t"]) for x in rows]
    assert len(rows) == 1001 and t[0] == pytest.approx(0.5) and t[-1] == pytest.approx(1.5)


def test_report_window(tmp_path, sim_log):
    r = run_cli("report", str(sim_log), "-o", str(tmp_path / "rep"), "--start", "1")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "rep" / "summary.json").read_text())
    full = run_cli("report", str(sim_log), "-o", str(tmp_path / "full"))
    assert full.returncode == 0
    whole = json.loads((tmp_path / "full" / "summary.json").read_text())
    # the first second holds the largest tilt (θ0 = 0.4363 rad); from t = 1 s on it is far smaller
    assert (
        doc["runs"][0]["metrics"]["peak_abs_pitch_rad"]
        < 0.1
        < whole["runs"][0]["metrics"]["peak_abs_pitch_rad"]
    )


def test_view_save_window(tmp_path, sim_log):
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    ra = run_cli("view", str(sim_log), "--save", str(a), "--start", "0", "--end", "0.5")
    rb = run_cli("view", str(sim_log), "--save", str(b))
    assert ra.returncode == 0 and rb.returncode == 0, ra.stderr + rb.stderr
    rows_a = int(re.search(r": (\d+) records", ra.stdout).group(1))
    rows_b = int(re.search(r": (\d+) records", rb.stdout).group(1))
    assert rows_a * 3 < rows_b


def test_replay_window(tmp_path):
    log = ROOT / "replay" / "sil_nominal.mcap"
    r = run_cli("replay", str(log), "--end", "0.5", "--json")
    assert r.returncode == 0, r.stderr
    full = run_cli("replay", str(log), "--json")
    assert json.loads(r.stdout)["samples"] < json.loads(full.stdout)["samples"]
    bad = run_cli("replay", str(log), "--start", "0.2")
    assert bad.returncode == 2 and "--start" in bad.stderr
    worse = run_cli("replay", str(log), "--start", "2", "--end", "1", "--mode", "closed-loop")
    assert worse.returncode == 2 and "before --start" in worse.stderr


def test_window_of_nan_is_refused(sim_log, tmp_path):
    r = run_cli("export", str(sim_log), "--csv", str(tmp_path / "x.csv"), "--start", "nan")
    assert r.returncode == 2 and "--start" in r.stderr and not (tmp_path / "x.csv").exists()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__]))
