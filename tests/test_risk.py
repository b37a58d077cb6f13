"""Risk, eqs. (8)-(10) and SPEC section 5: hand computations, reference grid, numpy = CasADi."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from cei_sumo.model import risk
from cei_sumo.model.belief import Belief, believe
from cei_sumo.model.communication import Observation
from cei_sumo.model.mathns import CASADI
from cei_sumo.params import STEP_S, BeliefParams, TrackParams, VehicleParams

TR = TrackParams()
VP = VehicleParams()
LW = TR.lane_width_m
HALF_PI = math.pi / 2


def _tanh_sig(z: float) -> float:
    return 0.5 - 0.5 * math.tanh(z)


def hand_collision(x_p, y_p, mu, sigma, gamma, x_lane) -> float:
    L = 4.4
    p = 0.0
    for s in (sigma, 3 * sigma):
        p += 0.5 * 0.5 * (math.erf((y_p + L - mu) / (s * math.sqrt(2))) - math.erf((y_p - L - mu) / (s * math.sqrt(2))))
    delta = 0.25 + 3.5 / 2 + 1.8 / 2
    d = math.sqrt((x_p - x_lane) ** 2 + 1e-4)
    f_lat = 0.5 - 0.5 * math.tanh(20 * (d - delta))
    return gamma * p * f_lat


def hand_boundary(x, y) -> float:
    s_lb = 0.5 - 0.5 * math.tanh(10 * (x + 1.75))
    s_rb = 0.5 + 0.5 * math.tanh(10 * (x - 1.75))
    s_lat = 0.5 - 0.5 * math.tanh(0.5 * (x - 1.75 + 1))
    s_lon = 0.5 + 0.5 * math.tanh(0.05 * (y - 300 + 25))
    s_re = 0.5 + 0.5 * math.tanh(10 * (x - 5.25))  # merge lane's outer edge (added to eq. 9)
    return s_rb * (1 - math.exp(-4 * (s_lat**2 + s_lon**2))) + s_lb + s_re


def hand_crossing(x, theta) -> float:
    f_cr = sum(1 - math.exp(-20 * (x - c) ** 2 / 2) for c in (0.0, 3.5))
    return math.exp(-500 * (theta - HALF_PI) ** 2) * (f_cr - 1)


# ---- collision (eq. 8) ----


@pytest.mark.parametrize(
    "x_p, y_p, mu, sigma, gamma, x_lane",
    [
        (1.0, 200.0, 195.0, 2.0, 0.7, 3.5),
        (0.1, 150.0, 152.0, 0.3, 1.0, 0.0),
        (2.9, 100.0, 108.0, 5.0, 0.4, 0.0),  # lateral factor at its midpoint
        (3.4, 50.0, 30.0, 12.0, 1.0, 3.5),
    ],
)
def test_collision_risk_by_hand(x_p, y_p, mu, sigma, gamma, x_lane):
    got = risk.collision_risk(
        np.array(x_p), np.array(y_p), np.array(mu), np.array(sigma), np.array(gamma), x_lane, VP, TR
    )
    assert float(got) == pytest.approx(hand_collision(x_p, y_p, mu, sigma, gamma, x_lane), abs=1e-14)


def test_collision_limits():
    # same position, same lane, tiny sigma: the probability is 1
    r = risk.collision_risk(np.array(0.0), np.array(100.0), np.array(100.0), np.array(1e-3), np.array(1.0), 0.0, VP, TR)
    assert float(r) == pytest.approx(1.0, abs=1e-6)
    # far apart longitudinally or laterally: ~0
    far = risk.collision_risk(np.array(0.0), np.array(100.0), np.array(130.0), np.array(1.0), np.array(1.0), 0.0, VP, TR)
    side = risk.collision_risk(np.array(-3.5), np.array(100.0), np.array(100.0), np.array(1.0), np.array(1.0), 3.5, VP, TR)
    assert float(far) < 1e-10 and float(side) < 1e-10


def test_collision_no_nan_at_tiny_or_zero_sigma():
    y = np.linspace(80.0, 120.0, 41)
    for s in (0.0, 1e-12, 1e-6, 2e-4):
        r = risk.collision_risk(np.zeros(41), y, np.full(41, 100.0), np.full(41, s), np.ones(41), 0.0, VP, TR)
        assert np.all(np.isfinite(r)) and np.all((r >= 0) & (r <= 1))


# ---- road boundary (corrected eq. 9) ----


def _rb(x, y) -> float:
    return float(risk.road_boundary_risk(np.array(float(x)), np.array(float(y)), TR))


@pytest.mark.parametrize("y", [0.0, 100.0, 200.0, 275.0, 300.0, 350.0, 450.0])
def test_boundary_zero_on_through_lane_centre(y):
    assert _rb(0.0, y) == pytest.approx(0.0, abs=0.005)


@pytest.mark.parametrize(
    "x, y, ref, tol",
    [
        (LW, 0.0, 0.014, 0.0006),
        (LW, 100.0, 0.014, 0.0006),
        (LW, 200.0, 0.014, 0.0006),
        (LW, 250.0, 0.037, 0.0006),
        (LW, 275.0, 0.64, 0.005),
        (LW, 300.0, 0.97, 0.005),
        (LW / 2, 0.0, 0.13, 0.005),
        (LW / 2, 200.0, 0.13, 0.005),
        (LW / 2, 250.0, 0.13, 0.005),
        (-LW / 2, 0.0, 0.5, 0.005),
        (-LW / 2, 300.0, 0.5, 0.005),
        (-LW / 2, 450.0, 0.5, 0.005),
        (-2.5, 0.0, 1.0, 0.005),
        (-2.5, 450.0, 1.0, 0.005),
    ],
)
def test_boundary_reference_grid_of_spec(x, y, ref, tol):
    assert _rb(x, y) == pytest.approx(ref, abs=tol)


def test_boundary_by_hand_on_a_grid():
    xs = np.linspace(-3.0, 6.0, 19)
    ys = np.linspace(0.0, 450.0, 10)
    X, Y = np.meshgrid(xs, ys)
    got = risk.road_boundary_risk(X, Y, TR)
    hand = np.vectorize(hand_boundary)(X, Y)
    assert got == pytest.approx(hand, abs=1e-14)


def test_boundary_rises_at_the_merge_lane_outer_edge():
    # Fig. 2B: risk ~1 outside the road on both sides; the outer edge is x = 3 lw / 2
    ys = np.array([0.0, 150.0, 250.0])
    assert np.all(risk.road_boundary_risk(np.full(3, 1.5 * LW), ys, TR) == pytest.approx(0.5, abs=0.03))
    assert np.all(risk.road_boundary_risk(np.full(3, 1.5 * LW + 0.75), ys, TR) > 0.99)
    assert np.all(risk.road_boundary_risk(np.full(3, LW + 0.5), ys, TR) < 0.05)


def test_boundary_shape():
    # merge lane closes along y; the through lane stays open
    ys = np.linspace(0.0, 450.0, 91)
    merge = risk.road_boundary_risk(np.full_like(ys, LW), ys, TR)
    assert np.all(np.diff(merge) >= -1e-15) and merge[-1] > 0.95
    assert risk.road_boundary_risk(np.zeros_like(ys), ys, TR).max() < 1e-6


# ---- lane crossing (eq. 10) ----


@pytest.mark.parametrize(
    "x, theta",
    [(0.0, HALF_PI), (LW / 2, HALF_PI), (LW / 2, HALF_PI + 0.1), (1.0, HALF_PI + 0.03), (2.6, HALF_PI - 0.02), (LW, 1.0)],
)
def test_lane_crossing_by_hand(x, theta):
    got = float(risk.lane_crossing_risk(np.array(x), np.array(theta), TR))
    assert got == pytest.approx(hand_crossing(x, theta), abs=1e-14)


def test_lane_crossing_reference_points():
    assert float(risk.lane_crossing_risk(np.array(0.0), np.array(HALF_PI), TR)) == pytest.approx(0.0, abs=1e-12)
    assert float(risk.lane_crossing_risk(np.array(LW / 2), np.array(HALF_PI), TR)) == pytest.approx(1.0, abs=1e-12)
    # changing lanes at 0.1 rad: low risk on the marking
    assert float(risk.lane_crossing_risk(np.array(LW / 2), np.array(HALF_PI + 0.1), TR)) == pytest.approx(
        math.exp(-5.0), abs=1e-9
    )


# ---- evaluator ----


def _belief() -> Belief:
    o = Observation(LW - 0.1, 175.0, HALF_PI + 0.03, 22.0, 0.4, 22.0, 0.4, 0.0, 0.0)
    t = np.arange(1, 351) * STEP_S
    return believe(o, t, True, BeliefParams(), TR, 27.8)


def _plan(b: Belief):
    t = b.t_s
    x = 0.05 + 0.2 * np.sin(t)
    y = 160.0 + 27.0 * t
    th = HALF_PI + 0.01 * np.cos(t)
    return x, y, th


def test_risk_per_point_and_perceived_risk_match_the_formulas():
    b = _belief()
    x, y, th = _plan(b)
    col, bound, cross = risk.risk_per_point(x, y, th, b.mu_m, b.sigma_m, b.gamma, VP, TR)
    for n in (0, 57, 200, 349):
        lanes = [hand_collision(x[n], y[n], b.mu_m[n], b.sigma_m[n], b.gamma[n, l], c) for l, c in enumerate((0.0, LW))]
        assert col[n] == pytest.approx(max(lanes), abs=1e-14)
        assert bound[n] == pytest.approx(hand_boundary(x[n], y[n]), abs=1e-14)
        assert cross[n] == pytest.approx(hand_crossing(x[n], th[n]), abs=1e-14)
    pr = risk.perceived_risk(x, y, th, b, VP, TR)
    assert (pr.collision, pr.boundary, pr.crossing) == (col.max(), bound.max(), cross.max())
    assert isinstance(pr.collision, float)
    assert 0.0 < pr.collision < 1.0


def test_perceived_risk_max_and_exceeds():
    pr = risk.PerceivedRisk(collision=0.2, boundary=0.7, crossing=0.1)
    assert pr.max() == 0.7
    assert pr.exceeds(0.65) and not pr.exceeds(0.7)


# ---- numpy == CasADi (one definition, two namespaces) ----


def test_casadi_equals_numpy_for_each_formula():
    x, y, th, mu, sg, g = (ca.SX.sym(n) for n in ("x", "y", "th", "mu", "sg", "g"))
    f_col = ca.Function("col", [x, y, mu, sg, g], [risk.collision_risk(x, y, mu, sg, g, LW, VP, TR, xp=CASADI)])
    f_bnd = ca.Function("bnd", [x, y], [risk.road_boundary_risk(x, y, TR, xp=CASADI)])
    f_crs = ca.Function("crs", [x, th], [risk.lane_crossing_risk(x, th, TR, xp=CASADI)])
    points = [
        (1.7, 201.3, 197.0, 2.3, 0.8, HALF_PI + 0.02),
        (3.1, 280.0, 270.0, 0.5, 1.0, HALF_PI - 0.01),
        (-1.0, 50.0, 49.0, 24.5, 0.3, HALF_PI),
        (0.0, 0.0, 0.0, 2e-4, 1.0, 1.0),
    ]
    for px, py, pm, ps, pg, pth in points:
        a = np.array
        num_col = float(risk.collision_risk(a(px), a(py), a(pm), a(ps), a(pg), LW, VP, TR))
        assert float(f_col(px, py, pm, ps, pg)) == pytest.approx(num_col, abs=1e-12)
        assert float(f_bnd(px, py)) == pytest.approx(float(risk.road_boundary_risk(a(px), a(py), TR)), abs=1e-12)
        assert float(f_crs(px, pth)) == pytest.approx(float(risk.lane_crossing_risk(a(px), a(pth), TR)), abs=1e-12)


def test_casadi_gradients_finite_at_first_belief_point():
    x, y, mu, sg, g = (ca.SX.sym(n) for n in ("x", "y", "mu", "sg", "g"))
    r = risk.collision_risk(x, y, mu, sg, g, 0.0, VP, TR, xp=CASADI)
    jac = ca.Function("j", [x, y, mu, sg, g], [ca.jacobian(r, ca.vertcat(x, y))])
    sigma0 = 0.5 * 1.0 * STEP_S**2  # first belief point, one step ahead
    for dy in (0.0, 4.4, 10.0):
        for dx in (0.0, 2.9):
            assert np.all(np.isfinite(np.array(jac(dx, 100.0 + dy, 100.0, sigma0, 1.0))))


def test_casadi_vectorised_over_plan_points():
    """The planner's use: SX vectors for the plan and the belief parameters."""
    n = 5
    x, y, mu, sg, g0 = (ca.SX.sym(s, n) for s in ("x", "y", "mu", "sg", "g0"))
    f = ca.Function("c", [x, y, mu, sg, g0], [risk.collision_risk(x, y, mu, sg, g0, 0.0, VP, TR, xp=CASADI)])
    rng = np.random.default_rng(0)
    vals = [rng.uniform(-1, 4, n), rng.uniform(90, 110, n), rng.uniform(90, 110, n), rng.uniform(0.1, 5, n), rng.uniform(0, 1, n)]
    got = np.array(f(*vals)).ravel()
    want = risk.collision_risk(*vals[:4], vals[4], 0.0, VP, TR)
    assert got == pytest.approx(want, abs=1e-12)
