"""``twiplab sweep``: sweep files, the batch simulator against ``twiplab sim``, the runner, Dask, report."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from distributed import LocalCluster
from distributed.diagnostics.plugin import SchedulerPlugin

from tests.conftest import EXPERIMENTS, ROOT, run_cli
from twiplab.config import load_experiment
from twiplab.control.factory import make_controller
from twiplab.log import read_log
from twiplab.sim import simulate
from twiplab.sweep.batch import Run, simulate_batch
from twiplab.sweep.run import run_sweep
from twiplab.sweep.spec import load_sweep

NOMINAL = EXPERIMENTS / "paper_sim_nominal.yaml"


def _sweep_file(tmp_path: Path, body: str, name: str = "sweep.yaml") -> Path:
    path = tmp_path / name
    path.write_text(f"name: test\nbase: {NOMINAL}\n{body}", encoding="utf-8")
    return path


def _compare(exps: list):
    """The batch simulator and `twiplab sim`'s simulate on the same experiments (their own controllers)."""
    batch = simulate_batch([Run(e, make_controller(e)) for e in exps], record=True)
    return batch, [simulate(e, make_controller(e)) for e in exps]


def _fell(result) -> bool:
    return any(ev[2] == "fallen" for ev in result.events)


def _until_fall(batch_x: np.ndarray, r) -> np.ndarray:
    """The samples to compare: all of them, or up to the sample after which the run fell (the batch stops
    integrating a fallen run)."""
    upright = np.abs(r.x[:, 2]) <= np.pi / 2
    last = len(r.t) if upright.all() else int(np.flatnonzero(~upright)[0])
    assert np.isfinite(batch_x[:last]).all()
    return np.arange(last)


@pytest.mark.parametrize("switching", ["tanh", "sat"])
def test_batch_agrees_with_twiplab_sim_run_by_run_for_smooth_switching(switching):
    exps = [
        load_experiment(NOMINAL, [f"controller.switching={switching}", f"plant.x0=[0.02, 0, {th}, 0]",
                                  f"plant.torque_limit_Nm={lim}", "simulation.duration_s=2.0"])
        for th, lim in ((0.1, "null"), (0.6, 1.0), (1.0, "null"), (1.2, 0.6), (1.4, 0.4))
    ]  # fmt: skip
    batch, singles = _compare(exps)
    for i, r in enumerate(singles):
        k = _until_fall(batch.x[i], r)
        for j in (0, 2):  # the positions Ψ_W and θ_p
            np.testing.assert_allclose(batch.x[i, k, j], r.x[k, j], rtol=0, atol=1e-9)
        assert bool(batch.outcomes["fell"][i]) == _fell(r)
        if not _fell(r):
            assert batch.outcomes["peak_abs_u_Nm"][i] == pytest.approx(r.summary["peak_abs_u_Nm"], rel=1e-9)
            for name in ("reaching_time_s", "settling_time_s"):
                assert batch.outcomes[name][i] == pytest.approx(r.summary[name], nan_ok=True)
            assert batch.outcomes["ultimate_bound_error_norm"][i] == pytest.approx(
                r.summary["ultimate_bound_error_norm"], rel=1e-9
            )
            assert batch.outcomes["u_sign_changes_per_s"][i] == pytest.approx(
                r.summary["u_sign_changes_per_s"]
            )
    assert batch.outcomes["fell"].any() and not batch.outcomes["fell"].all()  # both outcomes are covered


def test_batch_agrees_with_twiplab_sim_for_sign_switching_and_the_baselines():
    exps = [
        load_experiment(NOMINAL, [f"controller.type={kind}", f"plant.x0=[0.02, 0, {th}, 0]",
                                  "simulation.duration_s=2.0", "disturbance.tau_B=0.05*sin(7*t)"])
        for kind in ("smc", "lqr", "pid") for th in (0.3, 0.9, 1.35)
    ]  # fmt: skip
    batch, singles = _compare(exps)
    for i, r in enumerate(singles):
        tol = 3e-3 if exps[i].controller.type == "smc" else 1e-9
        assert bool(batch.outcomes["fell"][i]) == _fell(r), i
        k = _until_fall(batch.x[i], r)
        for j in (0, 2):
            np.testing.assert_allclose(batch.x[i, k, j], r.x[k, j], rtol=0, atol=tol)


