"""One run end to end (SPEC sections 1, 7, 8): cei_sumo.runs.simulation with keep-lane drivers in SUMO.

Keep-lane drivers (hold speed, pure pursuit on a lane centre, optionally a scripted lane change)
make a run take ~0.3 s, so the SUMO coupling, the trace, the outcome and the merge-frame
invariance are tested here independently of the CEI planner.

Scenario (the paper's default condition): gap 30 m, merging vehicle 30 km/h slower. The through
vehicle passes the merging vehicle after ~4 s (at merge y ~ 250 m); a lane change scripted from
y = 265 m therefore merges behind it, one from y = 175 m with equal speeds and a 40 m gap ahead.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cei_sumo.params import STEP_S
from cei_sumo.runs.simulation import RunConfig, run

pytestmark = pytest.mark.sumo

REPO = Path(__file__).resolve().parents[1]
ROTATED = str(REPO / "networks" / "merge-rotated" / "merge-rotated.net.xml")
LW = 3.5
BEHIND = dict(merge_controller="keep-lane", through_controller="keep-lane", scripted_lane_change_y_m=265.0)
AHEAD = dict(BEHIND, scripted_lane_change_y_m=175.0, gap_m=40.0, dv_kmh=0.0)
TRACE_COLUMNS = ["t", "vehicle", "x", "y", "heading", "speed", "accel", "steer", "lane"]
POSE_COLUMNS = ["x", "y", "heading", "speed", "sumo_x", "sumo_y"]


@pytest.fixture(scope="module")
def behind():
    return run(RunConfig(**BEHIND))


@pytest.fixture(scope="module")
def behind_rotated():
    return run(RunConfig(**BEHIND, network=ROTATED))


@pytest.fixture(scope="module")
def ahead():
    return run(RunConfig(**AHEAD))


def vehicle(trace: pd.DataFrame, role: str) -> pd.DataFrame:
    return trace[trace["vehicle"] == role].sort_values("t").reset_index(drop=True)


# -- a keep-lane run -------------------------------------------------------------------------------


def test_keep_lane_run_drives_to_the_end_of_the_road_with_sumo_on_the_model(behind):
    s, tr = behind.summary, behind.trace
    assert s["end_reason"] == "end_of_road" and not s["collision"] and s["sumo_collisions"] == 0
    assert list(tr.columns[: len(TRACE_COLUMNS)]) == TRACE_COLUMNS
    m, t = vehicle(tr, "merge"), vehicle(tr, "through")
    assert len(m) == len(t) == s["steps"]
    np.testing.assert_allclose(np.diff(m["t"]), STEP_S, atol=1e-9)
    np.testing.assert_array_equal(m["t"], t["t"])

    # Initial conditions (SPEC 7): merging centre 130 m before the merge-lane end, through
    # vehicle 30 m (bumper to bumper) behind at 27.8 m/s, merging 30 km/h slower.
    assert m["y"][0] == pytest.approx(170.0, abs=1e-6)
    assert m["y"][0] - t["y"][0] == pytest.approx(30.0 + 4.4, abs=1e-6)
    assert t["speed"][0] == pytest.approx(27.8) and m["speed"][0] == pytest.approx(27.8 - 30 / 3.6)
    assert abs(m["x"][0] - LW) <= 0.1 and abs(t["x"][0]) <= 0.1

    # The through vehicle (faster) reaches the end of the road (450 m) and stops the run; both
    # drove at constant speed the whole way (keep-lane: no throttle, no brake).
    assert t["y"].iloc[-1] >= 450.0 > t["y"].iloc[-2]
    assert s["duration_s"] == pytest.approx((450.0 - t["y"][0]) / 27.8, abs=STEP_S)
    for v in (m, t):
        np.testing.assert_allclose(v["speed"], v["speed"][0])
        step_m = np.hypot(np.diff(v["x"]), np.diff(v["y"]))
        np.testing.assert_allclose(step_m, v["speed"][0] * STEP_S, rtol=1e-6)
        assert (v["accel"] == 0).all()
        assert v["steer"].abs().max() <= math.radians(10) + 1e-12
    np.testing.assert_array_equal(tr["lane"], np.where(tr["x"] >= LW / 2, "merge", "through"))

    # SUMO is told where the vehicles are: its positions are the model's (< 1 cm) ...
    assert s["max_sumo_position_error_m"] < 0.01
    both = tr.dropna(subset=["sumo_x"])
    assert np.hypot(both["sumo_x"] - both["x"], both["sumo_y"] - both["y"]).max() < 0.01
    # ... for as long as SUMO holds them: a vehicle whose front passed the end of the road left.
    gone = tr[tr["sumo_x"].isna()]
    assert len(gone) > 0 and (gone["vehicle"] == "through").all()
    assert (gone["y"] + 2.2 >= 450.0 - 0.6).all()


def test_scripted_lane_change_behind_is_measured_consistently_with_the_trace(behind):
    check_crossing(behind, expect_ahead=False)
    s = behind.summary
    assert s["y_at_crossing_m"] > 265.0 and s["merged_before_end"]
    assert s["lane_change_aborts"] == 0
    assert s["through_speed_change_mps"] == 0.0


def test_scripted_lane_change_ahead_is_measured_consistently_with_the_trace(ahead):
    assert ahead.summary["end_reason"] == "end_of_road"
    check_crossing(ahead, expect_ahead=True)
    # Same speeds: the centre-to-centre headway is the initial gap + one length, less the few
    # cm of longitudinal progress the merging vehicle gives up to its lateral motion.
    assert 40.0 + 4.4 - 0.1 < ahead.summary["headway_at_crossing_m"] < 40.0 + 4.4


def check_crossing(result, expect_ahead: bool) -> None:
    s = result.summary
    m, t = vehicle(result.trace, "merge"), vehicle(result.trace, "through")
    assert s["merged"] is True and s["merged_first"] is expect_ahead
    assert math.isfinite(s["headway_at_crossing_m"])
    x = m["x"].to_numpy()
    k = np.flatnonzero((x[:-1] >= LW / 2) & (x[1:] < LW / 2))
    assert len(k) == 1  # one crossing of the marking into the through lane
    k = int(k[0])
    gap = (m["y"] - t["y"]).to_numpy()
    lo, hi = sorted(gap[k:k + 2])
    assert lo - 1e-9 <= s["headway_at_crossing_m"] <= hi + 1e-9
    assert m["t"][k] <= s["t_at_crossing_s"] <= m["t"][k + 1]
    w = (x[k] - LW / 2) / (x[k] - x[k + 1])
    assert s["headway_at_crossing_m"] == pytest.approx(gap[k] + w * (gap[k + 1] - gap[k]), abs=1e-9)
    assert (s["headway_at_crossing_m"] > 0) is expect_ahead
    assert x[-1] == pytest.approx(0.0, abs=0.1)  # ended up in the through lane


# -- invariance and reproducibility ----------------------------------------------------------------


def test_rotated_and_shifted_network_gives_the_same_merge_frame_run(behind, behind_rotated):
    a, b = behind.trace, behind_rotated.trace
    assert behind_rotated.summary["config"]["network"].endswith("merge-rotated.net.xml")
    assert len(a) == len(b)
    pd.testing.assert_series_equal(a["vehicle"], b["vehicle"])
    pd.testing.assert_series_equal(a["lane"], b["lane"])
    for col in POSE_COLUMNS:
        np.testing.assert_array_equal(a[col].isna(), b[col].isna())
        np.testing.assert_allclose(b[col], a[col], rtol=0, atol=1e-6, err_msg=col)
    for key in ("end_reason", "merged", "merged_first", "steps", "sumo_collisions"):
        assert behind.summary[key] == behind_rotated.summary[key]
    assert behind_rotated.summary["headway_at_crossing_m"] == pytest.approx(
        behind.summary["headway_at_crossing_m"], abs=1e-6)
    assert behind_rotated.summary["max_sumo_position_error_m"] < 0.01


def test_same_seed_gives_an_identical_trace(behind):
    again = run(RunConfig(**BEHIND))
    pd.testing.assert_frame_equal(again.trace, behind.trace)


def test_different_seed_gives_a_different_lateral_start():
    starts = {}
    for seed in (0, 1, 2):
        tr = run(RunConfig(**BEHIND, seed=seed, max_time_s=0.1)).trace
        first = tr[tr["t"] == 0].set_index("vehicle")
        starts[seed] = (first.loc["merge", "x"], first.loc["through", "x"])
        assert abs(starts[seed][0] - LW) <= 0.1 and abs(starts[seed][1]) <= 0.1
        # only the lateral start is random: the longitudinal one is the scenario's
        assert first.loc["merge", "y"] == pytest.approx(170.0, abs=1e-6)
    assert len({v for s in starts.values() for v in s}) == 6


# -- output files ----------------------------------------------------------------------------------


def strict_json(text: str):
    def reject(name):
        raise ValueError(f"non-JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def test_write_produces_parquet_and_strict_json(behind, tmp_path):
    out = tmp_path / "run"
    behind.write(out)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trace.parquet"]
    pd.testing.assert_frame_equal(pd.read_parquet(out / "trace.parquet"), behind.trace)
    summary = strict_json((out / "summary.json").read_text())
    assert summary["end_reason"] == "end_of_road"
    assert summary["headway_at_crossing_m"] == pytest.approx(behind.summary["headway_at_crossing_m"])
    assert summary["config"]["scripted_lane_change_y_m"] == 265.0
    # A behind-merge that never closes in has an infinite TTC: written as null, not Infinity.
    assert behind.summary["ttc_at_crossing_s"] == math.inf and summary["ttc_at_crossing_s"] is None


def test_write_of_a_run_without_merge_has_nulls_not_nan(tmp_path):
    result = run(RunConfig(merge_controller="keep-lane", through_controller="keep-lane", max_time_s=1.0))
    assert result.summary["end_reason"] == "max_time" and result.summary["merged"] is False
    assert math.isnan(result.summary["headway_at_crossing_m"])
    result.write(tmp_path)
    summary = strict_json((tmp_path / "summary.json").read_text())
    assert summary["merged"] is False and summary["headway_at_crossing_m"] is None
    assert summary["duration_s"] == pytest.approx(1.0)
    assert len(pd.read_parquet(tmp_path / "trace.parquet")) == 2 * (int(round(1.0 / STEP_S)) + 1)


# -- the relaxation fields (issue 14) --------------------------------------------------------------


def at_crossing(result, column: str, role: str) -> float:
    """``column`` of ``role`` interpolated to the crossing, from the trace (as check_crossing)."""
    m, v = vehicle(result.trace, "merge"), vehicle(result.trace, role)
    x = m["x"].to_numpy()
    k = int(np.flatnonzero((x[:-1] >= LW / 2) & (x[1:] < LW / 2))[-1])
    w = (x[k] - LW / 2) / (x[k] - x[k + 1])
    return float(v[column][k] + w * (v[column][k + 1] - v[column][k]))


def follower_ttc_from_trace(result, k: int) -> float:
    m, t = vehicle(result.trace, "merge"), vehicle(result.trace, "through")
    behind_m = m["y"][k] < t["y"][k]
    gap = abs(m["y"][k] - t["y"][k]) - 4.4
    closing = (m["speed"][k] - t["speed"][k]) if behind_m else (t["speed"][k] - m["speed"][k])
    return gap / closing if closing > 0 else math.inf


def test_behind_merge_speeds_at_the_crossing_and_no_relaxation_when_never_closing(behind, tmp_path):
    s = behind.summary
    assert s["merged_first"] is False
    assert s["merge_speed_at_crossing_mps"] == pytest.approx(at_crossing(behind, "speed", "merge"), abs=1e-12)
    assert s["through_speed_at_crossing_mps"] == pytest.approx(at_crossing(behind, "speed", "through"), abs=1e-12)
    assert s["merge_speed_at_crossing_mps"] < s["through_speed_at_crossing_mps"]  # 30 km/h slower: opening
    assert s["ttc_at_crossing_s"] == math.inf and s["ttc_2s_after_crossing_s"] == math.inf
    assert s["relaxed_after_crossing"] is False
    # summary.json: strict JSON, +inf 2 s later as "inf" (null means: no crossing)
    behind.write(tmp_path)
    written = strict_json((tmp_path / "summary.json").read_text())
    assert written["ttc_2s_after_crossing_s"] == "inf" and written["relaxed_after_crossing"] is False
    assert written["merge_speed_at_crossing_mps"] == pytest.approx(s["merge_speed_at_crossing_mps"])
    # the TTC series: 0.1 s apart from the first sample after the crossing, all opening
    series = behind.ttc
    assert len(series) == 51 and series["merge_behind"].all() and np.isinf(series["ttc_s"]).all()
    assert np.diff(series["t_since_crossing_s"]) == pytest.approx(0.1)


@pytest.fixture(scope="module")
def closing_ahead():
    # the merging vehicle 10 km/h slower changes lane 40 m ahead: the through vehicle closes in
    return run(RunConfig(**dict(AHEAD, dv_kmh=10.0)))


def test_finite_ttc_2s_after_the_crossing_matches_the_trace(closing_ahead):
    s, series = closing_ahead.summary, closing_ahead.ttc
    assert s["merged_first"] is True and s["relaxed_after_crossing"] is None  # relaxation: behind-merges only
    m = vehicle(closing_ahead.trace, "merge")
    x = m["x"].to_numpy()
    k = int(np.flatnonzero((x[:-1] >= LW / 2) & (x[1:] < LW / 2))[-1])
    later = k + 1 + int(round(2.0 / STEP_S))
    assert m["t"][later] - s["t_at_crossing_s"] == pytest.approx(2.0, abs=STEP_S)
    expected = follower_ttc_from_trace(closing_ahead, later)
    assert math.isfinite(expected) and s["ttc_2s_after_crossing_s"] == pytest.approx(expected, rel=1e-12)
    assert series["ttc_s"].iloc[20] == pytest.approx(expected, rel=1e-12)
    assert series["ttc_s"].iloc[0] == pytest.approx(follower_ttc_from_trace(closing_ahead, k + 1), rel=1e-12)
    assert not series["merge_behind"].any()
    assert s["merge_speed_at_crossing_mps"] == pytest.approx(27.8 - 10 / 3.6, abs=0.05)
