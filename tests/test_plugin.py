"""The CEI plugin in a user's own libsumo loop (real SUMO, no mocks): take-over in the merge
area, hand-back with restored modes and without a jump, detach, the on-ramp network.

Each test starts its own short simulation on ``networks/onramp`` with a hand-written route file
(the user's side) and closes it in ``finally`` (libsumo holds one simulation per process).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cei_sumo.control.plugin import CEIPlugin, select_others
from cei_sumo.sumo.bridge import sumo_binary

pytestmark = pytest.mark.sumo

ONRAMP = Path(__file__).resolve().parents[1] / "networks" / "onramp" / "onramp.net.xml"
DEFAULT_LC_MODE, DEFAULT_SPEED_MODE = 1621, 31

ROUTES = """<routes>
  <vType id="car" length="4.4" width="1.8" minGap="2.5" accel="2.6" decel="4.5" sigma="0"/>
  <vType id="cei" length="4.4" width="1.8" minGap="2.5" accel="1.5" decel="4.5" sigma="0"/>
  <route id="main" edges="up acc down"/>
  <route id="onramp" edges="ramp acc down"/>
{vehicles}
</routes>
"""
VEHICLES = [  # (depart, xml); SUMO wants a route file's departures sorted
    (0.0, '<vehicle id="t0" type="car" route="main" depart="0" departSpeed="27"/>'),
    (4.0, '<vehicle id="t1" type="car" route="main" depart="4" departSpeed="27"/>'),
]


def start(tmp_path: Path, depart: float = 3.0):
    import libsumo

    routes = tmp_path / "user.rou.xml"
    m = (depart, f'<vehicle id="m" type="cei" route="onramp" depart="{depart}" departSpeed="20" departPos="150"/>')
    routes.write_text(ROUTES.format(vehicles="\n".join(x for _, x in sorted(VEHICLES + [m], key=lambda v: v[0]))))
    libsumo.start([sumo_binary(), "-n", str(ONRAMP), "-r", str(routes), "--step-length", "0.02",
                   "--collision.action", "warn", "--no-step-log", "true", "--no-warnings", "true"])
    return libsumo


def test_take_over_on_the_acceleration_lane_and_smooth_hand_back(tmp_path):
    traci = start(tmp_path)
    try:
        cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)
        modes_while_driven, speeds = [], []
        while traci.simulation.getTime() < 30.0 and "m" not in cei.records or "m" in cei.driven:
            traci.simulationStep()
            if "m" in cei.driven:
                modes_while_driven.append((traci.vehicle.getLaneChangeMode("m"), traci.vehicle.getSpeedMode("m")))
        rec = cei.records["m"]
        for _ in range(50):  # one second under SUMO's model after the hand-back
            traci.simulationStep()
            speeds.append(traci.vehicle.getSpeed("m"))
        assert rec.role == "merge" and rec.take_over_y_m >= 0.0
        assert rec.hand_back_reason == "merged"
        assert set(modes_while_driven) == {(0, 0)}
        assert (traci.vehicle.getLaneChangeMode("m"), traci.vehicle.getSpeedMode("m")) == (DEFAULT_LC_MODE,
                                                                                          DEFAULT_SPEED_MODE)
        assert traci.vehicle.getRoadID("m") in ("acc", "down") and traci.vehicle.getLaneIndex("m") in (0, 1)
        assert not math.isnan(rec.crossing_y_m) and rec.aborts == 0 and not rec.collision_with
        # continuity: one step after the hand-back SUMO's pose is the extrapolated one, speed as before
        assert rec.jump_position_m < 0.05, rec
        assert abs(rec.jump_lateral_m) < 0.05, rec
        assert abs(rec.jump_speed_mps) <= 2.0 * 0.02 + 1e-6, rec
        assert np.all(np.abs(np.diff(speeds)) <= 2.6 * 0.02 + 1e-6)  # then SUMO's own accel limit
        cei.detach()
    finally:
        traci.close()


def test_detach_mid_merge_hands_the_vehicle_back(tmp_path):
    traci = start(tmp_path)
    try:
        cei = CEIPlugin(vtypes=["cei"], highlight=(255, 0, 0, 255)).attach(traci)
        colour = None
        while "m" not in cei.driven:
            traci.simulationStep()
            if colour is None and "m" in traci.vehicle.getIDList():
                colour = traci.vehicle.getColor("m")
            cei.step()
        for _ in range(10):
            traci.simulationStep()
            cei.step()
        assert traci.vehicle.getSpeedMode("m") == 0 and traci.vehicle.getColor("m") == (255, 0, 0, 255)
        cei.detach()
        assert not cei.driven and cei.records["m"].hand_back_reason == "detach"
        assert traci.vehicle.getLaneChangeMode("m") == DEFAULT_LC_MODE
        assert traci.vehicle.getSpeedMode("m") == DEFAULT_SPEED_MODE
        assert traci.vehicle.getColor("m") == colour
        v0 = traci.vehicle.getSpeed("m")
        traci.simulationStep()
        assert abs(traci.vehicle.getSpeed("m") - v0) < 0.1
        with pytest.raises(RuntimeError):
            cei.step()
    finally:
        traci.close()


def test_detach_before_take_over_restores_an_armed_vehicle(tmp_path):
    traci = start(tmp_path, depart=0.0)
    try:
        cei = CEIPlugin(ids=["m"], take_over_y_m=250.0).attach(traci)
        for _ in range(100):  # on the ramp: armed (no lane changes), not yet driven
            traci.simulationStep()
            cei.step()
        assert "m" not in cei.driven and traci.vehicle.getLaneChangeMode("m") == 0
        cei.detach()
        assert traci.vehicle.getLaneChangeMode("m") == DEFAULT_LC_MODE
    finally:
        traci.close()


def _perceived(x, y):
    return np.array([x, y, math.pi / 2, 20.0, 0.0, 4.4])  # (x, y, heading, speed, accel, length)


def test_select_others_picks_leader_follower_and_merge_lane_neighbour():
    own = np.array([3.5, 100.0, math.pi / 2, 20.0])
    states = {
        "lead_far": _perceived(0.0, 170.0), "lead": _perceived(0.0, 130.0),
        "foll": _perceived(0.1, 60.0), "foll_far": _perceived(0.0, 20.0),
        "beside": _perceived(3.4, 96.0), "ramp": _perceived(25.0, 99.0),
        "gone": _perceived(0.0, 400.0),
    }
    assert select_others("me", own, states, 3.5, 3, 120.0) == ["lead", "foll", "beside"]
    assert select_others("me", own, states, 3.5, 4, 120.0) == ["lead", "foll", "beside", "lead_far"]
    assert select_others("me", own, {"me": own}, 3.5, 3, 120.0) == []


def test_a_vehicle_behind_in_the_own_lane_is_not_a_conflict():
    """Car following: the vehicle queued behind keeps the gap; a vehicle beside (less than its
    length behind) and vehicles behind in the other lane still count."""
    merging = np.array([3.5, 100.0, math.pi / 2, 5.0])
    states = {"queued": _perceived(3.5, 92.0), "through_foll": _perceived(0.0, 80.0), "lead": _perceived(3.5, 130.0)}
    assert select_others("me", merging, states, 3.5, 3, 120.0) == ["through_foll", "lead"]
    states["beside"] = _perceived(3.4, 97.0)
    assert "beside" in select_others("me", merging, states, 3.5, 3, 120.0)
    merged = np.array([0.0, 100.0, math.pi / 2, 25.0])  # in the through lane: its follower there is not
    assert select_others("me", merged, states, 3.5, 3, 120.0) == ["beside", "queued", "lead"]


def test_plugin_needs_a_selection():
    with pytest.raises(ValueError, match="ids and/or vTypes"):
        CEIPlugin()


def test_traci_close_detaches_a_listening_plugin(tmp_path):
    import traci

    routes = tmp_path / "user.rou.xml"
    m = (3.0, '<vehicle id="m" type="cei" route="onramp" depart="3" departSpeed="20" departPos="150"/>')
    routes.write_text(ROUTES.format(vehicles="\n".join(x for _, x in sorted(VEHICLES + [m], key=lambda v: v[0]))))
    traci.start([sumo_binary(), "-n", str(ONRAMP), "-r", str(routes), "--step-length", "0.02",
                 "--no-step-log", "true", "--no-warnings", "true"], label="plugin-close")
    conn = traci.getConnection("plugin-close")
    cei = CEIPlugin(ids=["m"]).attach(conn, listen=True)
    while "m" not in cei.driven:
        conn.simulationStep()
    conn.simulationStep()
    assert conn.vehicle.getSpeedMode("m") == 0
    conn.close()  # removes the listener: its cleanUp detaches the plugin while SUMO still runs
    assert cei.api is None and not cei.driven
    assert cei.records["m"].hand_back_reason == "detach"


def test_plugin_finds_a_packaged_network_by_name_from_any_folder(tmp_path, monkeypatch):
    traci = start(tmp_path)
    monkeypatch.chdir(tmp_path)
    try:
        cei = CEIPlugin(ids=["m"], net_file="onramp").attach(traci)
        assert Path(cei.frame.net_file) == ONRAMP.resolve() and len(cei.areas) == 1
        cei.detach()
    finally:
        traci.close()


def test_a_vehicle_handed_back_while_another_perceives_it(tmp_path):
    """Regression (issue 13): a CEI vehicle handed back in a step stayed in the step's picture as a
    4-element model state, and the next CEI driver perceiving it crashed with ``IndexError: index 4
    is out of bounds``. Now it is perceived as SUMO reports it, with its acceleration."""
    import libsumo as traci

    routes = tmp_path / "two.rou.xml"
    cars = [(0.0, '<vehicle id="t0" type="car" route="main" depart="0" departSpeed="27"/>')]
    ceis = [(t, f'<vehicle id="c{i}" type="cei" route="onramp" depart="{t}" departSpeed="20" departPos="150"/>')
            for i, t in enumerate((1.0, 3.0, 5.0))]
    routes.write_text(ROUTES.format(vehicles="\n".join(x for _, x in sorted(cars + ceis, key=lambda v: v[0]))))
    traci.start([sumo_binary(), "-n", str(ONRAMP), "-r", str(routes), "--step-length", "0.02",
                 "--collision.action", "warn", "--no-step-log", "true", "--no-warnings", "true"])
    try:
        cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)
        overlap = []
        while traci.simulation.getTime() < 40.0 and (len(cei.records) < 3 or cei.driven):
            before = set(cei.driven)
            traci.simulationStep()
            handed = before - set(cei.driven)
            if handed and cei.driven:
                overlap.append((handed, set(cei.driven)))
        assert len(cei.records) == 3
        assert overlap, "no step where one CEI vehicle was handed back while another was driven"
        for rec in cei.records.values():
            assert rec.hand_back_reason == "merged" and not rec.collision_with and rec.aborts == 0, rec
        cei.detach()
    finally:
        traci.close()


def test_a_vehicle_of_another_size_is_driven_with_its_own_size(tmp_path):
    import libsumo as traci

    routes = tmp_path / "big.rou.xml"
    routes.write_text("""<routes>
  <vType id="car" length="4.4" width="1.8" sigma="0"/>
  <vType id="cei"/>
  <route id="main" edges="up acc down"/><route id="onramp" edges="ramp acc down"/>
  <vehicle id="t0" type="car" route="main" depart="0" departSpeed="27"/>
  <vehicle id="m" type="cei" route="onramp" depart="3" departSpeed="20" departPos="150"/>
