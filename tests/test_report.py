"""``twiplab report`` as a user meets it: the paper's Figures 2-4 as PNGs that show the data, with labelled
axes and the sliding start marked; summary.json figures that agree with the log (computed here, with numpy,
from the logged columns); a simulation and a device run overlaid in one report; bad input is one line on
stderr and exit code 2, and a log cut short is still reported up to where it ends."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import matplotlib
import matplotlib.figure
import matplotlib.image
import numpy as np
import pytest

from tests.conftest import EXPERIMENTS, run_cli
from tests.test_view import one_error_line, write_foreign_mcap
from twiplab import cli
from twiplab.log import read_log

NOMINAL = EXPERIMENTS / "paper_sim_nominal.yaml"
SIL = EXPERIMENTS / "paper_sil.yaml"
FIGURES = ("fig2_states.png", "fig3_errors.png", "fig4_control.png")


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """A simulation that settles within its 3 s, and a device run that loses frames (2 % corrupted)."""
    d = tmp_path_factory.mktemp("report")
    sim, device = d / "sim.mcap", d / "device.mcap"
    r = run_cli("sim", str(NOMINAL), "-o", str(sim), "--set", "simulation.duration_s=3.0")
    assert r.returncode == 0, r.stderr
    faults = ("--set", "device.sim.faults.corrupt_fraction=0.02", "--set", "safety.crc_burst_count=50")
    r = run_cli("run", str(SIL), "-o", str(device), "--set", "run.duration_s=1.5", *faults)
    assert r.returncode == 0, r.stderr
    return {"sim": sim, "device": device}


@pytest.fixture(scope="module")
def overlay(logs, tmp_path_factory):
    """``twiplab report sim.mcap device.mcap -o DIR`` (in this process, to look at the figures it draws)."""
    out = tmp_path_factory.mktemp("overlay") / "report"
    drawn: list[matplotlib.figure.Figure] = []
    save = matplotlib.figure.Figure.savefig

    def keep(fig, *args, **kwargs):
        drawn.append(fig)
        return save(fig, *args, **kwargs)

    stdout, stderr = io.StringIO(), io.StringIO()
    with (
        pytest.MonkeyPatch.context() as mp,
        contextlib.redirect_stdout(stdout),
        contextlib.redirect_stderr(stderr),
    ):
        mp.setattr(matplotlib.figure.Figure, "savefig", keep)
        code = cli.main(["report", str(logs["sim"]), str(logs["device"]), "-o", str(out)])
    assert code == 0 and stderr.getvalue() == "", stderr.getvalue()
    figures = dict(zip(FIGURES, drawn, strict=True))
    return out, figures, json.loads((out / "summary.json").read_text())


# -- expected values, from the log's columns ---------------------------------------------------------------


def expected(path: Path) -> dict:
    """The summary's figures computed from the logged state, control and actuator columns."""
    log = read_log(path)
    state, ctrl, act = log.topic("/twip/state"), log.topic("/twip/control"), log.topic("/twip/actuator")
    assert np.array_equal(state.log_time_ns, ctrl.log_time_ns)  # one controller sample per state sample
    assert np.array_equal(ctrl.log_time_ns, act.log_time_ns)
    t = state.log_time_ns * 1e-9
    theta = state["pitch_rad"]
    x = np.column_stack(
        [state[f] for f in ("wheel_angle_rad", "wheel_rate_rad_s", "pitch_rad", "pitch_rate_rad_s")]
    )
    u = ctrl["u_applied_Nm"]
    np.testing.assert_array_equal(u, act["torque_total_Nm"])  # the torque applied is the torque commanded
    sigma = ctrl["sigma"]
    exp = log.experiment()
    threshold = exp.get("analysis", {}).get("sigma_threshold", 0.05)
    fraction = exp.get("analysis", {}).get("settle_fraction", 0.02)
    x_d = np.array(exp.get("reference", {}).get("x_d", [0, 0, 0, 0]), dtype=float)
    below = np.abs(sigma) < threshold
    reaching = t[np.argmax(below)] if below.any() else math.nan
    outside = np.abs(theta) > fraction * abs(theta[0])
    last_out = np.flatnonzero(outside)[-1] if outside.any() else -1
    settling = t[last_out + 1] if last_out + 1 < t.size else math.nan
    signs = np.sign(u[u != 0])
    duration = t[-1] - t[0]
    last_second = t >= t[-1] - 1.0
    stats = log.topics.get("/link/stats")
    return {
        "samples": t.size,
        "duration_s": duration,
        "reaching_time_s": reaching,
        "settling_time_s": settling,
        "peak_abs_pitch_rad": np.max(np.abs(theta)),
        "peak_abs_u_Nm": np.max(np.abs(u)),
        "rms_u_Nm": np.sqrt(np.mean(u**2)),
        "ultimate_bound_error_norm": np.max(np.linalg.norm(x[last_second] - x_d, axis=1)),
        "u_sign_changes_per_s": np.count_nonzero(signs[1:] != signs[:-1]) / duration,
        "rms_delta_u_Nm": np.sqrt(np.mean(np.diff(u) ** 2)),
        "frames_lost": int(stats["telemetry_lost"][-1]) if stats is not None else 0,
    }


