"""Safety at a high CEI share (issue 13, part 2): the mechanisms found at 100 % CEI ramp traffic,
each pinned by a test. Real SUMO, netconvert-built motorways (:mod:`motorways`).

**Who fills the perception slots.** A merging vehicle faster than a dense, slower through lane
plans to cross tens of metres ahead of where it is. The through-lane vehicles nearest to it *now*
are the ones it passes; the two that bound the gap its plan cuts into were not perceived until it
was beside them, and it cut in 0.4-1.9 m behind a leader and rear-ended it (5 of the 6 CEI
collisions of the committed share-1.0 study run). The leader and follower slots now bound the gap
at the point where the plan reaches the through lane (:func:`cei_sumo.perception.select_others`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cei_sumo.params import VehicleParams
from cei_sumo.perception import plan_meets_through_lane, select_others
from cei_sumo.model.risk import lateral_reach_m
from motorways import VTYPES, build_motorway, run_loop

pytestmark = pytest.mark.sumo

LW = 3.5
ALONG = math.pi / 2


def _platoon(speed_mps: float, spacing_m: float, y_first: float, n: int) -> dict:
    return {f"p{i}": np.array([0.0, y_first - i * spacing_m, ALONG, speed_mps, 0.0, 4.4]) for i in range(n)}


def test_the_slots_bound_the_gap_the_plan_cuts_into_not_the_vehicles_passed_now():
    # a merger at 26 m/s beside a platoon at 14 m/s, 22.4 m apart; its plan reaches the through
    # lane 3 s from now, 78 m ahead, where p0 ... p5 will have moved on by 42 m
    own = np.array([LW, 100.0, ALONG, 26.0])
    others = _platoon(14.0, 22.4, 200.0, 8)  # p0 at 200, p1 at 177.6, ... p4 at 110.4, p5 at 88
    t = np.arange(0.0, 7.0, 0.02)
    plan = np.column_stack([np.where(t < 3.0, LW, 0.0), 100.0 + 26.0 * t])
    meets = plan_meets_through_lane(plan, 0.02, lateral_reach_m(LW, VehicleParams()))
    assert meets[0] == pytest.approx(3.0, abs=0.03) and meets[1] == pytest.approx(178.0, abs=0.6)
    # at t = 3 s: p0 at 242, p1 at 219.6, p2 at 197.2, p3 at 174.8: the gap p2 / p3 around y = 178
    assert select_others("me", own, others, LW, 3, 120.0, meets_through_lane=meets)[:2] == ["p2", "p3"]
    # without the plan (or before one): the vehicles nearest now (p4 ahead at 110.4, p5 behind at 88)
    assert select_others("me", own, others, LW, 3, 120.0)[:2] == ["p4", "p5"]
    # a plan that stays in the merge lane: as without one
    assert plan_meets_through_lane(np.column_stack([np.full(10, LW), np.arange(10.0)]), 0.02, 3.15) is None


@pytest.mark.slow
def test_mergers_faster_than_a_dense_platoon_do_not_cut_in_behind_a_leader(tmp_path):
    # three CEI vehicles from the ramp at 22 m/s onto a 300 m acceleration lane beside a platoon at
    # 14 m/s, 1.6 s apart (sigma 0: it drives as the model believes). With the slots chosen by the
    # vehicles nearest now, the first crossed 0.87 m behind its leader and the second rear-ended
    # its leader (CEI collision, 28 SUMO collision reports).
    net = build_motorway(tmp_path, lanes=1, ramp_length_m=300.0)
    veh = [(i * 1.6, f'<vehicle id="slow.{i}" type="slow" route="main" depart="{i * 1.6:.2f}" departSpeed="max"/>')
           for i in range(75)]
    veh += [(t, f'<vehicle id="m{j}" type="cei" route="ramp" depart="{t:.2f}" departSpeed="max"/>')
            for j, t in enumerate((60.0, 64.0, 70.0))]
    routes = tmp_path / "r.rou.xml"
    routes.write_text("<routes>\n" + VTYPES + '  <vType id="slow" length="4.4" width="1.8" sigma="0" maxSpeed="14"/>\n'
                      '  <route id="main" edges="up s1-AddedOnRampEdge s1"/>\n'
                      '  <route id="ramp" edges="ramp1 s1-AddedOnRampEdge s1"/>\n'
                      + "\n".join("  " + v for _, v in sorted(veh)) + "\n</routes>\n")
    cei, facts = run_loop(net, routes, end_s=100.0)
    assert sorted(cei.records) == ["m0", "m1", "m2"]
    assert facts["sumo_collisions"] == [] and facts["teleports"] == 0
    for rec in cei.merge_records:
        assert rec.collision_with == ""
        if rec.crossing_y_m == rec.crossing_y_m:  # crossed: a gap a human would take
            assert rec.leader_gap_m > 2.0 and rec.follower_gap_m > 2.0
    assert any(rec.crossing_y_m == rec.crossing_y_m for rec in cei.merge_records)
