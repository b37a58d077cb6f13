"""The per-step driver loop: each driven vehicle's perception, its driver's decision, the
car-following and side guards on the inputs, and the move (:mod:`cei_sumo.control.plugin`).

A mixin of :class:`~cei_sumo.control.plugin.CEIPlugin`; the guards are described in the plugin's
module docstring.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..model.geometry import vehicles_collide
from ..model.multi import OtherVehicle
from .handover import _Driven
from .perception import select_others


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


GUARD_LATERAL_MARGIN_M = 0.3
"""A vehicle ahead in the area's picture is the car-following guard's leader too when the centres
are less than the own width plus this apart laterally (the bodies overlap, or nearly), m."""


def _closing_decel_mps2(gap_m: float, v: float, v_leader: float, a_leader: float) -> float:
    """The braking that keeps a bumper-to-bumper gap ``gap_m`` to a leader above
    ``g_min = GUARD_GAP_M + GUARD_HEADWAY_S v``: ``c^2 / (2 (g - g_min)) + b_l`` (closing speed
    ``c``, the leader's braking ``b_l``; inside ``g_min`` the room is half the gap beyond
    :data:`GUARD_GAP_M`, at least 0.1 m); 0 when not closing, m/s^2."""
    closing = v - v_leader
    if closing <= 0.0:
        return 0.0
    room = max(gap_m - GUARD_GAP_M - GUARD_HEADWAY_S * v, 0.5 * (gap_m - GUARD_GAP_M), 0.1)
    return closing * closing / (2.0 * room) + max(0.0, -a_leader)


class DriverLoop:
    """One step of every driven vehicle: perceive, decide, guard, advance."""

    def _decide(self, d: _Driven, states: dict) -> bool:
        """The driver's inputs for the coming step; whether it replanned (solved its NLP)."""
        t0 = time.process_time()
        self._check_collision(d, states)
        if d.handover_since_s is not None:
            self._handover_inputs(d, states)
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
        self._guard(d, states)
        if d.side == "merge":
            self._side_guard(d, states)
        t2 = time.process_time()
        row = d.driver.trace()
        self.cpu["perceive"] += t1 - t0
        self.cpu["driver_replan" if row["replanned"] else "driver_continue"] += t2 - t1
        self.cpu["driver_solver_wall"] += row["solver_wall_s"]
        calm = not row["replanned"] and not row["emergency"] and d.driver.perceived_risk() <= d.driver.rho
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

    def _required_decel_mps2(self, vid: str, v: float) -> float:
        """The deceleration that stops ``vid`` closing in on its leader in its lane (SUMO's
        ``getLeader``) before the gap is down to ``g_min = GUARD_GAP_M + GUARD_HEADWAY_S v``:
        ``c^2 / (2 (g - g_min)) + b_l`` (``c`` closing speed, ``g`` bumper-to-bumper gap, ``b_l``
        the leader's current braking; inside ``g_min``, e.g. after a cut-in, the room is half the
        gap beyond :data:`GUARD_GAP_M`); 0 when not closing, m/s^2."""
        veh = self.api.vehicle
        leader = self.reader.leader(vid)
        if not leader or not leader[0]:
            return 0.0
        lid, gap = leader
        min_gap = self._min_gap.get(vid)
        if min_gap is None:
            min_gap = self._min_gap[vid] = veh.getMinGap(vid)
        gap += min_gap  # getLeader's gap is net of the follower's minGap
        speed, accel = self._speed_accel(lid)
        return _closing_decel_mps2(gap, v, speed, accel)

    def _picture_decel_mps2(self, d: _Driven, states: dict) -> float:
        """For a vehicle still in the merge lane: :meth:`_required_decel_mps2` against the
        nearest *merging* vehicle ahead in the area's picture whose body overlaps its own
        laterally (centres closer than one vehicle width plus :data:`GUARD_LATERAL_MARGIN_M`):
        SUMO's ``getLeader`` looks along the SUMO lane only, and misses a queued merger ahead that
        stands turned or off its lane centre, or one straddling the lane marking. Only mergers
        (a guard braking for a through vehicle ahead mid-merge put a merger in front of its
        through-lane follower: a collision in 40 s)."""
        if d.side != "merge":
            return 0.0
        x, y = float(d.state[0]), float(d.state[1])
        veh = d.params.vehicle
        best = None
        for vid, s in states.items():
            if vid == d.vehicle_id or s[1] <= y or abs(s[0] - x) >= veh.width_m + GUARD_LATERAL_MARGIN_M \
                    or (d.area, vid) not in self._seen_merging:
                continue
            if best is None or s[1] < best[1]:
                best = s
        if best is None:
            return 0.0
        gap = float(best[1]) - y - 0.5 * (veh.length_m + float(best[5]))
        return _closing_decel_mps2(gap, float(d.state[3]), float(best[3]), float(best[4]))

    def _speed_accel(self, vid: str) -> tuple[float, float]:
        """SUMO's speed and acceleration of a vehicle after the last step: from this step's read
        (:class:`~cei_sumo.sumo.bridge.EdgeReader`) when it is on a perceived edge, else getters."""
        got = self.reader.latest.get(vid) if self.reader is not None else None
        if got is not None:
            return got[4], got[5]
        veh = self.api.vehicle
        return veh.getSpeed(vid), veh.getAcceleration(vid)

    def _guard(self, d: _Driven, states: dict | None = None) -> None:
        """Car-following guard on the model's inputs of this step: when keeping the gap to the
        leader in the own lane needs at least :data:`GUARD_TRIGGER_MPS2` of braking
        (:meth:`_required_decel_mps2`) and the inputs give less, brake that hard, up to the
        vehicle's maximum; steering unchanged. Counted per vehicle
        (``MergeRecord.guard_steps``)."""
        veh = d.params.vehicle
        ua, ud, us = (float(q) for q in d.inputs)
        a_model = veh.max_accel_mps2 * ua - veh.max_decel_mps2 * ud
        need = self._required_decel_mps2(d.vehicle_id, float(d.state[3]))
        if states is not None:
            need = max(need, self._picture_decel_mps2(d, states))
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

    def _advance(self, d: _Driven) -> None:
        self.core.advance(d, self.areas[d.area])
