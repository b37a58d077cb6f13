"""Determinism of CEI runs (brief: same scenario and seed give bit-identical results).

A worker process reuses one planner build per parameter set (``Planner.shared``) across the
runs it is given, in whatever order they arrive; a run's result must not depend on that.
"""

import pandas as pd
import pytest

from cei_sumo.runs.simulation import RunConfig, run

pytestmark = pytest.mark.sumo


def _without_wall_times(trace: pd.DataFrame) -> pd.DataFrame:
    return trace.drop(columns=[c for c in trace.columns if "wall" in c])


def test_a_run_is_bit_identical_whatever_ran_before_it_in_the_process():
    first = run(RunConfig(gap_m=40, dv_kmh=30, seed=3, max_time_s=4.0))
    run(RunConfig(gap_m=20, dv_kmh=40, seed=5, max_time_s=4.0))  # other conditions, same planners
    again = run(RunConfig(gap_m=40, dv_kmh=30, seed=3, max_time_s=4.0))
    pd.testing.assert_frame_equal(_without_wall_times(first.trace), _without_wall_times(again.trace),
                                  check_exact=True)
    assert first.trace["replanned"].any()


def test_different_seeds_give_different_observation_noise():
    a = run(RunConfig(gap_m=40, dv_kmh=30, seed=3, max_time_s=1.0)).trace
    b = run(RunConfig(gap_m=40, dv_kmh=30, seed=4, max_time_s=1.0)).trace
    assert not a["noise_speed"].equals(b["noise_speed"])
