"""Run many: a scenario's runs on local worker processes or a Dask cluster, into a resumable
results folder.

``cei-sumo batch SCENARIO [--out DIR] [--workers N] [--engine processes|dask] [--scheduler ADDR]
[--limit N]`` (see :func:`main`; ``--out`` defaults to ``results/<scenario name>``). The results
folder::

    DIR/scenario.toml            the scenario file, copied byte for byte
    DIR/manifest.json            scenario hash, package/SUMO/Python versions, one record per batch
    DIR/runs/<run_id>.parquet    the run's trace (long table, simulation.run's columns)
    DIR/runs/<run_id>.ttc.parquet the TTC series after its lane crossing (0.1 s, 5 s; none: empty)
    DIR/runs/<run_id>.json       the run's summary row; written after the parquet files: "done"
    DIR/runs/<run_id>.error.json a failed run: its parameters, the error and the traceback
    DIR/summary.parquet          one row per run (done or failed), sorted by run_id
    DIR/ttc_after_crossing.parquet  the runs' TTC series, with run_id, sorted by run_id, sample

``ttc_after_crossing.parquet`` (:func:`cei_sumo.runs.metrics.ttc_series_after_crossing`) is small
(about 50 rows per run that merged) and holds what the report's Fig. 6 needs, so a results
folder can be committed without its traces; it is rebuilt with ``summary.parquet``. Infinite
TTCs (not closing) are ``inf`` in it; in the JSON rows, ``ttc_2s_after_crossing_s`` is written
``"inf"`` (:data:`cei_sumo.runs.metrics.INFINITE_FIELDS`) and read back as a float.

**Loss-free and resumable.** Every file is written to a temporary name in the same folder and
moved into place with ``os.replace``, so a batch killed at any moment (even SIGKILL to the whole
process group) leaves either the complete file or none; left-over temporaries (``.*.tmp``) are
deleted by the next batch. A run counts as done only once its ``.json`` exists, and that is
written after its trace. Re-running the same command runs what is not done: missing and failed
runs (a failure is retried). ``summary.parquet`` is rebuilt from the per-run files at the end of
every batch (also after Ctrl-C), so it never holds a run twice. A folder that holds the results
of a different scenario (by the hash of the parsed TOML content, :func:`cei_sumo.runs.scenario.content_hash`)
is refused; so is a folder that another batch is writing (a lock on ``DIR/.lock``).

**Deterministic.** A run depends on its :class:`~cei_sumo.runs.simulation.RunConfig` only (its seed is
derived from the scenario's master seed, cell and repetition), never on the worker or the order
in which runs finish; the summary is the same whatever the engine and number of workers, and
after an interrupted and resumed batch — except the wall-clock timing columns, which are the
columns whose name matches :data:`TIMING_COLUMNS` (``wall_time_s``, ``task_wall_s``, the
drivers' ``*solver_time*`` statistics, and a traffic run's ``wall_s``, ``steps_per_s``,
``real_time_factor``, ``planner_build_s``, and the ``cpu_*`` CPU times of its phases).

**Traffic studies** (:mod:`cei_sumo.runs.traffic_study`, ``kind = "traffic"``) run the same way; a
run's trace is its ``merges.parquet`` and its row its ``summary.json`` scalars.

**Engines.** ``processes``: a ``spawn`` ProcessPoolExecutor of ``--workers`` processes (libsumo
runs one simulation per process, SPEC section 9), reused across runs (so a per-process planner
cache is reused), at most two runs queued per worker. Local workers write their results into
``DIR`` themselves (the same atomic writes; it keeps the client process idle, which matters for
short runs) and get ``OMP_NUM_THREADS=1`` (and the OpenBLAS/MKL equivalents) unless set, so that
N workers use N cores. A worker process that dies (a crash in native code) breaks the pool: the
runs it held are retried one at a time in a new pool, and a run that kills its worker alone is
recorded as failed. ``dask``: a ``LocalCluster`` of ``--workers`` single-threaded worker
processes, or the cluster at ``--scheduler``; Dask workers return each run's trace and outcome
to this process, which writes the files, so they need no shared file system (the network file is
sent along with each run).

``python analysis/bench_batch.py SCENARIO`` measures the throughput (runs per minute) with 1 and
2 workers.
"""