</routes>""")  # SUMO's default vType: 5 x 1.8 m
    traci.start([sumo_binary(), "-n", str(ONRAMP), "-r", str(routes), "--step-length", "0.02",
                 "--collision.action", "warn", "--collision.mingap-factor", "0", "--no-step-log", "true",
                 "--no-warnings", "true"])
    try:
        cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)
        collisions = []
        with pytest.warns(UserWarning, match="5 x 1.8 m.*drives it with its own size"):
            while traci.simulation.getTime() < 40.0 and ("m" not in cei.records or "m" in cei.driven):
                traci.simulationStep()
                collisions += traci.simulation.getCollisions()
                if "m" in cei.driven:
                    assert cei.driven["m"].params.vehicle.length_m == 5.0
        traci.simulationStep()  # the first SUMO-driven step: the jump is measured
        rec = cei.records["m"]
        assert rec.hand_back_reason == "merged" and not rec.collision_with and not collisions
        assert rec.jump_position_m < 0.05  # placed for its own length: SUMO's front where the model's is
        cei.detach()
    finally:
        traci.close()


def test_time_to_collision_in_the_own_lane_only():
    from cei_sumo.control.perception import time_to_collision_s

    s = lambda x, y, v: np.array([x, y, math.pi / 2, v, 0.0, 4.4])  # noqa: E731
    states = {"me": s(0.0, 0.0, 20.0), "lead": s(0.1, 30.0, 10.0), "beside": s(3.5, 5.0, 0.0),
              "foll": s(0.0, -20.0, 25.0)}
    # ahead: (30 - 4.4) / (20 - 10) = 2.56 s; behind: (20 - 4.4) / (25 - 20) = 3.12 s
    assert time_to_collision_s("me", states, 1.75) == pytest.approx(2.56)
    states["foll"] = s(0.0, -10.0, 30.0)  # (10 - 4.4) / 10 = 0.56 s
    assert time_to_collision_s("me", states, 1.75) == pytest.approx(0.56)
    assert math.isnan(time_to_collision_s("beside", states, 1.75))  # alone in the merge lane


def test_car_following_guard_behind_a_slower_then_braking_leader(tmp_path):
    """A CEI vehicle (a through-lane driver: desired 27.8 m/s) catches up with a 22 m/s SUMO
    leader; at 29.5 s, still driven, its leader brakes at ~6.7 m/s^2 to 2 m/s. Eq. (8) alone let
    the follower close in until it overlapped the leader at 28.4 s, and the hand-over phase
    braked at 2 m/s^2 only; with the car-following guard: no overlap, by SUMO's check or ours."""
    import libsumo as traci

    routes = tmp_path / "follow.rou.xml"
    routes.write_text(ROUTES.replace('<vType id="cei"', '<vType id="slow" length="4.4" width="1.8" minGap="2.5" '
                                     'decel="7" emergencyDecel="9" maxSpeed="22" speedFactor="1" sigma="0"/>\n'
                                     '  <vType id="cei" maxSpeed="27.8" speedFactor="1"').format(vehicles="\n".join([
        '<vehicle id="lead" type="slow" route="main" depart="0" departSpeed="22" departPos="90"/>',
        '<vehicle id="c" type="cei" route="main" depart="0" departSpeed="22" departPos="40"/>'])))
    traci.start([sumo_binary(), "-n", str(ONRAMP), "-r", str(routes), "--step-length", "0.02",
                 "--collision.action", "warn", "--collision.mingap-factor", "0", "--no-step-log", "true",
                 "--no-warnings", "true"])
    try:
        cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)
        braked_at, collisions, speeds = None, [], []
        while traci.simulation.getTime() < 40.0 and (braked_at is None or traci.simulation.getTime() < braked_at + 6):
            traci.simulationStep()
            collisions += [(c.collider, c.victim) for c in traci.simulation.getCollisions()]
            if braked_at is None and "c" in cei.driven and traci.simulation.getTime() >= 29.5:
                braked_at = traci.simulation.getTime()  # it has caught up (~2 m behind) by then
                traci.vehicle.slowDown("lead", 2.0, 3.0)  # 22 -> 2 m/s in 3 s
            if braked_at is not None:
                speeds.append(traci.vehicle.getSpeed("c"))
        rec = cei.records["c"]
        assert braked_at is not None, "the CEI vehicle was no longer driven at 29.5 s"
        assert not collisions and not rec.collision_with, (collisions, rec.collision_with)
        assert rec.guard_steps > 0 and max(-np.diff(speeds)) > 2.5 * 0.02
        cei.detach()
    finally:
        traci.close()


