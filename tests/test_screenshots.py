"""``docs/screenshots.py``: the native Rerun viewer renders twiplab's blueprint under Xvfb, and the capture
shows the paper's figures (not a black or empty window).

Needs Xvfb, a Vulkan driver (Mesa's software lavapipe: Debian ``xvfb mesa-vulkan-drivers``) and the
``rerun`` viewer; where one is missing the test is skipped and says which.
"""

from __future__ import annotations

import glob
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.test_view import rrd_blueprint
from twiplab.quantities import X_COLOURS

ROOT = Path(__file__).resolve().parent.parent
VULKAN_ICDS = ("/usr/share/vulkan/icd.d/*.json", "/etc/vulkan/icd.d/*.json")

missing = [
    what
    for what, ok in (
        ("Xvfb (Debian package xvfb)", shutil.which("Xvfb") is not None),
        ("a Vulkan driver (Debian package mesa-vulkan-drivers)", any(glob.glob(p) for p in VULKAN_ICDS)),
        ("the rerun viewer", shutil.which("rerun") is not None),
    )
    if not ok
]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"screenshots need {', '.join(missing)}")


def _free_display() -> str:
    """An X display number nobody uses here (no socket, no lock file), from :87 up."""
    for n in range(87, 200):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return f":{n}"
    pytest.skip("no free X display number between :87 and :199")


def test_the_viewer_renders_the_blueprint_and_the_capture_shows_figure_2(tmp_path):
    from PIL import Image

    out = tmp_path / "img"
    r = subprocess.run(
        [sys.executable, str(ROOT / "docs/screenshots.py"), "--quick", "--out", str(out),
         "--keep-rrd", str(tmp_path), "--xvfb", _free_display()],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    png = out / "view_sil_end.png"
    tabs = rrd_blueprint(tmp_path / "view_sil_end.rrd")["tabs"]
    assert {"Fig. 2 states", "Fig. 3 errors", "Fig. 4 control", "SMC"} <= set(tabs)
    with Image.open(png) as im:
        img = np.asarray(im.convert("RGB"), dtype=np.int16)
    assert img.shape[0] >= 600 and img.shape[1] >= 1000
    assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 200  # not a blank window
    right = img[:, img.shape[1] * 2 // 5 :]  # the tabs' side of the window: Fig. 2 is open
    for colour in X_COLOURS:  # x1..x4 drawn, each in its own colour
        near = (np.abs(right - np.array(colour)).sum(axis=2) < 40).sum()
        assert near > 500, (colour, near)
