"""Speed of ``twiplab sim``: the nominal 5 s run at 1 kHz with RK4, log included.

Prints the real-time factor of twiplab's simulator (simulate + MCAP log) and, measured in the same run, of
scipy's ``solve_ivp`` (RK45) driving the same closed loop step by step (one integration per 1 ms controller
period, torque held). Floor: 10× real time (0.5 s); aim: 50×.

    python benchmarks/bench_sim.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from twiplab.config import load_experiment
from twiplab.control.factory import make_controller
from twiplab.log.sim_log import write_sim_log
from twiplab.model import Coefficients, xdot
from twiplab.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


def twiplab_run(exp, out: Path) -> float:
    t0 = time.perf_counter()
    result = simulate(exp)
    write_sim_log(result, exp, out)
    return time.perf_counter() - t0


def twiplab_sim_only(exp) -> float:
    t0 = time.perf_counter()
    simulate(exp)
    return time.perf_counter() - t0


def solve_ivp_run(exp) -> tuple[float, np.ndarray]:
    c = Coefficients.from_parameters(exp.plant.params)
    ctrl = make_controller(exp)
    dt = 1.0 / exp.controller.rate_hz
    n = round(exp.simulation.duration_s * exp.controller.rate_hz)
    x = np.array(exp.plant.x0, dtype=float)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        u = ctrl.step(t, *x).u
        sol = solve_ivp(
            lambda _t, y, u=u: xdot(y, u, 0.0, 0.0, c), (t, t + dt), x, method="RK45", rtol=1e-8, atol=1e-10
        )
        x = sol.y[:, -1]
    return time.perf_counter() - t0, x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    exp = load_experiment(ROOT / "experiments" / "paper_sim_nominal.yaml")
    duration = exp.simulation.duration_s
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "bench.mcap"
        twiplab_run(exp, out)  # warm-up
        runs = [twiplab_run(exp, out) for _ in range(args.repeat)]
        size = out.stat().st_size
    sims = [twiplab_sim_only(exp) for _ in range(args.repeat)]
    best, median = min(runs), float(np.median(runs))
    ivp_time, ivp_x = solve_ivp_run(exp)
    ref_x = simulate(exp).x_final
    print(
        f"nominal {duration:g} s at {exp.controller.rate_hz:g} Hz, RK4 × {exp.simulation.substeps}, "
        f"log {size / 1e6:.2f} MB"
    )
    print(
        f"twiplab sim + MCAP log : best {best:.3f} s, median {median:.3f} s -> "
        f"{duration / best:.0f}× real time "
        f"(median {duration / median:.0f}×)"
    )
    print(f"  of which simulation  : best {min(sims):.3f} s -> {duration / min(sims):.0f}×")
    print(f"scipy solve_ivp (RK45), step by step: {ivp_time:.3f} s -> {duration / ivp_time:.1f}× real time")
    print(
        f"speed-up over solve_ivp: {ivp_time / best:.0f}×;  final ‖x‖ twiplab {np.linalg.norm(ref_x):.4f}, "
        f"solve_ivp {np.linalg.norm(ivp_x):.4f}"
    )
    print(
        f"floor 10× (0.5 s): {'met' if best <= 0.5 else 'MISSED'};  aim 50× (0.1 s): "
        f"{'met' if best <= 0.1 else 'not met'}"
    )


if __name__ == "__main__":
    main()
