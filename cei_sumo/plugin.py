"""CEI merging for any TraCI / libsumo loop: the plugin (in the manner of SUMO's simpla, Plexe).

Usage, in your own script (``conn`` is the ``traci`` or ``libsumo`` module, or a
``traci.Connection``)::

    from cei_sumo.plugin import CEIPlugin
    cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)   # a TraCI step listener
    ...                                                          # your loop: traci.simulationStep()
    cei.detach()                                                 # hands every vehicle back

or, without a step listener, call ``cei.step()`` once after every ``simulationStep()``.

**Which vehicles.** Those named in ``ids`` and those whose vType is in ``vtypes``. Each is
taken over once: when it is on the merge edge of the network (the edge that carries the merge
lane, :mod:`.sumo.network`) with its centre at ``y >= take_over_y_m`` and before the end of the
merge lane. A vehicle in the merge lane then gets a merging CEI driver, one in the through lane a
through-lane CEI driver. The merge frame is derived from the network of the running simulation
(``simulation.getOption("net-file")``) unless ``net_file`` is given; a network without a merge
area raises :class:`~.sumo.network.NetworkError` at :meth:`CEIPlugin.attach`.

**What the driver perceives.** Up to ``max_others`` (3) vehicles, CEI-driven or SUMO-driven,
within ``perception_range_m`` (:func:`select_others`): the nearest through-lane vehicle ahead
(leader), the nearest through-lane vehicle behind (follower) and the nearest vehicle in the
merge lane; its collision risk is the max over them (:mod:`.model.multi`).

**Side effects on a vehicle while it is driven** (and nothing else; other vehicles are never
touched):

- ``vehicle.setLaneChangeMode(id, 0)`` already when a selected vehicle is on the merge edge or
  on an edge leading onto the merge lane (the ramp) but not yet taken over ("armed"): otherwise
  SUMO's lane-change model may change it into the through lane in the step it enters the merge
  lane, before the plugin sees it there (its car-following stays SUMO's until take-over);
- ``vehicle.setSpeedMode(id, 0)`` at take-over (the previous modes are read with
  ``getLaneChangeMode`` / ``getSpeedMode`` first, before arming);
- every step ``vehicle.setSpeed(id, v)`` and ``vehicle.moveToXY(id, "", -1, x, y, angle,
  keepRoute=3)``: our vehicle model is the truth, SUMO is told where the vehicle is (its route
  is kept);
- ``vehicle.setColor`` only if ``highlight`` is given (the previous colour is restored).

With ``show=True`` the plugin also draws, for every driven vehicle, its plan, its beliefs and its
perceived risk as polygons (ids ``cei-view:<vehicle id>:...``, :mod:`.sumo.view`; the README has
the legend), removed at hand-back and on :meth:`CEIPlugin.detach`. It never moves the user's view.

**Hand-back** (and :meth:`CEIPlugin.detach` for an armed vehicle) restores exactly those: the previous lane-change and speed modes, the colour, and
``setSpeed(id, -1)`` (SUMO's car-following model chooses the speed again); ``moveToXY`` is
simply not called any more. A vehicle is handed back (:class:`HandBack`) when

1. its **merge is done**: a merging vehicle's centre is in the through lane, a through-lane
   vehicle has passed the end of the merge lane; in both cases within ``lateral_tol_m`` of the
   through-lane centre and ``heading_tol_rad`` of the road direction;
2. it has **no conflict left**: its perceived risk has been ``<= rho`` with its plan continued
   (no replan, no emergency plan) for ``calm_steps`` steps;
3. SUMO's model can **continue smoothly**: the car-following speed SUMO would choose behind the
   current leader (``vehicle.getFollowSpeed``) is at most ``max_sumo_decel_mps2 * dt`` below
   the current speed, and the speed is not above the vehicle's own SUMO maximum
   (``getMaxSpeed``, ``getAllowedSpeed``: give the vType ``speedFactor = 1`` and a ``maxSpeed``
   at or above the drivers' desired speed, else SUMO brakes down to it after the hand-back).

When 1 and 2 hold but 3 does not (the CEI driver keeps a shorter gap than SUMO's car following
accepts, or drives above the vehicle's SUMO maximum speed), the plugin enters a **hand-over
phase** for at most ``handover_max_s``: the vehicle keeps the through-lane centre by pure pursuit
and its speed follows the speed SUMO's model would choose (``min(getMaxSpeed, getAllowedSpeed,
getFollowSpeed)``) at no more than ``max_sumo_decel_mps2`` / the model's acceleration, until 3
holds (``reason = "merged"`` or, after ``handover_max_s``, ``"handover_timeout"``).

It is also handed back, whatever its state, when its front comes within ``end_margin_m`` of the
end of the straight through road (``reason = "end_of_road"``), and on :meth:`CEIPlugin.detach`
(``reason = "detach"``). A vehicle that leaves the simulation while driven is dropped
(``reason = "left"``). With ``traci`` (socket), ``traci.close()`` detaches a plugin registered as
a step listener; ``libsumo.close()`` does not call listeners: call :meth:`CEIPlugin.detach`
before closing a simulation you want to inspect (after ``close`` there are no vehicles left).

Per driven vehicle a :class:`MergeRecord` keeps the take-over, the lane crossing (gaps to the
through-lane leader and follower), aborts, replans, emergency plans, solver times, the hand-back
and the jumps of position and speed measured in the first SUMO-driven step after it.

Determinism: each driver's noise is seeded from ``(seed, crc32(vehicle id))``.
"""

