"""Per-tick cost of the numeric core at 1 kHz: StateEstimator.update (host) and SensorModel (device).

Frames are generated once from SensorModel readings of θ = 0.4·e^(−t)·cos 6t, Ψ = 0.02 + t + 0.8·sin 2t,
then replayed into a fresh estimator; the figure is the best of ``--repeat`` runs, in µs per call.
Target: StateEstimator.update well under 20 µs.

Where ``pip install`` compiled twiplab.estimation (C doubles, twiplab/estimation.pxd), the same rows are
measured again in a second interpreter with ``TWIPLAB_PURE_PYTHON=1`` (the same tree from source, the peer),
and printed beside them with the ratio.

    python benchmarks/bench_estimation.py [--seconds 5] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time

import twiplab.estimation
from twiplab._compiled import PURE_PYTHON_VARIABLE
from twiplab.estimation import AngleTrackingObserver, MahonyFilter, StateEstimator
from twiplab.sensors import SensorModel, SensorParams


def trajectory(t: float) -> tuple[list[float], list[float]]:
    e, c, s = math.exp(-t), math.cos(6 * t), math.sin(6 * t)
    th, thd, thdd = 0.4 * e * c, 0.4 * e * (-c - 6 * s), 0.4 * e * (12 * s - 35 * c)
    psi, psid, psidd = 0.02 + t + 0.8 * math.sin(2 * t), 1 + 1.6 * math.cos(2 * t), -3.2 * math.sin(2 * t)
    return [psi, psid, th, thd], [psid, psidd, thd, thdd]


def best_us(fn, n: int, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds at 1 kHz per run")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON only (the peer's run)")
    args = ap.parse_args()
    n = round(args.seconds * 1000)
    params = SensorParams(seed=1)
    model = SensorModel(params)
    states = [trajectory(k * 1e-3) for k in range(n)]
    frames = []
    for k, (x, xd) in enumerate(states):
        left, right = model.encoder_counts(x)
        g, a, m = model.imu_counts(x, xd)
        frames.append((k * 1e-3, left, right, g, a, m))
    scales = params.scales
    physical = [
        (scales.gyro_to_rad_s(f[3]), scales.accel_to_m_s2(f[4]), scales.mag_to_uT(f[5])) for f in frames
    ]
    angles = [(f[1] + f[2]) * 0.5 * scales.rad_per_count for f in frames]

    def estimator(**kw: object):
        def run() -> None:
            est = StateEstimator(scales, **kw)  # type: ignore[arg-type]
            update = est.update
            for frame in frames:
                update(*frame)

        return run

    imu = [(f[0], f[1], f[2], (*f[3], *f[4], *f[5])) for f in frames]

    def update_counts() -> None:
        est = StateEstimator(scales)
        update = est.update_counts
        for t_s, left, right, counts in imu:
            update(t_s, left, right, counts)

    def mahony(with_mag: bool):
        def run() -> None:
            flt = MahonyFilter()
            update = flt.update
            for g, a, m in physical:
                update(g, a, 1e-3, m if with_mag else None)

        return run

    def observer() -> None:
        obs = AngleTrackingObserver()
        update = obs.update
        for angle in angles:
            update(angle, 1e-3)

    def device() -> None:
        dev = SensorModel(params)
        for x, xd in states:
            dev.encoder_counts(x)
            dev.imu_counts(x, xd)

    rows = [
        ("StateEstimator.update_counts (the pipeline's 1 kHz path, defaults)", update_counts),
        ("StateEstimator.update (defaults: mag, accel compensation)", estimator()),
        ("StateEstimator.update (mag_counts ignored)", estimator(use_magnetometer=False)),
        (
            "StateEstimator.update (no mag, no compensation)",
            estimator(use_magnetometer=False, accel_compensation_filter_s=0.0),
        ),
        ("MahonyFilter.update with magnetometer", mahony(True)),
        ("MahonyFilter.update without magnetometer", mahony(False)),
        ("AngleTrackingObserver.update", observer),
        ("SensorModel encoder_counts + imu_counts (device side)", device),
    ]
    figures = {name: best_us(fn, n, args.repeat) for name, fn in rows}
    if args.json:
        print(json.dumps(figures))
        return
    compiled = not twiplab.estimation.__file__.endswith(".py")
    py = f"{platform.python_implementation()} {platform.python_version()}"
    where = twiplab.estimation.__file__
    print(f"{py}, {n} samples x {args.repeat} runs, best run; twiplab.estimation from {where}")
    if not compiled:
        for name, us in figures.items():
            print(f"  {name:<66s} {us:6.2f} µs")
        return
    env = dict(os.environ, **{PURE_PYTHON_VARIABLE: "1"})
    peer_args = [
        sys.executable,
        __file__,
        "--json",
        "--seconds",
        str(args.seconds),
        "--repeat",
        str(args.repeat),
    ]
    peer = json.loads(subprocess.run(peer_args, env=env, check=True, capture_output=True, text=True).stdout)
    print(f"  {'':<66s} {'compiled':>9s} {'source':>9s} {'ratio':>6s}")
    for name, us in figures.items():
        print(f"  {name:<66s} {us:6.2f} µs {peer[name]:6.2f} µs {peer[name] / us:5.1f}×")


if __name__ == "__main__":
    main()
