"""What is measured per run (SPEC section 8), computed from a run's trace.

The trace is the long table written to ``trace.parquet``: one row per step and vehicle with
merge-frame columns ``t, vehicle, x, y, heading, speed, …``; ``vehicle`` is ``"merge"`` or
``"through"``. All outcomes are in the merge frame, SI units.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .params import TrackParams, VehicleParams

TTC_WINDOW_S = 2.0
"""Window after the lane crossing over which TTC is reported (paper Fig. 6), s."""


def _pair(trace: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    m = trace[trace["vehicle"] == "merge"].sort_values("t").reset_index(drop=True)
    t = trace[trace["vehicle"] == "through"].sort_values("t").reset_index(drop=True)
    n = min(len(m), len(t))
    return m.iloc[:n], t.iloc[:n]


def crossings(x: np.ndarray, boundary_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``k`` where the centre crosses ``boundary_m`` between samples ``k`` and ``k+1``.

    Returns (into the through lane: ``x_k >= b > x_{k+1}``, back into the merge lane).
    """
    inside_merge = x >= boundary_m
    into_through = np.flatnonzero(inside_merge[:-1] & ~inside_merge[1:])
    back_to_merge = np.flatnonzero(~inside_merge[:-1] & inside_merge[1:])
    return into_through, back_to_merge


def time_to_collision_s(gap_m: np.ndarray, closing_speed_mps: np.ndarray) -> np.ndarray:
    """Bumper-to-bumper gap over closing speed; ``inf`` when the gap is not closing."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(closing_speed_mps > 0, gap_m / closing_speed_mps, np.inf)


def outcome(trace: pd.DataFrame, track: TrackParams | None = None, vehicle: VehicleParams | None = None) -> dict:
    """The SPEC section 8 outcome of one run.

    ``merged_first``: the merging vehicle is ahead (``y_merge > y_through``) when its centre
    crosses ``x = lw/2`` into the through lane for the last time (``None`` if it never does).
    ``headway_at_crossing_m``: ``y_merge - y_through`` (centre to centre, signed) at that
    moment, linearly interpolated between the two samples around the crossing.
    """
    track = track or TrackParams()
    vehicle = vehicle or VehicleParams()
    m, t = _pair(trace)
    out: dict = {
        "merged": False,
        "merged_first": None,
        "headway_at_crossing_m": math.nan,
        "y_at_crossing_m": math.nan,
        "t_at_crossing_s": math.nan,
        "merged_before_end": False,
        "lane_change_aborts": 0,
        "ttc_at_crossing_s": math.nan,
        "ttc_min_after_crossing_s": math.nan,
    }
    if len(m) < 2:
        return out
    boundary = track.lane_width_m / 2.0
    xm = m["x"].to_numpy()
    into, back = crossings(xm, boundary)
    out["lane_change_aborts"] = int(len(back))
    through_speed = t["speed"].to_numpy()
    out["through_speed_change_mps"] = float(np.max(np.abs(through_speed - through_speed[0])))
    out["through_min_speed_mps"] = float(through_speed.min())
    out["through_max_lateral_dev_m"] = float(np.max(np.abs(t["x"].to_numpy())))
    out["merge_min_speed_mps"] = float(m["speed"].min())
    if len(into) == 0:
        return out
    k = int(into[-1])
    w = (xm[k] - boundary) / (xm[k] - xm[k + 1])  # fraction of the step at which x = lw/2

    def at(frame: pd.DataFrame, col: str) -> float:
        a, b = frame[col].iloc[k], frame[col].iloc[k + 1]
        return float(a + w * (b - a))

    headway = at(m, "y") - at(t, "y")
    out.update(
        merged=True,
        merged_first=bool(headway > 0),
        headway_at_crossing_m=headway,
        y_at_crossing_m=at(m, "y"),
        t_at_crossing_s=at(m, "t"),
        merged_before_end=bool(at(m, "y") < track.merge_lane_length_m),
    )
    if headway < 0:  # behind-merge: TTC of the merging vehicle on the through vehicle ahead
        after = slice(k + 1, None)
        tt = m["t"].to_numpy()[after]
        window = tt <= tt[0] + TTC_WINDOW_S
        gap = (t["y"].to_numpy()[after] - m["y"].to_numpy()[after] - vehicle.length_m)[window]
        closing = (m["speed"].to_numpy()[after] - t["speed"].to_numpy()[after])[window]
        ttc = time_to_collision_s(gap, closing)
        out["ttc_at_crossing_s"] = float(ttc[0])
        out["ttc_min_after_crossing_s"] = float(ttc.min())
    return out
