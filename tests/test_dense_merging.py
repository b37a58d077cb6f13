"""CEI mergers on netconvert's default ~94 m acceleration lane in dense traffic merge on their own
(issue 36, deliverable 1): a 3-lane motorway built with ``netconvert --ramps.guess``, ~4500 veh/h
on the motorway and 600 veh/h on the ramp, every ramp vehicle CEI, in a user's own libsumo loop.

With the paper's drivers alone (``behaviour="paper"``) 17 of 47 mergers stalled in 300 s on such a
road; with the traffic behaviours (:class:`~cei_sumo.params.TrafficBehaviourParams`: yielding
through drivers, waiting mergers that look for a gap and grow impatient, the default) none may
stall and none may collide. Before the waiting merger compared every guess and raised only the
thresholds of plans that leave the lane, 7 of 18 finished mergers stalled in the 150 s case, with
2 CEI collisions between queued mergers.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from motorways import VTYPES, build_motorway, run_loop

pytestmark = pytest.mark.sumo


def dense_flows(path: Path, end_s: float, main_veh_per_h: float = 4500.0, ramp_veh_per_h: float = 600.0) -> Path:
    """Random departures (SUMO's ``probability`` flows): the motorway flow in two flows on random
    lanes, every ramp vehicle of vType ``cei``."""
    p = main_veh_per_h / 3600 / 2
    flows = [f'  <flow id="main{k}" type="car" from="up" to="s1" begin="0" end="{end_s}" probability="{p}" '
             'departLane="random" departSpeed="max"/>' for k in range(2)]
    flows.append(f'  <flow id="ramp" type="cei" from="ramp1" to="s1" begin="0" end="{end_s}" '
                 f'probability="{ramp_veh_per_h / 3600}" departSpeed="max"/>')
    path.write_text("<routes>\n" + VTYPES + "\n".join(flows) + "\n</routes>\n")
    return path


def _check(cei, facts, min_merged: int) -> dict:
    merging = [r for r in cei.merge_records if r.role == "merge"]
    finished = [r for r in merging if r.hand_back_reason not in ("detach", "")]
    assert cei.areas[0].merge_lane_length_m == pytest.approx(94.2, abs=1.0)  # netconvert's default
    assert not [r.vehicle_id for r in merging if r.hand_back_reason == "stalled"]
    assert not [(r.vehicle_id, r.collision_with) for r in cei.merge_records if r.collision_with]
    assert facts["sumo_collisions"] == [] and facts["teleports"] == 0
    assert len(finished) >= min_merged and all(r.hand_back_reason == "merged" for r in finished)
    assert all(r.crossing_y_m < 94.2 for r in finished)  # merged by the model, inside the lane
    return {"merged": len(finished), "yields": sum(r.yields for r in merging),
            "waited": max((r.waited_s for r in merging), default=0.0)}


def test_dense_motorway_short_acceleration_lane_every_ramp_vehicle_cei(tmp_path: Path) -> None:
    net = build_motorway(tmp_path, lanes=3)
    cei, facts = run_loop(net, dense_flows(tmp_path / "d.rou.xml", 40.0), 40.0, seed=1)
    _check(cei, facts, min_merged=3)


@pytest.mark.slow
def test_dense_motorway_mergers_that_wait_merge_on_their_own(tmp_path: Path) -> None:
    """Long enough for queues on the ramp: mergers wait at the lane end, through drivers yield."""
    net = build_motorway(tmp_path, lanes=3)
    cei, facts = run_loop(net, dense_flows(tmp_path / "d.rou.xml", 150.0), 150.0, seed=1)
    seen = _check(cei, facts, min_merged=20)
    assert seen["yields"] >= 1 and seen["waited"] > 1.0  # the waiting case was exercised
