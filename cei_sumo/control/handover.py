"""Take-over and hand-back: which vehicles are chosen, armed and taken over in a merge area, when
and how they go back to SUMO (the hand-over phase included) (:mod:`cei_sumo.control.plugin`).

A mixin of :class:`~cei_sumo.control.plugin.CEIPlugin`; the rules are in the plugin's module
docstring and :class:`~cei_sumo.control.records.HandBack`.
"""

from __future__ import annotations

import math
import warnings
import zlib
from dataclasses import dataclass, replace

import numpy as np

from ..model.multi import MultiCEIDriver
from ..params import DriverParams
from .controller import ControlledVehicle
from .records import MergeRecord
from .selection import chosen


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
    waited_s: float = 0.0
    """Time a merging vehicle has waited in the merge lane (:class:`~cei_sumo.params.TrafficBehaviourParams`), s."""
    yielder: str | None = None
    """The through-lane vehicle yielding to it now (``yielding``), if any."""



class TakeOverHandBack:
    """Selection, arming, take-over and hand-back of the plugin's vehicles."""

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
        vehicle id, :func:`cei_sumo.control.selection.chosen`)."""
        if vid in self.ids:
            return True
        if not self.vtypes or self.api.vehicle.getTypeID(vid) not in self.vtypes:
            return False
        return chosen(vid, self.share, self.seed)

    def _consider(self, vid: str) -> None:
        if self._selected(vid):
            self._watch.add(vid)
            self.selected.add(vid)
            if self._area_edges.isdisjoint(self.api.vehicle.getRoute(vid)):
                self._note_without_area(vid)

    def _note_without_area(self, vid: str) -> None:
        """A selected vehicle whose route passes no merge area (:func:`~cei_sumo.sumo.areas.area_edges`)
        is never driven: counted (``counts()["without_area"]``), and warned about once, at the first."""
        self.selected_without_area.add(vid)
        if len(self.selected_without_area) == 1:
            warnings.warn(f"CEIPlugin: selected vehicle {vid!r}'s route passes none of the network's "
                          f"{len(self.areas)} merge area(s), so CEI never drives it; the number of such "
                          "vehicles is counted (cei_selected_without_area in a traffic run's summary)",
                          stacklevel=2)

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
        self.reader.watch_leader(vid)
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

    def _sumo_speed(self, vid: str, v: float) -> float:
        """The speed SUMO's car following would choose next (max speed, speed limit, leader), m/s."""
        veh = self.api.vehicle
        target = min(veh.getMaxSpeed(vid), veh.getAllowedSpeed(vid))
        leader = self.reader.leader(vid)
        if leader and leader[0]:
            lid, gap = leader
            target = min(target, veh.getFollowSpeed(vid, v, gap, self._speed_accel(lid)[0], veh.getDecel(lid), lid))
        return target

    def _handover_inputs(self, d: _Driven, states: dict | None = None) -> None:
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
        self._guard(d, states)

    def _hand_back(self, vid: str, reason: str) -> None:
        d = self.driven.pop(vid)
        self.reader.watch_leader(vid, False)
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
        self.reader.watch_leader(vid, False)
        if self.view is not None:
            self.view.forget(vid)
        self.core.forget(vid)
        d.record.hand_back_reason = "left"
        d.record.hand_back_t_s = self.time_s
        d.record.driver = d.driver.summary()
