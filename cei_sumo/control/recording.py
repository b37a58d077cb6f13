"""Records of the plugin's merges: the lane crossing and the gaps at it, the time to collision
after it, the jumps at the hand-back, and the summary rows (:mod:`cei_sumo.control.plugin`).

A mixin of :class:`~cei_sumo.control.plugin.CEIPlugin`; the records are
:class:`~cei_sumo.control.records.MergeRecord`.
"""

from __future__ import annotations

import math

import numpy as np

from .handover import _Driven
from .perception import time_to_collision_s
from .records import TTC_WINDOW_S


class Recording:
    """What the plugin measures and keeps about each merge."""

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

    def counts(self) -> dict[str, int]:
        """How the plugin's vehicles fared so far: ``selected`` (chosen for CEI driving),
        ``driven`` (taken over at least once), ``merged`` (merges made by the model: merging
        vehicles whose lane crossing happened while driven, not handed back as stalled),
        ``stalled`` (merging vehicles handed to SUMO after standing ``stall_s``) and
        ``collisions`` (take-overs with an overlap, ``MergeRecord.collision_with``) and
        ``without_area`` (selected vehicles whose routes pass no merge area: never driven)."""
        recs = self.merge_records
        merging = [r for r in recs if r.role == "merge"]
        return {"selected": len(self.selected),
                "driven": len({r.vehicle_id for r in recs}),
                "merged": len({r.vehicle_id for r in merging
                               if r.crossing_t_s == r.crossing_t_s and r.hand_back_reason != "stalled"}),
                "stalled": sum(1 for r in merging if r.hand_back_reason == "stalled"),
                "collisions": sum(1 for r in recs if r.collision_with),
                "without_area": len(self.selected_without_area)}
