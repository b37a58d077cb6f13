"""Belief about the other vehicle's future longitudinal position, eqs. (3)-(7), SPEC section 4.

One belief point per plan point, at the plan points' times ``t = dt, 2 dt, ...`` (``t = 0``
is never used: ``sigma(0) = 0`` gives NaN collision-risk derivatives). Every point is, per
lane, a Gaussian mixture over the other vehicle's longitudinal centre position with the same
mean ``mu`` and spread ``sigma`` in both lanes (the ``sigma``/``3 sigma`` mixture itself is
applied in :mod:`.risk`), weighted per lane by ``gamma in [0, 1]``.

Mean (eq. 3 with the desired-velocity rule)::

    mu(t) = y_o + v_o t + a_o t^2 / 2

except that the believed acceleration becomes 0 from ``t_end`` on, and the speed reached at
``t_end`` is held afterwards:

- ``a_o`` points toward ``v_d`` (``a_o > 0`` and ``v_o < v_d``, or ``a_o < 0`` and
  ``v_o > v_d``): ``t_end = t* = (v_d - v_o) / a_o``, speed held at ``v_d``;
- otherwise, ``a_o < 0`` (decelerating away from ``v_d``): ``t_end = v_o / |a_o|``, the stop;
  the position stays constant after it (believed speed never below 0);
- ``a_o >= 0`` away from ``v_d``: no ``t_end``, eq. (3) as printed.

The observed speed is clamped at 0 first (noise may make it slightly negative near a stop).

Spread (eq. 4): ``sigma(t) = a_c t^2 / 2``.

Lane weights (eqs. 5-7, SPEC section 4 rules 1-5). Column 0 is the through lane (centre
``x = 0``), column 1 the merge lane (centre ``x = lw``). With two lanes, the vehicle's
*own* lane is the one containing its centre (``x_o < lw/2`` -> through lane) and the
*other* lane is the only neighbour. Precedence, first match wins:

1. own lane: ``gamma = 1`` at every point (also for a through-lane vehicle that is, for
   whatever reason, in the merge lane: an observed position beats the role);
2. other lane is the merge lane and the observed vehicle is the through-lane vehicle
   (``other_is_merging`` False): ``gamma = 0``;
3. lane change in progress (``|theta_o - pi/2| > theta_t``) *toward* the other lane
   (``theta_o > pi/2`` moves toward ``-x``, i.e. toward the through lane): the other lane is
   the target, ``dt = dt_lc |x_o - x_lc| / lw`` with ``dt_lc = 3 s``, ``gamma = min(t/dt, 1)``.
   This also covers the aborted change of rule 5: a vehicle whose centre has already crossed
   into the through lane but whose heading points back toward the merge lane gets the merge
   lane as rule-3 target;
4. no lane change in progress, the merging vehicle in the merge lane: the through lane gets
   ``min(t/dt, 1) p_m(t)`` with ``dt_lc = 5 s`` and ``p_m = 1 - exp(-4 (mu(t)/l_ml)^2)``;
5. everything else gets 0: the lane just left (heading not pointing back toward it), and a
   lane the heading points *away* from (heading beyond the threshold toward the road edge:
   there is no neighbour lane in that direction, so no lane change toward the other lane is
   believed).

``dt -> 0`` is guarded (a vehicle at the target centre gets weight 1 at every point); with
two lanes it cannot occur for the other lane (its centre is at least ``lw/2`` away).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import BeliefParams, TrackParams
from .communication import Observation

MIN_LANE_CHANGE_TIME_S = 1e-9
"""Floor of the remaining lane-change duration ``dt`` of eq. (5), s: ``t / dt`` stays finite
and a vehicle already at the target lane centre gets ``gamma = min(t/dt, 1) = 1``."""


@dataclass(frozen=True)
class Belief:
    """Belief points at the plan points' times (merge frame, SI)."""

    t_s: np.ndarray
    """``(N,)`` times ahead of now of the belief points, s (first one step ahead, never 0)."""
    mu_m: np.ndarray
    """``(N,)`` mean longitudinal centre position, eq. (3) with the desired-velocity rule, m."""
    sigma_m: np.ndarray
    """``(N,)`` spread of eq. (4), ``a_c t^2 / 2``, m (the ``3 sigma`` part is in risk)."""
    gamma: np.ndarray
    """``(N, 2)`` lane weights; column 0 = through lane, column 1 = merge lane."""
    lane_centres_m: tuple[float, float]
    """Lateral centres of (through lane, merge lane), m."""