def test_side_guard_keeps_a_merging_vehicle_off_a_through_vehicle_beside_it():
    """The rule alone (no SUMO): heading toward the through lane with a through-lane vehicle
    beside and 0.4 m of lateral clearance, the steering is replaced by pursuit of the merge-lane
    centre (back to +x); with the vehicle 10 m ahead, or more clearance, the inputs stay."""
    from types import SimpleNamespace

    from cei_sumo.params import DriverParams
    from cei_sumo.control.records import MergeRecord

    plugin = CEIPlugin(vtypes=["cei"])
    plugin.areas = [SimpleNamespace(lane_width_m=3.5)]
    params = DriverParams(is_merging=True)

    def driven(x):
        return SimpleNamespace(vehicle_id="m", area=0, params=params, state=np.array([x, 100.0, math.pi / 2 + 0.05, 20.0]),
                               inputs=np.array([0.2, 0.0, 0.3]), record=MergeRecord("m", "merge"))

    beside = {"t": _perceived(0.0, 101.0)}
    d = driven(2.2)
    plugin._side_guard(d, beside)
    assert d.inputs[2] < 0.0 and d.inputs[:2].tolist() == [0.2, 0.0] and d.record.guard_steps == 1
    for x, others in ((2.2, {"t": _perceived(0.0, 110.0)}), (3.0, beside)):
        d = driven(x)
        plugin._side_guard(d, others)
        assert d.inputs.tolist() == [0.2, 0.0, 0.3] and d.record.guard_steps == 0


