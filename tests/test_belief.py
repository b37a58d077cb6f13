"""Belief, eqs. (3)-(7) and SPEC section 4: mean, spread and the lane weights of each case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cei_sumo.model.belief import Belief, believe
from cei_sumo.model.communication import Observation
from cei_sumo.params import STEP_S, BeliefParams, TrackParams

BP = BeliefParams()
TR = TrackParams()
LW = TR.lane_width_m
VD = 27.8
T = np.arange(1, 351) * STEP_S
HALF_PI = math.pi / 2


def obs(x=LW, y=170.0, heading=HALF_PI, v=20.0, a=0.0) -> Observation:
    return Observation(x, y, heading, v, a, v, a, 0.0, 0.0)


def at(belief: Belief, t: float) -> int:
    i = int(np.argmin(np.abs(belief.t_s - t)))
    assert belief.t_s[i] == pytest.approx(t, abs=1e-9)
    return i


def test_shapes_and_times():
    b = believe(obs(), T, True, BP, TR, VD)
    assert b.t_s.shape == b.mu_m.shape == b.sigma_m.shape == (350,)
    assert b.gamma.shape == (350, 2)
    assert b.t_s[0] == pytest.approx(STEP_S) and b.t_s[-1] == pytest.approx(7.0)
    assert b.lane_centres_m == (0.0, LW)
    assert np.all(np.isfinite(b.mu_m)) and np.all(b.sigma_m > 0)


def test_mu_constant_acceleration_away_from_desired_speed():
    # faster than v_d and accelerating: eq. (3) as printed over the whole horizon
    b = believe(obs(y=100.0, v=30.0, a=0.8), T, True, BP, TR, VD)
    for t in (0.02, 1.0, 4.5, 7.0):
        assert b.mu_m[at(b, t)] == pytest.approx(100.0 + 30.0 * t + 0.5 * 0.8 * t * t, abs=1e-9)


def test_mu_zero_acceleration():
    b = believe(obs(y=50.0, v=VD, a=0.0), T, True, BP, TR, VD)
    assert b.mu_m == pytest.approx(50.0 + VD * T, abs=1e-9)


def test_mu_desired_velocity_rule_accelerating():
    v, a = 20.0, 2.0
    t_star = (VD - v) / a  # 3.9 s
    b = believe(obs(y=170.0, v=v, a=a), T, True, BP, TR, VD)
    for t in (1.0, 3.0, 3.9):
        assert b.mu_m[at(b, t)] == pytest.approx(170.0 + v * t + 0.5 * a * t * t, abs=1e-9)
    for t in (4.0, 6.0, 7.0):
        hand = 170.0 + v * t_star + 0.5 * a * t_star**2 + VD * (t - t_star)
        assert b.mu_m[at(b, t)] == pytest.approx(hand, abs=1e-9)
        # eq. (3) without the rule would be ahead by a (t - t*)^2 / 2
        assert 170.0 + v * t + 0.5 * a * t * t - hand == pytest.approx(0.5 * a * (t - t_star) ** 2, abs=1e-9)


def test_mu_desired_velocity_rule_decelerating():
    v, a = 32.0, -1.5
    t_star = (VD - v) / a  # 2.8 s
    b = believe(obs(y=0.0, v=v, a=a), T, False, BP, TR, VD)
    assert b.mu_m[at(b, 2.0)] == pytest.approx(v * 2.0 + 0.5 * a * 4.0, abs=1e-9)
    hand = v * t_star + 0.5 * a * t_star**2 + VD * (6.0 - t_star)
    assert b.mu_m[at(b, 6.0)] == pytest.approx(hand, abs=1e-9)


def test_mu_braking_to_a_stop_stays_stopped():
    v, a = 5.0, -2.0  # slower than v_d and braking: away from v_d, stops at 2.5 s
    b = believe(obs(y=10.0, v=v, a=a), T, True, BP, TR, VD)
    assert b.mu_m[at(b, 1.0)] == pytest.approx(10.0 + 5.0 - 1.0, abs=1e-9)
    for t in (2.5, 3.0, 7.0):
        assert b.mu_m[at(b, t)] == pytest.approx(10.0 + v * v / (2 * -a), abs=1e-9)
    assert np.all(np.diff(b.mu_m) >= -1e-12)


def test_negative_observed_speed_is_clamped():
    b = believe(obs(y=10.0, v=-0.2, a=0.0), T, True, BP, TR, VD)
    assert b.mu_m == pytest.approx(np.full(350, 10.0), abs=1e-12)


def test_sigma_eq4():
    b = believe(obs(), T, True, BP, TR, VD)
    for t in (0.02, 1.0, 7.0):
        assert b.sigma_m[at(b, t)] == pytest.approx(0.5 * BP.comfortable_accel_mps2 * t * t, abs=1e-12)
    b2 = believe(obs(), T, True, BeliefParams(comfortable_accel_mps2=2.5), TR, VD)
    assert b2.sigma_m == pytest.approx(2.5 * 0.5 * T**2)


# ---- lane weights: column 0 = through lane, column 1 = merge lane ----


def test_own_lane_weight_one():
    b = believe(obs(x=0.05), T, False, BP, TR, VD)  # through vehicle in the through lane
    assert np.all(b.gamma[:, 0] == 1.0)
    b = believe(obs(x=LW - 0.05), T, True, BP, TR, VD)  # merger in the merge lane
    assert np.all(b.gamma[:, 1] == 1.0)
    # x < lw/2 is the through lane
    b = believe(obs(x=0.5 * LW - 1e-6, heading=HALF_PI), T, True, BP, TR, VD)
    assert np.all(b.gamma[:, 0] == 1.0)


def test_merge_lane_zero_for_through_vehicle():
    for heading in (HALF_PI, HALF_PI - 0.1, HALF_PI + 0.1):  # also steering toward the merge lane
        b = believe(obs(x=0.3, heading=heading), T, False, BP, TR, VD)
        assert np.all(b.gamma[:, 0] == 1.0) and np.all(b.gamma[:, 1] == 0.0)


def test_lane_change_in_progress_ramp():
    x_o = 2.5
    heading = HALF_PI + 0.05  # > pi/2: moving toward -x, the through lane
    b = believe(obs(x=x_o, heading=heading), T, True, BP, TR, VD)
    dt = 3.0 * abs(x_o - 0.0) / LW  # eq. (5): 2.142857 s
    assert np.all(b.gamma[:, 1] == 1.0)
    for t in (0.02, 1.0, 2.0, 2.2, 5.0):
        assert b.gamma[at(b, t), 0] == pytest.approx(min(t / dt, 1.0), abs=1e-12)
    # no merge probability factor once the change has started (early in the merge lane too)
    b0 = believe(obs(x=x_o, y=5.0, heading=heading), T, True, BP, TR, VD)
    assert b0.gamma[:, 0] == pytest.approx(b.gamma[:, 0])


def test_lane_change_threshold():
    # just below theta_t: not started (rule 4 applies, with p_m < 1); just above: rule 3
    below = believe(obs(x=LW, heading=HALF_PI + 0.019), T, True, BP, TR, VD)
    above = believe(obs(x=LW, heading=HALF_PI + 0.021), T, True, BP, TR, VD)
    i = at(below, 1.0)
    assert above.gamma[i, 0] == pytest.approx(1.0 / 3.0, abs=1e-12)  # dt = 3 s
    assert below.gamma[i, 0] < 1.0 / 5.0  # dt = 5 s, times p_m < 1


def test_not_started_ramp_times_merge_probability():
    x_o, y_o, v = 3.4, 170.0, 20.0
    b = believe(obs(x=x_o, y=y_o, heading=HALF_PI, v=v, a=0.0), T, True, BP, TR, VD)
    dt = 5.0 * abs(x_o - 0.0) / LW  # 4.857 s
    assert np.all(b.gamma[:, 1] == 1.0)
    for t in (0.02, 1.0, 4.0, 6.0, 7.0):
        mu = y_o + v * t
        p_m = 1.0 - math.exp(-4.0 * (mu / 300.0) ** 2)
        assert b.gamma[at(b, t), 0] == pytest.approx(min(t / dt, 1.0) * p_m, abs=1e-12)
    # p_m is small at the start of the merge lane
    early = believe(obs(x=x_o, y=0.0, v=0.0), T, True, BP, TR, VD)
    assert early.gamma[:, 0].max() < 1e-9


def test_lane_just_left_gets_zero():
    # merger whose centre has crossed into the through lane, still moving toward -x
    b = believe(obs(x=1.0, heading=HALF_PI + 0.05), T, True, BP, TR, VD)
    assert np.all(b.gamma[:, 0] == 1.0) and np.all(b.gamma[:, 1] == 0.0)
    # and after the change, driving straight
    b = believe(obs(x=0.2, heading=HALF_PI), T, True, BP, TR, VD)
    assert np.all(b.gamma[:, 0] == 1.0) and np.all(b.gamma[:, 1] == 0.0)


def test_aborted_change_heading_back_to_lane_just_left():
    x_o = 1.0
    b = believe(obs(x=x_o, heading=HALF_PI - 0.05), T, True, BP, TR, VD)  # back toward +x
    dt = 3.0 * abs(x_o - LW) / LW  # 2.142857 s
    assert np.all(b.gamma[:, 0] == 1.0)
    for t in (0.5, 2.0, 3.0):
        assert b.gamma[at(b, t), 1] == pytest.approx(min(t / dt, 1.0), abs=1e-12)


def test_merger_in_merge_lane_heading_away_from_through_lane():
    # heading beyond the threshold toward +x (the road edge): no change toward the through lane
    b = believe(obs(x=3.0, heading=HALF_PI - 0.05), T, True, BP, TR, VD)
    assert np.all(b.gamma[:, 1] == 1.0) and np.all(b.gamma[:, 0] == 0.0)


def test_weights_in_unit_interval_everywhere():
    for x in np.linspace(-1.0, 5.0, 13):
        for h in (HALF_PI - 0.1, HALF_PI, HALF_PI + 0.1):
            for merging in (True, False):
                g = believe(obs(x=x, heading=h), T, merging, BP, TR, VD).gamma
                assert np.all((g >= 0.0) & (g <= 1.0))
