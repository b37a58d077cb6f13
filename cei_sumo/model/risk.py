"""Perceived risk of a plan against a belief, eqs. (8)-(10) and SPEC section 5.

Each formula is written **once** against an array namespace ``xp`` (:data:`.mathns.NUMPY` or
:data:`.mathns.CASADI`): the per-step evaluator calls it with numpy arrays, the planner with
CasADi ``SX`` symbols, so that the optimiser and the evaluator agree (SPEC section 5). The
functions use only arithmetic, ``xp.tanh``, ``xp.erf``, ``xp.exp``, ``xp.sqrt`` and
``xp.fmax``; all of them broadcast over numpy arrays.

- **Collision** (eq. 8), per plan point ``n`` and lane ``l``::

      P_s    = 1/2 [erf((y_p + L - mu) / (s sqrt 2)) - erf((y_p - L - mu) / (s sqrt 2))]
      P      = 1/2 [P_sigma + P_3sigma]
      f_lat  = 1/2 - 1/2 tanh(20 (|x_p - x_lc| - Delta)),  Delta = 0.25 + lw/2 + vw/2
      r_col  = gamma_l P f_lat

  ``P_s`` is the probability that the other vehicle's centre, ``N(mu, s^2)``, lies in
  ``[y_p - L, y_p + L]`` with ``L`` the vehicle length. ``|d|`` is smoothed to
  ``sqrt(d^2 + SMOOTH_ABS_EPS)`` in numpy *and* CasADi. ``sigma`` is floored at
  :data:`MIN_SIGMA_M` so that ``sigma = 0`` cannot give ``0/0``.
- **Road boundary**, SPEC section 5's corrected eq. (9) with outward sigmoids::

      s_lb     = 1/2 - 1/2 tanh(10 (x + lw/2))
      s_rb     = 1/2 + 1/2 tanh(10 (x - lw/2))
      s_m,lat  = 1/2 - 1/2 tanh(0.5 (x - lw/2 + 1))
      s_m,lon  = 1/2 + 1/2 tanh(0.05 (y - l_ml + 25))
      s_re     = 1/2 + 1/2 tanh(10 (x - 3 lw/2))          (added, see below)
      r_bound  = s_rb (1 - exp(-4 (s_m,lat^2 + s_m,lon^2))) + s_lb + s_re

  ``s_rb`` switches on at the lane marking between the two lanes (not at the merge lane's
  outer edge): in the merge lane the risk is the shallow ``1 - exp(...)`` term, which rises
  towards the merge lane's end. As printed (and as SPEC keeps it), nothing rises at the merge
  lane's *outer* (right) edge: ``s_m,lat`` decreases with ``x``, so the risk there is
  ``~0.01`` before ``y = 250``. Fig. 2B shows the risk rising to 1 outside the road on both
  sides, and without that edge the planner found plans that leave the road to the right
  (``x ~ 4.9``, heading -0.35 rad: lane-crossing risk 0 by the heading factor, boundary risk
  ~0). So the outer edge gets the same steep sigmoid as the left edge, ``s_re``, centred on
  the merge lane's outer edge ``x = 3 lw / 2``. It is ``< 1e-15`` at the merge-lane centre, so
  every reference value of SPEC section 5 is unchanged. The through road's right edge beyond
  the merge lane's end is covered by ``s_m,lon -> 1``.
- **Lane crossing**, eq. (10) as printed, summed over the lane centres ``{0, lw}``::

      f_cr    = sum_l (1 - exp(-20 (x - x_lc)^2 / 2))
      f_h     = exp(-500 (theta - pi/2)^2)
      r_cross = f_h (f_cr - 1)

The driver's perceived risk is the exact max over plan points (and lanes) of each part
(:func:`perceived_risk`, numpy only). The planner instead constrains every point (and lane)
separately with the per-point formulas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import TrackParams, VehicleParams
from .belief import Belief
from .mathns import NUMPY

SMOOTH_ABS_EPS = 1e-4
"""``|d| ~ sqrt(d^2 + eps)`` in the lateral collision factor (SPEC section 5: smooth ``|x|``
as ``sqrt(x^2 + 1e-4)``). Used by both numpy and CasADi, so optimiser and evaluator agree."""

MIN_SIGMA_M = 1e-9
"""Floor of the belief spread ``sigma`` in the collision probability, m: keeps the erf
arguments finite at ``sigma = 0`` (``t = 0``). Belief points start one step ahead
(``sigma = a_c dt^2 / 2 = 2e-4 m`` at the defaults), far above this floor."""

_SQRT2 = math.sqrt(2.0)
_HALF_PI = 0.5 * math.pi


def smooth_abs(d, xp=NUMPY):
    """``sqrt(d^2 + SMOOTH_ABS_EPS)``: a smooth ``|d|`` (differs from ``|d|`` by < 0.01)."""
    return xp.sqrt(d * d + SMOOTH_ABS_EPS)


def longitudinal_probability(y_p, mu, sigma, vehicle: VehicleParams, xp=NUMPY):
    """``1/2 [P_sigma + P_3sigma]`` of eq. (8): the equal-weight ``sigma``/``3 sigma`` mixture.

    ``P_s = 1/2 [erf((y_p - mu + L) / (s sqrt 2)) - erf((y_p - mu - L) / (s sqrt 2))]`` is the
    probability that ``N(mu, s^2)`` lies in ``[y_p - L, y_p + L]``, ``L`` the vehicle length;
    the ``3 sigma`` arguments are the ``sigma`` ones divided by 3. Independent of the lane
    (both lanes share ``mu`` and ``sigma``). ``sigma`` is floored at :data:`MIN_SIGMA_M`.
    """
    half = vehicle.length_m
    scale = 1.0 / (_SQRT2 * xp.fmax(sigma, MIN_SIGMA_M))
    d = y_p - mu
    hi = (d + half) * scale
    lo = (d - half) * scale
    return 0.25 * ((xp.erf(hi) - xp.erf(lo)) + (xp.erf(hi / 3.0) - xp.erf(lo / 3.0)))


def lateral_factor(x_p, x_lane, vehicle: VehicleParams, track: TrackParams, xp=NUMPY):
    """``f_lat = 1/2 - 1/2 tanh(20 (|x_p - x_lc| - Delta))``, ``Delta = 0.25 + lw/2 + vw/2``.

    ``|.|`` is :func:`smooth_abs`.
    """
    delta = 0.25 + 0.5 * track.lane_width_m + 0.5 * vehicle.width_m
    return 0.5 - 0.5 * xp.tanh(20.0 * (smooth_abs(x_p - x_lane, xp) - delta))


def collision_risk(
    x_p, y_p, mu, sigma, gamma_lane, x_lane, vehicle: VehicleParams, track: TrackParams, xp=NUMPY
):
    """Eq. (8) for one plan point and one lane: ``gamma * 1/2 [P_sigma + P_3sigma] * f_lat``.

    Element-wise: with numpy, ``gamma_lane`` of shape ``(N, 2)``, ``x_lane`` of shape ``(2,)``
    and the rest ``(N, 1)`` gives all lanes at once. With CasADi, all arguments may be ``SX``.
    """
    return gamma_lane * longitudinal_probability(y_p, mu, sigma, vehicle, xp) * lateral_factor(
        x_p, x_lane, vehicle, track, xp
    )


def road_boundary_risk(x_p, y_p, track: TrackParams, xp=NUMPY):
    """SPEC section 5's corrected eq. (9) (outward edge sigmoids); see the module docstring."""
    half_lw = 0.5 * track.lane_width_m
    s_lb = 0.5 - 0.5 * xp.tanh(10.0 * (x_p + half_lw))
    s_rb = 0.5 + 0.5 * xp.tanh(10.0 * (x_p - half_lw))
    s_lat = 0.5 - 0.5 * xp.tanh(0.5 * (x_p - half_lw + 1.0))
    s_lon = 0.5 + 0.5 * xp.tanh(0.05 * (y_p - track.merge_lane_length_m + 25.0))
    s_re = 0.5 + 0.5 * xp.tanh(10.0 * (x_p - 3.0 * half_lw))
    return s_rb * (1.0 - xp.exp(-4.0 * (s_lat * s_lat + s_lon * s_lon))) + s_lb + s_re


