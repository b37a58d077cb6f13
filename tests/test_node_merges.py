"""Merge areas that are not an acceleration lane on the right (SPEC section 10), on networks built
by netconvert from plain XML the way users build them (:mod:`node_networks`): a ramp joining a
3-lane motorway at a zipper node on the right and on the left (its leftmost lane), an
acceleration lane on the left of a ``--lefthand`` network, a 2-lane ramp whose two lanes end.

Pinned: the areas found (kind, side, lanes, lengths, widths; the inner ending lane is the merge
lane), the frame (world -> frame -> world within 1 mm, headings, ``x`` positive toward the merge
lane, a node area's joining lane seen at ``x = lw``), the candidates skipped with their reason,
the count of routes that pass no area, and one short real SUMO run per kind with CEI vehicles
merging through :class:`~cei_sumo.control.plugin.CEIPlugin`: no collision, no teleport.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import sumolib

from cei_sumo.sumo.areas import NODE_BAND_LANES, routes_without_area
from cei_sumo.sumo.bridge import pose_to_net, poses_to_merge
from cei_sumo.sumo.network import NetworkError, inspect_network, netconvert_binary, read_merge_areas
from motorways import run_loop
from node_networks import (build_lefthand, build_node_merge, build_split_acceleration_lane, build_two_lane_ramp,
                           write_routes)

BUILD = {"node": lambda d: build_node_merge(d, "right"), "node_left": lambda d: build_node_merge(d, "left"),
         "lefthand": build_lefthand, "two_lane_ramp": build_two_lane_ramp, "split": build_split_acceleration_lane}
ROUTES = {"node": "node", "node_left": "node", "lefthand": "lefthand", "two_lane_ramp": "two_lane_ramp",
          "split": "split"}


@pytest.fixture(scope="module")
def nets(tmp_path_factory) -> dict[str, Path]:
    return {name: build(tmp_path_factory.mktemp(name)) for name, build in BUILD.items()}


def _lane(net_file: Path, lane_id: str):
    return sumolib.net.readNet(str(net_file), withInternal=True).getLane(lane_id)


def _only(net_file: Path):
    found = inspect_network(net_file)
    assert len(found.areas) == 1, found
    return found, found.areas[0]


# -- the areas found ----------------------------------------------------------------------------


def test_node_merge_on_the_right(nets):
    found, a = _only(nets["node"])
    assert (a.kind, a.side, a.node_id, found.lefthand) == ("node", "right", "j", False)
    assert (a.merge_edge_id, a.merge_lane_id, a.through_lane_id, a.through_edge_id) == ("ramp", "ramp_0", "in_0", "in")
    assert a.merge_lane_ids == ("ramp_0",) and a.through_lane_ids == ("in_0",) and a.outer_lane_ids == ()
    assert a.lane_width_m == a.merge_lane_width_m == a.through_lane_width_m == pytest.approx(3.2)
    assert a.route_edges == ("in", "out") and "ramp" in a.ramp_edges
    # the road runs east (in_0's centre at a constant y): the merge lane starts where ramp_0's
    # centre is 2 lane widths (6.4 m) from it and ends where its zipper connection reaches out_0
    ramp = np.array(_lane(nets["node"], "ramp_0").getShape())
    road_y = np.array(_lane(nets["node"], "in_0").getShape())[:, 1]
    assert np.ptp(road_y) == 0.0
    gap = road_y[0] - ramp[:, 1]
    k = int(np.nonzero(gap > NODE_BAND_LANES * 3.2)[0][-1])
    band = NODE_BAND_LANES * 3.2
    x0 = ramp[k, 0] + (gap[k] - band) / (gap[k] - gap[k + 1]) * (ramp[k + 1, 0] - ramp[k, 0])
    x_end = np.array(_lane(nets["node"], ":j_0_0").getShape())[-1, 0]
    assert a.merge_lane_length_m == pytest.approx(x_end - x0, abs=0.05)
    assert found.skipped == ()


def test_node_merge_into_the_leftmost_lane(nets):
    found, a = _only(nets["node_left"])
    assert (a.kind, a.side, a.merge_lane_id, a.through_lane_id) == ("node", "left", "ramp_0", "in_2")
    assert (a.merge_lane_index, a.through_lane_index) == (0, 2)
    assert a.lane_width_m == pytest.approx(3.2) and a.merge_lane_length_m > 50.0


def test_acceleration_lane_on_the_left_of_a_lefthand_network(nets):
    found, a = _only(nets["lefthand"])
    assert found.lefthand
    edge = "out-AddedOnRampEdge"
    assert (a.kind, a.side, a.merge_edge_id, a.merge_lane_index, a.through_lane_index) == ("lane_end", "left", edge,
                                                                                          0, 1)
    assert a.merge_lane_length_m == pytest.approx(_lane(nets["lefthand"], f"{edge}_0").getLength(), abs=0.05)
    assert a.lane_width_m == pytest.approx(3.2)


def test_two_lane_ramp_merges_from_its_inner_ending_lane(nets):
    found, a = _only(nets["two_lane_ramp"])
    assert (a.kind, a.side, a.merge_edge_id) == ("lane_end", "right", "acc")
    assert (a.merge_lane_id, a.through_lane_id, a.outer_lane_ids) == ("acc_1", "acc_2", ("acc_0",))
    assert a.takes_over("acc", 1) and a.takes_over("acc", 2) and not a.takes_over("acc", 0)
    assert a.lane_role("acc", 0) == "outer" and a.lane_role("acc", 3) == ""
    assert a.arms_on("acc", 1) and not a.arms_on("acc", 0) and a.arms_on("ramp", 0)
    assert a.merge_lane_length_m == pytest.approx(_lane(nets["two_lane_ramp"], "acc_1").getLength(), abs=0.05)
    # the outer ending lane is two lane widths out, beyond the merge lane
    outer = np.array(_lane(nets["two_lane_ramp"], "acc_0").getShape())
    assert a.to_merge(outer)[:, 0] == pytest.approx(2 * 3.2, abs=0.01)


def test_acceleration_lane_split_across_a_node_is_one_merge_lane(nets):
    found, a = _only(nets["split"])
    assert (a.kind, a.side, a.merge_edge_id, a.merge_lane_id) == ("lane_end", "right", "acc2", "acc2_0")
    assert a.merge_lane_ids == ("acc1_0", "acc2_0") and a.through_lane_ids == ("acc1_1", "acc2_1")
    assert a.takes_over("acc1", 0) and a.takes_over("acc1", 1) and not a.takes_over("acc1", 2)
    assert a.arms_on("ramp", 0) and a.arms_on("acc1", 0) and not a.arms_on("acc1", 1)
    lengths = [_lane(nets["split"], lane).getLength() for lane in ("acc1_0", ":m_0_0", "acc2_0")]
    assert a.merge_lane_length_m == pytest.approx(sum(lengths), abs=0.2)


# -- the frame ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(BUILD))
def test_frame_round_trip_and_headings(nets, name):
    (a,) = read_merge_areas(nets[name])
    rng = np.random.default_rng(3)
    xy = np.column_stack([rng.uniform(-2.5 * a.lane_width_m, 1.4 * a.lane_width_m, 400),
                          rng.uniform(-100.0, a.road_length_m, 400)])
    assert np.abs(a.to_merge(a.to_net(xy)) - xy).max() < 1e-3
    theta = rng.uniform(math.pi / 2 - 0.3, math.pi / 2 + 0.3, 400)
    back = a.heading_to_merge(a.heading_to_net(theta, xy[:, 1], xy[:, 0]), xy[:, 1], xy[:, 0])
    assert np.abs(back - theta).max() < 1e-9
    # a vehicle pose through SUMO's front bumper and back
    for x, y, th in [(a.lane_width_m, 20.0, 1.5), (0.0, 40.0, 1.6), (1.6, 60.0, 1.55), (-3.2, 80.0, 1.57)]:
        front, th_net = pose_to_net(a, x, y, th, 4.4)
        assert poses_to_merge(a, [front], [th_net], [4.4])[0] == pytest.approx([x, y, th], abs=1e-3)
    # x is positive toward the merge lane, on either side: the merge lane's own points are at +lw
    pts = np.array(_lane(nets[name], a.merge_lane_id).getShape())
    on = a.to_merge(pts)
    inside = (on[:, 1] >= 0.0) & (on[:, 1] <= a.merge_lane_length_m)
    if a.kind == "lane_end":
        assert on[inside, 0] == pytest.approx(a.lane_width_m, abs=0.01)
    through = a.to_merge(np.array(_lane(nets[name], a.through_lane_id).getShape()))
    assert through[:, 0] == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("name", ["node", "node_left"])
def test_node_frame_sees_the_joining_lane_at_lane_width(nets, name):
    """The lateral scale: where the joining lane's centre is 1 to 2 lane widths from the through
    lane's, it is at ``x = lw`` in the frame and a vehicle following it has heading pi/2; a
    vehicle the model holds at ``x = lw`` is placed on that centre line."""
    (a,) = read_merge_areas(nets[name])
    lw = a.lane_width_m
    ramp = _lane(nets[name], a.merge_lane_id)
    pts = np.array(ramp.getShape())
    seg = np.linspace(pts[-2], pts[-1], 50)[1:-1]  # a straight segment converging on the road
    xy = a.to_merge(seg)
    real_gap = np.abs(a.to_merge(seg)[:, 0] * np.interp(xy[:, 1], a.warp_y_m, a.warp_scale))
    band = (xy[:, 1] > 0.0) & (real_gap >= lw) & (real_gap <= NODE_BAND_LANES * lw - 0.1)  # the table is 2 m apart
    assert band.sum() > 10
    assert xy[band, 0] == pytest.approx(lw, abs=0.01)
    d = pts[-1] - pts[-2]
    heading = a.heading_to_merge(np.full(band.sum(), math.atan2(d[1], d[0])), xy[band, 1], xy[band, 0])
    assert heading == pytest.approx(math.pi / 2, abs=2e-3)
    placed = a.to_net(np.column_stack([np.full(band.sum(), lw), xy[band, 1]]))
    assert np.abs(placed - seg[band]).max() < 0.01
    # never closer than the model believes: the scale is >= 1 and at most NODE_BAND_LANES
    assert min(a.warp_scale) == 1.0 and max(a.warp_scale) == NODE_BAND_LANES


# -- what is skipped, and why -------------------------------------------------------------------


def test_a_crossroad_is_skipped_as_an_intersection(tmp_path):
    (tmp_path / "x.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="j" x="300" y="0"/>'
                                        '<node id="s" x="300" y="-300"/><node id="e" x="600" y="0"/></nodes>')
    (tmp_path / "x.edg.xml").write_text(
        '<edges><edge id="main" from="a" to="j" numLanes="1" priority="2"/>'
        '<edge id="side" from="s" to="j" numLanes="1" priority="1"/>'
        '<edge id="out" from="j" to="e" numLanes="1" priority="2"/></edges>')
    subprocess.run([netconvert_binary(), "-n", "x.nod.xml", "-e", "x.edg.xml", "-o", "x.net.xml"], cwd=tmp_path,
                   check=True, capture_output=True)
    found = inspect_network(tmp_path / "x.net.xml")
    assert found.areas == ()
    assert [(s.kind, s.where) for s in found.skipped] == [("node", "main_0 + side_0 -> out_0")]
    assert "meet at 90 deg" in found.skipped[0].reason and "an intersection" in found.skipped[0].reason
    with pytest.raises(NetworkError, match="no merge lane found"):
        read_merge_areas(tmp_path / "x.net.xml")


def test_routes_without_area_are_counted(nets):
    areas = read_merge_areas(nets["node"])
    routes = [("in", "out"), ("ramp", "out"), ("out",), ("in",)]
    assert routes_without_area(areas, routes) == 1  # only the vehicle that starts after the node


def test_net_inspect_on_the_command_line(nets, tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "cei_sumo.cli", "net", "inspect", *args], capture_output=True,
                              text=True, timeout=120, cwd=tmp_path)

    proc = cli(str(nets["two_lane_ramp"]))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].endswith("1 merge area(s), 0 candidate(s) skipped")
    assert lines[1].startswith("area 1: lane_end, right side, on edge acc: merge lane acc_1 ")
    assert "outer ending lanes acc_0 stay SUMO's" in lines[1] and "lane width 3.20 m" in lines[1]
    proc = cli("--json", str(nets["node_left"]))
    assert proc.returncode == 0, proc.stderr
    facts = json.loads(proc.stdout)
    assert [(a["kind"], a["side"], a["merge_lane_id"], a["through_lane_id"]) for a in facts["areas"]] == [
        ("node", "left", "ramp_0", "in_2")]
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge")
    proc = cli(str(bad))
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and str(bad) in proc.stderr


# -- real SUMO runs -----------------------------------------------------------------------------

RAMP_VEHICLES = [("m0", "cei", 2.0), ("c0", "car", 6.0), ("m1", "cei", 9.0), ("m2", "cei", 15.0)]


@pytest.mark.sumo
@pytest.mark.parametrize("name", list(BUILD))
def test_cei_vehicles_merge_in_sumo(nets, name, tmp_path):
    routes = write_routes(tmp_path / "r.rou.xml", ROUTES[name], RAMP_VEHICLES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the vType's size differs from the paper's
        cei, facts = run_loop(nets[name], routes, end_s=60.0)
    (area,) = cei.areas
    assert facts["teleports"] == 0 and facts["sumo_collisions"] == []
    merges = {r.vehicle_id: r for r in cei.merge_records if r.role == "merge"}
    assert sorted(merges) == ["m0", "m1", "m2"]
    for rec in merges.values():
        assert rec.collision_with == "", rec
        assert rec.hand_back_reason == "merged", rec  # by the model: not stalled, not at the end
        assert 0.0 <= rec.take_over_y_m < 5.0, rec
        assert rec.crossing_y_m < area.merge_lane_length_m, rec
        assert abs(rec.jump_lateral_m) <= cei.hand_back_rule.lateral_tol_m + 0.02, rec
        if area.kind == "node":  # handed back past the node, on the through road
            assert rec.hand_back_y_m >= area.merge_lane_length_m, rec


@pytest.mark.sumo
def test_a_vehicle_merged_before_the_node_is_on_the_through_road_for_sumo(nets, tmp_path):
    """Through traffic CEI too, and a SUMO car ahead of a CEI merger on the ramp (c1 before m3):
    a merger the model moves into the through lane before the node is put on the through lane's
    edge (SUMO would otherwise place it off the network, unseen by its drivers and by
    ``getLeader``; measured: m3 then ran into c1 where the ramp joins)."""
    vehicles = RAMP_VEHICLES + [("c1", "car", 17.0), ("m3", "cei", 19.0)]
    routes = write_routes(tmp_path / "r.rou.xml", "node", vehicles, through_every_s=2.0)
    routes.write_text(routes.read_text().replace('type="car" route="main"', 'type="cei" route="main"'))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cei, facts = run_loop(nets["node_left"], routes, end_s=60.0)
    (area,) = cei.areas
    assert facts["teleports"] == 0 and facts["sumo_collisions"] == []
    assert all(rec.collision_with == "" for rec in cei.merge_records)
    merges = [r for r in cei.merge_records if r.role == "merge"]
    assert sorted(r.vehicle_id for r in merges) == ["m0", "m1", "m2", "m3"]
    assert all(r.hand_back_reason == "merged" for r in merges)
    assert any(r.role == "through" for r in cei.merge_records)
    early = {r.vehicle_id for r in merges if r.crossing_y_m < area.merge_lane_length_m - 10.0}
    assert early and early <= {vid for (vid, _), st in cei.bridge._onto_through.items() if st == ("done",)}
