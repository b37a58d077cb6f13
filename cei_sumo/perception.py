"""Who a CEI driver perceives in traffic, and how close a merge came (pure numpy, merge frame).

States are merge-frame arrays ``(x, y, heading, speed, accel, length)`` by vehicle id, as the
plugin (:mod:`cei_sumo.plugin`) reads them for one merge area.
"""

from __future__ import annotations

import math

import numpy as np

from .metrics import time_to_collision_s as gap_ttc_s


def plan_meets_through_lane(plan: np.ndarray | None, step_s: float, reach_m: float) -> tuple[float, float] | None:
    """``(t, y)`` of the first point of a driver's plan (merge-frame states ``(n, >=2)``, one per
    step, the first one the previous step's) whose centre is within ``reach_m`` of the through
    lane's centre (``x <= reach_m``): where the plan starts to share the road with through-lane
    vehicles, ``t`` s from now. ``None`` without a plan or when the plan stays out of reach."""
    if plan is None or len(plan) == 0:
        return None
    inside = np.flatnonzero(np.asarray(plan)[:, 0] <= reach_m)
    if inside.size == 0:
        return None
    k = int(inside[0])
    return max(k - 1, 0) * step_s, float(plan[k][1])


def select_others(own_id: str, own: np.ndarray, candidates: dict, lane_width_m: float, k: int,
                  range_m: float, band_left_m: float | None = None,
                  meets_through_lane: tuple[float, float] | None = None) -> list[str]:
    """Ids of up to ``k`` perceived vehicles around ``own`` (merge-frame states by id).

    Only vehicles in the two-lane band (``-band_left_m <= x <= 2 lw``; ``band_left_m`` defaults
    to ``lw``; the plugin passes ``lw/2 + w/2``: a vehicle of width ``w`` in a lane further left
    counts once its body reaches the through lane; ``x <= 2 lw``: not yet on an angled ramp)
    count, within ``range_m`` longitudinally. In this order: the through-lane **leader** and
    **follower**, the nearest vehicle in the merge lane (ahead, beside or behind); then, while
    slots are left, the nearest of the rest.

    Leader and follower bound the gap the driver's plan merges into. ``meets_through_lane =
    (t, y)`` (:func:`plan_meets_through_lane`; the plugin passes it for a driver whose plan
    reaches the through lane): the leader is the through-lane vehicle nearest ahead of ``y``
    and the follower the nearest behind it, each at its position ``t`` s from now at its
    current speed. ``None`` (no plan, or a plan that stays out of the through lane's reach):
    ``t = 0`` and ``y`` the own position, the nearest ahead and behind now. (Decision, issue 13:
    a merging vehicle faster than the through lane plans to cross tens of metres ahead; the
    nearest through-lane vehicles *now* are then the ones it passes, while the vehicles bounding
    the gap its plan cuts into went unperceived until it was beside them: cut-ins 0.4-1.9 m
    behind a leader and rear-end collisions at a 100 % CEI share.)
    """
    y0 = own[1]
    t_ref, y_ref = (0.0, y0) if meets_through_lane is None else meets_through_lane
    left = lane_width_m if band_left_m is None else band_left_m
    near = [(abs(s[1] - y0), vid) for vid, s in candidates.items()
            if vid != own_id and abs(s[1] - y0) <= range_m and -left <= s[0] <= 2.0 * lane_width_m]
    near.sort()
    half = lane_width_m / 2.0
    chosen: list[str] = []
    through = [(s[1] + max(s[3], 0.0) * t_ref - y_ref, vid) for _, vid in near
               for s in (candidates[vid],) if s[0] < half]
    ahead = [(d, vid) for d, vid in through if d > 0.0]
    behind = [(-d, vid) for d, vid in through if d <= 0.0]
    for side in (ahead, behind):
        if side:
            chosen.append(min(side)[1])
    for _, vid in near:
        if vid not in chosen and candidates[vid][0] >= half:
            chosen.append(vid)
            break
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
