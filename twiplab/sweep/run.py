"""Running a sweep: chunks of runs on local processes or a Dask cluster, streamed into Parquet, resumable.

A sweep directory holds ``sweep.json`` (the resolved sweep and its fingerprint), ``chunks/NNNNN.parquet``
(one file per finished chunk, written atomically), ``results.parquet`` (all rows, with the resolved sweep
as metadata) and, with ``--logs N``, ``logs/run_NNNNN.mcap``. An interrupted sweep keeps every finished
chunk; run again, it computes only the chunks that are missing. The chunks' contents depend only on the
sweep (seeded draws, fixed chunking), so a local run and a cluster run give identical rows.
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from twiplab.analysis import json_safe
from twiplab.control import Controller
from twiplab.control.factory import make_controller
from twiplab.errors import TwiplabError
from twiplab.sweep.batch import OUTCOME_COLUMNS, Run, simulate_batch
from twiplab.sweep.spec import ResolvedSweep

SWEEP_META_KEY = b"twiplab.sweep"


class SweepError(TwiplabError):
    """A sweep that cannot run (one line: the directory, file or cluster and what is wrong)."""


def chunks_of(sweep: ResolvedSweep) -> list[range]:
    size = sweep.spec.chunk_runs
    n = len(sweep.points)
    return [range(i, min(i + size, n)) for i in range(0, n, size)]


_CONTROLLERS: dict[str, Controller] = {}


def runs_of(sweep: ResolvedSweep, indices: Sequence[int]) -> list[Run]:
    """The closed loops of the given runs; runs of one design share its controller (each run its own copy,
    for the PID's integral)."""
    runs = []
    for i in indices:
        key = sweep.design_key(i)
        ctrl = _CONTROLLERS.get(key)
        if ctrl is None:
            if len(_CONTROLLERS) > 1024:
                _CONTROLLERS.clear()
            ctrl = _CONTROLLERS[key] = make_controller(sweep.experiments(i)[1])
        runs.append(Run(sweep.plant_experiment(i), copy.copy(ctrl)))
    return runs


def compute_chunk(sweep: ResolvedSweep, start: int, stop: int) -> dict[str, list[Any]]:
    """One chunk's rows (a plain picklable table): what a worker process or Dask task computes."""
    indices = range(start, stop)
    res = simulate_batch(runs_of(sweep, indices))
    rows: dict[str, list[Any]] = {"run": list(indices)}
    for j, col in enumerate(sweep.columns):
        rows[col] = [_cell(sweep.points[i][j]) for i in indices]
    rows["seed"] = [sweep.spec.seed] * len(indices)
    rows["draw"] = [sweep.draws[i] for i in indices]
    for name in OUTCOME_COLUMNS:
        rows[name] = res.outcomes[name].tolist()
    rows["stopped_by"] = list(res.stopped_by or [""] * len(indices))  # an expression undefined for that run
    return rows


def _cell(v: Any) -> Any:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v


_WORKER_SWEEP: list[ResolvedSweep] = []


def _init_worker(sweep: ResolvedSweep) -> None:
    _WORKER_SWEEP[:] = [sweep]


def _compute_in_worker(start: int, stop: int) -> dict[str, list[Any]]:
    return compute_chunk(_WORKER_SWEEP[0], start, stop)


def _table(rows: dict[str, list[Any]], sweep: ResolvedSweep) -> pa.Table:
    columns = {}
    for name, values in rows.items():
        if name in sweep.columns and any(isinstance(v, str) for v in values):
            columns[name] = pa.array([None if v is None else str(v) for v in values], pa.string())
        elif name in sweep.columns:
            columns[name] = pa.array([math.nan if v is None else float(v) for v in values], pa.float64())
        else:
            columns[name] = pa.array(values)
    return pa.table(columns)


def _write_atomic(table: pa.Table, path: Path, metadata: dict[bytes, bytes] | None = None) -> None:
    tmp = path.with_name(path.name + ".tmp")
    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **metadata})
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def prepare_directory(sweep: ResolvedSweep, out: Path, *, force: bool) -> None:
    """Refuse a directory of another sweep (unless ``force``), else record this sweep there."""
    meta = out / "sweep.json"
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: exists and is not a directory")
    if meta.exists():
        try:
            old = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = {}
        if old.get("fingerprint") != sweep.fingerprint:
            if not force:
                raise SweepError(
                    f"{out}: holds another sweep ({old.get('source', '?')}, fingerprint "
                    f"{old.get('fingerprint', '?')}); use --force to replace its results, or another -o"
                )
            for f in sorted((out / "chunks").glob("*.parquet")):
                f.unlink()
            (out / "results.parquet").unlink(missing_ok=True)
    elif out.exists() and any(out.iterdir()) and not force:
        raise SweepError(f"{out}: not empty and not a sweep directory; use --force or another -o")
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    info = {"fingerprint": sweep.fingerprint, **sweep.to_json()}
    tmp = meta.with_name("sweep.json.tmp")
    tmp.write_text(json.dumps(json_safe(info), indent=1), encoding="utf-8")
    os.replace(tmp, meta)


