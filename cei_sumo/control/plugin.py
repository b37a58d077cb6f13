"""CEI merging for any TraCI / libsumo loop: the plugin (in the manner of SUMO's simpla, Plexe).

Usage, in your own script (``conn`` is the ``traci`` or ``libsumo`` module, or a
``traci.Connection``)::

    from cei_sumo.control.plugin import CEIPlugin
    cei = CEIPlugin(vtypes=["cei"]).attach(traci, listen=True)   # a TraCI step listener
    ...                                                          # your loop: traci.simulationStep()
    cei.detach()                                                 # hands every vehicle back

or, without a step listener, call ``cei.step()`` once after every ``simulationStep()``.

**Which vehicles.** Those named in ``ids`` and those whose vType is in ``vtypes``. The network
(the running simulation's ``net-file`` unless ``net_file`` names a packaged network or a file)
may hold several **merge areas** (:func:`~.sumo.network.read_merge_areas`: any edge with >= 2
lanes whose rightmost lane ends while its left neighbour continues, curved or straight); a
network without one raises :class:`~.sumo.network.NetworkError` at :meth:`CEIPlugin.attach`.
A selected vehicle is taken over in **every area it enters**, once per area: when it is on the
area's merge edge, in its merge lane or its through lane (SUMO lane index 0 or 1; lanes further
left stay SUMO's), with its centre at ``y >= take_over_y_m`` and before the end of the merge lane.
A vehicle in the merge lane then gets a merging CEI driver, one in the through lane a
through-lane CEI driver, with that area's track (lane width and merge-lane length from the
network). It is handed back before the next area starts (``end_of_road`` at the latest), so a
through-lane CEI vehicle meets each ramp as a through-lane driver.

**What the driver perceives.** Up to ``max_others`` (3) vehicles, CEI-driven or SUMO-driven,
within ``perception_range_m`` (:func:`select_others`), all in the frame of the area the driver
is in (vehicles read once per step on the area's ``perceived_edges``; other driven vehicles
through their model state): the nearest through-lane vehicle ahead (leader), the nearest
through-lane vehicle behind (follower) and the nearest vehicle in the merge lane; its collision
risk is the max over them (:mod:`.model.multi`). A vehicle in a lane further left counts once
its body reaches the through lane (``x >= -(lw/2 + w/2)``).

**Side effects on a vehicle while it is driven** (and nothing else; other vehicles are never
touched). Take-over, integration, ``moveToXY`` and hand-back go through
:class:`~.controller.ControlCore`, the one control path the paper's pair runs use too:

- ``vehicle.setLaneChangeMode(id, 0)`` already when a selected vehicle is in a merge lane or
  on an edge leading onto one (the ramp) but not yet taken over ("armed"; restored if it leaves
  those edges without a take-over): otherwise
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

**Car-following guard.** The CEI model's collision risk (eq. 8) is a probability of overlap, so
a plan that follows a leader in the same lane at a bumper gap of ~1 m is acceptable to it, and a
leader that brakes (SUMO's drivers dawdle, brake for their own leaders, or brake hard) then meets
a follower that reacts only once its risk exceeds ``rho`` (measured: a CEI through-lane driver
behind a 22 m/s SUMO vehicle closed to a 0.2 m gap and overlapped it; a merged CEI vehicle in
the hand-over phase, braking at 2 m/s^2, ran into a SUMO leader braking at 6.5 m/s^2). Every
driven step, the inputs (the model's or the hand-over phase's) are checked against the leader
in the vehicle's lane (SUMO's ``getLeader``): when staying above ``g_min = 2 m + 0.5 s v``
(:data:`GUARD_GAP_M`, :data:`GUARD_HEADWAY_S`) needs ``c^2 / (2 (g - g_min)) + b_l >=``
:data:`GUARD_TRIGGER_MPS2` (closing speed ``c``, gap ``g``, the leader's braking ``b_l``) and the
inputs brake less, the vehicle brakes that hard, up to its maximum. Steering
stays the model's. ``MergeRecord.guard_steps`` counts these steps.

It is also handed back, whatever its state, when its front comes within ``end_margin_m`` of the
end of its area (the next area's start or the end of the road; ``reason = "end_of_road"``), when
a merging vehicle has stood in the merge lane for ``stall_s`` (``reason = "stalled"``: on a short
acceleration lane the model can stop before the end and not start again; SUMO's lane-change
model then finishes the merge; counted, not hidden), and on :meth:`CEIPlugin.detach`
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
import time
import warnings
import zlib
from collections import Counter
from dataclasses import dataclass, replace
from typing import Iterable

import numpy as np

from ..model.geometry import vehicles_collide
from ..model.multi import DEFAULT_MAX_OTHERS, MultiCEIDriver, OtherVehicle
from .controller import ControlCore, ControlledVehicle
from ..params import DESIRED_SPEED_MPS, DriverParams, override
from .perception import select_others, time_to_collision_s
from .records import TTC_WINDOW_S, HandBack, MergeRecord
from ..resources import network_path
from ..sumo.bridge import SumoBridge, net_heading_rad, pose_to_net, poses_to_merge
from ..sumo.network import MergeFrame, read_merge_areas

__all__ = ["CEIPlugin", "HandBack", "MergeRecord", "select_others"]


@dataclass(kw_only=True)
class _Driven(ControlledVehicle):
    """A vehicle the plugin drives: the core's :class:`~.controller.ControlledVehicle` (its
    ``vehicle`` is ``params.vehicle``) and what the plugin keeps about it."""

    role: str
    area: int
    """Index of the merge area (``CEIPlugin.areas``) the vehicle is driven in; its state is in
    that area's frame."""
    record: MergeRecord
    params: DriverParams
    """The driver's parameters: the area's track, the vehicle's own SUMO length and width."""
    calm: int = 0
    side: str = "merge"
    handover_since_s: float | None = None
    """Start of the hand-over phase (module docstring), ``None`` before."""
    standing_since_s: float | None = None
    """Since when a merging vehicle stands in the merge lane (``HandBack.stall_s``)."""