from __future__ import annotations

import math
import warnings
import zlib
from dataclasses import dataclass, field, replace
from typing import Iterable, Sequence

import numpy as np

from .model.geometry import vehicles_collide
from .model.multi import DEFAULT_MAX_OTHERS, MultiCEIDriver, OtherVehicle
from .model.vehicle import step as vehicle_step
from .params import DESIRED_SPEED_MPS, DriverParams, override
from .sumo.bridge import SumoBridge, centre_from_front, net_heading_rad
from .sumo.network import MergeFrame, read_merge_network


@dataclass(frozen=True)
class HandBack:
    """When a driven vehicle goes back to SUMO's models (module docstring)."""

    lateral_tol_m: float = 0.15
    """Largest distance of the centre from the through-lane centre, m."""
    heading_tol_rad: float = 0.01
    """Largest heading deviation from the road direction, rad."""
    calm_steps: int = 25
    """Steps with the plan continued and the perceived risk ``<= rho`` (0.5 s at 50 Hz)."""
    max_sumo_decel_mps2: float = 2.0
    """SUMO's car-following speed behind the current leader may be at most this much below the
    current speed per second (else the hand-back waits: SUMO would brake at once), m/s^2."""
    handover_max_s: float = 10.0
    """Longest hand-over phase (speed matched to SUMO's choice) before handing back anyway, s."""
    end_margin_m: float = 10.0
    """Hand back unconditionally when the front is this close to the end of the through road, m."""


@dataclass
class MergeRecord:
    """What happened to one driven vehicle (merge frame, SI)."""

    vehicle_id: str
    role: str
    """``merge`` (taken over in the merge lane) or ``through``."""
    take_over_t_s: float
    take_over_y_m: float
    take_over_speed_mps: float
    crossing_t_s: float = math.nan
    """Last crossing of the lane marking ``x = lw/2`` into the through lane."""
    crossing_y_m: float = math.nan
    leader_gap_m: float = math.nan
    """Bumper-to-bumper gap to the through-lane leader at the crossing (nan: none)."""
    follower_gap_m: float = math.nan
    """Bumper-to-bumper gap to the through-lane follower at the crossing (nan: none)."""
    follower_id: str = ""
    leader_id: str = ""
    aborts: int = 0
    """Crossings back into the merge lane."""
    collision_with: str = ""
    """The first vehicle our own oriented-rectangle check found it overlapping."""
    max_others: int = 0
    """Most other vehicles perceived at once."""
    hand_back_t_s: float = math.nan
    hand_back_y_m: float = math.nan
    hand_back_speed_mps: float = math.nan
    hand_back_reason: str = ""
    handover_s: float = 0.0
    """Length of the hand-over phase (speed matched to SUMO's) before the hand-back, s."""
    jump_position_m: float = math.nan
    """After hand-back: SUMO's position minus the position extrapolated with the speed and
    heading at hand-back, one step later (centre, m)."""
    jump_lateral_m: float = math.nan
    """After hand-back: change of the lateral position ``x`` in that step, m."""
    jump_speed_mps: float = math.nan
    """After hand-back: SUMO's speed minus the speed at hand-back, one step later, m/s."""
    driver: dict = field(default_factory=dict)
    """The driver's summary: replans, emergency plans, solver failures and times."""


