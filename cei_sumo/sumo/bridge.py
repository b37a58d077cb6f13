"""The one place that talks to SUMO: start/stop, add and take over vehicles, move them.

The backend is a module object chosen once, ``libsumo`` (default, in-process, fastest) or
``traci`` (a socket; needed for ``sumo-gui``); everything else calls through
``self.api`` (the sumo-rl pattern). All poses crossing this boundary are converted between
SUMO's network frame (front-bumper centre, angle in degrees clockwise from north) and the
merge frame of SPEC section 1 (vehicle centre, heading in rad counter-clockwise from ``+x``).

Side effects on a vehicle that is taken over (see :meth:`SumoBridge.take_over`), in the
manner of SUMO's ``simpla``: lane-change mode 0 and speed mode 0 for as long as it is
controlled, and every step ``setSpeed`` + ``moveToXY(..., keepRoute=3)``; a vehicle that is
not placed in a step falls back to SUMO's own models. :meth:`release` restores the modes.
Moved vehicles are not removed by SUMO at the end of their route: :meth:`close` (and
:meth:`remove`) do it.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import traci.constants as tc

from ..params import STEP_S, VehicleParams
from .network import MergeFrame

DEFAULT_LANE_CHANGE_MODE = 0b011001010101  # SUMO's default (1621)
DEFAULT_SPEED_MODE = 31
_labels = itertools.count()


def sumo_binary(gui: bool = False) -> str:
    """Path of ``sumo`` / ``sumo-gui``: from the eclipse-sumo wheel, else ``$SUMO_HOME``/PATH."""
    name = "sumo-gui" if gui else "sumo"
    try:
        import sumo  # the eclipse-sumo wheel

        candidate = os.path.join(sumo.SUMO_HOME, "bin", name)
        if os.path.exists(candidate):
            return candidate
    except ImportError:
        pass
    import sumolib

    return sumolib.checkBinary(name)


def sumo_angle_deg(theta_net_rad):
    """SUMO angle (degrees clockwise from north) of a network-frame heading (rad CCW from +x)."""
    return np.mod(90.0 - np.degrees(theta_net_rad), 360.0)


def net_heading_rad(angle_sumo_deg):
    """Network-frame heading (rad CCW from +x) of a SUMO angle (degrees clockwise from north)."""
    return np.radians(90.0 - np.asarray(angle_sumo_deg, dtype=float))


def front_from_centre(centre_xy, theta_net_rad, length_m):
    """Front-bumper centre (SUMO's position) from the vehicle centre, network frame."""
    c = np.asarray(centre_xy, dtype=float)
    return c + 0.5 * length_m * np.stack([np.cos(theta_net_rad), np.sin(theta_net_rad)], axis=-1)


def centre_from_front(front_xy, theta_net_rad, length_m):
    """Vehicle centre from SUMO's front-bumper position, network frame."""
    f = np.asarray(front_xy, dtype=float)
    return f - 0.5 * length_m * np.stack([np.cos(theta_net_rad), np.sin(theta_net_rad)], axis=-1)


def pose_to_net(frame: MergeFrame, x: float, y: float, theta: float, length_m: float) -> tuple[np.ndarray, float]:
    """SUMO's front bumper ``(x_net, y_net)`` and network heading of a merge-frame centre pose.

    On a straight road: the centre mapped to the network plus ``length/2`` along the heading.
    On a curve the front is mapped from the frame (``centre + length/2`` along ``theta`` in the
    frame), so a vehicle at ``x = 0`` has its front on the through lane's centre line too; the
    heading is the one at the front (SPEC section 10).
    """
    if frame.straight:
        theta_net = float(frame.heading_to_net(theta))
        return front_from_centre(frame.to_net(np.array([x, y])), theta_net, length_m), theta_net
    front = np.array([x + 0.5 * length_m * math.cos(theta), y + 0.5 * length_m * math.sin(theta)])
    return frame.to_net(front), float(frame.heading_to_net(theta, front[1], front[0]))


def poses_to_merge(frame: MergeFrame, front_net, theta_net, length_m) -> np.ndarray:
    """Merge-frame centre poses ``(n, 3)`` ``(x, y, theta)`` of SUMO front bumpers ``(n, 2)`` with
    network headings ``(n,)`` and lengths ``(n,)``; the inverse of :func:`pose_to_net`."""
    front_net, theta_net = np.asarray(front_net, dtype=float), np.asarray(theta_net, dtype=float)
    length_m = np.asarray(length_m, dtype=float)
    if frame.straight:
        xy = frame.to_merge(centre_from_front(front_net, theta_net, length_m[..., None]))
        return np.column_stack([xy, frame.heading_to_merge(theta_net)])
    front = frame.to_merge(front_net)
    theta = frame.heading_to_merge(theta_net, front[:, 1], front[:, 0])
    centre = front - 0.5 * length_m[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    return np.column_stack([centre, theta])


@dataclass(frozen=True)
class VehicleState:
    """A vehicle's state in the merge frame: centre ``(x, y)`` m, heading rad, speed m/s."""

    vehicle_id: str
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    accel_mps2: float
    lane_index: int
    length_m: float
    width_m: float

    def as_array(self) -> np.ndarray:
        """``(x, y, heading, speed)`` as used by the vehicle model."""
        return np.array([self.x_m, self.y_m, self.heading_rad, self.speed_mps])


class SumoBridge:
    """A SUMO simulation of a merge network, seen in the merge frame.

    ``backend`` is ``"libsumo"`` (default) or ``"traci"``; ``gui=True`` implies ``traci``
    and starts ``sumo-gui``. SUMO runs with the given step length (50 Hz by default) and
    ``--collision.action warn`` (the default ``teleport`` silently ignores collisions of
    moved vehicles, SPEC section 9).
    """

    def __init__(
        self,
        frame: MergeFrame,
        *,
        backend: str = "libsumo",
        gui: bool = False,
        step_s: float = STEP_S,
        seed: int = 0,
        extra_args: Sequence[str] = (),
        route_files: Sequence[str] = (),
        config_file: str | None = None,
    ):
        if gui:
            backend = "traci"
        if backend not in ("libsumo", "traci"):
            raise ValueError(f"backend: expected 'libsumo' or 'traci', got {backend!r}")
        self.frame = frame
        self.backend = backend
        self.gui = gui
        self.step_s = step_s
        self.seed = seed
        self.extra_args = tuple(extra_args)
        self.route_files = tuple(route_files)
        self.config_file = config_file
        """A user's ``.sumocfg``: started as it is (``-c``), with only the step length, collision
        handling and seed of this bridge added (command-line options override the file's)."""
        self.api = None
        self._label: str | None = None
        self.controlled: dict[str, VehicleParams] = {}
        self._onto_through: dict[tuple[str, str], tuple] = {}
        """Vehicles of ``"node"`` areas moved onto the through road before the node
        (:meth:`_node_route`): ``(vid, merge lane id) -> (stage, edge, lane index, new route)``."""
        self._route_id: str | None = None

    # -- lifecycle -------------------------------------------------------------------------

    def command(self) -> list[str]:
        """The SUMO command line this bridge starts."""
        if self.config_file is not None:
            cmd = [sumo_binary(self.gui), "-c", str(self.config_file), "--step-length", repr(self.step_s),
                   "--collision.action", "warn", "--collision.check-junctions", "true", "--seed", str(self.seed),
                   "--no-step-log", "true", "--duration-log.disable", "true"]
            if self.gui:
                cmd += ["--start", "--quit-on-end"]
            return cmd + list(self.extra_args)
        cmd = [
            sumo_binary(self.gui),
            "--net-file", str(self.frame.net_file),
            "--step-length", repr(self.step_s),
            "--collision.action", "warn",
            "--collision.check-junctions", "true",
            "--seed", str(self.seed),
            "--no-step-log", "true",
            "--duration-log.disable", "true",
            "--no-warnings", "true",
            "--begin", "0",
        ]
        if self.route_files:
            cmd += ["--route-files", ",".join(map(str, self.route_files))]
        if self.gui:
            cmd += ["--start", "--quit-on-end", "--delay", "20"]
        return cmd + list(self.extra_args)

    def start(self) -> "SumoBridge":
        """Start SUMO. libsumo holds one simulation per process: a second start replaces it."""
        if self.backend == "libsumo":
            import libsumo as api

            api.start(self.command())
        else:
            import traci as api

            self._label = f"cei-sumo-{os.getpid()}-{next(_labels)}"
            api.start(self.command(), label=self._label)
            api = api.getConnection(self._label)
        self.api = api
        return self

    @classmethod
    def attach(cls, api, frame: MergeFrame, step_s: float | None = None) -> "SumoBridge":
        """Wrap a simulation the user already started (their own TraCI/libsumo script)."""
        bridge = cls(frame, step_s=step_s or api.simulation.getDeltaT())
        bridge.api = api
        bridge.backend = "attached"
        return bridge

    def close(self) -> None:
        """Remove our vehicles and, unless attached to a user's simulation, stop SUMO."""
        if self.api is None:
            return
        try:
            for vid in list(self.controlled):
                self.remove(vid)
        finally:
            if self.backend != "attached":
                self.api.close()
            self.api = None

    def __enter__(self) -> "SumoBridge":
        return self if self.api is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- time ----------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance SUMO by one step; poses placed before it take effect in it."""
        self.api.simulationStep()

    @property
    def time_s(self) -> float:
        return float(self.api.simulation.getTime())

    # -- vehicles ------------------------------------------------------------------------------

    def _route(self) -> str:
        if self._route_id is None:
            self._route_id = "cei_merge_route"
            if self._route_id not in self.api.route.getIDList():
                self.api.route.add(self._route_id, list(self.frame.route_edges))
        return self._route_id

    def ensure_vtype(self, type_id: str, vehicle: VehicleParams, color=(255, 160, 0, 255)) -> str:
        """A vType with the model's geometry and limits (created once)."""
        if type_id not in self.api.vehicletype.getIDList():
            vt = self.api.vehicletype
            vt.copy("DEFAULT_VEHTYPE", type_id)
            vt.setLength(type_id, vehicle.length_m)
            vt.setWidth(type_id, vehicle.width_m)
            vt.setMinGap(type_id, 0.0)
            vt.setAccel(type_id, vehicle.max_accel_mps2)
            vt.setDecel(type_id, vehicle.max_decel_mps2)
            vt.setEmergencyDecel(type_id, vehicle.max_decel_mps2)
            vt.setMaxSpeed(type_id, 70.0)
            vt.setImperfection(type_id, 0.0)
            vt.setColor(type_id, color)
        return type_id

    def add_controlled(
        self,
        vehicle_id: str,
        state: np.ndarray,
        vehicle: VehicleParams,
        type_id: str = "cei",
        color=(255, 160, 0, 255),
    ) -> None:
        """Insert a vehicle at merge-frame ``state = (x, y, heading, speed)`` and take it over.

        It is placed exactly by ``moveToXY`` and appears in the next :meth:`step`.
        """
        self.ensure_vtype(type_id, vehicle, color)
        x, y, _, v = state
        lane = self.frame.lane_index_at(x)
        front_y = y + vehicle.length_m / 2
        self.api.vehicle.add(
            vehicle_id,
            self._route(),
            typeID=type_id,
            depart="now",
            departLane=str(lane),
            departPos=str(float(max(front_y, vehicle.length_m))),
            departSpeed=str(float(max(v, 0.0))),
        )
        self.take_over(vehicle_id, vehicle)
        self.place(vehicle_id, state)

    def take_over(self, vehicle_id: str, vehicle: VehicleParams) -> None:
        """Take a vehicle away from SUMO's models: lane-change mode 0, speed mode 0."""
        self.api.vehicle.setLaneChangeMode(vehicle_id, 0)
        self.api.vehicle.setSpeedMode(vehicle_id, 0)
        self.controlled[vehicle_id] = vehicle

    def release(self, vehicle_id: str) -> None:
        """Hand a controlled vehicle back to SUMO's own models (default modes)."""
        self.controlled.pop(vehicle_id, None)
        if vehicle_id in self.api.vehicle.getIDList():
            self.api.vehicle.setLaneChangeMode(vehicle_id, DEFAULT_LANE_CHANGE_MODE)
            self.api.vehicle.setSpeedMode(vehicle_id, DEFAULT_SPEED_MODE)
            self.api.vehicle.setSpeed(vehicle_id, -1)

    def remove(self, vehicle_id: str) -> None:
        """Remove a vehicle (moved vehicles are not removed at the end of their route)."""
        self.controlled.pop(vehicle_id, None)
        ids = set(self.api.vehicle.getIDList()) | set(self.api.simulation.getPendingVehicles())
        if vehicle_id in ids:
            self.api.vehicle.remove(vehicle_id)

    def place(self, vehicle_id: str, state: np.ndarray, frame: MergeFrame | None = None) -> None:
        """Command a controlled vehicle to merge-frame ``state`` for the next step.

        Converts the centre to SUMO's front bumper and the heading to SUMO's angle (in ``frame``,
        default the bridge's: a network with several merge areas has one frame each), then
        ``setSpeed`` + ``moveToXY(keepRoute=3)``. Must be called every step (SPEC section 9).
        """
        frame = frame or self.frame
        length = self.controlled[vehicle_id].length_m
        x, y, theta, v = (float(s) for s in state)
        (fx, fy), theta_net = pose_to_net(frame, x, y, theta, length)
        self.api.vehicle.setSpeed(vehicle_id, max(v, 0.0))
        edge, lane, keep = self._node_route(vehicle_id, frame, x, y) if frame.kind == "node" else ("", -1, 3)
        self.api.vehicle.moveToXY(
            vehicle_id, edge, lane, float(fx), float(fy), float(sumo_angle_deg(theta_net)), keepRoute=keep
        )

    def _node_route(self, vehicle_id: str, frame: MergeFrame, x: float, y: float) -> tuple[str, int, int]:
        """``moveToXY``'s edge, lane and ``keepRoute`` for a vehicle driven in a ``"node"`` area.

        Before the node the merge lane is another edge than the through lane: a vehicle the model
        has moved into the through lane (``x < lw / 2``) there would still be on its ramp in
        SUMO's eyes, placed off the network once it is 2.5 m from the ramp lane (half the lane
        and vehicle widths), invisible to SUMO's drivers and to ``getLeader``. So it is moved onto
        the through lane's edge once (``keepRoute=2``: SUMO's route is then that edge alone) and,
        in the next step, given the through road's edges up to the node and its own route from
        the joined edge on (``setRoute``). Otherwise ``("", -1, 3)``: the route is kept.
        """
        veh = self.api.vehicle
        key = (vehicle_id, frame.merge_lane_id)
        stage = self._onto_through.get(key)
        if stage is not None and stage[0] == "route":
            if veh.getRoadID(vehicle_id) == stage[1]:
                veh.setRoute(vehicle_id, list(stage[3]))
                self._onto_through[key] = ("done",)
                return "", -1, 3
            stage = ("move",) + stage[1:]
        if stage is None:
            if x >= frame.lane_width_m / 2 or y >= frame.merge_lane_length_m or not frame.through_lane_starts_m:
                return "", -1, 3
            route, i = list(veh.getRoute(vehicle_id)), int(veh.getRouteIndex(vehicle_id))
            ramp = {lane.rsplit("_", 1)[0] for lane in frame.merge_lane_ids}
            if not 0 <= i < len(route) or route[i] not in ramp or frame.target_edge_id not in route[i:]:
                return "", -1, 3
            k = max(j for j, s0 in enumerate(frame.through_lane_starts_m) if s0 <= y or j == 0)
            lanes = [lane.rsplit("_", 1) for lane in frame.through_lane_ids[k:]]
            rest = route[route.index(frame.target_edge_id, i):]
            stage = ("move", lanes[0][0], int(lanes[0][1]), tuple(dict.fromkeys([e for e, _ in lanes] + rest)))
        if stage[0] == "move":
            self._onto_through[key] = ("route",) + stage[1:]
            return stage[1], stage[2], 2
        return "", -1, 3

    def vehicle_ids(self) -> list[str]:
        return list(self.api.vehicle.getIDList())

    def read(self, vehicle_id: str, frame: MergeFrame | None = None) -> VehicleState:
        """The state of any vehicle in the merge frame (centre, heading, speed); ``frame`` as in
        :meth:`place`."""
        frame = frame or self.frame
        veh = self.api.vehicle
        length = veh.getLength(vehicle_id)
        theta_net = float(net_heading_rad(veh.getAngle(vehicle_id)))
        x, y, theta = poses_to_merge(frame, [veh.getPosition(vehicle_id)], [theta_net], [length])[0]
        return VehicleState(
            vehicle_id=vehicle_id,
            x_m=float(x),
            y_m=float(y),
            heading_rad=float(theta),
            speed_mps=float(veh.getSpeed(vehicle_id)),
            accel_mps2=float(veh.getAcceleration(vehicle_id)),
            lane_index=int(veh.getLaneIndex(vehicle_id)),
            length_m=float(length),
            width_m=float(veh.getWidth(vehicle_id)),
        )

    def sumo_collisions(self) -> list[tuple[str, str]]:
        """Collisions SUMO itself reported in the last step (a cross-check only)."""
        return [(c.collider, c.victim) for c in self.api.simulation.getCollisions()]


class EdgeReader:
    """SUMO's vehicles on a set of edges, read once per step through subscriptions (the manner of
    SUMO's simpla): one code path for ``libsumo`` and ``traci``.

    Per-vehicle getters cost one round trip each over traci (a socket); subscriptions come back
    with ``simulationStep``'s answer. Each edge is subscribed to its vehicle list
    (``LAST_STEP_VEHICLE_ID_LIST``); a vehicle first seen on one of them is read with getters
    once and subscribed to :data:`VARS` for the following steps, and unsubscribed when it has
    left the edges. The values are the same as the getters' (SUMO's state after the last step).

    The simulation is subscribed to its time and the vehicles departed and arrived in a step
    (:meth:`step_facts`). Subscribing replaces a subscription of the same object made before (a
    user's own ``vehicle.subscribe`` of a vehicle on these edges, ``edge.subscribe`` of these
    edges, ``simulation.subscribe``).
    """

    VARS = (tc.VAR_LANE_INDEX, tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION)
    """What is subscribed of each vehicle, in the order of :attr:`latest`'s tuples (after the road).
    The road is the edge whose vehicle list holds it, and the length is read once, when the
    vehicle is first seen: over traci each subscribed value costs parsing in Python every step
    (two fewer values: the plugin's added wall time on ``examples/user_loop.py`` fell from 1.86 s
    to 1.50 s over traci and from 1.06 s to 0.94 s over libsumo, 1.75x to 1.6x)."""
    EDGE_VEHICLES = tc.LAST_STEP_VEHICLE_ID_LIST

    LEADER_RANGE_M = 200.0
    """Range of the leader read for :meth:`watch_leader` vehicles (the plugin's guard's ``getLeader(id, 200)``), m."""

    def __init__(self, api, edges):
        self.api = api
        self.edges = tuple(dict.fromkeys(edges))
        self.subscribed: set[str] = set()
        self._lengths: dict[str, float] = {}
        """Each subscribed vehicle's length, read when it was first seen, m."""
        self.leader_watched: set[str] = set()
        self.leaders: dict[str, tuple] = {}
        """The last :meth:`read`'s leader of each :meth:`watch_leader` vehicle: ``(id, gap)``
        as ``vehicle.getLeader(id, LEADER_RANGE_M)`` gives it."""
        # the leader's distance parameter: traci packs it by format, libsumo takes the value
        self._libsumo = getattr(api, "__name__", "").startswith("libsumo")
        self.latest: dict[str, tuple] = {}
        """The last :meth:`read`: vehicle id -> ``(road id, lane index, (x, y) front, angle deg,
        speed, acceleration, length)``."""
        for e in self.edges:
            api.edge.subscribe(e, [self.EDGE_VEHICLES])
        api.simulation.subscribe(list(self.SIMULATION))

    SIMULATION = (tc.VAR_TIME, tc.VAR_DEPARTED_VEHICLES_IDS, tc.VAR_ARRIVED_VEHICLES_IDS)
    """What is read of the simulation each step (:meth:`step_facts`)."""

    def step_facts(self) -> tuple[float, tuple, tuple]:
        """SUMO's time after the last step, s, and the vehicles that departed and arrived in it
        (the simulation's subscription; getters before its first results)."""
        res = self.api.simulation.getSubscriptionResults()
        if res and all(v in res for v in self.SIMULATION):
            return float(res[tc.VAR_TIME]), tuple(res[tc.VAR_DEPARTED_VEHICLES_IDS]), tuple(res[tc.VAR_ARRIVED_VEHICLES_IDS])
        sim = self.api.simulation
        return float(sim.getTime()), tuple(sim.getDepartedIDList()), tuple(sim.getArrivedIDList())

    def read(self) -> dict[str, tuple]:
        """Every vehicle on the edges (in the edges' order, each once): see :attr:`latest`."""
        api = self.api
        by_edge = api.edge.getAllSubscriptionResults()
        ids: dict[str, str] = {}  # vehicle -> the edge it is on
        for e in self.edges:
            res = by_edge.get(e)
            listed = res.get(self.EDGE_VEHICLES) if res else None
            for vid in (api.edge.getLastStepVehicleIDs(e) if listed is None else listed):
                ids.setdefault(vid, e)
        by_vehicle = api.vehicle.getAllSubscriptionResults()
        veh = api.vehicle
        out: dict[str, tuple] = {}
        lengths = self._lengths
        for vid, road in ids.items():
            res = by_vehicle.get(vid)
            if res is not None and len(res) >= len(self.VARS) and vid in lengths:
                out[vid] = (road, *(res[v] for v in self.VARS), lengths[vid])
                continue
            lengths[vid] = veh.getLength(vid)
            out[vid] = (road, veh.getLaneIndex(vid), veh.getPosition(vid), veh.getAngle(vid),
                        veh.getSpeed(vid), veh.getAcceleration(vid), lengths[vid])
            self._subscribe(vid)
        self.leaders = {}
        for vid in self.leader_watched:
            res = by_vehicle.get(vid)
            if res is not None and tc.VAR_LEADER in res:
                self.leaders[vid] = res[tc.VAR_LEADER]
        gone = self.subscribed.difference(out)
        if gone:
            live = set(veh.getIDList())
            for vid in gone:
                if vid in live:
                    veh.unsubscribe(vid)
            self.subscribed -= gone
            self.leader_watched -= gone
            for vid in gone:
                lengths.pop(vid, None)
        self.latest = out
        return out

    def _subscribe(self, vid: str) -> None:
        if vid in self.leader_watched:
            dist = self.LEADER_RANGE_M if self._libsumo else ("d", self.LEADER_RANGE_M)
            self.api.vehicle.subscribe(vid, [*self.VARS, tc.VAR_LEADER], 0.0, 2.0**31, {tc.VAR_LEADER: dist})
        else:
            self.api.vehicle.subscribe(vid, list(self.VARS))
        self.subscribed.add(vid)

    def watch_leader(self, vid: str, on: bool = True) -> None:
        """Also read ``vid``'s leader every step (:meth:`leader`), or no more (``on=False``)."""
        if on == (vid in self.leader_watched):
            return
        if on:
            self.leader_watched.add(vid)
        else:
            self.leader_watched.discard(vid)
            self.leaders.pop(vid, None)
        if vid in self.subscribed:
            self._subscribe(vid)

    def leader(self, vid: str):
        """``vehicle.getLeader(vid, LEADER_RANGE_M)``: from the last read for a watched vehicle,
        else (its first step) the getter."""
        if vid in self.leaders:
            return self.leaders[vid]  # None or ("", -1): no leader within range
        return self.api.vehicle.getLeader(vid, self.LEADER_RANGE_M)

    def close(self) -> None:
        """Drop this reader's subscriptions (of vehicles still in the simulation)."""
        try:
            live = set(self.api.vehicle.getIDList())
            for vid in self.subscribed & live:
                self.api.vehicle.unsubscribe(vid)
            for e in self.edges:
                self.api.edge.unsubscribe(e)
            self.api.simulation.unsubscribe("")
        except Exception:  # the simulation may be closing
            pass
        self.subscribed.clear()
        self._lengths.clear()


def heading_error_rad(a: float, b: float) -> float:
    """Smallest signed difference of two angles, rad."""
    return (a - b + math.pi) % (2 * math.pi) - math.pi
