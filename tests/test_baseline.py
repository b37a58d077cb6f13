"""SUMO baselines (cei_sumo.control.baseline + simulation.run): LC2013 / SL2015 vehicles.

Each run drives a real SUMO simulation (libsumo) of the paper's default condition (gap 30 m,
dv 30 km/h); a SUMO-driven pair takes ~0.1-0.4 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from cei_sumo.runs.simulation import RunConfig, run
from cei_sumo.control import baseline

pytestmark = pytest.mark.sumo

TRACE_COLUMNS = {"t", "vehicle", "x", "y", "heading", "speed", "accel", "steer", "lane", "sumo_lane"}


def _merge_rows(result):
    return result.trace[result.trace["vehicle"] == "merge"].reset_index(drop=True)


@pytest.mark.parametrize("controller", ["sumo:LC2013", "sumo:SL2015"])
def test_sumo_pair_finishes_and_merges(controller):
    result = run(RunConfig(merge_controller=controller, through_controller=controller, seed=3,
                           sumo_lanechange_duration_s=3.0))  # LC2013: a continuous lane change
    s = result.summary
    assert TRACE_COLUMNS <= set(result.trace.columns)
    assert s["end_reason"] == "end_of_road"
    assert not s["collision"]
    assert s["merged"] and s["lane_change_aborts"] == 0
    assert s["merged_before_end"]
    m = _merge_rows(result)
    assert abs(m["x"].iloc[-1]) < 0.5 and m["lane"].iloc[-1] == "through"  # ends in the through lane
    assert m["steer"].isna().all() and m["u_accel"].isna().all()
    assert np.isfinite(m["accel"]).all()
    # initial state as configured: centre 130 m before the end of the merge lane, 30 km/h slower
    assert m["y"].iloc[0] == pytest.approx(170.0, abs=1e-6)
    assert m["speed"].iloc[0] == pytest.approx(27.8 - 30 / 3.6, abs=1e-6)
    # the lateral motion takes several steps (LC2013 with --lanechange.duration, SL2015 sublanes)
    between = ((m["x"] > 0.05) & (m["x"] < 3.45)).sum()
    assert between > 20


def test_lc2013_default_through_vehicle_cooperates_and_merger_goes_first():
    """What SUMO 1.28 does on the default condition (documented in baseline's docstring)."""
    s = run(RunConfig(merge_controller="sumo:LC2013", through_controller="sumo:LC2013")).summary
    assert s["merged_first"] is True
    assert s["through_speed_change_mps"] > 3.0


@pytest.mark.parametrize("controller", ["sumo:LC2013", "sumo:SL2015"])
def test_lateral_jitter_becomes_depart_pos_lat(controller):
    result = run(RunConfig(merge_controller=controller, through_controller=controller, seed=3))
    first = result.trace.groupby("vehicle").head(1).set_index("vehicle")
    assert 0 < abs(first.loc["merge", "x"] - 3.5) <= 0.1
    assert 0 < abs(first.loc["through", "x"]) <= 0.1


def test_vtype_override_reaches_sumo():
    """An uncooperative LC2013 through vehicle keeps its speed; the merger has to go behind."""
    s = run(RunConfig(merge_controller="sumo:LC2013", through_controller="sumo:LC2013",
                      through_vtype=(("lcCooperative", 0.0),))).summary
    assert s["through_speed_change_mps"] == pytest.approx(0.0, abs=1e-9)
    assert s["merged_first"] is False


@pytest.mark.parametrize("through", ["sumo:LC2013", "sumo:SL2015"])
def test_mixed_pair_model_merger_and_sumo_through_vehicle(through):
    """A model-driven merger (keep-lane with a scripted change) among SUMO's car following."""
    result = run(RunConfig(merge_controller="keep-lane", through_controller=through,
                           scripted_lane_change_y_m=200.0))
    s = result.summary
    assert s["max_sumo_position_error_m"] < 1e-6
    assert s["merged"] and not s["collision"]
    t = result.trace[result.trace["vehicle"] == "through"]
    assert t["steer"].isna().all()
    m = _merge_rows(result)
    assert np.isfinite(m["steer"]).all()


def test_sumo_merger_with_model_through_vehicle():
    s = run(RunConfig(merge_controller="sumo:LC2013", through_controller="keep-lane")).summary
    assert s["end_reason"] == "end_of_road" and not s["collision"]


def test_lc2013_and_sl2015_cannot_share_a_run():
    config = RunConfig(merge_controller="sumo:LC2013", through_controller="sumo:SL2015")
    with pytest.raises(ValueError, match="cannot share one run"):
        config.validate()


@pytest.mark.parametrize(
    "values, message",
    [
        ({"lcCooperativ": 1.0}, r"merge\.vtype\.lcCooperativ: unknown SUMO vType attribute"),
        ({"length": 5.0}, r"merge\.vtype\.length: cannot be overridden"),
        ({"laneChangeModel": "DK2008"}, r"cannot be overridden"),
        ({"tau": -1.0}, r"merge\.vtype\.tau: expected a number >= 0, got -1\.0"),
        ({"accel": 0}, r"expected a number > 0"),
        ({"lcCooperative": "high"}, r"expected a number, got 'high'"),
        ({"sigma": float("nan")}, r"expected a finite number"),
    ],
)
def test_validate_vtype_rejects(values, message):
    with pytest.raises(ValueError, match=message):
        baseline.validate_vtype(values, "merge.vtype")


def test_validate_vtype_accepts_sumo_attributes():
    values = {"lcCooperative": 0.5, "lcStrategic": 2, "lcAssertive": 1.3, "tau": 0.8, "sigma": 0.0,
              "minGap": 1.0, "color": "red"}
    assert baseline.validate_vtype(values, "through.vtype") == values
    assert "lcCooperative" in baseline.vtype_attributes()


def test_vtype_xml_has_the_paper_geometry_and_overrides():
    from cei_sumo.params import VehicleParams

    xml = baseline.vtype_xml("t", "LC2013", VehicleParams(), 27.8, {"lcCooperative": 0.25})
    for attr in ('laneChangeModel="LC2013"', 'length="4.4"', 'width="1.8"', 'accel="1.5"', 'decel="6.0"',
                 'sigma="0.0"', 'speedFactor="1.0"', 'maxSpeed="27.8"', 'lcCooperative="0.25"'):
        assert attr in xml


def test_sumo_options():
    assert baseline.sumo_options({"LC2013"}) == []  # SUMO's default: a lane change within one step
    assert baseline.sumo_options({"LC2013"}, lanechange_duration_s=3) == ["--lanechange.duration", "3.0"]
    assert baseline.sumo_options({"SL2015"}) == ["--lateral-resolution", "0.8"]
    assert baseline.sumo_options(set()) == []
    assert baseline.LANECHANGE_DURATION_S == 0.0