GUARD_GAP_M = 2.0
"""Standstill part of the gap to the leader in the own lane that the car-following guard keeps
(bumper to bumper; SUMO's default ``minGap`` is 2.5 m), m."""
GUARD_HEADWAY_S = 0.5
"""Time-headway part of that gap, times the own speed: at 2 m alone a leader braking harder
than the follower can (SUMO's emergency braking, 9 m/s^2 by default) is not survivable, s."""
SIDE_GUARD_MARGIN_M = 1.0
"""Longitudinal margin within which a through-lane vehicle counts as beside a merging one, m."""
SIDE_GUARD_CLEARANCE_M = 0.6
"""Lateral clearance (centre distance minus the vehicle width) below which a merging vehicle
is not steered further toward a through-lane vehicle beside it, m."""
GUARD_TRIGGER_MPS2 = 1.0
"""The guard steps in once keeping :data:`GUARD_GAP_M` needs at least this braking; below it
the model's own plan is left to close the gap (its next replans see the leader), m/s^2."""


def _listener_base():
    from traci import StepListener  # libsumo.StepListener is the same class

    return StepListener


class CEIPlugin:
    """CEI control of chosen vehicles in a running simulation; see the module docstring.

    ``share``: the fraction of the ``vtypes`` vehicles driven (a seeded draw per vehicle id).
    ``net_file``: a packaged network name (``onramp``, ``merge``) or a ``.net.xml`` path; default
    the running simulation's. ``merge_params`` / ``through_params`` override fields of the
    merging / through-lane drivers' :class:`~.params.DriverParams` (nested dicts, as in scenario
    files); the track is always the network's (per merge area). ``highlight`` is an RGBA colour
    for driven vehicles (``None``: unchanged).
    """

    def __init__(self, *, ids: Iterable[str] = (), vtypes: Iterable[str] = (), net_file: str | None = None,
                 merge_params: dict | None = None, through_params: dict | None = None,
                 max_others: int = DEFAULT_MAX_OTHERS, seed: int = 0, take_over_y_m: float = 0.0,
                 hand_back: HandBack = HandBack(), perception_range_m: float = 120.0,
                 highlight: tuple | None = None, desired_speed_mps: float = DESIRED_SPEED_MPS,
                 show: bool = False, share: float = 1.0):
        self.ids = set(ids)
        self.share = float(share)
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"CEIPlugin: share: expected a value in [0, 1], got {share!r}")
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
        self.areas: tuple[MergeFrame, ...] = ()
        """Every merge area of the network (:func:`~.sumo.network.read_merge_areas`), upstream first."""
        self.frame: MergeFrame | None = None
        """The first merge area (the only one on a network with one on-ramp)."""
        self.bridge: SumoBridge | None = None
        self.core: ControlCore | None = None
        """Takes vehicles over, integrates, places and hands them back (:mod:`.controller`)."""
        self.driven: dict[str, _Driven] = {}
        self.records: dict[str, MergeRecord] = {}
        """The latest :class:`MergeRecord` of each vehicle (one per vehicle with one merge area)."""
        self.merge_records: list[MergeRecord] = []
        """Every take-over, in order: a vehicle passing several merge areas has one per area."""
        self._watch: set[str] = set()
        self.selected: set[str] = set()
        """Every vehicle chosen for CEI driving so far (departed, of ``ids`` or ``vtypes`` at ``share``)."""
        self._armed: dict[str, dict] = {}
        self._arm_areas: dict[str, list[int]] = {}
        """Edge id -> the areas whose merge lane it is (or leads onto)."""
        self._merge_edges: dict[str, int] = {}
        self._perceived: list[frozenset[str]] = []
        self._done: set[tuple[str, int]] = set()
        self._pending_jump: dict[str, tuple] = {}
        self._roads: dict[str, tuple[str, int]] = {}
        self._ttc_watch: dict[str, tuple] = {}
        self._sizes_warned: set[tuple[float, float]] = set()
        self._seen_merging: set[tuple[int, str]] = set()
        self._params: dict[tuple[int, str], DriverParams] = {}
        self._listener = None
        self._listener_id = None
        self.cpu: Counter = Counter()
        """CPU time (``time.process_time``) of the plugin's phases, s: ``read`` (SUMO's vehicles
        read and converted to the merge frames), ``take_over_hand_back``, ``perceive`` (choosing
        and packing the others), ``driver_continue`` / ``driver_replan`` (driver steps without /
        with an NLP solve: observe, believe, evaluate, solve), ``handover``, ``place``
        (integration and ``moveToXY``); ``driver_solver_wall`` is the solves' wall time."""
        self.replans_per_step: Counter = Counter()
        """Steps with a driven vehicle, by the number of drivers that replanned in them."""

    # -- lifecycle ---------------------------------------------------------------------------

    def attach(self, conn, listen: bool = False) -> "CEIPlugin":
        """Attach to a running simulation; ``listen=True`` also registers a step listener.

        Reads every merge area of the network (a ``NetworkError`` if there is none) and builds
        the planners (one per distinct track) before the first step.
        """
        if self.api is not None:
            raise RuntimeError("CEIPlugin: already attached; detach() first")
        net = network_path(self.net_file) if self.net_file else conn.simulation.getOption("net-file")
        self.areas = read_merge_areas(net)
        self.frame = self.areas[0]
        self.api = conn
        self.bridge = SumoBridge.attach(conn, self.frame)
        self.core = ControlCore(self.bridge)
        self._arm_areas = {}
        for i, a in enumerate(self.areas):
            for e in a.ramp_edges:
                self._arm_areas.setdefault(e, []).append(i)
        self._merge_edges = {a.merge_edge_id: i for i, a in enumerate(self.areas)}
        self._perceived = [frozenset(a.perceived_edges) for a in self.areas]
        from ..model.planners import shared_planner

        for i, area in enumerate(self.areas):
            for role in ("merge", "through"):
                base = DriverParams(rho=0.625 if role == "merge" else 0.65, is_merging=role == "merge",
                                    desired_speed_mps=self.desired_speed_mps)
                base = override(base, self._overrides[role], where=f"{role}_params")
                self._params[(i, role)] = replace(base, track=area.track())
            shared_planner(self._params[(i, "merge")], self.bridge.step_s, n_others=self.max_others)  # built now
        if self.show:
            from ..sumo.view import MergeView, ViewOptions

            self.view = MergeView(conn, self.frame, ViewOptions(follow=False, watchdog=False),
                                  self._params[(0, "merge")].vehicle)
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

    def _arm(self, roads: dict[str, tuple[str, int]]) -> None:
        """Lane-change mode 0 for watched vehicles on a ramp or in a merge lane of an area they
        have not been taken over in yet (module docstring); restored for armed vehicles that
        left those edges without being taken over."""
        veh = self.api.vehicle
        for vid in sorted(self._watch):
            if vid in self.driven or vid not in roads:
                continue
            road, lane = roads[vid]
            on = any((vid, i) not in self._done and self.areas[i].arms_on(road, lane)
                     for i in self._arm_areas.get(road, ()))
            if on and vid not in self._armed:
                self._armed[vid] = {"lane_change_mode": veh.getLaneChangeMode(vid)}
                veh.setLaneChangeMode(vid, 0)
            elif not on and vid in self._armed:
                veh.setLaneChangeMode(vid, self._armed.pop(vid)["lane_change_mode"])

    def _selected(self, vid: str) -> bool:
        """Named in ``ids``, or of a vType in ``vtypes`` and drawn at ``share`` (a seeded draw per
        vehicle id, :func:`cei_sumo.runs.sumocfg.chosen`)."""
        if vid in self.ids:
            return True
        if not self.vtypes or self.api.vehicle.getTypeID(vid) not in self.vtypes:
            return False
        from ..runs.sumocfg import chosen

        return chosen(vid, self.share, self.seed)

    def _consider(self, vid: str) -> None:
        if self._selected(vid):
            self._watch.add(vid)
            self.selected.add(vid)

    # -- the step ----------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return float(self.api.simulation.getTime())

    def step(self) -> None:
        """One step: call once after every ``simulationStep()`` (the listener does it for you).

        In this order, so that every driver sees one consistent picture of the step: arrivals
        and departures; SUMO's vehicles read once; take-overs; hand-backs; then every driven
        vehicle's state (after the hand-backs: a vehicle handed back is SUMO's again and is
        perceived as SUMO reports it) and the decisions; finally integration and placing.
        """
        if self.api is None:
            raise RuntimeError("CEIPlugin.step: not attached")
        api = self.api
        clock = self.cpu
        t0 = time.process_time()
        for vid in api.simulation.getArrivedIDList():
            self._watch.discard(vid)
            self._armed.pop(vid, None)
            if vid in self.driven:
                self._drop(vid)
        for vid in api.simulation.getDepartedIDList():
            self._consider(vid)
        raw, roads = self._read()
        self._roads = roads
        self._arm(roads)
        states = self._in_areas(raw, roads)
        self._measure_jumps(states)
        t1 = time.process_time()
        clock["read"] += t1 - t0
        for vid in sorted(self._watch - set(self.driven)):
            for i, area in enumerate(self.areas):
                if vid in states[i] and self._can_take_over(vid, i, roads[vid], states[i][vid]):
                    self._take_over(vid, i, states[i][vid])
                    break
        if not self.driven:
            self._watch_ttc(states)
            clock["take_over_hand_back"] += time.process_time() - t1
            return
        for vid in list(self.driven):
            reason = self._hand_back_reason(self.driven[vid])
            if reason:
                self._hand_back(vid, reason)
        t2 = time.process_time()
        clock["take_over_hand_back"] += t2 - t1
        for i in range(len(self.areas)):
            for vid in self.driven:
                states[i].pop(vid, None)
        self._add_driven(states, roads)
        self._watch_ttc(states)
        clock["read"] += time.process_time() - t2
        replans = 0
        for d in self.driven.values():
            replans += self._decide(d, states[d.area])
        self.replans_per_step[replans] += 1
        t3 = time.process_time()
        for d in self.driven.values():
            self._advance(d)
        if self.view is not None:
            self._show()
        clock["place"] += time.process_time() - t3

    def _show(self) -> None:
        """``show=True``: draw each driven vehicle's plan, beliefs and risk (not in the hand-over phase)."""
        for vid, d in self.driven.items():
            if d.handover_since_s is None:
                self.view.draw_driver(vid, d.role, d.state, d.driver, frame=self.areas[d.area])
            else:
                self.view.forget(vid)

    def _read(self) -> tuple[dict[str, tuple], dict[str, tuple[str, int]]]:
        """SUMO's pose of every vehicle near a merge area, read once: ``vid -> (front bumper
        (x_net, y_net), heading_net, speed, accel, length)``, and ``vid -> (road id, lane index)``."""
        veh, edge = self.api.vehicle, self.api.edge
        ids: list[str] = []
        seen: set[str] = set()
        for e in dict.fromkeys(e for a in self.areas for e in a.perceived_edges):
            for vid in edge.getLastStepVehicleIDs(e):
                if vid not in seen:
                    seen.add(vid)
                    ids.append(vid)
        raw, roads = {}, {}
        for vid in ids:
            roads[vid] = (veh.getRoadID(vid), veh.getLaneIndex(vid))
            if vid in self.driven:
                continue
            length = veh.getLength(vid)
            th = float(net_heading_rad(veh.getAngle(vid)))
            raw[vid] = (veh.getPosition(vid), th, veh.getSpeed(vid), veh.getAcceleration(vid), length)
        return raw, roads

    def _in_areas(self, raw: dict, roads: dict) -> list[dict[str, np.ndarray]]:
        """Per merge area: ``vid -> (x, y, heading, speed, accel, length)`` in its frame, for the
        vehicles on its perceived edges."""
        out: list[dict[str, np.ndarray]] = []
        for i, area in enumerate(self.areas):
            edges = self._perceived[i]
            vids = [vid for vid in raw if roads[vid][0] in edges]
            states: dict[str, np.ndarray] = {}
            if vids:
                poses = poses_to_merge(area, [raw[v][0] for v in vids], [raw[v][1] for v in vids],
                                       [raw[v][4] for v in vids])
                half = area.lane_width_m / 2
                for k, vid in enumerate(vids):
                    _, _, v, a, length = raw[vid]
                    x, y, th = poses[k]
                    if x > half and y < area.merge_lane_length_m:
                        self._seen_merging.add((i, vid))
                    states[vid] = np.array([x, y, th, v, a, length])
            out.append(states)
        return out

    def _add_driven(self, states: list[dict], roads: dict) -> None:
        """Every driven vehicle's model state into every area's picture (through the network
        frame for the other areas), as ``(x, y, heading, speed, accel, length)``."""
        for d in self.driven.values():
            own = self.areas[d.area]
            length = d.params.vehicle.length_m
            x, y, th, v = (float(q) for q in d.state)
            states[d.area][d.vehicle_id] = np.array([x, y, th, v, d.accel_mps2, length])
            if len(self.areas) == 1:
                continue
            front, th_net = pose_to_net(own, x, y, th, length)
            road = roads.get(d.vehicle_id, ("",))[0]
            for i, area in enumerate(self.areas):
                if i != d.area and road in self._perceived[i]:
                    xo, yo, tho = poses_to_merge(area, [front], [th_net], [length])[0]
                    states[i][d.vehicle_id] = np.array([xo, yo, tho, v, d.accel_mps2, length])

    def _can_take_over(self, vid: str, i: int, road: tuple[str, int], s: np.ndarray) -> bool:
        area = self.areas[i]
        return (area.takes_over(*road) and (vid, i) not in self._done  # merge or through lane (MergeFrame)
                and s[0] > -area.lane_width_m / 2 and self.take_over_y_m <= s[1] < area.merge_lane_length_m)

    def _take_over(self, vid: str, i: int, s: np.ndarray) -> None:
        veh = self.api.vehicle
        area = self.areas[i]
        role = "merge" if s[0] > area.lane_width_m / 2 else "through"
        params = self._params[(i, role)]
        length, width = float(s[5]), float(veh.getWidth(vid))
        if abs(length - params.vehicle.length_m) > 0.01 or abs(width - params.vehicle.width_m) > 0.01:
            # the model drives the vehicle with its own size (one planner build per size)
            params = replace(params, vehicle=replace(params.vehicle, length_m=length, width_m=width))
            if (length, width) not in self._sizes_warned:
                self._sizes_warned.add((length, width))
                warnings.warn(f"CEIPlugin: vehicle {vid} is {length:g} x {width:g} m, not the paper's "
                              f"{self._params[(i, role)].vehicle.length_m:g} x {self._params[(i, role)].vehicle.width_m:g} m: "
                              "the CEI model drives it with its own size (a planner is built once per size)",
                              stacklevel=3)
        key = vid if i == 0 else f"{vid}@{area.merge_edge_id}"  # area 0: the seed of a single-area network
        rng = np.random.default_rng([self.seed, zlib.crc32(key.encode())])
        driver = MultiCEIDriver(params, rng, self.bridge.step_s, max_others=self.max_others)
        rec = MergeRecord(vid, role, area.merge_edge_id, self.time_s, float(s[1]), float(s[3]))
        d = _Driven(vehicle_id=vid, driver=driver, state=s[:4].copy(), vehicle=params.vehicle, accel_mps2=float(s[4]),
                    role=role, area=i, record=rec, params=params, side="merge" if role == "merge" else "through")
        saved = self.core.take_over(d)  # lane-change and speed mode 0
        saved.update(self._armed.pop(vid, {}))  # the lane-change mode from before arming
        if self.highlight is not None:
            saved["color"] = veh.getColor(vid)
            veh.setColor(vid, self.highlight)
        self.driven[vid] = d
        self.records[vid] = rec
        self.merge_records.append(rec)
        self._done.add((vid, i))
        if role == "merge":
            self._seen_merging.add((i, vid))

    def _decide(self, d: _Driven, states: dict) -> bool:
        """The driver's inputs for the coming step; whether it replanned (solved its NLP)."""
        t0 = time.process_time()
        self._check_collision(d, states)
        if d.handover_since_s is not None:
            self._handover_inputs(d)
            self._note_crossing(d, states)
            self.cpu["handover"] += time.process_time() - t0
            return False
        area = self.areas[d.area]
        lw = area.lane_width_m
        veh = d.params.vehicle
        ids = select_others(d.vehicle_id, d.state, states, lw, self.max_others, self.perception_range_m,
                            band_left_m=lw / 2 + veh.width_m / 2)
        others = [OtherVehicle(vid, np.asarray(states[vid][:4], dtype=float), float(states[vid][4]),
                               (d.area, vid) in self._seen_merging) for vid in ids]
        d.record.max_others = max(d.record.max_others, len(others))
        t1 = time.process_time()
        d.inputs = np.asarray(d.driver.step_others(d.state, others), dtype=float)
        self._guard(d)
        if d.side == "merge":
            self._side_guard(d, states)
        t2 = time.process_time()
        row = d.driver.trace()
        self.cpu["perceive"] += t1 - t0
        self.cpu["driver_replan" if row["replanned"] else "driver_continue"] += t2 - t1
        self.cpu["driver_solver_wall"] += row["solver_wall_s"]
        calm = not row["replanned"] and not row["emergency"] and d.driver.perceived_risk() <= d.driver.params.rho
        d.calm = d.calm + 1 if calm else 0
        self._note_crossing(d, states)
        return bool(row["replanned"])

    def _check_collision(self, d: _Driven, states: dict) -> None:
        """Our own overlap check (``MergeRecord.collision_with``, the first one), every step the
        vehicle is driven, hand-over phase included, against every vehicle of its area's picture
        (not only the perceived ones), each with its own length."""
        if d.record.collision_with:
            return
        veh = d.params.vehicle
        for vid, s in states.items():
            if vid != d.vehicle_id and abs(s[1] - d.state[1]) < 0.5 * (s[5] + veh.length_m) + veh.width_m \
                    and vehicles_collide(d.state, s, veh.length_m, veh.width_m, float(s[5])):
                d.record.collision_with = vid
                return

    def _note_crossing(self, d: _Driven, states: dict) -> None:
        half = self.areas[d.area].lane_width_m / 2
        side = "merge" if d.state[0] > half else "through"
        if side == d.side:
            return
        d.side = side
        if side == "merge":
            d.record.aborts += 1
            return
        rec, y0, length = d.record, d.state[1], d.params.vehicle.length_m
        rec.crossing_t_s, rec.crossing_y_m = self.time_s, float(y0)
        self._ttc_watch[d.vehicle_id] = (rec, d.area, self.time_s + TTC_WINDOW_S)
        band = [(vid, s) for vid, s in states.items() if vid != d.vehicle_id and -half < s[0] < half]
        ahead = [(s[1] - y0, vid) for vid, s in band if s[1] > y0]
        behind = [(y0 - s[1], vid) for vid, s in band if s[1] <= y0]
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

    def _required_decel_mps2(self, vid: str, v: float) -> float:
        """The deceleration that stops ``vid`` closing in on its leader in its lane (SUMO's
        ``getLeader``) before the gap is down to ``g_min = GUARD_GAP_M + GUARD_HEADWAY_S v``:
        ``c^2 / (2 (g - g_min)) + b_l`` (``c`` closing speed, ``g`` bumper-to-bumper gap, ``b_l``
        the leader's current braking; inside ``g_min``, e.g. after a cut-in, the room is half the
        gap beyond :data:`GUARD_GAP_M`); 0 when not closing, m/s^2."""
        veh = self.api.vehicle
        leader = veh.getLeader(vid, 200.0)
        if not leader or not leader[0]:
            return 0.0
        lid, gap = leader
        gap += veh.getMinGap(vid)  # getLeader's gap is net of the follower's minGap
        closing = v - veh.getSpeed(lid)
        if closing <= 0.0:
            return 0.0
        leader_braking = max(0.0, -veh.getAcceleration(lid))
        room = max(gap - GUARD_GAP_M - GUARD_HEADWAY_S * v, 0.5 * (gap - GUARD_GAP_M), 0.1)
        return closing * closing / (2.0 * room) + leader_braking

    def _guard(self, d: _Driven) -> None:
        """Car-following guard on the model's inputs of this step: when keeping the gap to the
        leader in the own lane needs at least :data:`GUARD_TRIGGER_MPS2` of braking
        (:meth:`_required_decel_mps2`) and the inputs give less, brake that hard, up to the
        vehicle's maximum; steering unchanged. Counted per vehicle
        (``MergeRecord.guard_steps``)."""
        veh = d.params.vehicle
        ua, ud, us = (float(q) for q in d.inputs)
        a_model = veh.max_accel_mps2 * ua - veh.max_decel_mps2 * ud
        need = self._required_decel_mps2(d.vehicle_id, float(d.state[3]))
        decel = min(need, veh.max_decel_mps2)
        if need >= GUARD_TRIGGER_MPS2 and -decel < a_model:
            d.inputs = np.array([0.0, decel / veh.max_decel_mps2, us])
            d.record.guard_steps += 1

    def _side_guard(self, d: _Driven, states: dict) -> None:
        """Side guard on the model's inputs of this step: a merging vehicle heading toward the
        through lane while a through-lane vehicle is beside it (bodies overlapping
        longitudinally, with :data:`SIDE_GUARD_MARGIN_M` to spare) and the lateral clearance
        between them is below :data:`SIDE_GUARD_CLEARANCE_M` steers back toward the merge-lane
        centre (pure pursuit) instead; pedals unchanged. Counted in ``guard_steps``."""
        from ..model.vehicle import pure_pursuit_steer

        x, y, th = float(d.state[0]), float(d.state[1]), float(d.state[2])
        lw = self.areas[d.area].lane_width_m
        veh = d.params.vehicle
        if th <= math.pi / 2 or x < 0.0:  # not moving toward the through lane (-x)
            return
        for vid, o in states.items():
            if vid == d.vehicle_id or o[0] >= lw / 2:
                continue
            beside = abs(o[1] - y) < 0.5 * (o[5] + veh.length_m) + SIDE_GUARD_MARGIN_M
            if beside and (x - o[0]) - veh.width_m < SIDE_GUARD_CLEARANCE_M:
                us = float(pure_pursuit_steer(tuple(d.state), lw, veh, d.params.pure_pursuit))
                d.inputs = np.array([d.inputs[0], d.inputs[1], us])
                d.record.guard_steps += 1
                return

    def _handover_inputs(self, d: _Driven) -> None:
        """Hand-over phase: hold the through-lane centre, approach SUMO's speed gently (at most
        ``max_sumo_decel_mps2``); the car-following guard (:meth:`_guard`) brakes harder when the
        leader brakes or the gap closes faster than that gentle braking can match."""
        from ..model.vehicle import pursuit_inputs

        params = d.params
        veh, dt = params.vehicle, self.bridge.step_s
        v = float(d.state[3])
        a = float(np.clip((self._sumo_speed(d.vehicle_id, v) - v) / dt, -self.hand_back_rule.max_sumo_decel_mps2,
                          veh.max_accel_mps2))
        ua, ud = (a / veh.max_accel_mps2, 0.0) if a >= 0 else (0.0, -a / veh.max_decel_mps2)
        d.inputs = np.array(pursuit_inputs(tuple(d.state), ua, ud, 0.0, veh, params.pure_pursuit), dtype=float)
        self._guard(d)

    def _advance(self, d: _Driven) -> None:
        self.core.advance(d, self.areas[d.area])

    # -- hand-back ---------------------------------------------------------------------------

    def _hand_back_reason(self, d: _Driven) -> str:
        rule, frame, s = self.hand_back_rule, self.areas[d.area], d.state
        length = d.params.vehicle.length_m
        if s[1] + length / 2 >= frame.road_length_m - rule.end_margin_m:
            return "end_of_road"
        if d.role == "merge" and d.side == "merge" and s[3] < rule.stall_speed_mps:
            if d.standing_since_s is None:
                d.standing_since_s = self.time_s
            elif self.time_s - d.standing_since_s >= rule.stall_s:
                return "stalled"
        else:
            d.standing_since_s = None
        if (d.role == "through" or frame.kind == "node") and s[1] <= frame.merge_lane_length_m:
            return ""  # a node area's merge lane is another edge's: merged only past its end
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

    def _hand_back(self, vid: str, reason: str) -> None:
        d = self.driven.pop(vid)
        if self.view is not None:
            self.view.forget(vid)
        if reason == "stalled" and vid in self.api.vehicle.getIDList():
            # a standing vehicle may be turned or off the lane centre: set it straight on the
            # merge-lane centre first, so that SUMO's lane change starts from a clean pose
            d.state = np.array([self.areas[d.area].lane_width_m, d.state[1], math.pi / 2, d.state[3]])
            self.core.place(d, self.areas[d.area])
        rec = d.record
        rec.hand_back_t_s, rec.hand_back_y_m, rec.hand_back_speed_mps = self.time_s, float(d.state[1]), float(d.state[3])
        rec.hand_back_reason = reason
        rec.handover_s = 0.0 if d.handover_since_s is None else self.time_s - d.handover_since_s
        rec.driver = d.driver.summary()
        if vid in self.api.vehicle.getIDList():
            self.core.hand_back(vid)
            self._pending_jump[vid] = (d.state.copy(), self.time_s, d.area, rec, self._roads.get(vid))
        else:
            self.core.forget(vid)

    def _drop(self, vid: str) -> None:
        d = self.driven.pop(vid)
        if self.view is not None:
            self.view.forget(vid)
        self.core.forget(vid)
        d.record.hand_back_reason = "left"
        d.record.hand_back_t_s = self.time_s
        d.record.driver = d.driver.summary()

    def _watch_ttc(self, states: list[dict]) -> None:
        """Minimum time to collision after a crossing (``MergeRecord.ttc_min_after_crossing_s``):
        to the nearest vehicle ahead and behind in the same lane, bumper to bumper, closing in."""
        for vid, (rec, area, until) in list(self._ttc_watch.items()):
            pic = states[area]
            if self.time_s > until or vid not in pic:
                del self._ttc_watch[vid]
                continue
            ttc = time_to_collision_s(vid, pic, self.areas[area].lane_width_m / 2)
            if ttc == ttc and not ttc >= rec.ttc_min_after_crossing_s:  # a number, below the minimum so far
                rec.ttc_min_after_crossing_s = ttc

    def _measure_jumps(self, states: list[dict]) -> None:
        for vid, (s0, t0, area, rec, road0) in list(self._pending_jump.items()):
            del self._pending_jump[vid]
            if vid not in states[area]:
                continue
            s1 = states[area][vid].copy()
            road1 = self._roads.get(vid)
            if road0 and road1 and road0[0] == road1[0] and road0[1] != road1[1]:
                # SUMO changed lanes in its first step: lane index +1 is one lane width to the
                # left, towards x < 0 in the merge frame
                rec.lane_change_at_hand_back = True
                s1[0] += (road1[1] - road0[1]) * self.areas[area].lane_width_m
            dt = self.time_s - t0
            expect = s0[:2] + s0[3] * dt * np.array([math.cos(s0[2]), math.sin(s0[2])])
            rec.jump_position_m = float(np.hypot(*(s1[:2] - expect)))
            rec.jump_lateral_m = float(s1[0] - s0[0])
            rec.jump_speed_mps = float(s1[3] - s0[3])

    # -- results -----------------------------------------------------------------------------

    def summary_rows(self) -> list[dict]:
        """One flat dict per take-over (its :class:`MergeRecord`, driver summary inlined)."""
        rows = []
        for rec in self.merge_records:
            row = {k: v for k, v in rec.__dict__.items() if k != "driver"}
            live = self.driven.get(rec.vehicle_id)
            driver = rec.driver or (live.driver.summary() if live is not None and live.record is rec else {})
            row.update(driver)
            rows.append(row)
        return rows
