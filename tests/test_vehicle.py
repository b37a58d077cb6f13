"""Kinematic bicycle, RK4 and pure pursuit (SPEC section 2): cei_sumo.model.vehicle.

Pure numpy/scipy/CasADi, no SUMO. Reference numbers are pinned by hand in the tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cei_sumo.model import vehicle as V
from cei_sumo.model.keep_lane import KeepLaneDriver
from cei_sumo.params import STEP_S, PurePursuitParams, VehicleParams

VEH = VehicleParams()
PP = PurePursuitParams()
ALONG = math.pi / 2


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic least-squares circle ``(cx, cy, R)`` through the points (Kasa fit)."""
    a = np.column_stack([2 * x, 2 * y, np.ones_like(x)])
    (cx, cy, c), *_ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    return float(cx), float(cy), float(math.sqrt(c + cx * cx + cy * cy))


def simulate(state0, inputs, dt_s=STEP_S) -> np.ndarray:
    """States ``(n + 1, 4)`` of ``V.step`` applied to the input rows one by one."""
    out = [np.asarray(state0, dtype=float)]
    for u in inputs:
        out.append(V.step(out[-1], u, VEH, dt_s))
    return np.array(out)


# -- steady-state turning ------------------------------------------------------------------------


def test_full_steer_drives_the_centre_on_a_circle_of_the_bicycle_radius():
    # By hand: phi = 10 deg, l_r = l_f = 1.5 m -> beta = atan(tan(10 deg) * 1.5 / 3) = 0.0879372 rad,
    # R = l_r / sin(beta) = 1.5 / 0.0878239 = 17.0798 m (the rear axle runs on
    # wheelbase / tan(phi) = 17.0138 m; sqrt(17.0138^2 + 1.5^2) = 17.0798 m for the centre).
    r_hand_m = 17.0798
    beta = math.atan(math.tan(math.radians(10.0)) * 1.5 / 3.0)
    assert 1.5 / math.sin(beta) == pytest.approx(r_hand_m, abs=1e-4)

    n = int(round(20.0 / STEP_S))  # 20 s at 10 m/s: about 1.9 turns
    states = simulate([0.0, 0.0, ALONG, 10.0], np.tile([0.0, 0.0, 1.0], (n, 1)))
    cx, cy, r = fit_circle(states[:, 0], states[:, 1])
    assert r == pytest.approx(r_hand_m, abs=0.01)
    # Every sample lies on that circle, and u_s = +1 turns left (counter-clockwise): the centre
    # of the circle is on -x of a vehicle heading +y, behind it by l_r (the rear-axle line).
    dist = np.hypot(states[:, 0] - cx, states[:, 1] - cy)
    assert np.ptp(dist) < 1e-6
    assert cx == pytest.approx(-17.0138, abs=0.01)
    assert cy == pytest.approx(-1.5, abs=0.01)
    # Yaw rate v sin(beta) / l_r = 0.5855 rad/s by hand: the heading after 20 s.
    assert states[-1, 2] - ALONG == pytest.approx(20.0 * 10.0 * math.sin(beta) / 1.5, rel=1e-9)
    assert states[-1, 2] - ALONG == pytest.approx(11.710, abs=1e-3)
    np.testing.assert_allclose(states[:, 3], 10.0)  # no drag: speed held


def test_opposite_steering_mirrors_the_trajectory():
    n = 300
    left = simulate([0.0, 0.0, ALONG, 15.0], np.tile([0.2, 0.0, 0.6], (n, 1)))
    right = simulate([0.0, 0.0, ALONG, 15.0], np.tile([0.2, 0.0, -0.6], (n, 1)))
    np.testing.assert_allclose(right[:, 0], -left[:, 0], atol=1e-9)
    np.testing.assert_allclose(right[:, 1], left[:, 1], atol=1e-9)
    np.testing.assert_allclose(right[:, 2] - ALONG, -(left[:, 2] - ALONG), atol=1e-12)
    assert left[-1, 0] < -1.0  # left = towards -x for a vehicle heading +y


# -- integration accuracy ------------------------------------------------------------------------


def varying_inputs(n: int) -> np.ndarray:
    t = np.arange(n) * STEP_S
    return np.column_stack([
        0.5 + 0.5 * np.sin(1.3 * t),
        0.3 * (1 + np.cos(0.7 * t)) * (t > 2.0),
        0.8 * np.sin(2.1 * t),
    ])


