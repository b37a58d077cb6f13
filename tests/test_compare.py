"""CEI against SUMO's own models (issue 6): same start, same channel, same measurement.

Every run here is a real SUMO simulation (libsumo) and, where a role is ``cei``, the real CEI
driver and solver. SUMO-only runs take ~0.2 s; runs with a CEI driver are cut to a few
simulated seconds, except the four whole mixed-pair runs (0.5-5 s each). The numbers asserted
for LC2013 / SL2015 are what SUMO 1.28.0 does (module docstring of :mod:`cei_sumo.control.baseline`);
the outcomes of mixed pairs are not pinned (they follow the CEI model, which still changes).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cei_sumo.runs.metrics import outcome
from cei_sumo.runs.scenario import ScenarioError, load_scenario
from cei_sumo.runs.simulation import RunConfig, run
from cei_sumo.control import baseline

pytestmark = pytest.mark.sumo

REPO = Path(__file__).resolve().parents[1]
STATE = ["x", "y", "heading", "speed"]
SUMO_PAIRS = [("sumo:LC2013", "sumo:LC2013"), ("sumo:SL2015", "sumo:SL2015")]
MIXED_PAIRS = [("cei", "sumo:LC2013"), ("sumo:LC2013", "cei"), ("cei", "sumo:SL2015"), ("sumo:SL2015", "cei")]


def rows(result, role: str) -> pd.DataFrame:
    return result.trace[result.trace["vehicle"] == role].reset_index(drop=True)


def first_rows(result) -> pd.DataFrame:
    return result.trace.groupby("vehicle").head(1).set_index("vehicle")[STATE]


# -- same initial state -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cei_start():
    """First trace rows of two CEI drivers (seeds 0 and 3, gap 20 m, dv 30 km/h), one step only."""
    return {seed: first_rows(run(RunConfig(gap_m=20.0, seed=seed, max_time_s=0.02))) for seed in (0, 3)}


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("merge, through", SUMO_PAIRS + MIXED_PAIRS[:2])
def test_sumo_vehicle_starts_where_the_cei_one_would(cei_start, seed, merge, through):
    """Position, lateral offset, heading and speed of the first trace row, to 1e-9."""
    result = run(RunConfig(gap_m=20.0, seed=seed, merge_controller=merge, through_controller=through,
                           max_time_s=0.02))
    got, want = first_rows(result), cei_start[seed]
    np.testing.assert_allclose(got.loc[["merge", "through"]].to_numpy(), want.loc[["merge", "through"]].to_numpy(),
                               rtol=0, atol=1e-9)
    assert abs(want.loc["merge", "x"] - 3.5) > 1e-3  # the lateral jitter is really there


# -- LC2013: one-step lane change, or a continuous one with --lanechange.duration ------------

def lateral_motion(result) -> tuple[np.ndarray, np.ndarray]:
    m = rows(result, "merge")
    return m["t"].to_numpy(), m["x"].to_numpy()


def test_lc2013_changes_lanes_within_one_step_by_default():
    result = run(RunConfig(merge_controller="sumo:LC2013", through_controller="sumo:LC2013"))
    assert result.summary["config"]["sumo_lanechange_duration_s"] == 0.0
    t, x = lateral_motion(result)
    jumps = np.flatnonzero(np.abs(np.diff(x)) > 1e-3)
    assert len(jumps) == 1  # one step: from the merge lane into the through lane
    assert x[jumps[0]] - x[jumps[0] + 1] == pytest.approx(3.5, abs=1e-6)
    assert ((x > 0.5) & (x < 3.0)).sum() == 0
    s = result.summary
    assert s["merged"] and s["merged_first"]
    assert t[jumps[0]] < s["t_at_crossing_s"] < t[jumps[0] + 1]  # interpolated within that step


def test_lc2013_with_lanechange_duration_moves_over_about_that_time():
    result = run(RunConfig(merge_controller="sumo:LC2013", through_controller="sumo:LC2013",
                           sumo_lanechange_duration_s=3.0))
    t, x = lateral_motion(result)
    moving = np.flatnonzero(np.abs(np.diff(x)) > 1e-3)
    duration = t[moving[-1] + 1] - t[moving[0]]
    assert 3.0 <= duration <= 3.6  # measured 3.44 s (maxSpeedLat = 1 m/s, SUMO's default)
    steps = np.abs(np.diff(x))
    assert np.sort(steps)[-2] < 0.05  # < 5 cm per 20 ms step, except one residual snap of ~11 cm
    assert steps.max() < 0.15  # when SUMO ends the manoeuvre (SUMO 1.28, seed 0: at t = 3.2 s)
    assert result.summary["merged_first"]


# -- what SUMO's models do on the paper's nine conditions ------------------------------------------

SL2015_AHEAD = {(30, 20), (40, 20), (40, 30)}
"""(gap m, dv km/h) where two SL2015 vehicles let the merger in ahead (SUMO 1.28); elsewhere it yields."""


@pytest.mark.parametrize("gap", [20, 30, 40])
def test_sl2015_yields_at_small_gaps_and_lc2013_cooperates(gap):
    for dv in (20, 30, 40):
        sl = run(RunConfig(gap_m=gap, dv_kmh=dv, merge_controller="sumo:SL2015",
                           through_controller="sumo:SL2015")).summary
        lc = run(RunConfig(gap_m=gap, dv_kmh=dv, merge_controller="sumo:LC2013",
                           through_controller="sumo:LC2013")).summary
        for s in (sl, lc):
            assert s["merged"] and not s["collision"] and s["lane_change_aborts"] == 0
        assert sl["merged_first"] is ((gap, dv) in SL2015_AHEAD), (gap, dv, sl["headway_at_crossing_m"])
        if not sl["merged_first"]:  # yields: slows down, merges behind near the end of the merge lane
            assert sl["through_speed_change_mps"] == 0.0
            assert sl["headway_at_crossing_m"] < -30 and sl["y_at_crossing_m"] > 285
        assert lc["merged_first"] and lc["through_speed_change_mps"] > 2.0  # LC2013: through brakes at once


# -- same channel and same measurement ------------------------------------------------------------

def memory_mean(values: np.ndarray, initial: float, n: int = 12) -> np.ndarray:
    padded = np.concatenate([np.full(n - 1, initial), values])
    return np.convolve(padded, np.ones(n) / n, mode="valid")


@pytest.mark.parametrize("through", ["cei", "sumo:LC2013", "sumo:SL2015"])
def test_cei_driver_observes_any_vehicle_through_the_same_channel(through):
    """The merging CEI driver's observation (minus its noise) is the 12-sample memory mean of
    the other vehicle's true speed and of its acceleration over the step that ended then —
    whether the other is a CEI vehicle or one read back from SUMO."""
    result = run(RunConfig(merge_controller="cei", through_controller=through, max_time_s=2.0, seed=1))
    m, t = rows(result, "merge"), rows(result, "through")
    speed = t["speed"].to_numpy()
    accel_ended = np.concatenate([[0.0], np.diff(speed) / 0.02])  # what getAcceleration reports
    # (the last row repeats the driver's previous diagnostics: no decision is taken at the end)
    observed_speed, observed_accel = (m[f"obs_{q}"] - m[f"noise_{q}"] for q in ("speed", "accel"))
    np.testing.assert_allclose(observed_speed[:-1], memory_mean(speed, speed[0])[:-1], atol=1e-9)
    np.testing.assert_allclose(observed_accel[:-1], memory_mean(accel_ended, 0.0)[:-1], atol=1e-9)
    assert result.summary["max_sumo_position_error_m"] < 1e-6  # the CEI vehicle is where SUMO has it


@pytest.mark.parametrize("merge, through", [("cei", "cei"), ("cei", "sumo:LC2013"), ("sumo:SL2015", "cei")])
def test_accel_column_is_the_acceleration_of_the_coming_step_for_every_controller(merge, through):
    result = run(RunConfig(merge_controller=merge, through_controller=through, max_time_s=2.0, seed=2))
    for role in ("merge", "through"):
        r = rows(result, role)
        np.testing.assert_allclose(r["accel"].to_numpy()[:-1], np.diff(r["speed"].to_numpy()) / 0.02, atol=1e-6,
                                   err_msg=role)
        assert np.isfinite(r["accel"]).all()


def test_sumo_rows_have_the_trace_schema_and_the_same_metrics():
    cei = run(RunConfig(max_time_s=0.1)).trace
    result = run(RunConfig(merge_controller="sumo:SL2015", through_controller="sumo:SL2015"))
    assert list(result.trace.columns) == list(cei.columns[: len(result.trace.columns)])
    assert np.allclose(np.diff(rows(result, "merge")["t"]), 0.02)  # 50 Hz
    s = result.summary
    again = outcome(result.trace)
    assert {k: s[k] for k in again} == again


@pytest.mark.parametrize("merge, through", MIXED_PAIRS)
def test_mixed_pairs_run_to_an_outcome(merge, through):
    """Whole runs (0.5-5 s each): a CEI driver and a SUMO vehicle, both directions."""
    result = run(RunConfig(merge_controller=merge, through_controller=through))
    s = result.summary
    assert s["end_reason"] == "end_of_road" and not s["collision"]
    assert s["merged"] and np.isfinite(s["headway_at_crossing_m"])
    assert s["max_sumo_position_error_m"] < 1e-6
    cei_role = "merge" if merge == "cei" else "through"
    assert rows(result, cei_role)["obs_speed"].notna().all()
    assert s[f"{cei_role}_replans"] >= 1


# -- vType overrides reach SUMO ----------------------------------------------------------------------

def test_vtype_from_a_scenario_file_reaches_sumo(tmp_path):
    """Scenario file -> RunConfig -> route file -> SUMO, read back with SUMO's getters."""
    from cei_sumo.params import VehicleParams
    from cei_sumo.runs.simulation import initial_states
    from cei_sumo.sumo.bridge import SumoBridge
    from cei_sumo.sumo.network import default_network, read_merge_network

    path = tmp_path / "s.toml"
    path.write_text('[through]\ncontroller = "sumo:SL2015"\n'
                    '[through.vtype]\nlcCooperative = 0.25\nlcAssertive = 1.5\ntau = 0.8\nminGap = 1.0\n')
    config = load_scenario(path).runs[0].config
    frame = read_merge_network(default_network())
    state = initial_states(config, frame, np.random.default_rng(0))["through"]
    vehicle = VehicleParams()
    routes = baseline.write_routes(tmp_path / "r.rou.xml", "r", frame.route_edges, [
        baseline.vtype_xml("bt", "SL2015", vehicle, 27.8, dict(config.through_vtype)),
        baseline.vehicle_xml("through", "bt", "r", state, frame, "SL2015", vehicle.length_m)])
    options = baseline.sumo_options(config.lane_change_models(), config.sumo_lanechange_duration_s,
                                    config.sumo_lateral_resolution_m)
    with SumoBridge(frame, extra_args=options, route_files=[str(routes)]) as bridge:
        bridge.step()
        vt, veh = bridge.api.vehicletype, bridge.api.vehicle
        assert (vt.getTau("bt"), vt.getMinGap("bt")) == (0.8, 1.0)
        assert (vt.getLength("bt"), vt.getWidth("bt"), vt.getAccel("bt"), vt.getDecel("bt")) == (4.4, 1.8, 1.5, 6.0)
        assert (vt.getImperfection("bt"), vt.getSpeedFactor("bt"), vt.getMaxSpeed("bt")) == (0.0, 1.0, 27.8)
        assert float(veh.getParameter("through", "laneChangeModel.lcCooperative")) == 0.25
        assert float(veh.getParameter("through", "laneChangeModel.lcAssertive")) == 1.5
        assert bridge.read("through").x_m == pytest.approx(state[0], abs=1e-9)


