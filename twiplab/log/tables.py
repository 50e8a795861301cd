"""The state table of a log: one row per /twip/state sample, u and σ from /twip/control (twiplab export)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twiplab.log.reader import Log


def state_table(path: str | Path | Log) -> dict[str, np.ndarray]:
    """The classic table: one row per /twip/state sample, u and σ from /twip/control at the same time."""
    from twiplab.log import read_log

    log = path if isinstance(path, Log) else read_log(path, topics=["/twip/state", "/twip/control"])
    state = log.topic("/twip/state")
    ctrl = log.topics.get("/twip/control")
    t_ns = state.log_time_ns
    cols = {
        "t": t_ns * 1e-9,
        "psi": state["wheel_angle_rad"],
        "psi_dot": state["wheel_rate_rad_s"],
        "theta": state["pitch_rad"],
        "theta_dot": state["pitch_rate_rad_s"],
    }
    if ctrl is not None and len(ctrl):
        idx = np.searchsorted(ctrl.log_time_ns, t_ns)
        idx = np.clip(idx, 0, len(ctrl) - 1)
        match = ctrl.log_time_ns[idx] == t_ns
        cols["u"] = np.where(match, ctrl["u_applied_Nm"][idx], np.nan)
        cols["sigma"] = np.where(match, ctrl["sigma"][idx], np.nan)
    else:
        cols["u"] = np.full(len(t_ns), np.nan)
        cols["sigma"] = np.full(len(t_ns), np.nan)
    return cols
