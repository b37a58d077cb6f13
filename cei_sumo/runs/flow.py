"""Flow over a merge area in a traffic run: entry and exit times of the vehicles on the merge
edge, and the throughput, space-mean speed and delay computed from them (:mod:`.traffic`).

The delay of a vehicle is its travel time over the merge area (``l_ml`` m, the merge edge from
``y = 0`` to the end of the merge lane) minus ``l_ml / v_ref``, where ``v_ref`` is the speed it
would drive there in free flow: the edge's own speed limit (its fastest lane, SUMO's
``lane.getMaxSpeed``) times the vehicle's ``speedFactor``, at most its vType's ``maxSpeed``
(read when it enters the edge). A vehicle driving at its desired speed has no delay, whatever
the road's limit (a fixed 27.8 m/s gave negative delays on a 120 km/h motorway).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FlowCounter:
    """Entry and exit times of vehicles on the merge edge (the merge area), where each entered:
    ``ramp`` (in the merge lane, SUMO lane index 0) or ``through`` (any other lane), and each
    one's free-flow speed there (module docstring)."""

    edge_id: str
    entered: dict = field(default_factory=dict)
    left: dict = field(default_factory=dict)
    entry: dict = field(default_factory=dict)
    v_ref: dict = field(default_factory=dict)
    """vehicle id -> its free-flow speed on the edge (module docstring), m/s."""
    speed_limit_mps: float = math.nan
    """The edge's speed limit (its fastest lane), read at the first update, m/s."""
    _present: set = field(default_factory=set)

    def update(self, api, t: float) -> None:
        if self.speed_limit_mps != self.speed_limit_mps:
            lanes = api.edge.getLaneNumber(self.edge_id)
            self.speed_limit_mps = max(api.lane.getMaxSpeed(f"{self.edge_id}_{i}") for i in range(lanes))
        now = set(api.edge.getLastStepVehicleIDs(self.edge_id))
        veh = api.vehicle
        for vid in now - self._present:
            if vid not in self.entered:
                self.entered[vid] = t
                self.entry[vid] = "ramp" if veh.getLaneIndex(vid) == 0 else "through"
                self.v_ref[vid] = min(self.speed_limit_mps * veh.getSpeedFactor(vid), veh.getMaxSpeed(vid))
        for vid in self._present - now:
            self.left.setdefault(vid, t)
        self._present = now

    def metrics(self, length_m: float, warmup_s: float, end_s: float) -> dict:
        """Throughput, space-mean speed and mean delay (module docstring), over all vehicles and
        per class (``through_``, ``ramp_``), of the vehicles entering after ``warmup_s``."""
        out = {}
        done = {v: (self.entered[v], self.left[v]) for v in self.left if v in self.entered and self.entered[v] >= warmup_s}
        span_h = (end_s - warmup_s) / 3600.0
        for cls, pred in (("", lambda v: True), ("through_", lambda v: self.entry.get(v) == "through"),
                          ("ramp_", lambda v: self.entry.get(v) == "ramp")):
            ids = [v for v in done if pred(v)]
            tt = np.array([done[v][1] - done[v][0] for v in ids])
            free = np.array([length_m / self.v_ref[v] for v in ids])
            out[f"{cls}vehicles"] = int(tt.size)
            out[f"{cls}throughput_veh_per_h"] = (float(sum(1 for v in self.left if pred(v) and self.left[v] >= warmup_s)
                                                       / span_h) if span_h > 0 else math.nan)
            out[f"{cls}mean_speed_mps"] = float(tt.size * length_m / tt.sum()) if tt.size else math.nan
            out[f"{cls}mean_delay_s"] = float((tt - free).mean()) if tt.size else math.nan
        out["merge_area_speed_limit_mps"] = float(self.speed_limit_mps)
        return out