@pytest.mark.parametrize("kind, index", [("sim", 0), ("device", 1)])
def test_summary_json_agrees_with_the_log(logs, overlay, kind, index):
    _, _, summary = overlay
    got = summary["runs"][index]["metrics"]
    want = expected(logs[kind])
    for key, value in want.items():
        if isinstance(value, float) and math.isnan(value):
            assert got[key] is None, key  # JSON has no NaN: "never" is null
        else:
            assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    if kind == "sim":
        assert 0 < want["settling_time_s"] < 3.0  # the check above covered a settling time, not only "never"
    else:
        assert want["frames_lost"] > 0  # and frames lost that are not trivially zero


def test_overlay_of_a_simulation_and_a_device_run_is_one_report_with_both_labels(logs, overlay):
    out, figures, summary = overlay
    assert sorted(p.name for p in out.iterdir()) == sorted([*FIGURES, "summary.json", "summary.md"])
    runs = summary["runs"]
    assert [r["kind"] for r in runs] == ["sim", "device"]
    assert [r["log"] for r in runs] == [str(logs["sim"]), str(logs["device"])]
    labels = [r["label"] for r in runs]
    assert "paper_sim_nominal" in labels[0] and "paper_sil" in labels[1]
    md = (out / "summary.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| |"))
    assert all(label in header for label in labels)
    assert f"| frames lost | 0 | {runs[1]['metrics']['frames_lost']} |" in md
    for name, fig in figures.items():
        legend = {t.get_text() for lg in fig.legends for t in lg.get_texts()}
        assert set(labels) <= legend, name


# -- the figures ------------------------------------------------------------------------------------------


def coloured(img: np.ndarray) -> np.ndarray:
    """Pixels of a saturated colour: plotted data (axes, text and grid are black, grey or white)."""
    rgb = img[..., :3]
    return rgb.max(axis=2) - rgb.min(axis=2) > 0.25


def column_cover(mask: np.ndarray) -> float:
    """The fraction of the image's columns holding any pixel of ``mask``."""
    return float(np.count_nonzero(mask.any(axis=0))) / mask.shape[1]


