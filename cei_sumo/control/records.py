"""What the plugin records per merge, and when it hands a vehicle back (:mod:`cei_sumo.control.plugin`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


TTC_WINDOW_S = 3.0
"""How long after the lane crossing the time to collision is watched, s."""
NEAR_MISS_GAP_M = 5.0
"""A merge is a near miss when a bumper-to-bumper gap at the crossing is below this, m ..."""
NEAR_MISS_TTC_S = 1.5
"""... or the time to collision within ``TTC_WINDOW_S`` after it falls below this, s."""


def gap_ttc_s(gap_m: np.ndarray, closing_speed_mps: np.ndarray) -> np.ndarray:
    """Time to collision: bumper-to-bumper gap over closing speed; ``inf`` when the gap is not
    closing (arrays or scalars), s."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(closing_speed_mps > 0, gap_m / closing_speed_mps, np.inf)


def is_near_miss(leader_gap_m: float, follower_gap_m: float, ttc_min_s: float) -> bool:
    """Whether a merge came close: a gap at the crossing below ``NEAR_MISS_GAP_M`` or a time to
    collision after it below ``NEAR_MISS_TTC_S`` (nan values do not count)."""
    return bool(leader_gap_m < NEAR_MISS_GAP_M or follower_gap_m < NEAR_MISS_GAP_M or ttc_min_s < NEAR_MISS_TTC_S)


@dataclass(frozen=True)
class HandBack:
    """When a driven vehicle goes back to SUMO's models (module docstring)."""

    lateral_tol_m: float = 0.15
    """Largest distance of the centre from the through-lane centre, m."""
    heading_tol_rad: float = 0.01
    """Largest heading deviation from the road direction, rad."""
    calm_steps: int = 25
    """Steps with the plan continued and the perceived risk ``<= rho`` (0.5 s at 50 Hz)."""
    max_sumo_decel_mps2: float = 2.0
    """SUMO's car-following speed behind the current leader may be at most this much below the
    current speed per second (else the hand-back waits: SUMO would brake at once), m/s^2."""
    handover_max_s: float = 10.0
    """Longest hand-over phase (speed matched to SUMO's choice) before handing back anyway, s."""
    end_margin_m: float = 10.0
    """Hand back unconditionally when the front is this close to the end of the through road, m."""
    stall_speed_mps: float = 0.5
    """A merging vehicle still in the merge lane below this speed is standing, m/s."""
    stall_s: float = 5.0
    """Hand a merging vehicle back (``reason = "stalled"``) once it has stood this long in the
    merge lane: the model can stop before a short acceleration lane's end and not start again
    (a local optimum of its plan); SUMO's lane-change model then finishes the merge instead of
    the vehicle blocking the ramp until SUMO teleports it, s."""


@dataclass
class MergeRecord:
    """What happened to one driven vehicle (merge frame, SI)."""

    vehicle_id: str
    role: str
    """``merge`` (taken over in the merge lane) or ``through``."""
    area: str = ""
    """The merge area (its merge edge id) the vehicle was taken over in."""
    take_over_t_s: float = math.nan
    take_over_y_m: float = math.nan
    take_over_speed_mps: float = math.nan
    crossing_t_s: float = math.nan
    """Last crossing of the lane marking ``x = lw/2`` into the through lane."""
    crossing_y_m: float = math.nan
    leader_gap_m: float = math.nan
    """Bumper-to-bumper gap to the through-lane leader at the crossing (nan: none)."""
    follower_gap_m: float = math.nan
    """Bumper-to-bumper gap to the through-lane follower at the crossing (nan: none)."""
    follower_id: str = ""
    leader_id: str = ""
    ttc_min_after_crossing_s: float = math.nan
    """Smallest time to collision with the vehicle ahead or behind in the through lane (the same
    lane, closing in) over ``TTC_WINDOW_S`` after the crossing, whoever drives by then (nan: never
    closing), s."""
    aborts: int = 0
    """Crossings back into the merge lane."""
    collision_with: str = ""
    """The first vehicle our own oriented-rectangle check found it overlapping."""
    max_others: int = 0
    """Most other vehicles perceived at once."""
    hand_back_t_s: float = math.nan
    hand_back_y_m: float = math.nan
    hand_back_speed_mps: float = math.nan
    hand_back_reason: str = ""
    handover_s: float = 0.0
    """Length of the hand-over phase (speed matched to SUMO's) before the hand-back, s."""
    jump_position_m: float = math.nan
    """After hand-back: SUMO's position minus the position extrapolated with the speed and
    heading at hand-back, one step later (centre, m). When SUMO's lane-change model changes
    lanes in that first step (``lane_change_at_hand_back``; LC2013 changes lanes in one step),
    the lane's offset is taken out: the jump is the hand-back's, not the lane change's."""
    jump_lateral_m: float = math.nan
    """After hand-back: change of the lateral position ``x`` in that step (lane offset taken
    out, as above), m."""
    waited_s: float = 0.0
    """Longest time waited in the merge lane, slower than ``waiting_speed_mps``
    (:class:`~cei_sumo.params.TrafficBehaviourParams`; counted only with a behaviour on), s."""
    yields: int = 0
    """Through-lane vehicles asked to yield to it (``yielding``)."""
    rho_max_used: float = 0.0
    """Highest risk threshold its impatience reached (0: no impatience)."""
    guard_steps: int = 0
    """Steps in which one of the plugin's guards overrode the model's inputs: the car-following
    guard braked harder (the leader in the own lane closing in too fast for them;
    ``CEIPlugin._guard``) or the side guard steered back toward the merge lane (a through-lane
    vehicle beside; ``CEIPlugin._side_guard``)."""
    lane_change_at_hand_back: bool = False
    """SUMO changed the vehicle's lane in its first step after the hand-back (same road)."""
    jump_speed_mps: float = math.nan
    """After hand-back: SUMO's speed minus the speed at hand-back, one step later, m/s."""
    driver: dict = field(default_factory=dict)
    """The driver's summary: replans, emergency plans, solver failures and times."""