def test_batch_agrees_with_twiplab_sim_when_every_run_has_its_own_plant():
    """One plant per run (the mismatch sweeps): the coefficients are arrays, and runs fall at different
    times, so the arrays are compacted while the others go on."""
    exps = [
        load_experiment(NOMINAL, ["controller.switching=tanh", f"plant.x0=[0, 0, {th}, 0]",
                                  f"plant.params.M_B={m_b}", f"plant.params.L={length}",
                                  "plant.torque_limit_Nm=0.6", "simulation.duration_s=1.5"])
        for th, m_b, length in ((0.2, 0.8, 0.07), (1.1, 1.2, 0.1), (0.6, 1.0, 0.12), (0.7, 1.2, 0.08),
                                (0.5, 0.9, 0.1), (1.3, 0.9, 0.09))
    ]  # fmt: skip
    batch, singles = _compare(exps)
    assert 0 < batch.outcomes["fell"].sum() < len(exps)
    assert (batch.outcomes["saturation_fraction"][~batch.outcomes["fell"]] > 0).any()
    for i, r in enumerate(singles):
        assert bool(batch.outcomes["fell"][i]) == _fell(r), i
        k = _until_fall(batch.x[i], r)
        for j in (0, 2):
            np.testing.assert_allclose(batch.x[i, k, j], r.x[k, j], rtol=0, atol=1e-9)
        if not _fell(r):
            assert batch.outcomes["saturation_fraction"][i] == pytest.approx(float(np.mean(r.saturated)))


def test_a_fallen_run_stops_being_integrated():
    exps = [load_experiment(NOMINAL, [f"plant.x0=[0, 0, {th}, 0]", "plant.torque_limit_Nm=0.4",
                                      "simulation.duration_s=1.0"]) for th in (0.1, 1.3)]  # fmt: skip
    batch, _ = _compare(exps)
    assert not batch.outcomes["fell"][0] and batch.outcomes["fell"][1]
    k = int(round(batch.outcomes["fell_at_s"][1] * 1000))
    assert np.isfinite(batch.x[1, k]).all() and np.isnan(batch.x[1, k + 1 :]).all()
    assert np.isfinite(batch.x[0]).all()


@pytest.mark.parametrize("balanced_pitch_rad", [0.05, 0.2])
def test_twiplab_sim_and_the_batch_judge_balanced_by_the_experiments_analysis_key(balanced_pitch_rad):
    given = f"analysis.balanced_pitch_rad={balanced_pitch_rad}"
    exps = [
        load_experiment(NOMINAL, [f"plant.x0=[0.02, 0, {th}, 0]", f"simulation.duration_s={d}",
                                  "controller.switching=tanh", given])
        for th, d in ((0.6, 0.5), (0.6, 1.0), (1.0, 1.0), (1.0, 0.3))
    ]  # fmt: skip
    batch, singles = _compare(exps)
    judged = [bool(r.summary["balanced"]) for r in singles]
    assert batch.outcomes["balanced"].tolist() == judged
    # |θ(end)| is 0.076, 0.045, 0.164 and 1.06 rad (fell): the threshold decides the first and the third
    assert judged == (
        [False, True, False, False] if balanced_pitch_rad == 0.05 else [True, True, True, False]
    )


def test_the_older_sweep_key_balanced_pitch_rad_sets_the_experiments(tmp_path):
    sweep = load_sweep(
        _sweep_file(tmp_path, "axes:\n  - key: plant.x0[2]\n    values: [0.2]\nbalanced_pitch_rad: 0.2\n")
    )
    assert sweep.plant_experiment(0).analysis.balanced_pitch_rad == 0.2
    assert sweep.to_json()["base_experiment"]["analysis"]["balanced_pitch_rad"] == 0.2
    swept = load_sweep(
        _sweep_file(tmp_path, "axes:\n  - key: analysis.balanced_pitch_rad\n    values: [0.1, 0.3]\n")
    )
    assert [swept.plant_experiment(i).analysis.balanced_pitch_rad for i in (0, 1)] == [0.1, 0.3]


def test_design_model_vs_plant_mismatch(tmp_path):
    """applies_to: plant perturbs the simulated plant only; the controller keeps the nominal design."""
    spec = _sweep_file(tmp_path, """axes:
  - key: plant.params.M_B
    values: [0.7, 1.3]
    relative: true
    applies_to: plant
  - key: controller.rho
    values: [3.0]
""")  # fmt: skip
    sweep = load_sweep(spec)
    plant, design = sweep.experiments(1)
    assert plant.plant.params.M_B == 1.3 * 1.008
    assert design.plant.params.M_B == 1.008
    assert plant.controller.rho == design.controller.rho == 3.0
    nominal = make_controller(load_experiment(NOMINAL, ["controller.rho=3.0"]))
    ctrl = make_controller(design)
    assert ctrl.design.k_omega3 == nominal.design.k_omega3  # designed on the nominal model