def believed_mean(
    y_o: float, v_o: float, a_o: float, t_s: np.ndarray, desired_speed_mps: float
) -> np.ndarray:
    """Mean believed position ``mu(t)`` (eq. 3 with the desired-velocity and stop rules).

    ``t_end`` is the time from which the believed acceleration is 0 (see module docstring);
    with ``te = min(t, t_end)``: ``mu = y_o + v_o te + a_o te^2/2 + (v_o + a_o te)(t - te)``.
    """
    v = max(float(v_o), 0.0)
    a = float(a_o)
    vd = float(desired_speed_mps)
    if (a > 0.0 and v < vd) or (a < 0.0 and v > vd):
        t_end = (vd - v) / a
    elif a < 0.0:
        t_end = v / -a
    else:
        return y_o + v * t_s + 0.5 * a * t_s * t_s
    te = np.minimum(t_s, t_end)
    return y_o + v * te + 0.5 * a * te * te + (v + a * te) * (t_s - te)


def believe(
    obs: Observation,
    t_s: np.ndarray,
    other_is_merging: bool,
    params: BeliefParams,
    track: TrackParams,
    desired_speed_mps: float,
) -> Belief:
    """Belief points at the times ``t_s`` (``(N,)``, all ``> 0``) from one observation.

    ``other_is_merging`` says whether the *observed* vehicle is the merging vehicle (rule 2
    and 4 of SPEC section 4). ``desired_speed_mps`` is the shared ``v_d``.
    """
    t = np.asarray(t_s, dtype=float)
    mu = believed_mean(obs.y_m, obs.speed_mps, obs.accel_mps2, t, desired_speed_mps)
    sigma = (0.5 * params.comfortable_accel_mps2) * (t * t)

    lw = track.lane_width_m
    centres = (0.0, lw)
    x_o = obs.x_m
    own = 0 if x_o < 0.5 * lw else 1
    other = 1 - own
    gamma = np.zeros((t.shape[0], 2))
    gamma[:, own] = 1.0

    if not (other == 1 and not other_is_merging):  # rule 2: merge lane 0 for the through vehicle
        dev = obs.heading_rad - 0.5 * math.pi
        toward_other = centres[other] - x_o  # > 0: the other lane is at +x
        if abs(dev) > params.heading_threshold_rad:
            # lane change in progress; dev > 0 (theta > pi/2) moves toward -x
            if (dev > 0.0) == (toward_other < 0.0):  # rule 3 (incl. aborted change, rule 5)
                dt = params.lane_change_duration_s * abs(toward_other) / lw
                gamma[:, other] = np.minimum(t / max(dt, MIN_LANE_CHANGE_TIME_S), 1.0)
            # else: heading points away from the other lane -> 0 (rule 5)
        elif own == 1 and other_is_merging:  # rule 4: merging vehicle, change not started
            dt = params.lane_change_duration_not_started_s * abs(toward_other) / lw
            ramp = np.minimum(t / max(dt, MIN_LANE_CHANGE_TIME_S), 1.0)
            q = mu / track.merge_lane_length_m
            gamma[:, other] = ramp * (1.0 - np.exp(-params.merge_probability_scale * (q * q)))
        # else: the lane just left, heading not pointing back -> 0 (rule 5)

    return Belief(t_s=t, mu_m=mu, sigma_m=sigma, gamma=gamma, lane_centres_m=centres)