@dataclass
class _Driven:
    vehicle_id: str
    role: str
    driver: MultiCEIDriver
    state: np.ndarray
    record: MergeRecord
    saved: dict
    inputs: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_mps2: float = 0.0
    calm: int = 0
    side: str = "merge"
    handover_since_s: float | None = None
    """Start of the hand-over phase (module docstring), ``None`` before."""


def _listener_base():
    from traci import StepListener  # libsumo.StepListener is the same class

    return StepListener


def select_others(own_id: str, own: np.ndarray, candidates: dict, lane_width_m: float, k: int,
                  range_m: float) -> list[str]:
    """Ids of up to ``k`` perceived vehicles around ``own`` (merge-frame states by id).

    Only vehicles on the road band (``-lw <= x <= 2 lw``: not yet on an angled ramp) count. In
    this order, each if it exists within ``range_m`` longitudinally: the nearest vehicle ahead
    in the through lane (leader), the nearest behind in the through lane (follower), the
    nearest in the merge lane (ahead, beside or behind); then, while slots are left, the nearest
    of the rest.
    """
    y0 = own[1]
    near = [(abs(s[1] - y0), vid) for vid, s in candidates.items()
            if vid != own_id and abs(s[1] - y0) <= range_m and -lane_width_m <= s[0] <= 2.0 * lane_width_m]
    near.sort()
    half = lane_width_m / 2.0
    chosen: list[str] = []

    def first(pred):
        for _, vid in near:
            if vid not in chosen and pred(candidates[vid]):
                chosen.append(vid)
                return

    first(lambda s: s[0] < half and s[1] > y0)
    first(lambda s: s[0] < half and s[1] <= y0)
    first(lambda s: s[0] >= half)
    for _, vid in near:
        if len(chosen) >= k:
            break
        if vid not in chosen:
            chosen.append(vid)
    return chosen[:k]


