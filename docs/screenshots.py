"""The README's pictures: the native Rerun viewer with twiplab's blueprint, and the report's figures.

    python docs/screenshots.py                      # makes its logs, writes docs/img/*.png
    python docs/screenshots.py --sil run.mcap --long sim60.mcap --out /tmp/img
    python docs/screenshots.py --quick --out /tmp/img   # one capture (what the test runs)

Each capture is ``twiplab view LOG`` up to a time point (start, reaching time t_r, end), saved as an .rrd
with the shipped blueprint opened on one tab, then rendered by the native viewer (``rerun FILE
--screenshot-to PNG``) on an X display. Without ``--display`` (or ``DISPLAY``) the script starts
``Xvfb :87 -extension Composite`` for the captures and stops it (by its PID) at the end. The viewer needs
Vulkan (Mesa's software ``lavapipe`` will do: ``mesa-vulkan-drivers``); plain GL under Xvfb fails with
"Adapter does not support drawing to texture format R32Float", so ``WGPU_BACKEND=vulkan`` is set.

Logs, unless given: ``twiplab run experiments/paper_sil.yaml`` (5 s, the simulated board) and ``twiplab sim
experiments/paper_sim.yaml`` for 60 s. The .rrd files rendered are kept beside the PNGs (``--keep-rrd``)
so what a picture shows can be checked against its blueprint.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DISPLAY = ":87"  # unlikely to collide with a desktop's :0 or another test's display
WINDOW = "1600x1000"


@dataclass(frozen=True)
class Shot:
    name: str  # PNG file stem
    log: str  # "sil" or "long"
    tab: str  # the blueprint tab opened
    until: str  # "start", "reaching" or "end"


SHOTS = (
    Shot("view_sil_start", "sil", "Fig. 2 states", "start"),
    Shot("view_sil_reaching", "sil", "Fig. 3 errors", "reaching"),
    Shot("view_sil_end", "sil", "Fig. 2 states", "end"),
    Shot("view_sil_control", "sil", "Fig. 4 control", "end"),
    Shot("view_60s_smc", "long", "SMC", "end"),
    Shot("view_60s_states", "long", "Fig. 2 states", "end"),
)
QUICK = (Shot("view_sil_end", "sil", "Fig. 2 states", "end"),)
REPORT_FIGURES = {"sil": ("2", "4", "sigma"), "long": ("4",)}  # the ones the README shows
START_S = 0.25  # "start": the robot still tilted, the transient under way


def twiplab(*args: str) -> None:
    r = subprocess.run([sys.executable, "-m", "twiplab", *args], capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        raise SystemExit(f"twiplab {' '.join(args)}: exit {r.returncode}\n{r.stderr}")


def make_logs(work: Path, sil: str | None, long: str | None, need_long: bool) -> dict[str, Path]:
    logs: dict[str, Path] = {}
    if sil is None:
        logs["sil"] = work / "paper_sil.mcap"
        twiplab("run", str(ROOT / "experiments/paper_sil.yaml"), "-o", str(logs["sil"]), "--view", "off")
    else:
        logs["sil"] = Path(sil)
    if need_long:
        if long is None:
            logs["long"] = work / "paper_sim_60s.mcap"
            twiplab("sim", str(ROOT / "experiments/paper_sim.yaml"), "-o", str(logs["long"]), "--view", "off",
                    "--set", "simulation.duration_s=60")  # fmt: skip
        else:
            logs["long"] = Path(long)
    return logs


def start_xvfb(display: str) -> subprocess.Popen[bytes]:
    """``Xvfb DISPLAY`` (its process is ours to stop, by PID); waits until the display accepts clients."""
    exe = shutil.which("Xvfb")
    if exe is None:
        raise SystemExit("Xvfb is not installed (Debian: apt-get install xvfb mesa-vulkan-drivers)")
    # A screen larger than the viewer's window (2 px per point): the pointer, at the screen's centre, is
    # outside the window, so no tooltip covers a capture.
    proc = subprocess.Popen(
        [exe, display, "-screen", "0", "6600x4200x24", "-extension", "Composite", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    socket = Path(f"/tmp/.X11-unix/X{display.lstrip(':')}")
    for _ in range(200):  # the socket appears when the server listens
        if socket.exists():
            return proc
        if proc.poll() is not None:
            raise SystemExit(f"Xvfb {display} exited with code {proc.returncode} (display in use?)")
        try:
            proc.wait(timeout=0.05)
        except subprocess.TimeoutExpired:
            pass
    proc.terminate()
    raise SystemExit(f"Xvfb {display} did not start")


VULKAN = ("--renderer", "vulkan")


def capture(rrd: Path, png: Path, display: str, window: str) -> None:
    exe = shutil.which("rerun")
    if exe is None:
        raise SystemExit("the `rerun` viewer (rerun-sdk) is not on PATH")
    env = dict(os.environ, DISPLAY=display, WGPU_BACKEND="vulkan", WINIT_X11_SCALE_FACTOR="1")
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run(
        # --new: a viewer of its own on a free port (another viewer on 9876 would otherwise get the data)
        [exe, str(rrd), "--new", "--screenshot-to", str(png), "--window-size", window, *VULKAN],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    if r.returncode != 0 or not png.exists():
        tail = "\n".join(r.stderr.splitlines()[-5:])
        raise SystemExit(f"rerun {rrd} --screenshot-to {png}: exit {r.returncode}\n{tail}")
    from PIL import Image

    w, h = (int(v) for v in window.split("x"))
    with Image.open(png) as im:  # the viewer renders at 2 px per point: keep the README's files small
        small = im.convert("RGB").resize((w, h), Image.Resampling.LANCZOS) if im.width > w else None
    if small is not None:
        small.save(png, optimize=True)


def not_blank(png: Path) -> bool:
    """True if the capture shows something: many colours and light and dark pixels (not one flat fill)."""
    from PIL import Image

    with Image.open(png) as im:
        a = np.asarray(im.convert("RGB"), dtype=np.int16)
    colours = len(np.unique(a.reshape(-1, 3)[:: max(1, a.size // 300_000)], axis=0))
    return bool(a.std() > 10 and colours > 50)


def render(shots: tuple[Shot, ...], logs: dict[str, Path], out: Path, rrd_dir: Path, display: str,
           window: str) -> list[Path]:  # fmt: skip
    from twiplab.log import read_log as load_log
    from twiplab.report import run_from_log, time_window
    from twiplab.view.convert import save_rrd

    loaded = {k: load_log(p) for k, p in logs.items()}
    reaching = {k: run_from_log(log).metrics.get("reaching_time_s") for k, log in loaded.items()}
    pngs = []
    for s in shots:
        log = loaded[s.log]
        tr = reaching[s.log]
        until = {"start": START_S, "reaching": tr if tr is not None and np.isfinite(tr) else START_S}
        window_log = time_window(log, None, until[s.until]) if s.until in until else log
        rrd = rrd_dir / f"{s.name}.rrd"
        save_rrd(window_log, rrd, active_tab=s.tab, collapse_panels=True)
        png = out / f"{s.name}.png"
        capture(rrd, png, display, window)
        if not not_blank(png):
            raise SystemExit(f"{png}: the capture is blank (no Vulkan device? see the module docstring)")
        print(f"{png}: {s.tab}, {s.log} log up to {s.until}", flush=True)
        pngs.append(png)
    return pngs


def report_figures(logs: dict[str, Path], out: Path) -> list[Path]:
    from twiplab.log import read_log as load_log
    from twiplab.report import FigureOptions, run_from_log, write_report

    pngs = []
    for key, figures in REPORT_FIGURES.items():
        if key not in logs:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            paths = write_report([run_from_log(load_log(logs[key]))], tmp,
                                 FigureOptions(figures=figures, dpi=90))  # fmt: skip
            for name, path in paths.items():
                if name.endswith(".png"):
                    dest = out / f"report_{key}_{name}"
                    shutil.copyfile(path, dest)
                    pngs.append(dest)
                    print(f"{dest}: twiplab report {logs[key].name}")
    return pngs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs/img"), help="where the PNGs go (default docs/img)")
    ap.add_argument("--sil", help="a paper_sil log to show (default: run it)")
    ap.add_argument("--long", help="a 60 s log to show (default: simulate it)")
    ap.add_argument("--display", help="a running X display to use (default: DISPLAY, else start Xvfb)")
    ap.add_argument(
        "--xvfb", default=DISPLAY, metavar=":N", help=f"the display Xvfb gets (default {DISPLAY})"
    )
    ap.add_argument("--window", default=WINDOW, help=f"viewer window size (default {WINDOW})")
    ap.add_argument("--quick", action="store_true", help="one capture of paper_sil, no report figures")
    ap.add_argument("--only", help="comma-separated capture names (e.g. view_sil_end): render just these")
    ap.add_argument("--no-report", action="store_true", help="no report figures")
    ap.add_argument("--keep-rrd", help="keep the rendered .rrd files in this directory")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shots: tuple[Shot, ...] = QUICK if args.quick else SHOTS
    if args.only:
        names = set(args.only.split(","))
        shots = tuple(s for s in SHOTS if s.name in names)
        if not shots:
            raise SystemExit(f"--only {args.only}: no such capture (have {', '.join(s.name for s in SHOTS)})")
    xvfb = None
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rrd_dir = Path(args.keep_rrd) if args.keep_rrd else work
        rrd_dir.mkdir(parents=True, exist_ok=True)
        logs = make_logs(work, args.sil, args.long, any(s.log == "long" for s in shots))
        display = args.display or os.environ.get("DISPLAY")
        try:
            if not display:
                xvfb = start_xvfb(args.xvfb)
                display = args.xvfb
            render(shots, logs, out, rrd_dir, display, args.window)
        finally:
            if xvfb is not None:
                xvfb.terminate()
                xvfb.wait(timeout=10)
        if not (args.quick or args.no_report):
            report_figures(logs, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