class _Progress:
    def __init__(self, total: int, done: int, stream: Any) -> None:
        self.total, self.done, self.stream = total, done, stream
        self.t0 = time.monotonic()
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def add(self, n: int) -> None:
        self.done += n
        if self.tty:
            rate = self.done / max(time.monotonic() - self.t0, 1e-9)
            self.stream.write(f"\rsweep: {self.done}/{self.total} runs ({rate:.0f} runs/s)   ")
            self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def _local_results(
    tasks: list[tuple[int, range]], sweep: ResolvedSweep, workers: int
) -> Iterator[tuple[int, dict[str, list[Any]]]]:
    if workers <= 1:
        for i, r in tasks:
            yield i, compute_chunk(sweep, r.start, r.stop)
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(sweep,)) as pool:
        pending: dict[Future[Any], int] = {
            pool.submit(_compute_in_worker, r.start, r.stop): i for i, r in tasks
        }
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield pending.pop(fut), fut.result()
        finally:
            for fut in pending:
                fut.cancel()


def connect(cluster: str, workers: int) -> Any:
    """A Dask client: on a new LocalCluster (``local``) or on the scheduler at an address. A scheduler that
    does not answer is a :class:`SweepError` within seconds."""
    from distributed import Client, LocalCluster

    if cluster == "local":
        local = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1, processes=True,
                             dashboard_address=None)  # fmt: skip
        return Client(local)
    try:
        return Client(cluster, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"--cluster {cluster}: no Dask scheduler answers there ({exc})") from None


def _dask_results(
    tasks: list[tuple[int, range]], sweep: ResolvedSweep, client: Any
) -> Iterator[tuple[int, dict[str, list[Any]]]]:
    from distributed import as_completed

    shared = client.scatter(sweep, broadcast=True)
    futures = {
        client.submit(compute_chunk, shared, r.start, r.stop, pure=False, retries=2): i for i, r in tasks
    }
    try:
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    finally:
        client.cancel(list(futures))


def run_sweep(
    sweep: ResolvedSweep,
    out: str | Path,
    *,
    workers: int | None = None,
    cluster: str | None = None,
    force: bool = False,
    progress: Any = None,
) -> Path:
    """Compute every missing chunk of ``sweep`` into ``out``; returns ``out/results.parquet``."""
    out = Path(out)
    workers = workers or os.cpu_count() or 1
    client = connect(cluster, workers) if cluster is not None else None  # before anything is written
    try:
        return _run(sweep, out, workers, client, force, progress)
    finally:
        if client is not None:
            cluster_obj = client.cluster
            client.close()
            if cluster_obj is not None and cluster == "local":
                cluster_obj.close()


