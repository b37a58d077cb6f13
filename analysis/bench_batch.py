"""Throughput of ``cei-sumo batch``: runs per minute with 1 and 2 (or more) workers.

    python analysis/bench_batch.py scenarios/keep-lane.toml [--workers 1,2] [--limit N] [--engine dask]

Each worker count runs the scenario (or its first N runs) into a fresh temporary results folder.
``total``: runs over the whole batch wall time, including starting the worker processes;
``steady``: the runs that finished after the first ``workers`` ones, over the time from the
``workers``-th to the last completion (start-up excluded). Use keep-lane runs to measure the
batch machinery, CEI runs to measure the planner.
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
from pathlib import Path

from cei_sumo.runs.batch import run_batch
from cei_sumo.runs.scenario import load_scenario


def bench(scenario_path: str, workers_list: list[int], limit: int | None, engine: str = "processes") -> list[dict]:
    scenario = load_scenario(scenario_path)
    rows = []
    for n in workers_list:
        out = Path(tempfile.mkdtemp(prefix=f"cei-sumo-bench-{n}-"))
        try:
            rep = run_batch(scenario, out, workers=n, engine=engine, limit=limit, progress=False)
        finally:
            shutil.rmtree(out, ignore_errors=True)
        c = sorted(rep.completion_s)
        steady = (len(c) - n) / (c[-1] - c[n - 1]) * 60 if len(c) > n and c[-1] > c[n - 1] else math.nan
        rows.append({"workers": n, "runs": rep.ran, "failed": rep.failed, "wall_s": rep.wall_s,
                     "total": rep.ran / rep.wall_s * 60, "steady": steady})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    p.add_argument("--limit", type=int, default=None, help="only the first N runs")
    p.add_argument("--engine", choices=["processes", "dask"], default="processes")
    args = p.parse_args(argv)
    rows = bench(args.scenario, [int(w) for w in args.workers.split(",")], args.limit, args.engine)
    base = rows[0]
    print(f"{'workers':>7} {'runs':>5} {'failed':>6} {'wall s':>7} {'runs/min':>9} {'speed-up':>8} "
          f"{'steady runs/min':>15} {'speed-up':>8}")
    for r in rows:
        print(f"{r['workers']:>7} {r['runs']:>5} {r['failed']:>6} {r['wall_s']:>7.1f} {r['total']:>9.1f} "
              f"{r['total'] / base['total']:>8.2f} {r['steady']:>15.1f} {r['steady'] / base['steady']:>8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
