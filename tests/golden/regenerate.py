"""Regenerate the golden run of tests/test_golden.py (one seeded merge in SUMO).

From the repository root, with the project's environment::

    python -m tests.golden.regenerate          # or: python tests/golden/regenerate.py

writes ``tests/golden/merge_g30_dv30_s7.parquet`` (the run's trace without wall-time
columns) and ``tests/golden/merge_g30_dv30_s7.json`` (the run's outcome fields). Regenerate
only when a change of the model's behaviour is intended, and commit both files with it.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
NAME = "merge_g30_dv30_s7"
TRACE_PATH = HERE / f"{NAME}.parquet"
OUTCOME_PATH = HERE / f"{NAME}.json"
CONFIG = dict(gap_m=30.0, dv_kmh=30.0, seed=7)
"""The golden run: the paper's default condition, seed 7 (~7 s wall; merges ahead, no collision)."""
OUTCOME_KEYS = (
    "end_reason", "collision", "steps", "merged", "merged_first", "headway_at_crossing_m", "y_at_crossing_m",
    "t_at_crossing_s", "lane_change_aborts", "merge_replans", "through_replans", "merge_emergency_plans",
    "through_emergency_plans",
)
REGENERATE = "python -m tests.golden.regenerate   (from the repository root)"


def golden_run():
    """Run the golden configuration: ``(trace without wall-time columns, outcome dict, wall s)``."""
    from cei_sumo.runs.simulation import RunConfig, run

    result = run(RunConfig(**CONFIG))
    trace = result.trace[[c for c in result.trace.columns if "wall" not in c]].reset_index(drop=True)
    outcome = {k: result.summary.get(k) for k in OUTCOME_KEYS}
    outcome = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in outcome.items()}
    return trace, outcome, result.summary["wall_time_s"]


def main() -> int:
    trace, outcome, wall = golden_run()
    trace.to_parquet(TRACE_PATH, index=False)
    OUTCOME_PATH.write_text(json.dumps({"config": CONFIG, "outcome": outcome}, indent=2) + "\n")
    print(f"wrote {TRACE_PATH} ({len(trace)} rows) and {OUTCOME_PATH} (run took {wall:.1f} s wall)")
    print(json.dumps(outcome, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