from __future__ import annotations

import argparse
import collections
import datetime as _dt
import json
import math
import os
import platform
import re
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable

import pandas as pd

from .. import __version__
from .metrics import FLAGS_OR_NULL, from_json
from .scenario import RunSpec, Scenario, load_scenario

TIMING_COLUMNS = re.compile(r"wall|solver_time|build_time|build_s|real_time_factor|steps_per_s|^cpu_")
"""Columns of the summary that hold wall-clock timings (machine-dependent, not deterministic)."""

MANIFEST_FORMAT = "cei-sumo-batch/1"
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Set to 1 for local worker processes unless already set: one run per core, no oversubscription."""
RUNS_PER_WORKER_QUEUED = 2


class BatchError(ValueError):
    """Bad batch input (wrong folder, bad option): one line, exit code 2."""


def timing_columns(columns: Iterable[str]) -> list[str]:
    """The wall-clock timing columns among ``columns`` (excluded from determinism comparisons)."""
    return [c for c in columns if TIMING_COLUMNS.search(c)]


# -- atomic files -------------------------------------------------------------------------------

def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")


def _fsync_replace(tmp: Path, path: Path) -> None:
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    tmp = _tmp_name(path)
    tmp.write_bytes(data)
    _fsync_replace(tmp, path)


def write_json_atomic(path: Path, value) -> None:
    from .simulation import _json_default, _nan_to_none

    text = json.dumps(_nan_to_none(value), indent=1, default=_json_default, allow_nan=False)
    write_bytes_atomic(path, (text + "\n").encode())


def write_parquet_atomic(df: pd.DataFrame, path: Path) -> None:
    tmp = _tmp_name(path)
    df.to_parquet(tmp, index=False)
    _fsync_replace(tmp, path)


# -- the results folder ---------------------------------------------------------------------------

class ResultStore:
    """The results folder of one scenario (module docstring for the layout)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.runs = self.root / "runs"
        self._lock_file = None

    # paths
    def trace_path(self, run_id: str) -> Path:
        return self.runs / f"{run_id}.parquet"

    def ttc_path(self, run_id: str) -> Path:
        return self.runs / f"{run_id}.ttc.parquet"

    @property
    def ttc_summary_path(self) -> Path:
        return self.root / "ttc_after_crossing.parquet"

    def row_path(self, run_id: str) -> Path:
        return self.runs / f"{run_id}.json"

    def error_path(self, run_id: str) -> Path:
        return self.runs / f"{run_id}.error.json"

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    @property
    def summary_path(self) -> Path:
        return self.root / "summary.parquet"

    # opening
    def open(self, scenario: Scenario, batch_record: dict) -> None:
        """Create or reopen the folder for ``scenario``: lock, check, copy, clean temporaries.

        Raises :class:`BatchError` for a folder of another scenario, a foreign non-empty
        folder, or a folder another batch holds.
        """
        if self.root.exists() and not self.root.is_dir():
            raise BatchError(f"--out {self.root}: exists and is not a folder")
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock()
        manifest = self._read_manifest()
        if manifest is None:
            foreign = [p.name for p in self.root.iterdir() if p.name not in (".lock", "scenario.toml", "runs")
                       and not p.name.endswith(".tmp")]
            if foreign or any(self.runs.glob("*.json")):
                raise BatchError(f"--out {self.root}: not empty and not a cei-sumo batch folder "
                                 f"(no manifest.json); use a new folder")
            manifest = {
                "format": MANIFEST_FORMAT,
                "scenario": {"name": scenario.name, "source": str(scenario.path), "sha256": scenario.sha256},
                "n_runs": len(scenario.runs),
                "run_order": "grid cells in the order written (first key slowest), repetitions innermost",
                "timing_columns": TIMING_COLUMNS.pattern,
                "created_utc": _now(),
                "batches": [],
            }
        elif manifest.get("scenario", {}).get("sha256") != scenario.sha256:
            old = manifest.get("scenario", {})
            raise BatchError(
                f"--out {self.root}: holds results of a different scenario ({old.get('name')!r} from "
                f"{old.get('source')}, sha256 {str(old.get('sha256'))[:12]}) than {scenario.path} "
                f"(sha256 {scenario.sha256[:12]}); use another --out folder")
        new = not manifest["batches"]
        self.runs.mkdir(exist_ok=True)
        for tmp in [*self.root.glob(".*.tmp"), *self.runs.glob(".*.tmp")]:
            tmp.unlink(missing_ok=True)
        manifest["batches"].append(batch_record)
        write_json_atomic(self.manifest_path, manifest)
        if new or not (self.root / "scenario.toml").exists():
            write_bytes_atomic(self.root / "scenario.toml", scenario.text)

    def _read_manifest(self) -> dict | None:
        if not self.manifest_path.exists():
            return None
        try:
            return json.loads(self.manifest_path.read_text())
        except (OSError, ValueError) as exc:
            raise BatchError(f"--out {self.root}: unreadable manifest.json ({exc})") from None

    def _lock(self) -> None:
        import fcntl

        f = open(self.root / ".lock", "a+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            raise BatchError(f"--out {self.root}: another batch is writing this folder") from None
        self._lock_file = f

    def close(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def record_batch_end(self, **values) -> None:
        manifest = self._read_manifest()
        if manifest and manifest["batches"]:
            manifest["batches"][-1].update(values)
            write_json_atomic(self.manifest_path, manifest)

    # runs
    def is_done(self, run_id: str) -> bool:
        return self.row_path(run_id).exists()

    def write_result(self, run_id: str, trace: pd.DataFrame, row: dict, ttc: pd.DataFrame | None = None) -> None:
        """The trace and TTC series, then the summary row (the "done" mark), then drop an old
        failure record."""
        write_parquet_atomic(trace, self.trace_path(run_id))
        if ttc is not None:
            write_parquet_atomic(ttc, self.ttc_path(run_id))
        write_json_atomic(self.row_path(run_id), row)
        self.error_path(run_id).unlink(missing_ok=True)

    def write_failure(self, run_id: str, row: dict, tb: str) -> None:
        write_json_atomic(self.error_path(run_id), {**row, "traceback": tb})

    def rows(self, specs: Iterable[RunSpec]) -> list[dict]:
        """Summary rows of the runs that have a result or a failure record, in run-id order."""
        out = []
        for spec in sorted(specs, key=lambda s: s.run_id):
            for path in (self.row_path(spec.run_id), self.error_path(spec.run_id)):
                if path.exists():
                    row = from_json(json.loads(path.read_text()))
                    row.pop("traceback", None)
                    out.append(row)
                    break
        return out

    def build_summary(self, scenario: Scenario) -> pd.DataFrame:
        """Rebuild ``summary.parquet`` from the per-run files (atomically) and return it."""
        rows = self.rows(scenario.runs)
        df = _typed(pd.DataFrame(rows))
        if len(df):
            first = list(scenario.runs[0].parameters()) + ["status", "error"]
            rest = [c for c in df.columns if c not in first]
            timing = timing_columns(rest)
            df = df[[c for c in first if c in df.columns] + [c for c in rest if c not in timing] + timing]
        write_parquet_atomic(df, self.summary_path)
        self.build_ttc_summary(scenario)
        return df

    def build_ttc_summary(self, scenario: Scenario) -> pd.DataFrame | None:
        """Rebuild ``ttc_after_crossing.parquet`` from the per-run series of the done runs
        (atomically) and return it; None (no file) when no done run has a series (a traffic study)."""
        parts = []
        for spec in sorted(scenario.runs, key=lambda s: s.run_id):
            path = self.ttc_path(spec.run_id)
            if self.is_done(spec.run_id) and path.exists():
                part = pd.read_parquet(path)
                parts.append(part.assign(run_id=spec.run_id)[["run_id", *part.columns]])
        if not parts:
            return None
        df = pd.concat(parts, ignore_index=True)
        write_parquet_atomic(df, self.ttc_summary_path)
        return df


def _typed(df: pd.DataFrame) -> pd.DataFrame:
    """Column types from JSON rows (null = missing): true/false/null -> nullable boolean,
    numbers/null -> float, all-null outcome columns -> float NaN, but nullable boolean for the
    outcome's flags (:data:`metrics.FLAGS_OR_NULL`), whatever the rows hold."""
    for col in df.columns:
        if df[col].dtype != object or col == "error":
            continue
        values = [v for v in df[col] if v is not None and not (isinstance(v, float) and math.isnan(v))]
        if not values and col in FLAGS_OR_NULL:
            df[col] = pd.array([None] * len(df), dtype="boolean")
        elif not values:
            df[col] = pd.array([math.nan] * len(df), dtype="float64")
        elif all(isinstance(v, bool) for v in values):
            df[col] = df[col].astype("boolean")
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            df[col] = pd.to_numeric(df[col], errors="coerce").astype("float64")
    return df


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# -- one run on a worker --------------------------------------------------------------------------

_RUN_LOCK = threading.Lock()  # libsumo: one simulation per process, even on a multi-threaded worker
_FRAMES: dict = {}


def _network_file(name: str, xml: bytes) -> str:
    """A local copy of a network sent by the client (workers need no shared file system).

    Content-addressed in ``$TMPDIR/cei-sumo-networks-<uid>/``: one small file per distinct
    network, shared by all worker processes and batches of a user.
    """
    import hashlib

    folder = Path(tempfile.gettempdir()) / f"cei-sumo-networks-{os.getuid()}"
    folder.mkdir(mode=0o700, exist_ok=True)
    path = folder / f"{hashlib.sha256(xml).hexdigest()[:16]}-{Path(name).name}"
    if not path.exists() or path.stat().st_size != len(xml):
        write_bytes_atomic(path, xml)
    return str(path)


def execute(task: dict) -> dict:
    """Run one task on this (worker) process; never raises for a run error.

    ``task``: ``run_id``, ``config`` (RunConfig), ``network_xml`` (bytes of the network file or
    None), ``row`` (the run's parameter columns) and ``out`` (the results folder, or None).
    Returns ``run_id``, ``status`` (``"ok"``/``"failed"``), ``outcome`` (the scalar entries of the
    run's summary), ``trace`` and ``ttc`` (DataFrames; ``ttc`` None for a traffic run), or ``error`` and ``traceback``; ``task_wall_s``.
    With ``out`` (local workers), the worker stores the result itself (:func:`store_result`:
    less work for the client process) and returns only ``run_id``, ``status``, ``error``,
    ``written = True``.
    """
    result = _execute(task)
    if task.get("out") is None:
        return result
    result = store_result(ResultStore(task["out"]), task["row"], result)
    return {k: result.get(k) for k in ("run_id", "status", "error")} | {"written": True}


def store_result(store: "ResultStore", params: dict, result: dict) -> dict:
    """Write a run's result (trace, then row) or its failure record; return the result as stored."""
    row = {**params, "status": result["status"], "error": result.get("error")}
    if result["status"] == "ok":
        try:
            store.write_result(result["run_id"], result["trace"], {**row, **result["outcome"]}, result.get("ttc"))
            return result
        except (OSError, ValueError, TypeError) as exc:  # e.g. a trace column parquet cannot hold
            result = {**result, "status": "failed", "error": f"writing the result: {_one_line(exc)}",
                      "traceback": traceback.format_exc()}
            row.update(status="failed", error=result["error"])
    row["task_wall_s"] = result.get("task_wall_s", math.nan)
    store.write_failure(result["run_id"], row, result.get("traceback", ""))
    return result


def _execute(task: dict) -> dict:
    from . import traffic_study
    from .simulation import run
    from ..sumo.network import read_merge_network
    from .traffic import TrafficConfig

    t0 = time.perf_counter()
    with _RUN_LOCK:
        try:
            config = task["config"]
            if task.get("network_xml") is not None:
                config = replace(config, network=_network_file(config.network, task["network_xml"]))
            if isinstance(config, TrafficConfig):  # a traffic study's run (cei_sumo.runs.traffic_study)
                outcome, trace = traffic_study.execute(config)
                outcome["cei_sumo_version"] = __version__
                outcome["task_wall_s"] = time.perf_counter() - t0
                return {"run_id": task["run_id"], "status": "ok", "outcome": outcome, "trace": trace}
            if config.network not in _FRAMES:
                _FRAMES[config.network] = read_merge_network(config.network)
            result = run(config, frame=_FRAMES[config.network])
        except Exception as exc:  # noqa: BLE001 - a failed run is recorded, the batch goes on
            return {"run_id": task["run_id"], "status": "failed", "error": _one_line(exc),
                    "traceback": traceback.format_exc(), "task_wall_s": time.perf_counter() - t0}
    outcome = {k: v for k, v in result.summary.items() if k != "config" and _is_scalar(v)}
    outcome["cei_sumo_version"] = outcome.pop("version", __version__)
    outcome["task_wall_s"] = time.perf_counter() - t0
    return {"run_id": task["run_id"], "status": "ok", "outcome": outcome, "trace": result.trace, "ttc": result.ttc}


def _is_scalar(v) -> bool:
    return v is None or isinstance(v, (bool, int, float, str)) or hasattr(v, "item")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the client's business
    import cei_sumo.runs.simulation  # noqa: F401  (import cost paid once, before the first run)


# -- engines --------------------------------------------------------------------------------------

Handler = Callable[[dict], None]


def _run_processes(tasks: list[dict], workers: int, handle: Handler, fn: Callable = execute) -> None:
    """Run ``fn(task)`` on a spawn process pool; isolate and retry runs that lose their worker."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = collections.deque(tasks)
    suspects: collections.deque = collections.deque()
    ctx = multiprocessing.get_context("spawn")
    while queue or suspects:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
        inflight: dict = {}
        broken = False
        try:
            while (queue or suspects or inflight) and not broken:
                if suspects:  # one at a time, alone, so that a crash is attributed to its run
                    if not inflight:
                        task = suspects.popleft()
                        inflight[pool.submit(fn, task)] = (task, True)
                else:
                    while queue and len(inflight) < RUNS_PER_WORKER_QUEUED * workers:
                        task = queue.popleft()
                        inflight[pool.submit(fn, task)] = (task, False)
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    task, alone = inflight.pop(fut)
                    try:
                        handle(fut.result())
                    except BrokenProcessPool:
                        broken = True
                        if alone:
                            handle(_lost(task, "its worker process died (killed or crashed in native code)"))
                        else:
                            suspects.append(task)
            if broken:
                for fut, (task, alone) in inflight.items():
                    suspects.append(task)
        except BaseException:
            _kill_pool(pool)
            raise
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)


def _kill_pool(pool) -> None:
    for proc in list(getattr(pool, "_processes", {}).values()):
        try:
            proc.kill()
        except Exception:  # noqa: BLE001
            pass
    pool.shutdown(wait=False, cancel_futures=True)


def _lost(task: dict, why: str) -> dict:
    return {"run_id": task["run_id"], "status": "failed", "error": f"WorkerDied: {why}", "traceback": ""}


def _run_dask(tasks: list[dict], workers: int, scheduler: str | None, handle: Handler) -> None:
    """Run tasks on a Dask cluster: the one at ``scheduler``, or a LocalCluster of ``workers``."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise BatchError("--engine dask: dask.distributed is not installed "
                         "(pip install 'cei-sumo[dask]')") from None
    import logging

    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise BatchError(f"--scheduler {scheduler}: cannot connect ({_one_line(exc)})") from None
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.WARNING)
            client = Client(cluster)
        with client:
            token = os.urandom(4).hex()
            futures = [client.submit(execute, t, key=f"cei-sumo-{t['run_id']}-{token}", pure=False)
                       for t in tasks]
            by_key = {f.key: t for f, t in zip(futures, tasks)}
            try:
                for fut in as_completed(futures):
                    try:
                        result = fut.result()
                    except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker
                        result = _lost(by_key[fut.key], _one_line(exc))
                    fut.release()
                    handle(result)
            except BaseException:
                client.cancel(futures)
                raise
    finally:
        if cluster is not None:
            cluster.close()