def _rows(path: Path) -> list[dict]:
    """The results table's rows, NaN as the string "nan" (so that equal tables compare equal)."""
    rows = pq.read_table(path / "results.parquet").to_pylist()
    return [{k: "nan" if isinstance(v, float) and v != v else v for k, v in r.items()} for r in rows]


SMALL = """axes:
  - key: plant.x0[2]
    values: [0.2, 1.35]
  - key: plant.torque_limit_Nm
    values: [null, 0.4]
  - key: plant.params.L
    uniform: {low: 0.08, high: 0.1}
draws: 2
seed: 3
chunk_runs: 3
"""


def test_sweep_writes_one_row_per_run_with_the_axes_by_their_keys(tmp_path):
    spec = _sweep_file(tmp_path, SMALL)
    out = tmp_path / "out"
    done = run_cli("sweep", str(spec), "-o", str(out), "--workers", "2", "--logs", "2")
    assert done.returncode == 0, done.stderr
    rows = _rows(out)
    assert len(rows) == 8 and [r["run"] for r in rows] == list(range(8))
    assert {"plant.x0[2]", "plant.torque_limit_Nm", "plant.params.L", "seed", "balanced", "fell_at_s"} <= set(
        rows[0]
    )
    assert all(isinstance(r["balanced"], bool) for r in rows)
    limits = [r["plant.torque_limit_Nm"] for r in rows]
    assert sum(v == 0.4 for v in limits) == 4 and sum(v == "nan" for v in limits) == 4  # none: NaN
    lows = [r for r in rows if r["plant.x0[2]"] == 0.2]
    assert all(r["balanced"] for r in lows)  # a small tilt is caught with or without a limit
    assert not all(r["balanced"] for r in rows)  # 1.35 rad with 0.4 N·m is not
    meta = json.loads(pq.read_schema(out / "results.parquet").metadata[b"twiplab.sweep"])
    assert meta["runs"] == 8 and meta["sweep"]["seed"] == 3
    logs = sorted((out / "logs").glob("*.mcap"))
    assert len(logs) == 2
    for log in logs:
        assert len(read_log(log).topic("/twip/state")) > 0
    report = run_cli("sweep", "report", str(out))
    assert report.returncode == 0, report.stderr
    for name in ("robustness_map.png", "robustness_map.pdf", "summary.md"):
        assert (out / name).stat().st_size > 0
    assert "critical plant.x0[2]" in (out / "summary.md").read_text()


def test_an_interrupted_sweep_continues_without_recomputing(tmp_path):
    spec = _sweep_file(tmp_path, SMALL)
    out = tmp_path / "out"
    assert run_cli("sweep", str(spec), "-o", str(out), "--workers", "1").returncode == 0
    first = _rows(out)
    chunks = sorted((out / "chunks").glob("*.parquet"))
    assert len(chunks) == 3
    chunks[1].unlink()  # as if the sweep had been stopped before that chunk finished
    (out / "results.parquet").unlink()
    kept = {c: c.stat().st_mtime_ns for c in (chunks[0], chunks[2])}
    again = run_cli("sweep", str(spec), "-o", str(out), "--workers", "1")
    assert again.returncode == 0, again.stderr
    assert {c: c.stat().st_mtime_ns for c in kept} == kept  # finished chunks were not computed again
    assert _rows(out) == first


