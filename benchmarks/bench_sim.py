"""Speed of ``twiplab sim``: the nominal 5 s run at 1 kHz with RK4, log included.

Prints the real-time factor of twiplab's simulator (simulate + MCAP log) and, measured in the same run, of
scipy's ``solve_ivp`` (RK45) driving the same closed loop step by step (one integration per 1 ms controller
period, torque held). Floor: 10× real time (0.5 s); aim: 50×.

``--per-call``: instead, the time of one call of what the simulated board runs every period
(``SensorModel.sample``, ``SensorModel.encoder_counts_of``, ``rk4_held_step``) and, measured in the same
run, of eq. (4)'s terms (``make_eq4_terms``' closure, four calls of which are in each RK4 step); it says
which of the modules are compiled. Run it with one built tree and another on ``PYTHONPATH`` (or
``TWIPLAB_PURE_PYTHON=1``) to compare builds.

    python benchmarks/bench_sim.py [--repeat 5] [--per-call]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from twiplab import integrate, sensors
from twiplab.config import load_experiment
from twiplab.control.factory import make_controller
from twiplab.log.sim_log import write_sim_log
from twiplab.model import Coefficients, make_eq4_terms, xdot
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


def per_call(exp, repeat: int) -> None:
    """µs per call (best of ``repeat``) of the board's per-period numeric calls, on a state of the run."""
    for module in (sensors, integrate):
        print(f"{module.__name__}: {'source' if module.__file__.endswith('.py') else 'compiled'}")
    model = sensors.SensorModel()
    terms = make_eq4_terms(Coefficients.from_parameters(exp.plant.params))
    x1, x2, x3, x4 = 0.02, -0.3, 0.05, 0.4
    calls = {
        "SensorModel.sample": lambda: model.sample(x3, x4, 1.5, -2.5),
        "SensorModel.encoder_counts_of": lambda: model.encoder_counts_of(x1, x3),
        "rk4_held_step (a motor law: damping)": lambda: integrate.rk4_held_step(
            terms, 1e-3, x1, x2, x3, x4, 0.4, 0.02
        ),
        "eq. (4) terms (4 in each RK4 step)": lambda: terms(x3, x4),
    }
    n = 100_000
    for name, call in calls.items():
        best = min(timeit.repeat(call, number=n, repeat=repeat)) / n
        print(f"{name:38s}: {best * 1e6:.3f} µs a call")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--per-call", action="store_true", help="time the board's per-period calls instead")
    args = ap.parse_args()
    if args.per_call:
        per_call(load_experiment(ROOT / "experiments" / "paper_sim_nominal.yaml"), args.repeat)
        return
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