def test_rk4_at_50_hz_matches_a_tight_tolerance_reference_within_a_micrometre():
    n = int(round(5.0 / STEP_S))
    inputs = varying_inputs(n)
    state0 = np.array([3.5, 10.0, ALONG, 20.0])
    coarse = simulate(state0, inputs)

    # Independent reference: DOP853 at 1e-13 tolerance over each 20 ms hold of the same inputs.
    ref = [state0]
    for u in inputs:
        sol = solve_ivp(lambda _t, s: V.derivatives(s, u, VEH), (0.0, STEP_S), ref[-1],
                        method="DOP853", rtol=1e-13, atol=1e-13)
        ref.append(sol.y[:, -1])
    ref = np.array(ref)
    assert coarse[:, 3].min() > 0  # the clamp at v = 0 never acts here
    pos_err = np.abs(coarse[:, :2] - ref[:, :2]).max()
    assert pos_err < 1e-6
    assert np.abs(coarse[:, 2] - ref[:, 2]).max() < 1e-8

    # And RK4 at 0.02 / 64 s agrees with it even better; halving the step divides the error by
    # about 2^4 = 16 (a fourth-order method).
    def rk4_sub(h, sub):
        out, s = [state0], state0
        for u in inputs:
            for _ in range(sub):
                s = np.array(V.rk4(tuple(s), tuple(u), VEH, h))
            out.append(s)
        return np.array(out)

    fine = rk4_sub(STEP_S / 64, 64)
    assert np.abs(fine[:, :2] - ref[:, :2]).max() < 1e-10
    half = rk4_sub(STEP_S / 2, 2)
    ratio = pos_err / np.abs(half[:, :2] - ref[:, :2]).max()
    assert 10.0 < ratio < 22.0


# -- pure-pursuit lane change --------------------------------------------------------------------


def test_pure_pursuit_lane_change_of_one_lane_width_at_desired_speed_takes_2_84_s():
    # Measured once (0.02 s steps): from x = 3.5 m (merge-lane centre) to target x = 0 at 27.8 m/s
    # the centre crosses the marking x = 1.75 m after 1.36 s, reaches 95 % of the change
    # (x <= 0.175 m) after 2.84 s and 99 % after 3.14 s; it overshoots by 0.15 m (4 %).
    # The belief's lane-change duration of 3 s (BeliefParams.lane_change_duration_s, eq. 5)
    # is thus about the time this pursuit controller needs for a full lane change
    # (between 95 % and 99 % done): the belief assumes the other driver changes lanes the
    # way our own "continue the plan" controller does.
    n = int(round(8.0 / STEP_S))
    states, inputs = V.rollout(np.array([3.5, 0.0, ALONG, 27.8]), n, 0.0, 0.0, 0.0, VEH, PP)
    x = states[0, :, 0]
    t = np.arange(n + 1) * STEP_S

    def first_time(mask):
        assert mask.any()
        return t[np.argmax(mask)]

    assert first_time(x <= 0.05 * 3.5) == pytest.approx(2.84, abs=0.1)
    assert first_time(x <= 1.75) == pytest.approx(1.36, abs=0.1)
    assert 3.0 < first_time(x <= 0.01 * 3.5) < 3.3
    assert -0.175 < x.min() < 0.0  # overshoot stays within the 5 % band
    assert abs(x[-1]) < 0.01  # settled on the target line
    # Never more than the 10 deg limit, heading within a few degrees of the road.
    assert np.abs(inputs[0, :, 2]).max() <= 1.0
    assert np.degrees(np.abs(states[0, :, 2] - ALONG).max()) < 5.0
    np.testing.assert_allclose(states[0, :, 3], 27.8)

    # KeepLaneDriver with a lane change scripted from the start is the same controller.
    driver = KeepLaneDriver(3.5, VEH, PP, change_at_y_m=0.0, change_to_x_m=0.0)
    s = states[0, 0]
    for k in range(n):
        u = driver.step(s)
        np.testing.assert_allclose(u, inputs[0, k], atol=1e-12)
        s = V.step(s, u, VEH)
    np.testing.assert_allclose(s, states[0, -1], atol=1e-9)


def test_keep_lane_driver_switches_target_at_the_scripted_y():
    driver = KeepLaneDriver(3.5, VEH, PP, change_at_y_m=100.0, change_to_x_m=0.0)
    on_centre = np.array([3.5, 50.0, ALONG, 20.0])
    assert driver.step(on_centre)[2] == pytest.approx(0.0, abs=1e-12)
    assert driver.trace() == {"target_x": 3.5}
    u = driver.step(np.array([3.5, 100.0, ALONG, 20.0]))
    assert u[2] > 0  # steer left, towards x = 0
    assert driver.trace() == {"target_x": 0.0}
    assert u[0] == 0.0 and u[1] == 0.0


# -- limits ----------------------------------------------------------------------------------------


