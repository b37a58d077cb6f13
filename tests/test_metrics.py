"""Per-run outcomes (cei_sumo.runs.metrics, SPEC section 8) on constructed traces with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from cei_sumo.runs.metrics import (INFINITE_FIELDS, THROUGH_SPEED_TOLERANCE_MPS, TTC_WINDOW_S, first_collision_t_s,
                              from_json, json_value, outcome, through_speed_change, ttc_after_crossing,
                              ttc_series_after_crossing)
from cei_sumo.params import VehicleParams

STEP_S = 0.02
LENGTH_M = VehicleParams().length_m  # 4.4


def trace(t, merge_x, merge_y, merge_v, through_y, through_v, through_x=0.0) -> pd.DataFrame:
    """A long trace of the two vehicles (heading along the road) from per-step arrays."""
    t = np.asarray(t, dtype=float)
    n = len(t)

    def rows(name, x, y, v):
        return pd.DataFrame({"t": t, "vehicle": name, "x": np.broadcast_to(x, n).astype(float),
                             "y": np.broadcast_to(y, n).astype(float), "heading": math.pi / 2,
                             "speed": np.broadcast_to(v, n).astype(float)})

    both = pd.concat([rows("merge", merge_x, merge_y, merge_v), rows("through", through_x, through_y, through_v)])
    return both.sort_values(["t", "vehicle"], kind="stable").reset_index(drop=True)


def lane_change(n: int, start: int, steps: int) -> np.ndarray:
    """x from the merge-lane centre (3.5) to the through-lane centre (0) linearly over ``steps``."""
    x = np.full(n, 3.5)
    x[start:start + steps] = np.linspace(3.5, 0.0, steps + 1)[1:]
    x[start + steps:] = 0.0
    return x


def test_merging_ahead_headway_and_crossing_interpolated():
    # both at 20 m/s, merge 15 m ahead; x = 3.5 - 0.1 k crosses 1.75 at k = 17.5
    n = 60
    t = np.arange(n) * STEP_S
    x = np.maximum(3.5 - 0.1 * np.arange(n), 0.0)
    out = outcome(trace(t, x, 200 + 20 * t, 20.0, 185 + 20 * t, 20.0))
    assert out["merged"] and out["merged_first"] is True
    assert out["headway_at_crossing_m"] == pytest.approx(15.0)
    assert out["t_at_crossing_s"] == pytest.approx(17.5 * STEP_S)
    assert out["y_at_crossing_m"] == pytest.approx(200 + 20 * 17.5 * STEP_S)
    assert out["merged_before_end"] and out["lane_change_aborts"] == 0
    assert math.isnan(out["ttc_at_crossing_s"]) and out["closing_after_crossing"] is None  # not behind
    assert math.isnan(out["ttc_min_s"])  # same speed: never closing
    assert math.isnan(out["collision_t_s"])


def test_last_crossing_counts_after_an_abort():
    # into the through lane, back to the merge lane (abort), then in again behind the through vehicle
    n = 300
    t = np.arange(n) * STEP_S
    x = np.full(n, 3.5)
    x[50:60] = 1.0   # first crossing between k = 49 and 50 (ahead)
    x[60:200] = 3.5  # back: an abort
    x[200:] = 0.0    # last crossing between k = 199 and 200
    merge_y = 200 + 20 * t
    through_y = 180 + 30 * t  # 20 m behind at t = 0, level at t = 2 s, ahead afterwards
    out = outcome(trace(t, x, merge_y, 20.0, through_y, 30.0))
    assert out["lane_change_aborts"] == 1
    k = 199 + (3.5 - 1.75) / 3.5  # interpolated at the last crossing
    assert out["t_at_crossing_s"] == pytest.approx(k * STEP_S)
    assert out["headway_at_crossing_m"] == pytest.approx(20 - 10 * k * STEP_S)
    assert out["merged_first"] is False


def test_never_merged():
    n = 100
    t = np.arange(n) * STEP_S
    out = outcome(trace(t, 3.5, 200 + 20 * t, 20.0, 180 + 20 * t, 20.0))
    assert out["merged"] is False and out["merged_first"] is None
    assert math.isnan(out["headway_at_crossing_m"]) and math.isnan(out["y_at_crossing_m"])
    assert out["lane_change_aborts"] == 0 and out["through_kept_speed"] is True


def test_ttc_after_a_behind_merge():
    # merge behind: 10 m centre to centre (gap 5.6 m), 1 m/s faster than the through vehicle
    n = 220
    t = np.arange(n) * STEP_S
    x = lane_change(n, 100, 1)  # x = 3.5 up to k = 99, 0 from k = 100: crosses at w = 0.5
    tr = trace(t, x, 190 + 21 * t, 21.0, 200 + 20 * t, 20.0)
    series = ttc_after_crossing(tr)
    assert list(series["step_after"][:3]) == [1, 2, 3]
    assert series["t_since_crossing_s"].iloc[0] == pytest.approx(0.5 * STEP_S)
    assert series["t_since_crossing_s"].iloc[-1] == pytest.approx(TTC_WINDOW_S + 0.5 * STEP_S)
    gap = 10 - 1 * t[100:][: len(series)] - LENGTH_M
    np.testing.assert_allclose(series["gap_m"], gap, atol=1e-9)
    np.testing.assert_allclose(series["ttc_s"], gap / 1.0, atol=1e-9)
    out = outcome(tr)
    assert out["merged_first"] is False and out["closing_after_crossing"] is True
    assert out["ttc_at_crossing_s"] == pytest.approx(10 - 100 * STEP_S - LENGTH_M)  # 3.6 s
    assert out["ttc_min_after_crossing_s"] == pytest.approx(series["ttc_s"].iloc[-1])  # 1.6 s
    # the whole run after the crossing: the gap keeps closing until the end (t = 4.38 s)
    assert out["ttc_min_s"] == pytest.approx(10 - t[-1] - LENGTH_M)


def test_ttc_of_a_behind_merge_that_opens_is_infinite():
    n = 300
    t = np.arange(n) * STEP_S
    tr = trace(t, lane_change(n, 50, 1), 190 + 15 * t, 15.0, 200 + 27.8 * t, 27.8)
    series = ttc_after_crossing(tr)
    assert len(series) == int(round(TTC_WINDOW_S / STEP_S)) + 1 and np.isinf(series["ttc_s"]).all()
    out = outcome(tr)
    assert out["closing_after_crossing"] is False and math.isinf(out["ttc_min_after_crossing_s"])
    assert math.isnan(out["ttc_min_s"])


def test_ttc_min_of_the_through_vehicle_closing_on_a_merge_ahead():
    n = 200
    t = np.arange(n) * STEP_S
    tr = trace(t, lane_change(n, 20, 1), 230 + 20 * t, 20.0, 200 + 25 * t, 25.0)  # 30 m, closing 5 m/s
    out = outcome(tr)
    assert out["merged_first"] is True and ttc_after_crossing(tr).empty
    assert out["ttc_min_s"] == pytest.approx((30 - 5 * t[-1] - LENGTH_M) / 5)


def test_collision_time_from_overlapping_rectangles():
    # same lane, the through vehicle 3 m/s faster from 20 m behind (centre to centre):
    # the rectangles touch when the centres are a length apart: t = (20 - 4.4) / 3 = 5.2 s
    n = 300
    t = np.arange(n) * STEP_S
    tr = trace(t, 0.0, 220 + 20 * t, 20.0, 200 + 23 * t, 23.0)
    hit = first_collision_t_s(tr)
    assert hit == pytest.approx(5.2, abs=STEP_S + 1e-9)
    assert outcome(tr)["collision_t_s"] == hit
    # side by side in neighbouring lanes (centres 3.5 m apart, 1.8 m wide): no collision
    assert math.isnan(first_collision_t_s(trace(t, 3.5, 200 + 20 * t, 20.0, 200 + 20 * t, 20.0)))


def test_through_vehicle_speed_change_and_tolerance():
    v0 = 27.8
    kept = through_speed_change(np.array([v0, v0 + 0.2, v0 - 0.3, v0]))
    assert kept["through_kept_speed"] is True
    assert kept["through_speed_change_mps"] == pytest.approx(0.3)
    assert kept["through_speed_gain_mps"] == pytest.approx(0.2)
    assert kept["through_speed_loss_mps"] == pytest.approx(0.3)
    yielded = through_speed_change(np.array([v0, v0 - 1.0, v0 - 4.0, v0 - 3.0]))
    assert yielded["through_kept_speed"] is False and yielded["through_speed_loss_mps"] == pytest.approx(4.0)
    assert yielded["through_speed_gain_mps"] == 0.0
    edge = through_speed_change(np.array([v0, v0 + THROUGH_SPEED_TOLERANCE_MPS]))
    assert edge["through_kept_speed"] is True


# -- the relaxation fields (issue 14): speeds at the crossing, TTC 2 s later, relaxed ------------------


def integrate(v: np.ndarray, y0: float) -> np.ndarray:
    """Positions of a vehicle with per-step speeds ``v`` (explicit Euler, like a trace)."""
    return y0 + np.concatenate([[0.0], np.cumsum(v[:-1]) * STEP_S])


def test_a_behind_merge_that_closes_then_opens_relaxes():
    # crosses at w = 0.5 between k = 99 and 100; 1 m/s faster than the through vehicle until
    # 1 s after, then 1 m/s slower: TTC finite at the crossing, not closing 2 s later
    n = 400
    t = np.arange(n) * STEP_S
    vm = np.where(np.arange(n) < 150, 21.0, 19.0)
    tr = trace(t, lane_change(n, 100, 1), integrate(vm, 180.0), vm, 200 + 20 * t, 20.0)
    out = outcome(tr)
    assert out["merged_first"] is False
    assert out["ttc_at_crossing_s"] == pytest.approx((20 - 100 * STEP_S - LENGTH_M) / 1.0)  # 13.6 s
    assert out["ttc_2s_after_crossing_s"] == math.inf and out["relaxed_after_crossing"] is True
    assert out["merge_speed_at_crossing_mps"] == 21.0 and out["through_speed_at_crossing_mps"] == 20.0
    series = ttc_series_after_crossing(tr)
    assert list(series["sample"][:3]) == [0, 1, 2] and len(series) == 51  # 0.1 s for 5 s
    np.testing.assert_allclose(series["t_since_crossing_s"], 0.5 * STEP_S + 0.1 * np.arange(51), atol=1e-9)
    assert series["merge_behind"].all()
    assert series["ttc_s"].iloc[0] == out["ttc_at_crossing_s"] and series["ttc_s"].iloc[20] == math.inf
    assert np.isfinite(series["ttc_s"].iloc[:10]).all() and np.isinf(series["ttc_s"].iloc[11:]).all()


def test_a_behind_merge_that_keeps_closing_does_not_relax():
    n = 220
    t = np.arange(n) * STEP_S
    tr = trace(t, lane_change(n, 100, 1), 190 + 21 * t, 21.0, 200 + 20 * t, 20.0)  # closing at 1 m/s
    out = outcome(tr)
    later = 10 - 1 * t[200] - LENGTH_M  # 2 s after the first sample after the crossing (k = 100)
    assert out["ttc_2s_after_crossing_s"] == pytest.approx(later)  # 1.6 s < 3.6 s at the crossing
    assert out["ttc_2s_after_crossing_s"] == out["ttc_min_after_crossing_s"] == ttc_after_crossing(tr)["ttc_s"].iloc[-1]
    assert out["relaxed_after_crossing"] is False
    # the stored series ends with the run: samples k = 100, 105, ..., 215 (k = 219 is the last)
    series = ttc_series_after_crossing(tr)
    assert len(series) == 24 and series["t_since_crossing_s"].iloc[-1] == pytest.approx(0.01 + 2.3)


def test_a_behind_merge_not_closing_at_the_crossing_does_not_relax():
    n = 300
    t = np.arange(n) * STEP_S
    out = outcome(trace(t, lane_change(n, 50, 1), 190 + 15 * t, 15.0, 200 + 27.8 * t, 27.8))
    assert out["ttc_at_crossing_s"] == math.inf and out["ttc_2s_after_crossing_s"] == math.inf
    assert out["relaxed_after_crossing"] is False


def test_time_headway_grows_after_a_behind_merge_that_never_closes():
    # the merging vehicle 15 m/s behind a 27.8 m/s through vehicle: no TTC relaxation (never
    # closing), but the follower's time headway grows, as the traffic-flow literature measures it
    n = 300
    t = np.arange(n) * STEP_S
    out = outcome(trace(t, lane_change(n, 50, 1), 190 + 15 * t, 15.0, 200 + 27.8 * t, 27.8))
    k = 50  # the first sample after the crossing (between k = 49 and 50)
    assert out["time_headway_at_crossing_s"] == pytest.approx((10 + 12.8 * t[k] - LENGTH_M) / 15.0)
    assert out["time_headway_2s_after_crossing_s"] == pytest.approx((10 + 12.8 * t[k + 100] - LENGTH_M) / 15.0)
    assert out["time_headway_grew_after_crossing"] is True and out["relaxed_after_crossing"] is False


def test_time_headway_shrinks_when_the_merging_vehicle_keeps_closing():
    n = 220
    t = np.arange(n) * STEP_S
    out = outcome(trace(t, lane_change(n, 100, 1), 190 + 21 * t, 21.0, 200 + 20 * t, 20.0))
    assert out["time_headway_2s_after_crossing_s"] < out["time_headway_at_crossing_s"]
    assert out["time_headway_grew_after_crossing"] is False


def test_a_run_that_ends_within_2_s_of_the_crossing():
    n = 150  # crossing at k = 99.5, the run ends 1 s later
    t = np.arange(n) * STEP_S
    out = outcome(trace(t, lane_change(n, 100, 1), 190 + 21 * t, 21.0, 200 + 20 * t, 20.0))
    assert math.isfinite(out["ttc_at_crossing_s"]) and math.isnan(out["ttc_2s_after_crossing_s"])
    assert out["relaxed_after_crossing"] is False  # relaxation not shown


def test_speeds_at_the_crossing_are_interpolated_and_an_ahead_merge_has_no_relaxation():
    # merge ahead and accelerating, the through vehicle 5 m/s faster and closing
    n = 200
    t = np.arange(n) * STEP_S
    vm = 20.0 + 0.5 * t
    x = np.maximum(3.5 - 0.1 * np.arange(n), 0.0)  # crosses 1.75 at k = 17.5
    tr = trace(t, x, integrate(vm, 230.0), vm, 200 + 25 * t, 25.0)
    out = outcome(tr)
    assert out["merged_first"] is True and out["relaxed_after_crossing"] is None
    assert out["merge_speed_at_crossing_mps"] == pytest.approx(20.0 + 0.5 * 17.5 * STEP_S)
    assert out["through_speed_at_crossing_mps"] == 25.0
    m = tr[tr["vehicle"] == "merge"].reset_index(drop=True)
    k2 = 18 + 100  # 2 s after the first sample after the crossing
    gap = m["y"][k2] - (200 + 25 * t[k2]) - LENGTH_M
    assert out["ttc_2s_after_crossing_s"] == pytest.approx(gap / (25.0 - m["speed"][k2]))
    series = ttc_series_after_crossing(tr)
    assert not series["merge_behind"].any() and series["ttc_s"].iloc[20] == out["ttc_2s_after_crossing_s"]


def test_no_crossing_gives_nulls_and_an_empty_series():
    n = 100
    t = np.arange(n) * STEP_S
    tr = trace(t, 3.5, 200 + 20 * t, 20.0, 180 + 25 * t, 25.0)
    out = outcome(tr)
    for key in ("ttc_2s_after_crossing_s", "merge_speed_at_crossing_mps", "through_speed_at_crossing_mps"):
        assert math.isnan(out[key]), key
    assert out["relaxed_after_crossing"] is None
    series = ttc_series_after_crossing(tr)
    assert series.empty and list(series.columns) == ["sample", "t_since_crossing_s", "merge_behind", "gap_m",
                                                     "closing_speed_mps", "ttc_s"]


def test_infinite_ttc_is_a_string_in_json_and_null_stays_null():
    row = {"ttc_2s_after_crossing_s": math.inf, "ttc_at_crossing_s": math.inf, "headway_at_crossing_m": math.nan}
    encoded = {k: json_value(k, v) for k, v in row.items()}
    assert encoded == {"ttc_2s_after_crossing_s": "inf", "ttc_at_crossing_s": None, "headway_at_crossing_m": None}
    assert json_value("ttc_2s_after_crossing_s", math.nan) is None
    back = from_json(json.loads(json.dumps(encoded, allow_nan=False)))
    assert back["ttc_2s_after_crossing_s"] == math.inf and back["ttc_at_crossing_s"] is None
    assert INFINITE_FIELDS == ("ttc_2s_after_crossing_s",)
