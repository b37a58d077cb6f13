"""CEI merging on motorways built the way SUMO users build them (netconvert defaults: internal
links, 3.2 m lanes; ``--ramps.guess`` acceleration lanes of ~94 m), in a user's own libsumo loop
with ``CEIPlugin(vtypes=["cei"])`` among SUMO traffic with random (Poisson-like) departures.

On every network: each CEI vehicle that reaches an acceleration lane is taken over there, merges
before the lane ends and is handed back; no overlap by our check, none by SUMO's
(``--collision.mingap-factor 0``), no teleport. (Speed is a benchmark, not a test: the CPU time
of each run is in ``facts["cpu_s"]``; a CPU-time assertion here failed under load, 111.5 s for
70 s simulated with other jobs on the 2 cores.)
"""

from __future__ import annotations

from pathlib import Path

import pytest

from motorways import build_motorway, run_loop, write_flows

pytestmark = pytest.mark.sumo

CASES = {
    "2-lane": dict(lanes=2),
    "3-lane": dict(lanes=3),
    "2-lane, 1 km curve": dict(lanes=2, radius_m=1000.0),
    "2-lane, two ramps": dict(lanes=2, ramps=2),
}


def check(cei, facts, ramps: int) -> None:
    areas = {a.merge_edge_id: a for a in cei.areas}
    assert len(areas) == ramps
    assert facts["teleports"] == 0
    assert facts["sumo_collisions"] == []
    merges = [r for r in cei.merge_records if r.role == "merge"]
    assert merges, "no CEI vehicle merged"
    for rec in cei.merge_records:
        assert rec.collision_with == "", rec
    for rec in merges:
        area = areas[rec.area]
        assert 0.0 <= rec.take_over_y_m < 5.0, rec  # taken over as it enters the acceleration lane
        if rec.hand_back_reason == "detach":  # still merging when the loop ended
            continue
        assert rec.crossing_y_m < area.merge_lane_length_m - 2.2, rec  # front still on the lane
        assert rec.hand_back_reason == "merged", rec
    # every CEI vehicle was taken over on its ramp, or is still upstream of the acceleration lane
    ramp_ids = {vid for vid in facts["cei_departed"] if vid.startswith("ramp")}
    taken = {r.vehicle_id for r in merges}
    assert ramp_ids - taken <= facts["upstream_at_end"], (ramp_ids - taken, facts["upstream_at_end"])


@pytest.mark.parametrize("case", list(CASES))
def test_cei_vehicles_merge_on_netconvert_motorways(tmp_path: Path, case: str) -> None:
    kw = CASES[case]
    net = build_motorway(tmp_path, **kw)
    routes = write_flows(tmp_path / "flows.rou.xml", kw.get("ramps", 1), end_s=60.0, through_p=0.3, ramp_p=0.12)
    cei, facts = run_loop(net, routes, end_s=70.0, seed=7)
    check(cei, facts, kw.get("ramps", 1))
    if kw.get("ramps", 1) == 2:  # a ramp-1 CEI vehicle meets ramp 2 as a through-lane vehicle
        second = [r for r in cei.merge_records if r.area == cei.areas[1].merge_edge_id and r.role == "through"]
        assert second and all(r.vehicle_id.startswith("ramp1") for r in second)
        assert all(r.hand_back_reason in ("merged", "end_of_road", "detach") for r in second)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_longer_runs_with_more_traffic(tmp_path: Path, case: str, seed: int) -> None:
    kw = CASES[case]
    net = build_motorway(tmp_path, **kw)
    routes = write_flows(tmp_path / "flows.rou.xml", kw.get("ramps", 1), end_s=280.0, through_p=0.4, ramp_p=0.15)
    cei, facts = run_loop(net, routes, end_s=300.0, seed=seed)
    check(cei, facts, kw.get("ramps", 1))