def _user_loop_records(backend: str) -> list[dict]:
    """examples/user_loop.py's scenario (through and ramp traffic, two CEI vehicles) in a loop of
    the given backend; the plugin's records without timings."""
    import importlib

    api = importlib.import_module(backend)
    root = ONRAMP.parents[2]
    api.start([sumo_binary(), "-n", str(ONRAMP), "-r", str(root / "examples" / "user_loop.rou.xml"),
               "--step-length", "0.02", "--collision.action", "warn", "--no-step-log", "true", "--no-warnings",
               "true", "--end", "60"])
    try:
        cei = CEIPlugin(vtypes=["cei"]).attach(api, listen=True)
        while api.simulation.getMinExpectedNumber() > 0 and api.simulation.getTime() < 60:
            api.simulationStep()
        cei.detach()
        return [{k: v for k, v in row.items() if "solver_time" not in k} for row in cei.summary_rows()]
    finally:
        api.close()


def test_the_subscription_path_over_traci_gives_the_same_records_as_libsumo():
    """The plugin reads SUMO through subscriptions (:class:`~cei_sumo.sumo.bridge.EdgeReader`), one
    code path for both backends: over traci (a socket) every record is the same as over libsumo."""
    over_libsumo = _user_loop_records("libsumo")
    over_traci = _user_loop_records("traci")
    assert len(over_libsumo) == 2 and all(r["hand_back_reason"] == "merged" for r in over_libsumo)
    assert over_traci == over_libsumo
