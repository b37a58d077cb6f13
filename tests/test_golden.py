"""Golden-file regression: one seeded merge in SUMO must reproduce its stored trace.

The run is ``simulation.run(RunConfig(gap_m=30, dv_kmh=30, seed=7))`` (~7-10 s wall), two CEI
drivers in SUMO via libsumo. Its trace (wall-time columns excluded) is compared with
``tests/golden/merge_g30_dv30_s7.parquet``:

- row count, ``t``, ``vehicle``: exact (the run must last as long);
- ``x, y, heading, speed, accel, steer, u_accel, u_brake, u_steer`` and the observation,
  noise and risk columns: absolute tolerance 1e-6;
- ``lane``, ``replanned``, ``emergency``, ``sumo_lane``: exact.

Solver bookkeeping (status, iteration and solve counts, the guess label) is stored but not
compared: it may change with an IPOPT/MUMPS build without changing the behaviour. The outcome
(``tests/golden/merge_g30_dv30_s7.json``) is compared too: ``merged_first``, ``collision``,
``end_reason``, ``steps``, replans and emergency plans exactly, ``headway_at_crossing_m``,
``y_at_crossing_m`` and ``t_at_crossing_s`` to 1e-6.

When a change of behaviour is intended, regenerate both files with one command from the
repository root and commit them::

    python -m tests.golden.regenerate
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.sumo

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("golden_regenerate", HERE / "golden" / "regenerate.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

TOL = 1e-6
CLOSE_COLUMNS = ("x", "y", "heading", "speed", "accel", "steer", "u_accel", "u_brake", "u_steer",
                 "obs_speed", "obs_accel", "noise_speed", "noise_accel",
                 "risk_collision", "risk_boundary", "risk_crossing")
EXACT_COLUMNS = ("vehicle", "lane", "replanned", "emergency", "sumo_lane")
EXACT_OUTCOME = ("end_reason", "collision", "steps", "merged", "merged_first", "lane_change_aborts",
                 "merge_replans", "through_replans", "merge_emergency_plans", "through_emergency_plans")
CLOSE_OUTCOME = ("headway_at_crossing_m", "y_at_crossing_m", "t_at_crossing_s")
HOW = f"If the change of behaviour is intended, regenerate the golden files: {golden.REGENERATE}"


@pytest.fixture(scope="module")
def stored():
    if not golden.TRACE_PATH.exists() or not golden.OUTCOME_PATH.exists():
        pytest.fail(f"golden files missing ({golden.TRACE_PATH.name}, {golden.OUTCOME_PATH.name}). {HOW}")
    return pd.read_parquet(golden.TRACE_PATH), json.loads(golden.OUTCOME_PATH.read_text())


@pytest.fixture(scope="module")
def fresh():
    trace, outcome, wall = golden.golden_run()
    return trace, outcome, wall


def _where(gold: pd.DataFrame, rows: np.ndarray) -> str:
    r = int(rows[0])
    return f"row {r} (t = {gold['t'].iloc[r]:.2f} s, vehicle {gold['vehicle'].iloc[r]})"


def _py(value):
    return value.item() if isinstance(value, np.generic) else value


def test_golden_config_is_the_documented_run():
    assert golden.CONFIG == {"gap_m": 30.0, "dv_kmh": 30.0, "seed": 7}
    assert golden.TRACE_PATH.name == "merge_g30_dv30_s7.parquet"


def test_golden_run_is_short(fresh):
    """A short run keeps the suite quick. Judged on simulated steps, not wall time (a timed
    assertion fails on a loaded machine: 30 s wall was exceeded with 4 jobs on 2 cores)."""
    steps = fresh[1]["steps"]
    assert steps <= 750, f"the golden run simulates {steps} steps (> 15 s); pick a quicker seed/condition"


def test_trace_matches_the_golden_trace(stored, fresh):
    gold, new = stored[0], fresh[0]
    assert not [c for c in new.columns if "wall" in c]
    assert len(new) == len(gold), (
        f"the run has {len(new)} trace rows, the golden run {len(gold)} (it ended at t = {new['t'].max():.2f} s, "
        f"the golden at {gold['t'].max():.2f} s). {HOW}")
    missing = [c for c in ("t", *CLOSE_COLUMNS, *EXACT_COLUMNS) if c not in new.columns or c not in gold.columns]
    assert not missing, f"columns missing from the new or the golden trace: {missing}. {HOW}"
    assert np.array_equal(new["t"].to_numpy(), gold["t"].to_numpy()), f"time column differs. {HOW}"

    problems = []
    for col in CLOSE_COLUMNS:
        a, b = new[col].to_numpy(dtype=float), gold[col].to_numpy(dtype=float)
        bad = np.flatnonzero(~((np.abs(a - b) <= TOL) | (np.isnan(a) & np.isnan(b))))
        if bad.size:
            r = bad[0]
            problems.append(f"{col}: {bad.size} rows differ by > {TOL:g}, first at {_where(gold, bad)}: "
                            f"golden {b[r].item()!r}, now {a[r].item()!r} (max |diff| {np.nanmax(np.abs(a - b)):.3g})")
    for col in EXACT_COLUMNS:
        a, b = new[col].to_numpy(), gold[col].to_numpy()
        bad = np.flatnonzero(a != b)
        if bad.size:
            r = bad[0]
            problems.append(f"{col}: {bad.size} rows differ, first at {_where(gold, bad)}: golden {_py(b[r])!r}, now {_py(a[r])!r}")
    assert not problems, "trace differs from the golden trace:\n  " + "\n  ".join(problems) + f"\n{HOW}"


def test_outcome_matches_the_golden_outcome(stored, fresh):
    gold, new = stored[1]["outcome"], fresh[1]
    assert stored[1]["config"] == golden.CONFIG, f"golden files are of another run. {HOW}"
    problems = []
    for key in EXACT_OUTCOME:
        if new.get(key) != gold.get(key):
            problems.append(f"{key}: golden {gold.get(key)!r}, now {new.get(key)!r}")
    for key in CLOSE_OUTCOME:
        a, b = new.get(key), gold.get(key)
        if (a is None) != (b is None) or (a is not None and not math.isclose(a, b, rel_tol=0, abs_tol=TOL)):
            problems.append(f"{key}: golden {b!r}, now {a!r}")
    assert not problems, "outcome differs from the golden outcome:\n  " + "\n  ".join(problems) + f"\n{HOW}"
