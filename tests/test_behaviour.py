"""The paper's qualitative behaviour (Siebinga et al. IV 2025, section IV), one seeded run per condition.

SLOW (~10 s per condition, SUMO via libsumo): ``pytest -m slow tests/test_behaviour.py -s``.

For each of the 9 conditions (initial gap 20/30/40 m x speed difference 20/30/40 km/h), and for
conditions the paper did not test (``OFF_PAPER``: smaller and larger gaps, no and larger speed
differences), one run with seed ``SEED`` and the paper's mean thresholds (rho_merge 0.625,
rho_through 0.65):

- the merging vehicle changes lanes before the end of the merge lane (``merged`` and
  ``y_at_crossing_m < 300``);
- the through vehicle stays in its lane (``through_max_lateral_dev_m < 0.5``);
- no collision;
- the merging vehicle's acceleration is piecewise constant (the paper's plans are held open
  loop between replans): fewer than 10 % of the steps change ``accel`` by more than 0.05 m/s^2.

Across the 9 paper conditions, who goes first varies: both outcomes occur, and the merging
vehicle goes first at least as often at the largest gap as at the smallest, and at the smallest
speed difference as at the largest.

Nothing here is tuned to pass: the test documents the behaviour. ``-s`` prints one line per
condition (merged_first, headway, y at crossing, collision, replans, wall time).
"""

from __future__ import annotations

import numpy as np
import pytest

from functools import lru_cache

from cei_sumo.runs.simulation import RunConfig, run

pytestmark = [pytest.mark.slow, pytest.mark.sumo]

SEED = 0
GAPS_M = (20.0, 30.0, 40.0)
DVS_KMH = (20.0, 30.0, 40.0)
ACCEL_JUMP_MPS2 = 0.05
MAX_JUMP_FRACTION = 0.10
OFF_PAPER = ((10.0, 10.0), (15.0, 0.0), (50.0, 20.0), (60.0, 50.0), (25.0, 45.0))
"""(gap m, dv km/h) outside the paper's grid."""


@lru_cache(maxsize=None)
def seeded_run(gap: float, dv: float):
    result = run(RunConfig(gap_m=gap, dv_kmh=dv, seed=SEED))
    return result.summary, accel_jump_fraction(result.trace)


def accel_jump_fraction(trace) -> float:
    """Fraction of the merging vehicle's steps whose ``accel`` changes by more than ACCEL_JUMP_MPS2."""
    m = trace[trace["vehicle"] == "merge"].sort_values("t")
    accel = m["accel"].to_numpy()[:-1]  # the last row is the stop row (inputs zeroed)
    return float(np.mean(np.abs(np.diff(accel)) > ACCEL_JUMP_MPS2))


def describe(gap, dv, s, jumps) -> str:
    return (f"gap {gap:g} dv {dv:g} seed {SEED}: merged {s['merged']} merged_first {s['merged_first']} "
            f"headway {s['headway_at_crossing_m']:+.1f} m y_cross {s['y_at_crossing_m']:.1f} m "
            f"collision {s['collision']} (end {s['end_reason']} at {s['duration_s']:.2f} s) "
            f"through_lat {s.get('through_max_lateral_dev_m', float('nan')):.2f} m "
            f"replans {s['merge_replans']}+{s['through_replans']} "
            f"emergencies {s['merge_emergency_plans']}+{s['through_emergency_plans']} "
            f"accel jumps {100 * jumps:.1f}% wall {s['wall_time_s']:.1f} s")


def check(gap: float, dv: float) -> None:
    s, jumps = seeded_run(gap, dv)
    line = describe(gap, dv, s, jumps)
    print("\n" + line)
    failures = []
    if not (s["merged"] and s["y_at_crossing_m"] < 300.0):
        failures.append("no lane change before the end of the merge lane")
    if not s["through_max_lateral_dev_m"] < 0.5:
        failures.append(f"through vehicle left its lane ({s['through_max_lateral_dev_m']:.2f} m)")
    if s["collision"]:
        failures.append("collision")
    if not jumps < MAX_JUMP_FRACTION:
        failures.append(f"merging accel not piecewise constant ({100 * jumps:.1f}% of steps jump)")
    assert not failures, f"{'; '.join(failures)}: {line}"


@pytest.mark.parametrize("dv", DVS_KMH)
@pytest.mark.parametrize("gap", GAPS_M)
def test_paper_behaviour(gap, dv):
    check(gap, dv)


@pytest.mark.parametrize(("gap", "dv"), OFF_PAPER)
def test_behaviour_in_conditions_the_paper_did_not_test(gap, dv):
    check(gap, dv)


def test_who_goes_first_varies_with_the_condition():
    first = {(g, d): bool(seeded_run(g, d)[0]["merged_first"]) for g in GAPS_M for d in DVS_KMH}
    assert set(first.values()) == {True, False}, first
    by_gap = {g: sum(first[g, d] for d in DVS_KMH) for g in GAPS_M}
    by_dv = {d: sum(first[g, d] for g in GAPS_M) for d in DVS_KMH}
    assert by_gap[max(GAPS_M)] >= by_gap[min(GAPS_M)], by_gap
    assert by_dv[min(DVS_KMH)] >= by_dv[max(DVS_KMH)], by_dv