def test_unknown_vtype_attribute_in_a_scenario_is_one_line_naming_file_field_value(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[through]\ncontroller = "sumo:LC2013"\n[through.vtype]\nlcCooperatve = 0.5\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: through.vtype.lcCooperatve: unknown SUMO vType attribute")
    assert "lcCooperative" in message  # the suggestion
    path.write_text('[through]\ncontroller = "sumo:LC2013"\n[through.vtype]\ntau = -1\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml: through\.vtype\.tau: expected a number >= 0, got -1$"):
        load_scenario(path)


# -- the comparison scenario ---------------------------------------------------------------------------

def test_compare_scenario_is_the_nine_conditions_for_seven_pairs():
    sc = load_scenario(REPO / "scenarios" / "compare.toml")
    pairs = {(r.config.merge_controller, r.config.through_controller) for r in sc.runs}
    assert pairs == {("cei", "cei"), *SUMO_PAIRS, *MIXED_PAIRS}
    assert len(sc.runs) == 9 * 7 * 5
    conditions = {(r.config.gap_m, r.config.dv_kmh) for r in sc.runs}
    assert conditions == {(g, dv) for g in (20, 30, 40) for dv in (20, 30, 40)}
    # common random numbers: all pairs of one condition and repetition share the seed and thresholds
    by_run = {}
    for r in sc.runs:
        key = (r.config.gap_m, r.config.dv_kmh, r.repetition)
        by_run.setdefault(key, set()).add((r.config.seed, r.config.rho_merge, r.config.rho_through))
    assert all(len(v) == 1 for v in by_run.values())
    # ... and they are paper.toml's runs of the same condition and repetition
    paper = {(r.config.gap_m, r.config.dv_kmh, r.repetition): r.config.seed
             for r in load_scenario(REPO / "scenarios" / "paper.toml").runs if r.repetition < 5}
    assert {k: next(iter(v))[0] for k, v in by_run.items()} == paper
    assert sc.runs[5].run_id == "c01_gap20_dv20_pairLC2013-LC2013_r000"
    params = sc.runs[5].parameters()
    assert (params["merge_controller"], params["through_controller"]) == ("sumo:LC2013", "sumo:LC2013")


def test_a_sumo_pair_of_compare_starts_like_its_cei_pair():
    sc = load_scenario(REPO / "scenarios" / "compare.toml")
    cei, sl = sc.runs[0].config, sc.runs[10].config
    assert (sl.merge_controller, sl.seed) == ("sumo:SL2015", cei.seed)
    a = first_rows(run(replace(cei, max_time_s=0.02)))
    b = first_rows(run(replace(sl, max_time_s=0.02)))
    np.testing.assert_allclose(a.loc[["merge", "through"]].to_numpy(), b.loc[["merge", "through"]].to_numpy(),
                               atol=1e-9)


def test_batch_summary_has_the_controllers_of_every_run(tmp_path):
    from cei_sumo.runs.batch import run_batch

    path = tmp_path / "pairs.toml"
    path.write_text('seed = 1\nmax_time_s = 15.0\n[grid]\n"through.gap_m" = [20]\n'
                    'pair = ["sumo:LC2013/sumo:LC2013", "sumo:SL2015/sumo:SL2015", "sumo:SL2015/keep-lane",'
                    ' "keep-lane/sumo:LC2013"]\n[merge]\nlane_change_at_y_m = 230\n')
    sc = load_scenario(path)
    report = run_batch(sc, tmp_path / "out", workers=1, progress=False)
    assert report.failed == 0
    s = pd.read_parquet(tmp_path / "out" / "summary.parquet")
    assert list(zip(s["merge_controller"], s["through_controller"])) == [
        ("sumo:LC2013", "sumo:LC2013"), ("sumo:SL2015", "sumo:SL2015"), ("sumo:SL2015", "keep-lane"),
        ("keep-lane", "sumo:LC2013")]
    assert list(s["grid.pair"]) == [r.config.merge_controller + "/" + r.config.through_controller for r in sc.runs]
    assert s["seed"].nunique() == 1 and s["merged"].all()
