"""Who a CEI driver perceives in traffic, and how close a merge came (pure numpy, merge frame).

States are merge-frame arrays ``(x, y, heading, speed, accel, length)`` by vehicle id, as the
plugin (:mod:`cei_sumo.control.plugin`) reads them for one merge area.
"""

from __future__ import annotations

import math

import numpy as np

from .records import gap_ttc_s


def select_others(own_id: str, own: np.ndarray, candidates: dict, lane_width_m: float, k: int,
                  range_m: float, band_left_m: float | None = None) -> list[str]:
    """Ids of up to ``k`` perceived vehicles around ``own`` (merge-frame states by id).

    Only vehicles in the two-lane band (``-band_left_m <= x <= 2 lw``; ``band_left_m`` defaults
    to ``lw``; the plugin passes ``lw/2 + w/2``: a vehicle of width ``w`` in a lane further left
    counts once its body reaches the through lane; ``x <= 2 lw``: not yet on an angled ramp)
    count. In this order, each if it exists within ``range_m`` longitudinally: the nearest
    vehicle ahead in the through lane (leader), the nearest behind in the through lane
    (follower), the nearest in the merge lane (ahead, beside or behind); then, while slots are
    left, the nearest of the rest.

    A vehicle **behind in the driver's own lane** (centre at least its own length behind) is not
    perceived as a conflict: keeping the gap is its driver's task, as in car following. This is
    the traffic extension's rule (the paper has one other vehicle, never behind in the same
    lane at the start): with a CEI vehicle queued behind, a slow merging driver's belief about
    it (constant speed, spread ``a_c t^2 / 2``) reached through its own position within the
    horizon whatever the plan, every solve failed and the emergency-plan / retry cycle repeated
    for as long as the queue stood. The lane is the through lane when ``x < lw/2``, else the
    merge lane.
    """
    y0 = own[1]
    left = lane_width_m if band_left_m is None else band_left_m
    half = lane_width_m / 2.0
    own_through = own[0] < half

    def behind_in_own_lane(s) -> bool:
        return (s[0] < half) == own_through and y0 - s[1] >= s[5]

    near = [(abs(s[1] - y0), vid) for vid, s in candidates.items()
            if vid != own_id and abs(s[1] - y0) <= range_m and -left <= s[0] <= 2.0 * lane_width_m
            and not behind_in_own_lane(s)]
    near.sort()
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


def time_to_collision_s(own_id: str, states: dict, half_lane_m: float) -> float:
    """Smallest time to collision of ``own_id`` with the nearest vehicle ahead and the nearest
    behind in its lane (``|x - x_own| < lw/2``): bumper-to-bumper gap over closing speed, for
    pairs closing in; ``nan`` if none closes in, s."""
    own = states[own_id]
    same = [s for k, s in states.items() if k != own_id and abs(s[0] - own[0]) < half_lane_m]
    ahead = min((s for s in same if s[1] > own[1]), key=lambda s: s[1], default=None)
    behind = max((s for s in same if s[1] <= own[1]), key=lambda s: s[1], default=None)
    best = math.nan
    for other in (ahead, behind):
        if other is None:
            continue
        front, back = (other, own) if other[1] > own[1] else (own, other)
        gap = front[1] - back[1] - 0.5 * (front[5] + back[5])
        closing = back[3] - front[3]
        if closing > 0.0:
            ttc = float(gap_ttc_s(max(gap, 0.0), closing))
            best = ttc if not ttc >= best else best
    return float(best)