# -- a batch --------------------------------------------------------------------------------------

@dataclass
class BatchReport:
    """What a batch did."""

    selected: int
    """Runs of the expansion considered (all, or the first ``--limit``)."""
    already_done: int
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    completion_s: list = field(default_factory=list)
    """Seconds from the batch start at which each run finished (analysis/bench_batch.py)."""
    summary: pd.DataFrame | None = None


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_batch(scenario: Scenario, out: str | os.PathLike, *, workers: int | None = None,
              engine: str = "processes", scheduler: str | None = None, limit: int | None = None,
              progress: bool = True) -> BatchReport:
    """Run the scenario's runs that ``out`` does not hold yet; rebuild the summary."""
    workers = workers or default_workers()
    if workers < 1:
        raise BatchError(f"--workers: expected an integer >= 1, got {workers}")
    if limit is not None and limit < 0:
        raise BatchError(f"--limit: expected an integer >= 0, got {limit}")
    if scheduler and engine != "dask":
        engine = "dask"
    if engine not in ("processes", "dask"):
        raise BatchError(f"--engine: expected 'processes' or 'dask', got {engine!r}")
    for name in THREAD_VARIABLES:  # inherited by the worker processes started below
        os.environ.setdefault(name, "1")
    store = ResultStore(out)
    store.open(scenario, {"started_utc": _now(), "engine": engine, "workers": workers, "scheduler": scheduler,
                          "limit": limit, "host": socket.gethostname(), "cei_sumo_version": __version__,
                          "sumo_version": _sumo_version(), "python": platform.python_version()})
    try:
        return _run_pending(scenario, store, workers, engine, scheduler, limit, progress)
    finally:
        store.close()