@pytest.mark.parametrize("name, rows, cols", [(FIGURES[0], 2, 2), (FIGURES[1], 2, 2), (FIGURES[2], 2, 1)])
def test_figures_are_pngs_showing_both_runs_in_every_panel(overlay, name, rows, cols):
    out, _, _ = overlay
    img = matplotlib.image.imread(out / name)
    assert img.ndim == 3 and img.shape[0] > 400 and img.shape[1] > 600
    h, w = img.shape[0] // rows, img.shape[1] // cols
    for i in range(rows):
        for j in range(cols):
            cell = img[i * h : (i + 1) * h, j * w : (j + 1) * w, :3]
            data = coloured(cell)
            blue = data & (cell[..., 2] > cell[..., 0] + 0.15)
            red = data & (cell[..., 0] > cell[..., 2] + 0.15)
            device_only = name == FIGURES[2] and i == 1  # the PWM duty: the simulation has no motor model
            if not device_only:
                assert column_cover(blue) > 0.5, (name, i, j)  # the 3 s run drawn across the time axis
            assert column_cover(red) > 0.25, (name, i, j)  # the 1.5 s run over half of it
            assert len(np.unique((cell * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50


def test_figures_label_their_axes_with_units_and_mark_the_sliding_start(logs, overlay):
    _, figures, _ = overlay
    reaching = [expected(logs[k])["reaching_time_s"] for k in ("sim", "device")]
    units = {FIGURES[0]: ("[rad]", "[rad/s]"), FIGURES[1]: ("[rad]", "[rad/s]"), FIGURES[2]: ("[N·m]", "[%]")}
    for name, fig in figures.items():
        axes = fig.get_axes()
        assert len(axes) == (4 if name != FIGURES[2] else 2)
        for ax in axes:
            assert any(u in ax.get_ylabel() for u in units[name]), (name, ax.get_ylabel())
            verticals = {
                float(line.get_xdata()[0])
                for line in ax.get_lines()
                if len(set(np.atleast_1d(line.get_xdata()))) == 1
            }
            assert all(any(abs(v - tr) < 1e-9 for v in verticals) for tr in reaching), (name, verticals)
        assert axes[-1].get_xlabel() == "t [s]"
        notes = [t.get_text() for ax in axes for t in ax.texts]
        assert any("sliding starts" in n and f"{reaching[0]:.3f} s" in n for n in notes), name


# -- bad input --------------------------------------------------------------------------------------------


def test_report_of_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log\n")
    out = tmp_path / "report"
    line = one_error_line(run_cli("report", str(bad), "-o", str(out)))
    assert str(bad) in line and "not an MCAP file" in line
    assert not out.exists()


def test_report_of_an_mcap_from_another_tool(tmp_path):
    foreign = tmp_path / "foreign.mcap"
    write_foreign_mcap(foreign)
    out = tmp_path / "report"
    line = one_error_line(run_cli("report", str(foreign), "-o", str(out)))
    assert str(foreign) in line and "not a twiplab log" in line and "/twip/state" in line
    assert not out.exists()


def test_report_of_a_truncated_log_reports_what_it_holds_and_says_where_it_ends(logs, tmp_path):
    data = logs["device"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "report"
    line = one_error_line(run_cli("report", str(cut), "-o", str(out)))
    held = read_log(cut)
    state = held.topic("/twip/state")
    end = state.log_time_ns[-1] * 1e-9  # where the plotted data ends
    assert str(cut) in line and f"of {len(data) // 2}" in line and f"t = {end:.3f} s" in line
    summary = json.loads((out / "summary.json").read_text())
    n = len(state)
    assert 0 < n < len(read_log(logs["device"]).topic("/twip/state"))
    metrics = summary["runs"][0]["metrics"]
    assert metrics["samples"] == n
    assert metrics["peak_abs_pitch_rad"] == pytest.approx(np.max(np.abs(state["pitch_rad"])))
    assert any("cut short" in note for note in summary["runs"][0]["notes"])
    assert all((out / f).stat().st_size > 10_000 for f in FIGURES)


def test_a_bad_log_among_good_ones_is_said_and_the_others_are_reported(logs, tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log\n")
    out = tmp_path / "report"
    line = one_error_line(run_cli("report", str(logs["sim"]), str(bad), "-o", str(out)))
    assert str(bad) in line and "not an MCAP file" in line
    summary = json.loads((out / "summary.json").read_text())
    assert [r["log"] for r in summary["runs"]] == [str(logs["sim"])]


# -- figures a paper can use ------------------------------------------------------------------------------


def _pdf_text(data: bytes) -> list[str]:
    """The text drawn on a PDF's pages: each text object's strings (2-byte codes, Unicode in
    matplotlib's Type 42 fonts, as the file's ToUnicode map states), from its deflated content streams."""
    import re
    import zlib

    escapes = {b"n": b"\n", b"r": b"\r", b"t": b"\t", b"b": b"\b", b"f": b"\f"}

    def unescape(raw: bytes) -> bytes:
        def one(m: re.Match) -> bytes:
            e = m.group(1)
            if e[:1].isdigit():
                return bytes([int(e, 8)])
            return escapes.get(e, e)

        return re.sub(rb"\\([0-7]{1,3}|.)", one, raw, flags=re.S)

    texts = []
    for m in re.finditer(rb"stream\r?\n(.*?)\r?\nendstream", data, re.S):
        body = m.group(1)
        with contextlib.suppress(zlib.error):
            body = zlib.decompress(body)
        for obj in re.findall(rb"BT(.*?)ET", body, re.S):
            raw = b"".join(unescape(x) for x in re.findall(rb"\(((?:[^()\\]|\\.)*)\)", obj, re.S))
            texts.append(raw.decode("utf-16-be", errors="replace"))
    return texts


@pytest.mark.parametrize("fmt", ["svg", "pdf"])
def test_vector_figures_keep_their_labels_as_text(logs, tmp_path, fmt):
    out = tmp_path / fmt
    r = run_cli("report", str(logs["sim"]), "-o", str(out), "--format", fmt, "--figures", "2,sigma")
    assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in out.iterdir() if p.suffix == f".{fmt}")
    assert files == [f"fig2_states.{fmt}", f"fig_sigma.{fmt}"]
    data = (out / f"fig2_states.{fmt}").read_bytes()
    if fmt == "svg":
        text = data.decode("utf-8")
        assert "<text" in text and "t [s]" in text and "sliding starts" in text
        assert "x2 = dΨ_W/dt [rad/s]" in text  # the axis label is text a reader can search and edit
    else:
        assert b"/Subtype /Type3" not in data  # no glyphs drawn as paths (Type 3 procedures)
        assert b"/FontFile2" in data and b"/ToUnicode" in data  # embedded TrueType, mapped to Unicode
        text = _pdf_text(data)
        assert "t [s]" in text and "sliding starts" in text
        assert "x2 = dΨ_W/dt [rad/s]" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["figures"] == files


def test_png_resolution_follows_dpi_and_a_bad_option_is_one_line(logs, tmp_path):
    for dpi in (50, 100):
        out = tmp_path / f"dpi{dpi}"
        r = run_cli("report", str(logs["sim"]), "-o", str(out), "--figures", "4", "--dpi", str(dpi))
        assert r.returncode == 0, r.stderr
        assert [p.name for p in out.glob("*.png")] == ["fig4_control.png"]
    small = matplotlib.image.imread(tmp_path / "dpi50" / "fig4_control.png")
    large = matplotlib.image.imread(tmp_path / "dpi100" / "fig4_control.png")
    assert abs(large.shape[1] / small.shape[1] - 2.0) < 0.02
    for bad in (("--figures", "2,5"), ("--dpi", "nan"), ("--format", "jpg"), ("--start", "-1")):
        r = run_cli("report", str(logs["sim"]), "-o", str(tmp_path / "bad"), *bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert bad[0] in r.stderr
        assert not (tmp_path / "bad").exists()


def test_start_and_end_report_only_that_window(logs, tmp_path):
    out = tmp_path / "window"
    r = run_cli("report", str(logs["sim"]), "-o", str(out), "--start", "1.0", "--end", "2.0")
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "summary.json").read_text())["runs"][0]["metrics"]
    state = read_log(logs["sim"]).topic("/twip/state")
    t = np.asarray(state["t_s"])
    inside = (t >= 1.0) & (t <= 2.0)
    assert metrics["samples"] == int(inside.sum())
    assert metrics["peak_abs_pitch_rad"] == pytest.approx(np.max(np.abs(state["pitch_rad"][inside])))
    r = run_cli("report", str(logs["sim"]), "-o", str(tmp_path / "empty"), "--start", "2", "--end", "1")
    assert r.returncode == 2 and "--end" in r.stderr and not (tmp_path / "empty").exists()


def test_a_long_series_is_drawn_as_its_envelope_keeping_every_extreme():
    import matplotlib.pyplot as plt

    from twiplab.report import ENVELOPE_BINS, plot_series

    t = np.linspace(0.0, 60.0, 60_001)
    y = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0) * (1.0 + 0.5 * np.sin(t))  # chattering ±(1..1.5)
    y[31_234] = 4.0  # one peak
    fig, ax = plt.subplots()
    plot_series(ax, t, y, color="#1f77b4", linewidth=0.8)
    (band,) = ax.collections
    (mean,) = ax.lines
    assert mean.get_xdata().size <= ENVELOPE_BINS  # not 60,001 points stacked into a solid block
    edges = band.get_paths()[0].vertices[:, 1]
    assert edges.max() == 4.0 and edges.min() == pytest.approx(-1.5, abs=1e-3)  # every extreme kept
    assert np.abs(mean.get_ydata()).max() < 0.1  # the mean of the chattering is ≈ 0: the trend
    plt.close(fig)


def test_right_duty_is_visible_where_it_equals_the_left(logs, tmp_path):
    out = tmp_path / "duty"
    r = run_cli("report", str(logs["device"]), "-o", str(out), "--figures", "4")
    assert r.returncode == 0, r.stderr
    img = matplotlib.image.imread(out / "fig4_control.png")[..., :3]
    duty = img[img.shape[0] // 2 :]  # the lower panel
    red = (duty[..., 0] > 0.6) & (duty[..., 1] < 0.35) & (duty[..., 2] < 0.35)  # right: red, dashed, on top
    blue = (duty[..., 2] > duty[..., 0] + 0.15) & (duty[..., 2] > 0.5)  # left: blue, wide, underneath
    assert column_cover(red) > 0.3 and column_cover(blue) > 0.3
