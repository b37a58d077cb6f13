"""The curvilinear merge frame (cei_sumo.sumo.frame, SPEC section 10) on networks built with
netconvert from plain XML: round trips, SUMO's lane centre at x = 0, continuous headings, and the
straight road's affine frame reproduced by the curvilinear code within 1e-9 m."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cei_sumo.sumo.frame import MergeFrame
from cei_sumo.sumo.network import read_merge_areas, read_merge_network

from motorways import build_motorway


@pytest.fixture(scope="module")
def curved(tmp_path_factory) -> MergeFrame:
    net = build_motorway(tmp_path_factory.mktemp("curve"), lanes=2, radius_m=1000.0, ramp_length_m=200.0)
    return read_merge_network(net)


def test_curve_is_read_with_the_network_lane_width_and_radius(curved: MergeFrame) -> None:
    assert not curved.straight
    assert curved.lane_width_m == pytest.approx(3.2, abs=1e-9)  # netconvert's default lane width
    assert 900.0 < curved.min_radius_m < 1100.0  # the 1 km arc, measured over 50 m
    assert curved.merge_lane_length_m == pytest.approx(195.0, abs=1.0)


def test_round_trip_world_frame_world_within_1_mm(curved: MergeFrame) -> None:
    rng = np.random.default_rng(3)
    xy = np.stack([rng.uniform(-8.0, 8.0, 400), rng.uniform(-200.0, curved.road_length_m + 100.0, 400)], axis=-1)
    world = curved.to_net(xy)
    np.testing.assert_allclose(curved.to_merge(world), xy, atol=1e-3)
    np.testing.assert_allclose(curved.to_net(curved.to_merge(world)), world, atol=1e-3)
    theta = rng.uniform(1.0, 2.0, 400)
    back = curved.heading_to_merge(curved.heading_to_net(theta, xy[:, 1]), xy[:, 1])
    np.testing.assert_allclose(back, theta, atol=1e-12)


def test_lane_centres_map_to_their_frame_lines(curved: MergeFrame) -> None:
    import sumolib

    net = sumolib.net.readNet(curved.net_file, withInternal=True)
    through = curved.to_merge(np.array(net.getLane(curved.through_lane_id).getShape()))
    merge = curved.to_merge(np.array(net.getLane(curved.merge_lane_id).getShape()))
    after = curved.to_merge(np.array(net.getLane("s1_0").getShape()))  # the through lane on the curve
    assert np.abs(through[:, 0]).max() < 1e-6 and np.abs(after[:, 0]).max() < 1e-6
    assert np.abs(merge[:, 0] - 3.2).max() < 0.02
    assert merge[0, 1] == pytest.approx(0.0, abs=1e-6)


def test_headings_are_continuous_across_shape_points(curved: MergeFrame) -> None:
    y = np.arange(-50.0, curved.road_length_m, 0.05)
    road = np.unwrap(curved.tangent_angle_net_rad(y))
    jumps = np.abs(np.diff(road))
    # a 1 km curve turns 5e-5 rad in 5 cm; the polyline itself turns 1 degree (0.017 rad) at a point
    assert jumps.max() < 2e-4, jumps.max()
    assert road[-1] - road[0] > math.radians(15)  # it does turn
    # a vehicle driving along the road (theta = pi/2 in the frame) has a continuous network heading
    net_heading = np.unwrap(curved.heading_to_net(np.full_like(y, math.pi / 2), y))
    assert np.abs(np.diff(net_heading)).max() < 2e-4


@pytest.mark.parametrize("angle_deg", [0.0, 37.0])
def test_curvilinear_code_reproduces_the_affine_frame_on_a_straight_road(angle_deg: float) -> None:
    th = math.radians(angle_deg)
    along, origin = np.array([math.cos(th), math.sin(th)]), np.array([1234.5, -678.9])
    lateral = (along[1], -along[0])
    affine = MergeFrame("x", tuple(origin), tuple(along), lateral, 3.5, 300.0, 450.0, "m", "m_0", "m_1", ("m",))
    s = np.array([0.0, 40.0, 120.0, 300.0, 301.0, 450.0, 700.0])  # several collinear points: the curve code
    pts = tuple(map(tuple, origin + (s - 40.0)[:, None] * along))
    curve = MergeFrame("x", tuple(origin), tuple(along), lateral, 3.5, 300.0, 450.0, "m", "m_0", "m_1", ("m",),
                       reference_net=pts, origin_s_m=40.0)
    assert affine.straight and not curve.straight
    rng = np.random.default_rng(0)
    xy = np.stack([rng.uniform(-7.0, 7.0, 200), rng.uniform(-30.0, 640.0, 200)], axis=-1)
    np.testing.assert_allclose(curve.to_net(xy), affine.to_net(xy), rtol=0, atol=1e-9)
    world = affine.to_net(xy)
    np.testing.assert_allclose(curve.to_merge(world), affine.to_merge(world), rtol=0, atol=1e-9)
    theta = rng.uniform(-math.pi, math.pi, 200)
    np.testing.assert_allclose(curve.heading_to_net(theta, xy[:, 1]), affine.heading_to_net(theta), atol=1e-12)


def test_a_vehicle_held_at_x0_stays_on_sumos_lane_centre_along_the_curve(curved: MergeFrame) -> None:
    from cei_sumo.params import VehicleParams
    from cei_sumo.sumo.bridge import SumoBridge

    veh = VehicleParams()
    offsets, lanes = [], set()
    with SumoBridge(curved) as bridge:
        state = np.array([0.0, 5.0, math.pi / 2, 25.0])
        bridge.add_controlled("v", state, veh)
        while state[1] < curved.road_length_m - 20.0:
            bridge.step()
            if "v" in bridge.vehicle_ids() and bridge.time_s > 0.05:
                offsets.append(bridge.api.vehicle.getLateralLanePosition("v"))
                lanes.add(bridge.api.vehicle.getLaneID("v"))
            state = state + np.array([0.0, 25.0 * bridge.step_s, 0.0, 0.0])
            bridge.place("v", state)
    assert len(offsets) > 500 and {"s1_0", curved.through_lane_id} <= lanes  # the whole curve, internal lane too
    assert np.abs(offsets).max() < 0.01, np.abs(offsets).max()


def test_two_ramp_corridor_gives_two_areas_ending_at_the_next(tmp_path: Path) -> None:
    areas = read_merge_areas(build_motorway(tmp_path, lanes=3, ramps=2))
    assert [a.merge_edge_id for a in areas] == ["s1-AddedOnRampEdge", "s2-AddedOnRampEdge"]
    first, second = areas
    start2 = first.to_merge(second.origin_net)
    assert first.road_length_m == pytest.approx(start2[1], abs=1e-6) and abs(start2[0]) < 1e-6
    assert "s2-AddedOnRampEdge" not in first.route_edges and second.route_edges[-1] == "s2"
    assert all(a.lane_width_m == pytest.approx(3.2) for a in areas)
    assert any(e.startswith(":") for e in first.perceived_edges)  # internal lanes are read as well