class CEIPlugin:
    """CEI control of chosen vehicles in a running simulation; see the module docstring.

    ``merge_params`` / ``through_params`` override fields of the merging / through-lane drivers'
    :class:`~.params.DriverParams` (nested dicts, as in scenario files); the track is always
    the network's. ``highlight`` is an RGBA colour for driven vehicles (``None``: unchanged).
    """

    def __init__(self, *, ids: Iterable[str] = (), vtypes: Iterable[str] = (), net_file: str | None = None,
                 merge_params: dict | None = None, through_params: dict | None = None,
                 max_others: int = DEFAULT_MAX_OTHERS, seed: int = 0, take_over_y_m: float = 0.0,
                 hand_back: HandBack = HandBack(), perception_range_m: float = 120.0,
                 highlight: tuple | None = None, desired_speed_mps: float = DESIRED_SPEED_MPS,
                 show: bool = False):
        self.ids = set(ids)
        self.vtypes = set(vtypes)
        if not self.ids and not self.vtypes:
            raise ValueError("CEIPlugin: expected vehicle ids and/or vTypes to drive, got neither")
        self.net_file = net_file
        self.max_others = int(max_others)
        self.seed = int(seed)
        self.take_over_y_m = float(take_over_y_m)
        self.hand_back_rule = hand_back
        self.perception_range_m = float(perception_range_m)
        self.highlight = highlight
        self.desired_speed_mps = float(desired_speed_mps)
        self.show = bool(show)
        self.view = None
        self._overrides = {"merge": dict(merge_params or {}), "through": dict(through_params or {})}
        self.api = None
        self.frame: MergeFrame | None = None
        self.bridge: SumoBridge | None = None
        self.driven: dict[str, _Driven] = {}
        self.records: dict[str, MergeRecord] = {}
        self._watch: set[str] = set()
        self._armed: dict[str, dict] = {}
        self._arm_edges: frozenset[str] = frozenset()
        self._done: set[str] = set()
        self._pending_jump: dict[str, tuple] = {}
        self._seen_merging: set[str] = set()
        self._params: dict[str, DriverParams] = {}
        self._listener = None
        self._listener_id = None
        self._area_edges: tuple[str, ...] = ()

    # -- lifecycle ---------------------------------------------------------------------------

    def attach(self, conn, listen: bool = False) -> "CEIPlugin":
        """Attach to a running simulation; ``listen=True`` also registers a step listener."""
        if self.api is not None:
            raise RuntimeError("CEIPlugin: already attached; detach() first")
        net = self.net_file or conn.simulation.getOption("net-file")
        self.frame = read_merge_network(net)
        self.api = conn
        self.bridge = SumoBridge.attach(conn, self.frame)
        import sumolib

        sumo_net = sumolib.net.readNet(self.frame.net_file)
        self._area_edges = self._perception_edges(sumo_net)
        self._arm_edges = self._edges_onto_merge_lane(sumo_net)
        track = self.frame.track()
        for role in ("merge", "through"):
            base = DriverParams(rho=0.625 if role == "merge" else 0.65, is_merging=role == "merge",
                                desired_speed_mps=self.desired_speed_mps)
            base = override(base, self._overrides[role], where=f"{role}_params")
            self._params[role] = replace(base, track=track)
        from .model.planner import Planner

        Planner.shared(self._params["merge"], self.bridge.step_s, n_others=self.max_others)  # built once, now
        if self.show:
            from .sumo.view import MergeView, ViewOptions

            self.view = MergeView(conn, self.frame, ViewOptions(follow=False, watchdog=False), self._params["merge"].vehicle)
        for vid in conn.vehicle.getIDList():
            self._consider(vid)
        if listen:
            self._listener_id = conn.addStepListener(self.as_step_listener())
        return self

    def as_step_listener(self):
        """A ``traci.StepListener`` calling :meth:`step` after every ``simulationStep``.

        It removes itself after :meth:`detach`; its ``cleanUp`` (called by ``traci.close()``)
        detaches the plugin.
        """
        if self._listener is None:
            plugin = self

            class _Listener(_listener_base()):
                def step(self, t=0):
                    if plugin.api is None:
                        return False
                    plugin.step()
                    return True

                def cleanUp(self):  # traci.close() removes listeners (libsumo.close() does not)
                    if plugin.api is not None:
                        plugin._listener_id = None  # being removed already
                        plugin.detach()

            self._listener = _Listener()
        return self._listener

    def detach(self) -> None:
        """Hand every driven vehicle back (restoring its modes) and stop driving."""
        if self.api is None:
            return
        try:
            for vid in list(self.driven):
                self._hand_back(vid, "detach")
            live = set(self.api.vehicle.getIDList())
            for vid, saved in self._armed.items():
                if vid in live:
                    self.api.vehicle.setLaneChangeMode(vid, saved["lane_change_mode"])
            self._armed.clear()
            if self.view is not None:
                self.view.close()
        finally:
            self.view = None
            api, lid = self.api, self._listener_id
            self.api = None
            self._listener_id = None
            if lid is not None:
                try:
                    api.removeStepListener(lid)  # calls cleanUp: api is None by now, no recursion
                except Exception:  # the connection may be closing
                    pass

    # -- selection ---------------------------------------------------------------------------

    def _perception_edges(self, net) -> tuple[str, ...]:
        """The through road and the edges that feed the merge edge (through approach, ramp)."""
        edges = list(self.frame.route_edges)
        frontier = [net.getEdge(self.frame.merge_edge_id)]
        for _ in range(2):  # two edges upstream is ample for a perception range of ~100 m
            nxt = []
            for e in frontier:
                for inc in e.getIncoming():
                    if inc.getFunction() == "" and inc.getID() not in edges:
                        edges.append(inc.getID())
                        nxt.append(inc)
            frontier = nxt
        return tuple(edges)

    def _edges_onto_merge_lane(self, net) -> frozenset[str]:
        """The merge edge and the edges with a connection onto the merge lane (the ramp)."""
        feeders = {lane.getEdge().getID() for lane in net.getLane(self.frame.merge_lane_id).getIncoming()}
        return frozenset({self.frame.merge_edge_id, *feeders})

    def _arm(self) -> None:
        """Lane-change mode 0 for watched vehicles on the ramp or the merge edge (docstring)."""
        veh = self.api.vehicle
        for vid in self._watch:
            if vid not in self._armed and veh.getRoadID(vid) in self._arm_edges:
                self._armed[vid] = {"lane_change_mode": veh.getLaneChangeMode(vid)}
                veh.setLaneChangeMode(vid, 0)

    def _selected(self, vid: str) -> bool:
        return vid in self.ids or (bool(self.vtypes) and self.api.vehicle.getTypeID(vid) in self.vtypes)

    def _consider(self, vid: str) -> None:
        if vid not in self._done and self._selected(vid):
            self._watch.add(vid)

    # -- the step ----------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return float(self.api.simulation.getTime())

    def step(self) -> None:
        """One step: call once after every ``simulationStep()`` (the listener does it for you).

        Reads the simulation, takes over vehicles entering the merge area, hands back those
        whose merge is done, and for the rest decides, integrates and places them for the next
        ``simulationStep()``.
        """
        if self.api is None:
            raise RuntimeError("CEIPlugin.step: not attached")
        api = self.api
        for vid in api.simulation.getArrivedIDList():
            self._watch.discard(vid)
            self._armed.pop(vid, None)
            if vid in self.driven:
                self._drop(vid)
        for vid in api.simulation.getDepartedIDList():
            self._consider(vid)
        self._arm()
        states = self._read_area()
        self._measure_jumps(states)
        for vid in sorted(self._watch):
            if vid in states and self._can_take_over(vid, states[vid]):
                self._take_over(vid, states[vid])
        if not self.driven:
            return
        for vid, d in self.driven.items():
            states[vid] = d.state  # our model is the truth for driven vehicles
        accel = {vid: d.accel_mps2 for vid, d in self.driven.items()}  # also of those handed back now
        for vid in list(self.driven):
            reason = self._hand_back_reason(self.driven[vid])
            if reason:
                self._hand_back(vid, reason)
        for d in self.driven.values():
            self._decide(d, states, accel)
        for d in self.driven.values():
            self._advance(d)
        if self.view is not None:
            self._show()

    def _show(self) -> None:
        """``show=True``: draw each driven vehicle's plan, beliefs and risk (not in the hand-over phase)."""
        for vid, d in self.driven.items():
            if d.handover_since_s is None:
                self.view.draw_driver(vid, d.role, d.state, d.driver)
            else:
                self.view.forget(vid)

    def _read_area(self) -> dict[str, np.ndarray]:
        """Merge-frame ``(x, y, heading, speed, accel, length)`` of every vehicle near the merge."""
        veh, frame = self.api.vehicle, self.frame
        out = {}
        ids = []
        for e in self._area_edges:
            ids.extend(self.api.edge.getLastStepVehicleIDs(e))
        if not ids:
            return out
        half = frame.lane_width_m / 2
        for vid in ids:
            if vid in self.driven:
                continue
            length = veh.getLength(vid)
            th = float(net_heading_rad(veh.getAngle(vid)))
            c = centre_from_front(np.array(veh.getPosition(vid)), th, length)
            x, y = frame.to_merge(c)
            if x > half and y < frame.merge_lane_length_m:
                self._seen_merging.add(vid)
            out[vid] = np.array([x, y, float(frame.heading_to_merge(th)), veh.getSpeed(vid),
                                 veh.getAcceleration(vid), length])
        return out

    def _can_take_over(self, vid: str, s: np.ndarray) -> bool:
        on_merge_edge = self.api.vehicle.getRoadID(vid) == self.frame.merge_edge_id
        return on_merge_edge and self.take_over_y_m <= s[1] < self.frame.merge_lane_length_m

    def _take_over(self, vid: str, s: np.ndarray) -> None:
        veh = self.api.vehicle
        role = "merge" if s[0] > self.frame.lane_width_m / 2 else "through"
        params = self._params[role]
        if abs(s[5] - params.vehicle.length_m) > 0.01 or abs(veh.getWidth(vid) - params.vehicle.width_m) > 0.01:
            warnings.warn(f"CEIPlugin: vehicle {vid} is {s[5]:g} x {veh.getWidth(vid):g} m, the CEI model's "
                          f"{params.vehicle.length_m:g} x {params.vehicle.width_m:g} m (positions are placed "
                          "for the model's length)", stacklevel=3)
        saved = {"lane_change_mode": veh.getLaneChangeMode(vid), "speed_mode": veh.getSpeedMode(vid)}
        saved.update(self._armed.pop(vid, {}))  # the mode from before arming
        if self.highlight is not None:
            saved["color"] = veh.getColor(vid)
            veh.setColor(vid, self.highlight)
        veh.setLaneChangeMode(vid, 0)
        veh.setSpeedMode(vid, 0)
        rng = np.random.default_rng([self.seed, zlib.crc32(vid.encode())])
        driver = MultiCEIDriver(params, rng, self.bridge.step_s, max_others=self.max_others)
        state = s[:4].copy()
        rec = MergeRecord(vid, role, self.time_s, float(s[1]), float(s[3]))
        self.driven[vid] = _Driven(vid, role, driver, state, rec, saved, accel_mps2=float(s[4]),
                                   side="merge" if role == "merge" else "through")
        self.bridge.controlled[vid] = params.vehicle
        self.records[vid] = rec
        self._watch.discard(vid)
        self._done.add(vid)
        if role == "merge":
            self._seen_merging.add(vid)

    def _decide(self, d: _Driven, states: dict, accel: dict) -> None:
        if d.handover_since_s is not None:
            self._handover_inputs(d)
            self._note_crossing(d, states)
            return
        lw = self.frame.lane_width_m
        ids = select_others(d.vehicle_id, d.state, states, lw, self.max_others, self.perception_range_m)
        others = []
        for vid in ids:
            s = states[vid]
            a = accel[vid] if vid in accel else float(s[4])
            others.append(OtherVehicle(vid, np.asarray(s[:4], dtype=float), a, vid in self._seen_merging))
        d.record.max_others = max(d.record.max_others, len(others))
        veh = self._params[d.role].vehicle
        if not d.record.collision_with:
            for o in others:
                if vehicles_collide(d.state, o.state, veh.length_m, veh.width_m):
                    d.record.collision_with = o.key
                    break
        d.inputs = np.asarray(d.driver.step_others(d.state, others), dtype=float)
        row = d.driver.trace()
        calm = not row["replanned"] and not row["emergency"] and d.driver.perceived_risk() <= d.driver.params.rho
        d.calm = d.calm + 1 if calm else 0
        self._note_crossing(d, states)

    def _note_crossing(self, d: _Driven, states: dict) -> None:
        half = self.frame.lane_width_m / 2
        side = "merge" if d.state[0] > half else "through"
        if side == d.side:
            return
        d.side = side
        if side == "merge":
            d.record.aborts += 1
            return
        rec, y0, length = d.record, d.state[1], self._params[d.role].vehicle.length_m
        rec.crossing_t_s, rec.crossing_y_m = self.time_s, float(y0)
        ahead = [(s[1] - y0, vid) for vid, s in states.items() if vid != d.vehicle_id and s[0] < half and s[1] > y0]
        behind = [(y0 - s[1], vid) for vid, s in states.items() if vid != d.vehicle_id and s[0] < half and s[1] <= y0]
        rec.leader_gap_m, rec.leader_id = (float(min(ahead)[0] - length), min(ahead)[1]) if ahead else (math.nan, "")
        rec.follower_gap_m, rec.follower_id = (float(min(behind)[0] - length), min(behind)[1]) if behind else (math.nan, "")

    def _sumo_speed(self, vid: str, v: float) -> float:
        """The speed SUMO's car following would choose next (max speed, speed limit, leader), m/s."""
        veh = self.api.vehicle
        target = min(veh.getMaxSpeed(vid), veh.getAllowedSpeed(vid))
        leader = veh.getLeader(vid, 200.0)
        if leader and leader[0]:
            lid, gap = leader
            target = min(target, veh.getFollowSpeed(vid, v, gap, veh.getSpeed(lid), veh.getDecel(lid), lid))
        return target

    def _handover_inputs(self, d: _Driven) -> None:
        """Hand-over phase: hold the through-lane centre, approach SUMO's speed gently."""
        from .model.vehicle import pursuit_inputs

        params = self._params[d.role]
        veh, dt = params.vehicle, self.bridge.step_s
        v = float(d.state[3])
        a = float(np.clip((self._sumo_speed(d.vehicle_id, v) - v) / dt, -self.hand_back_rule.max_sumo_decel_mps2,
                          veh.max_accel_mps2))
        ua, ud = (a / veh.max_accel_mps2, 0.0) if a >= 0 else (0.0, -a / veh.max_decel_mps2)
        d.inputs = np.array(pursuit_inputs(tuple(d.state), ua, ud, 0.0, veh, params.pure_pursuit), dtype=float)

    def _advance(self, d: _Driven) -> None:
        veh = self._params[d.role].vehicle
        new = vehicle_step(d.state, d.inputs, veh, self.bridge.step_s)
        d.accel_mps2 = float((new[3] - d.state[3]) / self.bridge.step_s)
        d.state = new
        self.bridge.place(d.vehicle_id, new)

    # -- hand-back ---------------------------------------------------------------------------

    def _hand_back_reason(self, d: _Driven) -> str:
        rule, frame, s = self.hand_back_rule, self.frame, d.state
        length = self._params[d.role].vehicle.length_m
        if s[1] + length / 2 >= frame.road_length_m - rule.end_margin_m:
            return "end_of_road"
        if d.role == "through" and s[1] <= frame.merge_lane_length_m:
            return ""
        if d.handover_since_s is None and (abs(s[0]) > rule.lateral_tol_m
                                           or abs(s[2] - math.pi / 2) > rule.heading_tol_rad):
            return ""
        if d.handover_since_s is None and d.calm < rule.calm_steps:
            return ""
        if self._sumo_can_follow(d):
            return "merged"
        if d.handover_since_s is None:
            d.handover_since_s = self.time_s
        elif self.time_s - d.handover_since_s >= rule.handover_max_s:
            return "handover_timeout"
        return ""

    def _sumo_can_follow(self, d: _Driven) -> bool:
        """SUMO's next speed (its maximum and speed limit, car following behind the current
        leader) needs at most comfortable braking."""
        v = float(d.state[3])
        slack = self.hand_back_rule.max_sumo_decel_mps2 * self.bridge.step_s
        return self._sumo_speed(d.vehicle_id, v) >= v - slack

    def _restore(self, vid: str, saved: dict) -> None:
        veh = self.api.vehicle
        veh.setLaneChangeMode(vid, saved["lane_change_mode"])
        veh.setSpeedMode(vid, saved["speed_mode"])
        if "color" in saved:
            veh.setColor(vid, saved["color"])
        veh.setSpeed(vid, -1)

    def _hand_back(self, vid: str, reason: str) -> None:
        d = self.driven.pop(vid)
        if self.view is not None:
            self.view.forget(vid)
        self.bridge.controlled.pop(vid, None)
        rec = d.record
        rec.hand_back_t_s, rec.hand_back_y_m, rec.hand_back_speed_mps = self.time_s, float(d.state[1]), float(d.state[3])
        rec.hand_back_reason = reason
        rec.handover_s = 0.0 if d.handover_since_s is None else self.time_s - d.handover_since_s
        rec.driver = d.driver.summary()
        if vid in self.api.vehicle.getIDList():
            self._restore(vid, d.saved)
            self._pending_jump[vid] = (d.state.copy(), self.time_s)

    def _drop(self, vid: str) -> None:
        d = self.driven.pop(vid)
        if self.view is not None:
            self.view.forget(vid)
        self.bridge.controlled.pop(vid, None)
        d.record.hand_back_reason = "left"
        d.record.hand_back_t_s = self.time_s
        d.record.driver = d.driver.summary()

    def _measure_jumps(self, states: dict) -> None:
        for vid, (s0, t0) in list(self._pending_jump.items()):
            del self._pending_jump[vid]
            if vid not in states:
                continue
            s1 = states[vid]
            dt = self.time_s - t0
            expect = s0[:2] + s0[3] * dt * np.array([math.cos(s0[2]), math.sin(s0[2])])
            rec = self.records[vid]
            rec.jump_position_m = float(np.hypot(*(s1[:2] - expect)))
            rec.jump_lateral_m = float(s1[0] - s0[0])
            rec.jump_speed_mps = float(s1[3] - s0[3])

    # -- results -----------------------------------------------------------------------------

    def summary_rows(self) -> list[dict]:
        """One flat dict per driven vehicle (its :class:`MergeRecord`, driver summary inlined)."""
        rows = []
        for rec in self.records.values():
            row = {k: v for k, v in rec.__dict__.items() if k != "driver"}
            driver = rec.driver or (self.driven[rec.vehicle_id].driver.summary() if rec.vehicle_id in self.driven else {})
            row.update(driver)
            rows.append(row)
        return rows
