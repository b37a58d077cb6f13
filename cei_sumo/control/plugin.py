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
touched, except a through-lane vehicle asked to yield to a waiting merger with the default
``behaviour``: ``vehicle.openGap`` with the merger as reference, :mod:`.behaviour`). Take-over, integration, ``moveToXY`` and hand-back go through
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
perceived risk as polygons (ids ``cei-view:<vehicle id>:...``, :mod:`.sumo.view`;
docs/getting-started/watching.md has the legend), removed at hand-back and on
:meth:`CEIPlugin.detach`. It never moves the user's view.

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
stays the model's. For a vehicle in the merge lane the leader is also the nearest merging vehicle
ahead in the area's picture whose body overlaps laterally (:data:`~.driving.GUARD_LATERAL_MARGIN_M`): a queued merger standing turned
or off its lane centre, which SUMO's ``getLeader`` misses (measured: two CEI mergers queued on a
94 m acceleration lane crept into each other). ``MergeRecord.guard_steps`` counts these steps.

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

import time
from collections import Counter
from dataclasses import replace
from typing import Iterable

from ..model.multi import DEFAULT_MAX_OTHERS
from ..params import BEHAVIOURS, DESIRED_SPEED_MPS, TRAFFIC_BEHAVIOUR, DriverParams, TrafficBehaviourParams, override
from ..resources import network_path
from ..sumo.bridge import EdgeReader, SumoBridge
from ..sumo.areas import area_edges
from ..sumo.network import MergeFrame, read_merge_areas
from .areas import AreaPicture
from .behaviour import TrafficBehaviour
from .controller import ControlCore
from .driving import (GUARD_GAP_M, GUARD_HEADWAY_S, GUARD_TRIGGER_MPS2, SIDE_GUARD_CLEARANCE_M,  # noqa: F401
                      SIDE_GUARD_MARGIN_M, DriverLoop)
from .handover import TakeOverHandBack, _Driven  # noqa: F401
from .perception import select_others
from .records import HandBack, MergeRecord
from .recording import Recording

__all__ = ["CEIPlugin", "HandBack", "MergeRecord", "select_others"]


def _listener_base():
    from traci import StepListener  # libsumo.StepListener is the same class

    return StepListener



class CEIPlugin(AreaPicture, TakeOverHandBack, DriverLoop, Recording, TrafficBehaviour):
    """CEI control of chosen vehicles in a running simulation; see the module docstring.

    ``share``: the fraction of the ``vtypes`` vehicles driven (a seeded draw per vehicle id).
    ``net_file``: a packaged network name (``onramp``, ``merge``) or a ``.net.xml`` path; default
    the running simulation's. ``merge_params`` / ``through_params`` override fields of the
    merging / through-lane drivers' :class:`~.params.DriverParams` (nested dicts, as in scenario
    files); the track is always the network's (per merge area). ``highlight`` is an RGBA colour
    for driven vehicles (``None``: unchanged). ``behaviour``: yielding through drivers and
    impatient waiting mergers (:class:`~.params.TrafficBehaviourParams`, :mod:`.behaviour`),
    default :data:`~.params.TRAFFIC_BEHAVIOUR`; :data:`~.params.PAPER_BEHAVIOUR` for the paper's
    drivers alone (or their names, ``"traffic"``, ``"paper"``).
    """

    def __init__(self, *, ids: Iterable[str] = (), vtypes: Iterable[str] = (), net_file: str | None = None,
                 merge_params: dict | None = None, through_params: dict | None = None,
                 max_others: int = DEFAULT_MAX_OTHERS, seed: int = 0, take_over_y_m: float = 0.0,
                 hand_back: HandBack = HandBack(), perception_range_m: float = 120.0,
                 highlight: tuple | None = None, desired_speed_mps: float = DESIRED_SPEED_MPS,
                 show: bool = False, share: float = 1.0,
                 behaviour: TrafficBehaviourParams | str = TRAFFIC_BEHAVIOUR):
        self.ids = set(ids)
        if isinstance(behaviour, str):
            if behaviour not in BEHAVIOURS:
                raise ValueError(f"CEIPlugin: behaviour: expected one of {', '.join(BEHAVIOURS)}, got {behaviour!r}")
            behaviour = BEHAVIOURS[behaviour]
        self.behaviour = behaviour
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
        self.reader: EdgeReader | None = None
        """Reads SUMO's vehicles on the areas' perceived edges once per step (subscriptions)."""
        self._now_s = 0.0
        self._min_gap: dict[str, float] = {}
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
        self.selected_without_area: set[str] = set()
        """The selected vehicles whose routes pass no merge area (never driven; warned about once)."""
        self._area_edges: frozenset[str] = frozenset()
        self._armed: dict[str, dict] = {}
        self._arm_areas: dict[str, list[int]] = {}
        """Edge id -> the areas whose merge lane it is (or leads onto)."""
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
        the planners before the first step: one per driver parameter set, whatever the areas'
        shapes (an area's lane width and merge-lane length are parameters of each solve; a
        merging driver's planner is still built per lane width, SPEC section 10).
        """
        if self.api is not None:
            raise RuntimeError("CEIPlugin: already attached; detach() first")
        net = network_path(self.net_file) if self.net_file else conn.simulation.getOption("net-file")
        self.areas = read_merge_areas(net)
        self._area_edges = area_edges(self.areas)
        self.frame = self.areas[0]
        self.api = conn
        self.bridge = SumoBridge.attach(conn, self.frame)
        self.core = ControlCore(self.bridge)
        self._arm_areas = {}
        for i, a in enumerate(self.areas):
            for e in a.ramp_edges:
                self._arm_areas.setdefault(e, []).append(i)
        self._perceived = [frozenset(a.perceived_edges) for a in self.areas]
        self.reader = EdgeReader(conn, [e for a in self.areas for e in a.perceived_edges])
        self._now_s = float(conn.simulation.getTime())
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
            if self.reader is not None:
                self.reader.close()
                self.reader = None
            api, lid = self.api, self._listener_id
            self.api = None
            self._listener_id = None
            if lid is not None:
                try:
                    api.removeStepListener(lid)  # calls cleanUp: api is None by now, no recursion
                except Exception:  # the connection may be closing
                    pass

    # -- the step ----------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """SUMO's time, read once per step (at attach and at the start of :meth:`step`), s."""
        return self._now_s

    def step(self) -> None:
        """One step: call once after every ``simulationStep()`` (the listener does it for you).

        In this order, so that every driver sees one consistent picture of the step: arrivals
        and departures; SUMO's vehicles read once; take-overs; hand-backs; then every driven
        vehicle's state (after the hand-backs: a vehicle handed back is SUMO's again and is
        perceived as SUMO reports it) and the decisions; finally integration and placing.
        """
        if self.api is None:
            raise RuntimeError("CEIPlugin.step: not attached")
        clock = self.cpu
        t0 = time.process_time()
        self._now_s, departed, arrived = self.reader.step_facts()
        for vid in arrived:
            self._watch.discard(vid)
            self._armed.pop(vid, None)
            if vid in self.driven:
                self._drop(vid)
        for vid in departed:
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
        self._behave(states)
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
