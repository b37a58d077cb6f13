"""Traffic behaviours the paper's model does not have, for a merger waiting in the merge lane:
through drivers that yield to it and a risk threshold that rises with its waiting time
(:class:`~cei_sumo.params.TrafficBehaviourParams`, whose docstring has the why and the rules).

A mixin of :class:`~cei_sumo.control.plugin.CEIPlugin`, called once per step after the
take-overs and hand-backs, before the drivers decide. With :data:`~cei_sumo.params.PAPER_BEHAVIOUR`
it does nothing. **Side effect on other vehicles** (the one exception to "only driven vehicles
are touched", with ``yielding`` on): a SUMO-driven through-lane vehicle asked to yield gets
``vehicle.openGap(id, yield_time_headway_s, yield_space_m, yield_hold_s, 1.0, yield_decel_mps2,
merger id)``: SUMO's car following keeps that gap to the merger for ``yield_hold_s`` once
reached, then returns to its own headway by itself.
"""

from __future__ import annotations

from .handover import _Driven


class TrafficBehaviour:
    """Yielding through drivers and impatient waiting mergers."""

    def _behave(self, states: list[dict]) -> None:
        b = self.behaviour
        if not (b.yielding or b.impatience):
            return
        dt = self.bridge.step_s
        for d in self.driven.values():
            if d.role != "merge" or d.handover_since_s is not None:
                continue
            if d.side != "merge":  # merged: its own threshold again
                d.waited_s, d.yielder = 0.0, None
                d.driver.clear_raise()
                continue
            waiting = d.state[3] < b.waiting_speed_mps
            if waiting:
                d.waited_s += dt
                every = max(1, int(round(b.waiting_replan_s / dt)))
                if int(round(d.waited_s / dt)) % every == 0:
                    d.driver.replan_requested = True
            d.record.waited_s = max(d.record.waited_s, d.waited_s)
            if b.impatience:
                impatient_s = max(0.0, d.waited_s - b.impatience_after_s)
                rho = d.driver.params.rho
                d.driver.rho_raise = min(max(0.0, b.rho_max - rho), impatient_s * b.rho_raise_per_s)
                d.driver.lane_end_raise = min(max(0.0, b.lane_end_rho_max - rho), impatient_s * b.lane_end_raise_per_s)
                d.record.rho_max_used = max(d.record.rho_max_used, d.driver.rho)
            if b.yielding and waiting and d.waited_s >= b.yield_after_s:
                self._ask_to_yield(d, states[d.area])

    def _ask_to_yield(self, d: _Driven, pic: dict) -> None:
        """The nearest SUMO-driven through-lane vehicle behind the merger that can yield braking
        at most ``yield_decel_mps2`` keeps a gap to it (module docstring); one at a time."""
        b = self.behaviour
        half = self.areas[d.area].lane_width_m / 2
        y_m, v_m, l_m = float(d.state[1]), float(d.state[3]), d.params.vehicle.length_m
        current = pic.get(d.yielder) if d.yielder is not None else None
        if current is not None and current[1] < y_m and abs(current[0]) < half:
            return  # still yielding, still behind
        d.yielder = None
        best = None
        for vid, s in pic.items():
            if vid in self.driven or not abs(s[0]) < half or not s[1] < y_m:
                continue
            gap = y_m - float(s[1]) - 0.5 * (l_m + float(s[5]))
            if gap > b.yield_range_m:
                continue
            room = gap - b.yield_space_m
            v = float(s[3])
            need = max(0.0, v * v - v_m * v_m) / (2.0 * room) if room > 0.1 else float("inf")
            if need <= b.yield_decel_mps2 and (best is None or s[1] > best[1]):
                best = (vid, float(s[1]))
        if best is None:
            return
        self.api.vehicle.openGap(best[0], b.yield_time_headway_s, b.yield_space_m, b.yield_hold_s, 1.0,
                                 b.yield_decel_mps2, d.vehicle_id)
        d.yielder = best[0]
        d.record.yields += 1