def lane_crossing_risk(x_p, theta_p, track: TrackParams, xp=NUMPY):
    """Eq. (10) as printed: ``f_h (f_cr - 1)``, ``f_cr`` summed over the lane centres."""
    f_cr = 0.0
    for x_lc in track.lane_centres_m:
        d = x_p - x_lc
        f_cr = f_cr + (1.0 - xp.exp(-10.0 * (d * d)))  # -20 d^2 / 2
    dh = theta_p - _HALF_PI
    return xp.exp(-500.0 * (dh * dh)) * (f_cr - 1.0)


@dataclass(frozen=True)
class PerceivedRisk:
    """The driver's perceived risk: each part the max over plan points (and lanes)."""

    collision: float
    boundary: float
    crossing: float

    def max(self) -> float:
        """The largest of the three parts."""
        return max(self.collision, self.boundary, self.crossing)

    def exceeds(self, rho: float) -> bool:
        """True when any part is above the threshold ``rho`` (strictly)."""
        return self.collision > rho or self.boundary > rho or self.crossing > rho


def collision_per_point(plan_x, plan_y, mu, sigma, gamma, vehicle: VehicleParams, track: TrackParams) -> np.ndarray:
    """Numpy eq. (8) per plan point, max over the two lanes: ``(N,)``, or ``(K, N)`` for ``K``
    other vehicles at once (``mu``, ``sigma`` ``(K, N)``, ``gamma`` ``(K, N, 2)``).

    ``plan_x``, ``plan_y`` are ``(N,)``; ``gamma`` is per lane (through, merge) in its last axis.
    """
    p_lon = longitudinal_probability(plan_y, mu, sigma, vehicle)
    # lateral factor of both lanes in one broadcast: (N, 1) against (2,)
    f_lat = lateral_factor(plan_x[:, None], np.asarray(track.lane_centres_m), vehicle, track)
    return p_lon * (gamma * f_lat).max(axis=-1)  # p_lon >= 0 is common to both lanes