def test_ctrl_c_keeps_the_finished_chunks(tmp_path):
    spec = _sweep_file(tmp_path, SMALL.replace("chunk_runs: 3", "chunk_runs: 1"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "twiplab", "sweep", str(spec), "-o", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while not list((out / "chunks").glob("*.parquet")) and proc.poll() is None:
            time.sleep(0.02)  # polling for the first finished chunk (the condition, not the delay, decides)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    finished = sorted((out / "chunks").glob("*.parquet"))
    assert finished and all(pq.read_table(f).num_rows == 1 for f in finished)
    if proc.returncode != 0:  # interrupted before the end
        assert proc.returncode == 130 and "interrupted" in err
    done = run_cli("sweep", str(spec), "-o", str(out), "--workers", "1")
    assert done.returncode == 0, done.stderr
    assert len(_rows(out)) == 8


def test_a_directory_of_another_sweep_is_refused_unless_forced(tmp_path):
    out = tmp_path / "out"
    a = _sweep_file(tmp_path, "axes:\n  - key: plant.x0[2]\n    values: [0.2]\n", "a.yaml")
    b = _sweep_file(tmp_path, "axes:\n  - key: plant.x0[2]\n    values: [0.3]\n", "b.yaml")
    assert run_cli("sweep", str(a), "-o", str(out)).returncode == 0
    before = (out / "results.parquet").read_bytes()
    refused = run_cli("sweep", str(b), "-o", str(out))
    assert refused.returncode == 2 and "another sweep" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    assert (out / "results.parquet").read_bytes() == before
    forced = run_cli("sweep", str(b), "-o", str(out), "--force")
    assert forced.returncode == 0
    assert _rows(out)[0]["plant.x0[2]"] == 0.3


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("axes:\n  - key: plant.x0[2]\n    values: [0.2]\nbogus: 1\n", "bogus"),
        ("axes:\n  - key: plant.pitch0\n    values: [0.2]\n", "axes[0].key"),
        ("axes:\n  - key: plant.x0[7]\n    values: [0.2]\n", "axes[0].key"),
        ("axes:\n  - key: plant.x0[2]\n    normal: {mean: 0.2, std: -1}\ndraws: 5\n", "axes[0].normal: std"),
        ("axes:\n  - key: plant.x0[2]\n    uniform: {low: 0.5, high: 0.1}\ndraws: 5\n", "axes[0].uniform"),
        ("axes:\n  - key: plant.x0[2]\n    uniform: {low: 0.1, high: 0.5}\n", "draws"),
        ("axes:\n  - key: plant.x0[2]\n    range: {start: 0, stop: 1}\n", "axes[0].range"),
        ("axes:\n  - key: controller.rate_hz\n    values: [1000, -5]\n", "axes[0] (controller.rate_hz = -5)"),
        ("axes:\n  - key: plant.x0[2]\n    lattice: {low: 0, high: 1}\n", "axes[0].lattice"),
        (
            "axes:\n  - key: plant.x0[2]\n    values: [0.2]\nbalanced_pitch_rad: 2\n",
            "analysis.balanced_pitch_rad",
        ),
    ],
)
def test_bad_sweep_files_are_one_line_exit_2_and_nothing_written(tmp_path, body, key):
    spec = _sweep_file(tmp_path, body)
    out = tmp_path / "out"
    done = run_cli("sweep", str(spec), "-o", str(out))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{spec}: {key}" in lines[0], done.stderr
    assert not out.exists()


