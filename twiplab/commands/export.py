"""``twiplab export run.mcap --csv out.csv``: one row per controller sample."""

from __future__ import annotations

import argparse
import csv

import numpy as np

from twiplab.commands import output_path
from twiplab.errors import LogFormatError
from twiplab.log.mcap_log import read_log

STATE_COLUMNS = (
    ("t", "s"),
    ("psi", "rad"),
    ("psi_dot", "rad/s"),
    ("theta", "rad"),
    ("theta_dot", "rad/s"),
    ("u", "N·m"),
    ("sigma", ""),
)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("export", help="export a log to CSV")
    p.add_argument("log", help="MCAP log")
    p.add_argument("--csv", required=True, help="output CSV (t, psi, psi_dot, theta, theta_dot, u, sigma)")
    return p


def state_table(path: str) -> dict[str, np.ndarray]:
    log = read_log(path, topics=["/twip/state", "/twip/control"])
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
    if not log.complete and log.problem:
        raise_or_warn = log.problem
        print(f"warning: {path}: {raise_or_warn}; exported what it holds")
    return cols


def run(args: argparse.Namespace) -> int:
    out = output_path(args.csv)
    cols = state_table(args.log)
    n = len(cols["t"])
    if n == 0:
        raise LogFormatError(f"{args.log}: no /twip/state samples to export")
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([name for name, _ in STATE_COLUMNS])
        arrays = [cols[name] for name, _ in STATE_COLUMNS]
        for i in range(n):
            w.writerow([repr(float(a[i])) for a in arrays])
    print(f"{out}: {n} rows")
    return 0