def risk_per_point(
    plan_x: np.ndarray,
    plan_y: np.ndarray,
    plan_heading: np.ndarray,
    mu: np.ndarray,
    sigma: np.ndarray,
    gamma: np.ndarray,
    vehicle: VehicleParams,
    track: TrackParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numpy ``(collision, boundary, crossing)``, each ``(N,)``; collision is max over lanes.

    Plain arrays in, plain arrays out (the evaluator's hot path): ``plan_*``, ``mu`` and
    ``sigma`` are ``(N,)``, ``gamma`` is ``(N, 2)`` (through lane, merge lane). The lane
    centres are ``track.lane_centres_m``.
    """
    collision = collision_per_point(plan_x, plan_y, mu, sigma, gamma, vehicle, track)
    boundary = road_boundary_risk(plan_x, plan_y, track)
    crossing = lane_crossing_risk(plan_x, plan_heading, track)
    return collision, boundary, crossing


def perceived_risk(
    plan_x: np.ndarray,
    plan_y: np.ndarray,
    plan_heading: np.ndarray,
    belief: Belief,
    vehicle: VehicleParams,
    track: TrackParams,
) -> PerceivedRisk:
    """Numpy evaluator: exact max over the plan points of each risk part (eqs. 8-10).

    The plan points must be at the belief's times (``len(plan_x) == len(belief.t_s)``).
    """
    collision, boundary, crossing = risk_per_point(
        plan_x, plan_y, plan_heading, belief.mu_m, belief.sigma_m, belief.gamma, vehicle, track
    )
    return PerceivedRisk(
        collision=float(collision.max()), boundary=float(boundary.max()), crossing=float(crossing.max())
    )