def test_a_cluster_that_does_not_answer_is_one_line_and_nothing_written(tmp_path):
    spec = _sweep_file(tmp_path, "axes:\n  - key: plant.x0[2]\n    values: [0.2]\n")
    out = tmp_path / "out"
    done = run_cli("sweep", str(spec), "-o", str(out), "--cluster", "tcp://127.0.0.1:9", timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--cluster tcp://127.0.0.1:9" in lines[0], done.stderr
    assert not out.exists()


def test_a_dask_local_cluster_gives_the_local_results(tmp_path):
    """A real distributed.LocalCluster of two workers: chunks as tasks, the same rows as local processes."""
    spec = _sweep_file(tmp_path, SMALL)
    local, dask = tmp_path / "local", tmp_path / "dask"
    assert run_cli("sweep", str(spec), "-o", str(local), "--workers", "2").returncode == 0
    done = run_cli("sweep", str(spec), "-o", str(dask), "--cluster", "local", "--workers", "2")
    assert done.returncode == 0, done.stderr
    assert "Dask (local)" in done.stdout
    assert _rows(dask) == _rows(local)


def test_the_paper_sweeps_load():
    paper = load_sweep(EXPERIMENTS / "sweep_paper.yaml")
    assert len(paper.points) == 28 * 4 * 3
    assert paper.columns[:2] == ["plant.x0[2]", "plant.torque_limit_Nm"]
    mismatch = load_sweep(EXPERIMENTS / "sweep_mismatch.yaml")
    assert {a.applies_to for a in mismatch.spec.axes if a.key.startswith("plant.params")} == {"plant"}
    assert os.fspath(ROOT)  # the sweep files live in the repository's experiments/


class _ChunkWatch(SchedulerPlugin):
    """A scheduler plugin (the LocalCluster's scheduler runs in this process): which worker each sweep
    chunk task is processing on, and where its result ended up; ``started`` is set when a chunk task is
    first reported processing on a worker."""

    def __init__(self, scheduler) -> None:
        super().__init__()
        self.scheduler = scheduler
        self.started = threading.Event()
        self.first: tuple[str, str] | None = None  # (task key, worker address)
        self.done_on: dict[str, set[str]] = {}

    def transition(self, key, start, finish, *args, **kwargs) -> None:
        if not str(key).startswith("compute_chunk"):
            return
        ts = self.scheduler.tasks.get(key)
        if ts is None:
            return
        if finish == "processing" and ts.processing_on is not None and self.first is None:
            self.first = (str(key), ts.processing_on.address)
            self.started.set()
        if finish == "memory":
            self.done_on[str(key)] = {ws.address for ws in ts.who_has}


def test_a_lost_workers_chunk_is_recomputed(tmp_path):
    """A real two-worker LocalCluster; as soon as the scheduler reports a chunk processing on a worker, that
    worker's process is SIGKILLed. The chunk is computed again elsewhere and the sweep completes with every
    row exactly once, identical to the local run's rows."""
    spec_path = _sweep_file(tmp_path, SMALL.replace("chunk_runs: 3", "chunk_runs: 2"))
    sweep = load_sweep(spec_path)
    run_sweep(sweep, tmp_path / "local", workers=1, progress=io.StringIO())
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        watch = _ChunkWatch(cluster.scheduler)
        cluster.scheduler.add_plugin(watch, name="chunk-watch")
        failure: list[BaseException] = []

        def sweep_on_the_cluster() -> None:
            try:
                run_sweep(sweep, tmp_path / "dask", cluster=cluster.scheduler_address, progress=io.StringIO())
            except BaseException as exc:  # reported by the test thread
                failure.append(exc)

        runner = threading.Thread(target=sweep_on_the_cluster)
        runner.start()
        try:
            assert watch.started.wait(timeout=180), "no chunk was ever processing on a worker"
            assert watch.first is not None
            key, address = watch.first
            pid = cluster.scheduler.workers[address].pid
            assert pid not in (os.getpid(), 0)
            os.kill(pid, signal.SIGKILL)  # a worker process this test's LocalCluster started
        finally:
            runner.join(timeout=300)
        assert not runner.is_alive(), "the sweep did not complete after a worker was lost"
    assert not failure, failure
    assert watch.done_on[key] and address not in watch.done_on[key]  # that chunk was computed again elsewhere
    rows = _rows(tmp_path / "dask")
    assert [r["run"] for r in rows] == list(range(len(sweep.points)))  # every row exactly once
    assert rows == _rows(tmp_path / "local")


def test_a_run_whose_disturbance_is_undefined_stops_alone_and_the_others_are_unchanged(tmp_path):
    # τ_B = sqrt(v + 0.4 - |θ| - t/10): undefined from the start for v = 0 (|θ(0)| = 0.4363), fine for 1, 2
    axes = (
        "axes:\n  - key: simulation.duration_s\n    values: [1.0]\n  - key: disturbance.tau_B\n"
        '    values: [{}]\n    template: "0.05*sqrt({{value}} + 0.4 - abs(x3) - 0.1*t)*sin(2*pi*t)"\n'
    )
    outs = []
    for name, values in (("both", "0.0, 1.0, 2.0"), ("good", "1.0, 2.0")):
        spec = _sweep_file(tmp_path, axes.format(values), f"{name}.yaml")
        done = run_cli("sweep", str(spec), "-o", str(tmp_path / name), "--workers", "1", "--logs", "3")
        assert done.returncode == 0, done.stderr
        outs.append((done, _rows(tmp_path / name)))
    (done, rows), (_, alone) = outs
    assert "1 run stopped early where an expression was undefined" in done.stdout
    first = rows[0]["stopped_by"]
    assert first.startswith("disturbance.tau_B: ") and first.endswith("gave nan at t = 0 s"), first
    assert not rows[0]["balanced"] and not rows[0]["fell"]
    assert [r["stopped_by"] for r in rows[1:]] == ["", ""]
    outcome = [k for k in rows[0] if k not in ("run", "draw")]
    for r, a in zip(rows[1:], alone, strict=True):  # the stopped run changed nothing of the others
        assert {k: r[k] for k in outcome} == {k: a[k] for k in outcome}
    assert len(list((tmp_path / "both" / "logs").glob("*.mcap"))) == 2  # no log of the stopped run
    report = run_cli("sweep", "report", str(tmp_path / "both"))
    assert report.returncode == 0, report.stderr
    assert "1 run stopped early" in (tmp_path / "both" / "summary.md").read_text()
