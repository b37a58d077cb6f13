"""The SUMO bridge (SPEC sections 1 and 9): cei_sumo.sumo.bridge, against real SUMO (libsumo).

libsumo holds one simulation per process: every test opens its bridge with ``with`` (or closes
it in ``finally``) so that the next test starts from a fresh simulation.

Expected network coordinates are computed here by hand from the networks' node files, not with
the bridge's own transform, so that a consistently wrong transform (e.g. mirrored) fails too:

- ``networks/merge``: the road runs along ``+x_net`` and the merge lane is at ``y_net = -3.5``, so
  ``(x_net, y_net) = (y, -x)`` and a heading ``theta`` is ``theta - pi/2`` in the network frame;
- ``networks/merge-rotated``: the same, rotated by +37 deg and shifted by ``(1234.5, -678.9)`` m.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cei_sumo.model.geometry import vehicles_collide
from cei_sumo.model.vehicle import rollout
from cei_sumo.params import STEP_S, PurePursuitParams, VehicleParams
from cei_sumo.sumo.bridge import SumoBridge, heading_error_rad
from cei_sumo.sumo.network import default_network, read_merge_network

pytestmark = pytest.mark.sumo

REPO = Path(__file__).resolve().parents[1]
NETWORKS = {
    "merge": (default_network(), 0.0, (0.0, 0.0)),
    "merge-rotated": (REPO / "networks" / "merge-rotated" / "merge-rotated.net.xml", 37.0, (1234.5, -678.9)),
}
VEH = VehicleParams()
ALONG = math.pi / 2
POSITION_TOL_M = 0.01


@pytest.fixture(params=sorted(NETWORKS), scope="module")
def network(request):
    path, rot_deg, shift = NETWORKS[request.param]
    return read_merge_network(path), rot_deg, shift


def expected_sumo_pose(state, rot_deg: float, shift) -> tuple[np.ndarray, float]:
    """SUMO's front-bumper position (network frame) and angle (deg clockwise from north) of a
    merge-frame centre pose, by hand (module docstring)."""
    x, y, theta = state[0], state[1], state[2]
    c, s = math.cos(math.radians(rot_deg)), math.sin(math.radians(rot_deg))
    theta_net = theta - math.pi / 2 + math.radians(rot_deg)
    centre = np.array([y, -x])
    front = centre + VEH.length_m / 2 * np.array([math.cos(theta_net - math.radians(rot_deg)),
                                                  math.sin(theta_net - math.radians(rot_deg))])
    front_net = np.array([c * front[0] - s * front[1], s * front[0] + c * front[1]]) + np.asarray(shift)
    return front_net, (90.0 - math.degrees(theta_net)) % 360.0


def angle_diff_deg(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


def assert_at(bridge: SumoBridge, vid: str, state, rot_deg: float, shift) -> None:
    """SUMO's own getters and the bridge's merge-frame read both give the commanded pose."""
    front_net, angle = expected_sumo_pose(state, rot_deg, shift)
    np.testing.assert_allclose(bridge.api.vehicle.getPosition(vid), front_net, rtol=0, atol=POSITION_TOL_M)
    assert abs(angle_diff_deg(bridge.api.vehicle.getAngle(vid), angle)) < 1e-4
    r = bridge.read(vid)
    assert math.hypot(r.x_m - state[0], r.y_m - state[1]) < POSITION_TOL_M
    assert abs(heading_error_rad(r.heading_rad, state[2])) < 1e-6
    assert r.speed_mps == pytest.approx(state[3], abs=1e-9)


# -- poses ---------------------------------------------------------------------------------------


def test_sumo_reports_the_commanded_pose_through_a_lane_change(network):
    frame, rot_deg, shift = network
    assert frame.lane_width_m == pytest.approx(3.5, abs=1e-6)
    # A pure-pursuit lane change from the merge lane into the through lane (crosses the marking).
    states, _ = rollout(np.array([3.5, 80.0, ALONG, 25.0]), 200, 0.0, 0.0, 0.0, VEH, PurePursuitParams())
    states = states[0]
    assert states[:, 0].min() < 0.1 and np.degrees(np.abs(states[:, 2] - ALONG)).max() > 2.0
    lanes = set()
    with SumoBridge(frame) as bridge:
        bridge.add_controlled("ego", states[0], VEH)
        bridge.step()
        assert_at(bridge, "ego", states[0], rot_deg, shift)
        for k in range(1, len(states)):
            bridge.place("ego", states[k])
            # moveToXY takes effect in the next step: until then SUMO still reports the last pose.
            assert math.hypot(bridge.read("ego").x_m - states[k - 1][0],
                              bridge.read("ego").y_m - states[k - 1][1]) < POSITION_TOL_M
            bridge.step()
            assert_at(bridge, "ego", states[k], rot_deg, shift)
            lanes.add(bridge.read("ego").lane_index)
    assert lanes == {0, 1}  # SUMO moved it from the merge lane (0) onto the through lane (1)


@pytest.mark.parametrize("heading_off_deg", [-4.0, 0.0, 3.0, 6.0])
def test_sumo_reports_the_commanded_pose_while_straddling_the_marking(network, heading_off_deg):
    frame, rot_deg, shift = network
    theta = ALONG + math.radians(heading_off_deg)
    state = np.array([frame.lane_width_m / 2, 120.0, theta, 22.0])
    with SumoBridge(frame) as bridge:
        bridge.add_controlled("ego", state, VEH)
        bridge.step()
        for _ in range(10):
            assert_at(bridge, "ego", state, rot_deg, shift)
            state = state + np.array([0.0, 22.0 * STEP_S, 0.0, 0.0])  # slide along the marking
            bridge.place("ego", state)
            bridge.step()
        assert_at(bridge, "ego", state, rot_deg, shift)


# -- collisions ----------------------------------------------------------------------------------


def straddle_run(frame, x_m: float, heading_off_deg: float, n_steps: int = 6):
    """One vehicle straddling the marking at ``x_m``, one in the through lane (x = 0) 2 m ahead,
    both at 20 m/s. Returns SUMO's collision reports, our check per step and SUMO's lanes."""
    a = np.array([x_m, 100.0, ALONG + math.radians(heading_off_deg), 20.0])
    c = np.array([0.0, 102.0, ALONG, 20.0])
    reported, ours, lanes = [], [], []
    with SumoBridge(frame) as bridge:
        bridge.add_controlled("a", a, VEH)
        bridge.add_controlled("c", c, VEH)
        bridge.step()
        for _ in range(n_steps):
            ra, rc = bridge.read("a"), bridge.read("c")
            ours.append(vehicles_collide(ra.as_array(), rc.as_array(), VEH.length_m, VEH.width_m))
            reported.extend(bridge.sumo_collisions())
            lanes.append((ra.lane_index, rc.lane_index))
            a, c = a + [0.0, 0.4, 0.0, 0.0], c + [0.0, 0.4, 0.0, 0.0]
            bridge.place("a", a)
            bridge.place("c", c)
            bridge.step()
    return reported, ours, lanes


# (lateral offset from the marking m, heading offset deg, SUMO lane of the straddler or None).
# SUMO puts a vehicle on the lane of its front bumper and only checks vehicles on the same lane
# (SPEC section 9): with the front in the merge lane it misses the overlap. Exactly on the
# marking (offset 0, heading straight) is a tie that SUMO breaks either way (lane 0 on
# networks/merge, lane 1 on the rotated copy): whatever SUMO reports, our check must see it.
STRADDLES = [(0.0, 0.0, None), (0.02, 0.0, 0), (0.0, -4.0, 0), (0.0, 4.0, 1)]


@pytest.mark.parametrize("offset_m, heading_off_deg, sumo_lane", STRADDLES)
def test_straddling_overlap_is_caught_by_our_check_whatever_sumo_reports(network, offset_m, heading_off_deg,
                                                                        sumo_lane):
    frame, _, _ = network
    x = frame.lane_width_m / 2 + offset_m
    reported, ours, lanes = straddle_run(frame, x, heading_off_deg)
    assert len(set(lanes)) == 1
    lane_a, lane_c = lanes[0]
    assert lane_c == 1
    if sumo_lane is not None:
        assert lane_a == sumo_lane
    if lane_a == 1:
        # Same lane: SUMO does report it (from the second step on) and our check agrees.
        assert set(reported) == {("a", "c")}
    else:
        # Neighbouring lanes: SUMO 1.28 reports nothing although the footprints overlap.
        assert reported == []
    # 1.8 m wide vehicles, centres <= 1.77 m apart laterally, 2 m longitudinally: they overlap.
    assert all(ours)


def test_sumo_misses_a_straddling_overlap_on_both_networks():
    # The point of the own check, pinned: on each network at least one straddling overlap is
    # invisible to SUMO.
    for name in sorted(NETWORKS):
        frame = read_merge_network(NETWORKS[name][0])
        reported, ours, _ = straddle_run(frame, frame.lane_width_m / 2 + 0.02, 0.0, n_steps=3)
        assert reported == [] and all(ours)


# -- life cycle -----------------------------------------------------------------------------------


def test_close_removes_the_controlled_vehicles_from_an_attached_simulation():
    import libsumo

    frame = read_merge_network(default_network())
    libsumo.start(SumoBridge(frame).command())
    try:
        libsumo.simulationStep()
        bridge = SumoBridge.attach(libsumo, frame)
        assert bridge.step_s == pytest.approx(STEP_S)
        bridge.add_controlled("m", np.array([3.5, 170.0, ALONG, 20.0]), VEH)
        bridge.add_controlled("t", np.array([0.0, 130.0, ALONG, 27.8]), VEH)
        bridge.step()
        assert sorted(libsumo.vehicle.getIDList()) == ["m", "t"]
        bridge.close()
        assert bridge.controlled == {}
        libsumo.simulationStep()  # the user's simulation still runs, without our vehicles
        assert libsumo.vehicle.getIDList() == ()
        assert libsumo.simulation.getTime() == pytest.approx(3 * STEP_S)
    finally:
        libsumo.close()


def test_a_placed_vehicle_stays_at_the_end_of_its_route_until_it_is_no_longer_placed():
    frame = read_merge_network(default_network())
    with SumoBridge(frame) as bridge:
        # Front 0.1 m before the end of the road at 10 m/s: SUMO alone would carry it past the
        # end within one step. While placed every step it stays.
        state = np.array([0.0, frame.road_length_m - VEH.length_m / 2 - 0.1, ALONG, 10.0])
        bridge.add_controlled("ego", state, VEH)
        bridge.step()
        for _ in range(20):
            bridge.place("ego", state)
            bridge.step()
        assert bridge.vehicle_ids() == ["ego"]
        assert bridge.read("ego").y_m == pytest.approx(state[1], abs=POSITION_TOL_M)
        bridge.step()  # not placed: SUMO moves it past the end and it arrives
        assert bridge.vehicle_ids() == []
        assert "ego" in bridge.api.simulation.getArrivedIDList()
        bridge.remove("ego")  # removing a vehicle that has left is a no-op
        assert bridge.controlled == {}
    assert bridge.api is None


def test_a_step_without_placement_hands_the_vehicle_to_sumos_movement():
    # Measured SUMO behaviour: a vehicle not placed in a step is moved by SUMO itself along its
    # lane (heading snapped to the lane, lateral offset of the front bumper kept) at the speed
    # last commanded with setSpeed (speed mode 0 keeps it); release() gives the speed back to
    # SUMO's car-following model.
    frame = read_merge_network(default_network())
    theta = ALONG + math.radians(3.0)
    state = np.array([0.5, 100.0, theta, 20.0])
    with SumoBridge(frame) as bridge:
        bridge.add_controlled("ego", state, VEH)
        bridge.step()
        bridge.place("ego", state)
        bridge.step()
        front_x = state[0] + VEH.length_m / 2 * math.cos(theta)
        front_y = state[1] + VEH.length_m / 2 * math.sin(theta)
        for k in range(1, 6):
            bridge.step()  # no place()
            r = bridge.read("ego")
            assert r.heading_rad == pytest.approx(ALONG, abs=1e-9)
            assert r.x_m == pytest.approx(front_x, abs=1e-6)  # heading along the lane: x of the front
            assert r.y_m + VEH.length_m / 2 == pytest.approx(front_y + k * 20.0 * STEP_S, abs=1e-6)
            assert r.speed_mps == pytest.approx(20.0, abs=1e-9)
        bridge.release("ego")
        assert "ego" not in bridge.controlled
        speeds = []
        for _ in range(10):
            bridge.step()
            speeds.append(bridge.read("ego").speed_mps)
        gains = np.diff([20.0, *speeds])
        # Free road: SUMO's model accelerates towards the speed limit, at most at the vType's 1.5 m/s^2.
        assert np.all(gains > 0) and np.all(gains <= VEH.max_accel_mps2 * STEP_S + 1e-9)
        assert bridge.api.vehicle.getLaneChangeMode("ego") != 0
        bridge.remove("ego")
        assert bridge.vehicle_ids() == []