def test_speed_never_goes_below_zero_under_full_braking():
    states = simulate([0.0, 0.0, ALONG, 3.0], np.tile([0.0, 1.0, 0.3], (100, 1)))
    assert states[:, 3].min() >= 0.0
    # 3 m/s at 6 m/s^2: stopped after 0.5 s = 25 steps, then stays put: a stopped vehicle that
    # keeps braking does not creep backwards (position and heading frozen).
    stop = int(np.argmax(states[:, 3] < 1e-12))
    assert stop == 25
    np.testing.assert_allclose(states[stop:, :3], np.broadcast_to(states[stop, :3], states[stop:, :3].shape),
                               rtol=0, atol=1e-12)
    # The braking distance v^2 / (2 d) = 0.75 m (RK4 is exact for constant deceleration; the
    # path is curved, summed here as chords of 2 cm).
    path = np.hypot(*np.diff(states[:, :2], axis=0).T).sum()
    assert path == pytest.approx(0.75, abs=1e-6)
    # Stopping inside a step: from 0.05 m/s full braking stops after 1/120 s; the vehicle
    # moves forward by v^2 / (2 v / dt) over the step and never backwards.
    s1 = V.step(np.array([0.0, 0.0, ALONG, 0.05]), [0.0, 1.0, 0.0], VEH)
    assert s1[3] == 0.0
    assert 0.0 < s1[1] <= 0.05 * STEP_S / 2 + 1e-15

    rolled, rolled_inputs = V.rollout(np.array([0.0, 0.0, ALONG, 3.0]), 100, 0.0, 1.0, 0.0, VEH, PP)
    assert rolled[0, :, 3].min() == 0.0
    assert rolled_inputs[0, -1, 1] == 0.0  # no braking once stopped (no reversing)


def test_inputs_are_clipped_to_their_ranges():
    s = np.array([1.0, 2.0, ALONG + 0.1, 10.0])
    for raw, clipped in [
        ([5.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
        ([-2.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        ([0.0, 3.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, -1.0, 0.0], [0.0, 0.0, 0.0]),
        ([0.0, 0.0, 4.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, -4.0], [0.0, 0.0, -1.0]),
    ]:
        np.testing.assert_array_equal(V.step(s, raw, VEH), V.step(s, clipped, VEH))
    # Clipping really limits: full throttle for one step adds exactly 1.5 m/s^2 * 0.02 s.
    assert V.step(s, [9.0, 0.0, 0.0], VEH)[3] == pytest.approx(10.0 + 1.5 * STEP_S, abs=1e-12)
    # Pure pursuit never asks for more than the steering limit, however far the target.
    far = V.pure_pursuit_steer((40.0, 0.0, ALONG, 5.0), -40.0, VEH, PP)  # L_d = 10 m: phi = 31 deg
    assert far == pytest.approx(1.0)


def test_step_is_vectorised_over_candidates():
    states = np.array([[0.0, 0.0, ALONG, 10.0], [3.5, 5.0, ALONG + 0.05, 20.0]])
    inputs = np.array([[1.0, 0.0, 0.2], [0.0, 0.5, -0.7]])
    both = V.step(states, inputs, VEH)
    for k in range(2):
        np.testing.assert_array_equal(both[k], V.step(states[k], inputs[k], VEH))


# -- CasADi form of the same step ----------------------------------------------------------------


@pytest.mark.parametrize("u_accel, u_brake, target_x", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 3.5),
                                                        (0.3, 0.2, 0.0)])
def test_casadi_pursuit_rollout_equals_numpy_rollout(u_accel, u_brake, target_x):
    n = 200
    rollouts = V.CasadiRollouts(VEH, PP, n)
    s0 = np.array([3.4, 50.0, ALONG + 0.02, 3.0])
    states, inputs = rollouts.pursuit(s0, u_accel, u_brake, target_x)
    ref_states, ref_inputs = V.rollout(s0, n, u_accel, u_brake, target_x, VEH, PP)
    assert states.shape == (n + 1, 4) and inputs.shape == (n, 3)
    np.testing.assert_allclose(states, ref_states[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(inputs, ref_inputs[0], rtol=0, atol=1e-9)


def test_casadi_open_loop_equals_numpy_step_including_clipping_and_stop():
    n = 200
    rng = np.random.default_rng(1)
    inputs = np.column_stack([rng.uniform(-0.5, 1.5, n), rng.uniform(-0.5, 1.5, n), rng.uniform(-2, 2, n)])
    s0 = np.array([3.4, 50.0, ALONG + 0.02, 3.0])
    out = V.CasadiRollouts(VEH, PP, n).open_loop(s0, inputs)
    ref = simulate(s0, inputs)
    assert ref[:, 3].min() == 0.0  # the sequence brakes to a stop: the clamp is exercised
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9)