def _run(sweep: ResolvedSweep, out: Path, workers: int, client: Any, force: bool, progress: Any) -> Path:
    prepare_directory(sweep, out, force=force)
    all_chunks = chunks_of(sweep)
    chunk_dir = out / "chunks"
    todo = [(i, r) for i, r in enumerate(all_chunks) if not (chunk_dir / f"{i:05d}.parquet").exists()]
    prog = _Progress(len(sweep.points), len(sweep.points) - sum(len(r) for _, r in todo),
                     progress if progress is not None else sys.stderr)  # fmt: skip
    try:
        if client is not None:
            results = _dask_results(todo, sweep, client)
        else:
            results = _local_results(todo, sweep, min(workers, len(todo)))
        for i, rows in results:
            _write_atomic(_table(rows, sweep), chunk_dir / f"{i:05d}.parquet")
            prog.add(len(rows["run"]))
    finally:
        prog.close()
    return combine(sweep, out)


def combine(sweep: ResolvedSweep, out: Path) -> Path:
    """All chunks into ``results.parquet`` in run order, streamed (memory does not grow with the runs)."""
    files = [out / "chunks" / f"{i:05d}.parquet" for i in range(len(chunks_of(sweep)))]
    target = out / "results.parquet"
    tmp = target.with_name("results.parquet.tmp")
    meta = {
        SWEEP_META_KEY: json.dumps(json_safe({"fingerprint": sweep.fingerprint, **sweep.to_json()})).encode()
    }
    writer = None
    try:
        for f in files:
            table = pq.read_table(f)
            if "stopped_by" not in table.column_names:  # a chunk of an older version: no run stopped early
                table = table.append_column("stopped_by", pa.array([""] * table.num_rows, pa.string()))
            if writer is None:
                schema = table.schema.with_metadata(meta)
                writer = pq.ParquetWriter(tmp, schema)
            writer.write_table(table.cast(writer.schema))
    finally:
        if writer is not None:
            writer.close()
    os.replace(tmp, target)
    return target


def read_results(out: str | Path) -> tuple[pa.Table, dict[str, Any]]:
    """The results table and the resolved sweep it came from."""
    path = Path(out) / "results.parquet"
    if not path.exists():
        raise SweepError(f"{out}: no results.parquet (run `twiplab sweep SWEEP.yaml -o {out}` first)")
    table = pq.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(SWEEP_META_KEY, b"{}"))
    return table, meta


def choose_logged_runs(table: pa.Table, n: int, seed: int = 0) -> list[int]:
    """Which runs get a full log: the balanced run closest to falling (largest peak |θ|), the earliest
    fall, then random runs; never a run an undefined expression stopped (``twiplab sim`` of it stops too)."""
    runs = np.asarray(table.column("run"))
    if "stopped_by" in table.column_names:
        ran = np.array([not v for v in table.column("stopped_by").to_pylist()], dtype=bool)
        table = table.filter(ran)
        runs = runs[ran]
    balanced = np.asarray(table.column("balanced"))
    peak = np.asarray(table.column("peak_abs_pitch_rad"))
    fell_at = np.asarray(table.column("fell_at_s"), dtype=float)
    chosen: list[int] = []
    if balanced.any():
        chosen.append(int(runs[balanced][np.argmax(peak[balanced])]))
    if (~balanced).any() and np.isfinite(fell_at).any():
        chosen.append(int(runs[np.nanargmin(fell_at)]))
    rest = [int(r) for r in np.random.default_rng(seed).permutation(runs) if int(r) not in chosen]
    return (chosen + rest)[:n]


def write_logs(sweep: ResolvedSweep, out: Path, runs: Sequence[int]) -> list[Path]:
    """Full MCAP logs of the given runs, by ``twiplab sim``'s simulator (which the batch agrees with)."""
    from twiplab.log.sim_log import write_sim_log
    from twiplab.sim import simulate

    paths = []
    (out / "logs").mkdir(exist_ok=True)
    for i in runs:
        path = out / "logs" / f"run_{i:05d}.mcap"
        if path.exists():  # a resumed sweep: that log is already there (never overwrite a log)
            paths.append(path)
            continue
        plant, design = sweep.experiments(i)
        result = simulate(plant, make_controller(design))
        paths.append(write_sim_log(result, plant, path))
    return paths