def _run_pending(scenario, store, workers, engine, scheduler, limit, progress) -> BatchReport:
    from tqdm import tqdm

    selected = list(scenario.runs[:limit] if limit is not None else scenario.runs)
    pending = [s for s in selected if not store.is_done(s.run_id)]
    report = BatchReport(selected=len(selected), already_done=len(selected) - len(pending))
    specs = {s.run_id: s for s in pending}
    networks = {name: Path(name).read_bytes() for name in {s.config.network for s in pending}}  # for Dask
    local = engine == "processes"  # local workers write their results themselves
    tasks = [{"run_id": s.run_id, "config": s.config, "row": s.parameters(),
              "network_xml": None if local else networks[s.config.network],
              "out": str(store.root) if local else None} for s in pending]
    bar = tqdm(total=len(selected), initial=report.already_done, desc=scenario.name, unit="run",
               file=sys.stderr, disable=not progress or not pending, dynamic_ncols=True, smoothing=0.1)
    t0 = time.perf_counter()

    def handle(result: dict) -> None:
        spec = specs[result["run_id"]]
        if not result.get("written"):
            result = store_result(store, spec.parameters(), result)
        if result["status"] != "ok":
            report.failed += 1
            bar.write(f"{spec.run_id}: FAILED: {result['error']}", file=sys.stderr)
        report.ran += 1
        report.completion_s.append(time.perf_counter() - t0)
        bar.set_postfix(failed=report.failed, refresh=False)
        bar.update(1)

    previous = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        if tasks and engine == "processes":
            _run_processes(tasks, min(workers, len(tasks)), handle)
        elif tasks:
            _run_dask(tasks, workers, scheduler, handle)
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous)
        bar.close()
        report.wall_s = time.perf_counter() - t0
        report.summary = store.build_summary(scenario)
        store.record_batch_end(finished_utc=_now(), ran=report.ran, failed=report.failed)
    return report


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def _sumo_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("libsumo")
    except PackageNotFoundError:
        return "unknown"


def main(args: argparse.Namespace) -> int:
    """``cei-sumo batch``: 0 if every selected run is done, 1 if some failed (re-run to retry)."""
    scenario = load_scenario(args.scenario)
    if args.workers is not None and args.workers < 1:
        raise BatchError(f"--workers: expected an integer >= 1, got {args.workers}")
    if args.out is None:  # the scenario's own folder under ./results (git-ignored)
        args.out = str(Path("results") / re.sub(r"[^A-Za-z0-9._-]+", "-", scenario.name))
    report = run_batch(scenario, args.out, workers=args.workers, engine=args.engine,
                       scheduler=args.scheduler, limit=args.limit, progress=not getattr(args, "quiet", False))
    done = int((report.summary["status"] == "ok").sum()) if len(report.summary) else 0
    failed_total = len(report.summary) - done
    print(f"{scenario.name}: ran {report.ran} run(s) in {report.wall_s:.1f} s ({report.failed} failed); "
          f"{done} of {len(scenario.runs)} done in {args.out}"
          + (f", {failed_total} failed (see runs/*.error.json; re-run to retry)" if failed_total else "")
          + f"; summary: {Path(args.out) / 'summary.parquet'}")
    return 1 if report.failed else 0
