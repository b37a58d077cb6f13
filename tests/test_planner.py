"""The CasADi planner (SPEC section 6): cei_sumo.model.planner, driven by real IPOPT solves.

What is pinned here (the risk, belief and communication equations themselves are pinned in
test_risk.py, test_belief.py and test_communication.py):

- the NLP is built once per planner and every solve reuses the same solver objects;
- a clear rear-end conflict is resolved by the driver's replan at ``0.75 rho``, judged on the
  plan as the *simulator* will execute it (``vehicle.step`` in a loop over the plan inputs);
- the NLP's constraint rows are the numpy evaluator's formulas (risk rows) and the
  simulator's RK4 (dynamics rows);
- a per-solve iteration cap is obeyed and is not sticky;
- input blocking: ``block_s = 0.1`` gives 70 blocks of 5 steps; other lengths are refused.

Three planners are built (~2.5 s each), once per module.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from cei_sumo.model import risk, vehicle
from cei_sumo.model.belief import believe
from cei_sumo.model.communication import Observation
from cei_sumo.model.driver import CEIDriver
from cei_sumo.model.planner import Planner
from cei_sumo.params import STEP_S, DriverParams, PlannerParams

ALONG = math.pi / 2
VD = 27.8
MERGE = DriverParams(rho=0.625, is_merging=True)
THROUGH = DriverParams(rho=0.65, is_merging=False)
BLOCKED = DriverParams(rho=0.625, is_merging=True, planner=PlannerParams(block_s=0.1))
VEH, TRACK, PURSUIT = THROUGH.vehicle, THROUGH.track, THROUGH.pure_pursuit
LW = TRACK.lane_width_m
N = 350


@pytest.fixture(scope="module")
def merge_planner() -> Planner:
    return Planner(MERGE)


@pytest.fixture(scope="module")
def through_planner() -> Planner:
    return Planner(THROUGH)


@pytest.fixture(scope="module")
def blocked_planner() -> Planner:
    return Planner(BLOCKED)


def observation(x, y, v, heading=ALONG, a=0.0) -> Observation:
    """A noise-free observation (what a driver's first observation is: ``W_0 = 0``)."""
    return Observation(x, y, heading, v, a, v, a, 0.0, 0.0)


def belief_of(obs: Observation, params: DriverParams, t_s: np.ndarray):
    return believe(obs, t_s, not params.is_merging, params.belief, params.track, params.desired_speed_mps)


def simulate(state0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """The plan as the simulator executes it: ``vehicle.step`` per input row; ``(n, 4)`` without state0."""
    out, s = [], np.asarray(state0, dtype=float)
    for u in inputs:
        s = vehicle.step(s, u, VEH)
        out.append(s)
    return np.array(out)


def risks(states: np.ndarray, belief) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return risk.risk_per_point(states[:, 0], states[:, 1], states[:, 2], belief.mu_m, belief.sigma_m,
                               belief.gamma, VEH, TRACK)


def pursuit_plan(state0, u_accel, u_brake, target_x) -> tuple[np.ndarray, np.ndarray]:
    states, inputs = vehicle.rollout(state0, N, u_accel, u_brake, target_x, VEH, PURSUIT)
    return states[0], inputs[0]


def paper_merge_problem(planner: Planner, params: DriverParams, *, dv_kmh=30.0, gap_m=30.0, bound_frac=0.75):
    """The merging driver's first replan in the paper's condition: ``(p, x0, lane-change guess)``."""
    own = np.array([LW + 0.05, 170.0, ALONG, VD - dv_kmh / 3.6])
    b = belief_of(observation(0.0, 170.0 - gap_m - VEH.length_m, VD), params, planner.t_s)
    p = planner.parameters(own, b.mu_m, b.sigma_m, b.gamma, bound_frac * params.rho, np.zeros(3))
    states, inputs = pursuit_plan(own, 1.0, 0.0, 0.0)
    return p, own, planner.pack(states, inputs)


# -- built once ----------------------------------------------------------------------------------


def test_nlp_is_built_once_and_every_solve_reuses_the_same_solvers(merge_planner):
    pl = merge_planner
    assert pl.n_points == N and pl.n_blocks == N and pl.block_steps == 1
    assert 0.0 < pl.build_s < 60.0
    cold, warm = pl._cold, pl._warm

    p1, x1, w1 = paper_merge_problem(pl, MERGE, dv_kmh=30.0, gap_m=30.0)
    p2, x2, w2 = paper_merge_problem(pl, MERGE, dv_kmh=20.0, gap_m=40.0, bound_frac=0.95)
    assert not np.array_equal(p1, p2)
    s1 = pl.solve(p1, x1, w1)
    s2 = pl.solve(p2, x2, w2)
    s3 = pl.solve(p2, x2, s2.w, lam=(s2.lam_x, s2.lam_g))  # the warm solver
    assert pl._cold is cold and pl._warm is warm
    # The parameters are really used: different problems give different plans ...
    assert np.max(np.abs(s1.states[:, 1] - s2.states[:, 1])) > 1.0
    # ... and a solve costs no build: each is faster than building the NLP.
    for s in (s1, s2, s3):
        assert np.all(np.isfinite(s.w)) and s.wall_s < pl.build_s, (s.status, s.wall_s, pl.build_s)
    assert s2.wall_s < pl.build_s

    # A driver handed the planner uses it (no second build) and keeps it across replans.
    driver = CEIDriver(MERGE, np.random.default_rng(0), VD, planner=pl)
    assert driver.planner is pl
    own, other = x1, np.array([0.0, 135.6, ALONG, VD])
    driver.step(own, other, 0.0)
    assert driver.trace()["replanned"]
    assert driver.planner is pl and pl._cold is cold and pl._warm is warm


# -- a clear conflict is resolved below 0.75 rho ---------------------------------------------------


def test_driver_resolves_a_clear_rear_end_conflict_below_three_quarters_rho(through_planner):
    """Through driver at 27.8 m/s, 15 m (centre to centre) behind the merging vehicle, which
    has just merged at the end of the merge lane (x = 0, y = 295) at 19.5 m/s.

    Holding speed closes the 10.6 m gap in ~1.3 s: the keep-speed plan's collision risk is
    ~0.84 > rho. A full brake to the other's speed keeps > 9 m centre to centre (risk ~0.2),
    so a plan at <= 0.75 rho exists; after the merge lane's end braking is the only way out.
    """
    params, rho = THROUGH, THROUGH.rho
    own = np.array([0.0, 280.0, ALONG, VD])
    other = np.array([0.0, 295.0, ALONG, 19.5])
    b = belief_of(observation(other[0], other[1], other[3]), params, through_planner.t_s)

    keep_states, keep_inputs = pursuit_plan(own, 0.0, 0.0, 0.0)
    keep_col = risks(keep_states[1:], b)[0]
    assert keep_col.max() > rho  # the precondition: a real conflict

    driver = CEIDriver(params, np.random.default_rng(0), other[3], planner=through_planner)
    u = driver.step(own, other, 0.0)
    tr = driver.trace()
    assert tr["obs_speed"] == other[3] and tr["noise_speed"] == 0.0  # the belief above is the driver's
    assert tr["replanned"] and not tr["emergency"], (
        f"no acceptable plan for a conflict that braking resolves: status {tr['solver_status']}, "
        f"{tr['solver_iterations']} iterations in {tr['solver_solves']} solves")

    states = simulate(own, driver.plan_inputs)
    assert np.array_equal(u, driver.plan_inputs[0])
    np.testing.assert_allclose(states, driver.plan_states[1:], atol=1e-9)  # the driver checked this plan
    col, bound, cross = risks(states, b)
    parts = {"collision": col.max(), "boundary": bound.max(), "crossing": cross.max()}
    assert col.max() <= 0.75 * rho + 1e-3, (
        f"accepted plan's collision risk {col.max():.4f} > 0.75 rho = {0.75 * rho:.4f} "
        f"(status {tr['solver_status']}, guess {tr.get('plan_guess')!r}); parts {parts}")
    assert max(parts.values()) <= rho, parts

    # It brakes: at the point closest to the believed position it is slower than holding speed.
    k = int(np.argmin(np.abs(states[:, 1] - b.mu_m)))
    assert states[k, 3] < keep_states[k + 1, 3] - 1.0, (k, states[k, 3])
    assert states[:, 3].min() < VD - 3.0


# -- the NLP's constraints are the evaluator's and the simulator's formulas -------------------------


def g_function(planner: Planner) -> ca.Function:
    return ca.Function("g", [planner._w_sym, planner._p_sym], [planner._g_sym])


def test_risk_rows_of_g_equal_the_numpy_risk_formulas_minus_the_bound(through_planner):
    """Risk rows (after the 4N dynamics rows): per plan point, the collision risk *summed over
    the two lanes* (planner.py: sum >= max, so the optimiser is never less strict than the
    evaluator), the road-boundary risk and the lane-crossing risk, each minus the bound."""
    pl, params = through_planner, THROUGH
    rng = np.random.default_rng(42)
    # The merging vehicle in the merge lane, seen by the through driver: rule 4 gives both
    # lanes a weight (merge lane 1, through lane ramp * p_m), so both collision terms matter.
    b = belief_of(observation(LW, 205.0, 22.0), params, pl.t_s)
    assert b.gamma[:, 0].max() > 0.1 and b.gamma[:, 1].min() == 1.0
    own = np.array([0.02, 195.0, ALONG, VD])
    states, inputs = pursuit_plan(own, rng.uniform(0.0, 0.5), 0.0, LW)  # through vehicle swerves right
    states = states.copy()
    states[1:] += rng.normal(0.0, [0.05, 0.3, 0.01, 0.2], size=(N, 4))  # off the dynamics on purpose
    inputs = np.clip(inputs + rng.normal(0.0, 0.05, size=inputs.shape), [0, 0, -1], [1, 1, 1])
    bound = 0.3
    p = pl.parameters(own, b.mu_m, b.sigma_m, b.gamma, bound, np.array([0.01, -0.02, 0.03]))
    g = np.asarray(g_function(pl)(pl.pack(states, inputs), p)).ravel()
    assert g.shape == ((4 + pl.n_risk_rows) * N,) and pl.n_risk_rows == 3
    rows = g[4 * N :].reshape(3, N)

    x, y, th = states[1:, 0], states[1:, 1], states[1:, 2]
    col_t = risk.collision_risk(x, y, b.mu_m, b.sigma_m, b.gamma[:, 0], 0.0, VEH, TRACK)
    col_m = risk.collision_risk(x, y, b.mu_m, b.sigma_m, b.gamma[:, 1], LW, VEH, TRACK)
    np.testing.assert_allclose(rows[0], col_t + col_m - bound, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows[1], risk.road_boundary_risk(x, y, TRACK) - bound, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows[2], risk.lane_crossing_risk(x, th, TRACK) - bound, rtol=0, atol=1e-9)

    # Not vacuous: the plan meets the believed position, in both lanes, and crosses the marking.
    assert col_t.max() > 0.05 and col_m.max() > 0.05
    assert (rows[2] + bound).max() > 0.05
    # The evaluator's per-point collision (max over lanes) never exceeds the constrained sum.
    ev_col, ev_bound, ev_cross = risks(states[1:], b)
    assert np.all(ev_col <= rows[0] + bound + 1e-12)
    np.testing.assert_allclose(ev_bound, rows[1] + bound, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ev_cross, rows[2] + bound, rtol=0, atol=1e-9)


def test_net_acceleration_input_gives_one_pedal_at_a_time(merge_planner):
    """The NLP's input is the net acceleration; its pedals are throttle *or* brake, and
    pack/unpack keep the net value (``a_max u_a - d_max u_d``)."""
    pl = merge_planner
    rng = np.random.default_rng(5)
    own = np.array([LW, 170.0, ALONG, 19.47])
    inputs = np.column_stack([rng.uniform(0, 1, N), rng.uniform(0, 1, N), rng.uniform(-0.1, 0.1, N)])
    states = np.vstack([own, simulate(own, inputs)])
    w = pl.pack(states, inputs)
    assert w.size == pl.n_w == 2 * N + 4 * N
    s2, u2 = pl.unpack(w, own)
    assert np.all(np.minimum(u2[:, 0], u2[:, 1]) == 0.0)  # never both pedals
    net = VEH.max_accel_mps2 * inputs[:, 0] - VEH.max_decel_mps2 * inputs[:, 1]
    np.testing.assert_allclose(VEH.max_accel_mps2 * u2[:, 0] - VEH.max_decel_mps2 * u2[:, 1], net, atol=1e-12)
    np.testing.assert_array_equal(u2[:, 2], inputs[:, 2])
    # the same net acceleration moves the vehicle the same way
    np.testing.assert_allclose(simulate(own, u2), states[1:], rtol=0, atol=1e-9)


def test_dynamics_rows_vanish_on_a_simulator_rollout(merge_planner):
    pl = merge_planner
    own = np.array([LW - 0.07, 170.0, ALONG, 19.47])
    states, inputs = pursuit_plan(own, 0.6, 0.0, 0.0)  # lane change while accelerating
    p, _, _ = paper_merge_problem(pl, MERGE)
    p[:4] = own
    g = np.asarray(g_function(pl)(pl.pack(states, inputs), p)).ravel()
    dyn = g[: 4 * N].reshape(N, 4)  # row n: X_n - rk4(X_{n-1}, U_n), per state component
    assert np.max(np.abs(dyn)) < 1e-9
    assert states[-1, 0] < 0.5 and np.ptp(inputs[:, 2]) > 0.1  # the roll-out really steers

    moved = states.copy()
    moved[101, 1] += 0.1  # one plan point off the dynamics: exactly its two rows react
    dyn2 = np.asarray(g_function(pl)(pl.pack(moved, inputs), p)).ravel()[: 4 * N].reshape(N, 4)
    bad = np.argwhere(np.abs(dyn2) > 1e-6)
    assert {int(r) for r in bad[:, 0]} == {100, 101}
    assert dyn2[100, 1] == pytest.approx(0.1, abs=1e-9)


def test_dynamics_rows_vanish_on_a_blocked_rollout(blocked_planner):
    pl = blocked_planner
    rng = np.random.default_rng(3)
    blocks = np.column_stack([rng.uniform(0, 1, pl.n_blocks), np.zeros(pl.n_blocks), rng.uniform(-0.05, 0.05, pl.n_blocks)])
    inputs = np.repeat(blocks, pl.block_steps, axis=0)[:N]
    own = np.array([LW, 170.0, ALONG, 19.47])
    states = np.vstack([own, simulate(own, inputs)])
    p, _, _ = paper_merge_problem(pl, BLOCKED)
    p[:4] = own
    g = np.asarray(g_function(pl)(pl.pack(states, inputs), p)).ravel()
    assert np.max(np.abs(g[: 4 * pl.n_blocks])) < 1e-9  # one dynamics row per block end
    s2, u2 = pl.unpack(pl.pack(states, inputs), own)
    np.testing.assert_allclose(u2, inputs, rtol=0, atol=1e-12)
    # the points inside each block are the simulator's RK4 steps from the block's start
    np.testing.assert_allclose(s2, states, rtol=0, atol=1e-9)


# -- iteration cap ---------------------------------------------------------------------------------


def test_iteration_cap_is_obeyed_per_solve_and_is_not_sticky(merge_planner):
    """A stay-in-lane guess needs hundreds of iterations (SPEC section 6): a hard instance."""
    pl = merge_planner
    p, own, _ = paper_merge_problem(pl, MERGE, dv_kmh=40.0, gap_m=20.0)
    keep_states, keep_inputs = pursuit_plan(own, 0.0, 0.0, LW)
    w0 = pl.pack(keep_states, keep_inputs)
    for cap in (0, 1, 3):
        sol = pl.solve(p, own, w0, max_iter=cap)
        assert sol.iterations <= cap + 1, (cap, sol.iterations, sol.status)
        assert sol.status != "Solve_Succeeded" and sol.status
        assert np.all(np.isfinite(sol.w)) and np.all(np.isfinite(sol.states)) and np.all(np.isfinite(sol.inputs))
        assert math.isfinite(sol.cost)
        assert np.all(sol.inputs >= [0, 0, -1]) and np.all(sol.inputs <= [1, 1, 1])
    # The warm solver obeys the cap too.
    warm = pl.solve(p, own, sol.w, lam=(sol.lam_x, sol.lam_g), max_iter=3)
    assert warm.iterations <= 4 and np.all(np.isfinite(warm.w))
    # The cap of one solve does not carry over to the next.
    free = pl.solve(p, own, w0, max_iter=40)
    assert free.iterations > 4, free.status


# -- input blocking --------------------------------------------------------------------------------


def test_blocked_planner_has_70_blocks_and_holds_each_input_for_5_steps(blocked_planner):
    pl = blocked_planner
    assert pl.block_steps == 5 and pl.n_blocks == 70 and pl.n_points == N
    assert pl.n_w == 2 * 70 + 4 * 70  # (net acceleration, steering) and the end state of each block
    p, own, w0 = paper_merge_problem(pl, BLOCKED)
    sol = pl.solve(p, own, w0)
    assert sol.inputs.shape == (N, 3) and sol.states.shape == (N + 1, 4)
    held = sol.inputs.reshape(70, 5, 3)
    np.testing.assert_array_equal(held, np.repeat(held[:, :1], 5, axis=1))
    assert np.ptp(held[:, 0, 2]) > 0.0  # the blocks are not all the same: there is a plan
    # The blocked plan is integrated at 50 Hz by the simulator's step: rolling its inputs
    # out reproduces its states (when it converged: IPOPT's per-point constraint tolerance,
    # accumulated over 350 steps, stays at the millimetre level).
    if sol.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
        np.testing.assert_allclose(simulate(own, sol.inputs), sol.states[1:], rtol=0, atol=1e-2)


@pytest.mark.parametrize("block_s", [0.01, 0.03, 0.05, 0.11])
def test_block_length_not_a_multiple_of_the_step_is_refused(block_s):
    with pytest.raises(ValueError, match=r"planner\.block_s"):
        Planner(DriverParams(planner=PlannerParams(block_s=block_s)), STEP_S)


# -- early stop against a converged solve ----------------------------------------------------------


def test_early_stop_is_a_planner_parameter_and_off_means_converged_to_tol(merge_planner):
    """``planner.early_stop`` (IPOPT's default planner: on) stops at the first acceptable iterate;
    off, with ``tol`` 1e-8, the same solve from the same guess runs on to a converged optimum that
    is no worse (the optimality benchmark's reference, driven in closed loop by ``bench closed-loop``)."""
    assert PlannerParams().early_stop is True and PlannerParams(solver="fatrop").early_stop is False
    assert PlannerParams().with_solver("fatrop").early_stop is False
    converged = DriverParams(rho=0.625, is_merging=True,
                             planner=PlannerParams(tol=1e-8, early_stop=False, first_max_iter=3000, max_iter=3000))
    tight = Planner(converged)
    p, own, w0 = paper_merge_problem(merge_planner, MERGE, dv_kmh=20.0, gap_m=40.0)
    early = merge_planner.solve(p, own, w0, max_iter=100)
    full = tight.solve(p, own, w0, max_iter=3000)
    assert early.status == "Solved_To_Acceptable_Level", early.status
    assert full.status == "Solve_Succeeded", full.status
    assert full.iterations > early.iterations
    assert full.cost < early.cost, (full.cost, early.cost)  # measured: 39.23 against 41.88


CONVERGED_1E_9 = {"tol": 1e-9, "early_stop": False, "mu_strategy": "monotone", "first_max_iter": 3000, "max_iter": 3000}
"""IPOPT converged to 1e-9 at its own monotone barrier update, caps out of the way (the paper
scenario's solver, uncapped)."""


def test_complementarity_tol_takes_a_cruising_plan_to_its_optimum():
    """``planner.complementarity_tol``: an interior-point plan lies off the optimum by about the
    barrier parameter times the number of inequalities, and at ``tol`` 1e-9 IPOPT lowers its barrier
    only to about 1e-10. A through driver 0.1 m off its lane centre, the merging vehicle 30 m
    behind, optimally holds its heading at no cost (the reference: ``tol`` 1e-10, complementarity
    1e-13); at 1e-9 with IPOPT's default complementarity bound its plan costs more than 1e-7 (0.1 on
    the optimality benchmark's 1e-6 floor; measured 2.2e-7), with 1e-12 less than 1e-12 (measured
    2e-18), converged to ``tol`` both times."""
    variants = {"default": {}, "tight": {"complementarity_tol": 1e-12},
                "reference": {"tol": 1e-10, "complementarity_tol": 1e-13}}
    assert PlannerParams().complementarity_tol == 1e-4  # IPOPT's own compl_inf_tol
    costs = {}
    for name, extra in variants.items():
        params = DriverParams(rho=0.65, planner=PlannerParams(**dict(CONVERGED_1E_9, **extra)))
        planner = Planner(params)
        own = np.array([0.1, 150.0, ALONG, VD - 0.01])
        b = belief_of(observation(LW, 120.0, VD - 5.0), params, planner.t_s)
        p = planner.parameters(own, b.mu_m, b.sigma_m, b.gamma, 0.6 * params.rho, np.zeros(3))
        sol = planner.solve(p, own, planner.pack(*pursuit_plan(own, 0.0, 0.0, 0.0)), max_iter=3000)
        assert sol.status == "Solve_Succeeded", (name, sol.status)
        costs[name] = sol.cost
    assert costs["reference"] < 1e-12, costs
    assert costs["default"] - costs["reference"] > 1e-7, costs
    assert costs["tight"] - costs["reference"] < 1e-12, costs


def test_a_complementarity_bound_round_off_cannot_meet_ends_converged_to_tol():
    """Without an early stop IPOPT's acceptable level is ``tol`` itself
    (:data:`~cei_sumo.model.planner.CONVERGED_STALL_ITER`): a bound of 1e-18, which round-off
    keeps the products above, ends the merging driver's first plan a few iterations after the
    1e-12 solve converged (measured 138 against 124), at the same optimum, and the solve counts
    as converged. Without the stall stop (``acceptable_iter`` 0) it ran on to 293 iterations, and
    8 of the optimality benchmark's recorded replans to their cap of 1000 (round twelve)."""
    from cei_sumo.model.planner import ACCEPTED_STATUSES, CONVERGED_STALL_ITER

    sols = {}
    for bound in (1e-12, 1e-18):
        params = DriverParams(rho=0.625, is_merging=True, planner=PlannerParams(**CONVERGED_1E_9, complementarity_tol=bound))
        planner = Planner(params)
        p, own, w0 = paper_merge_problem(planner, params, dv_kmh=20.0, gap_m=40.0)
        sols[bound] = planner.solve(p, own, w0, max_iter=3000)
    met, unmet = sols[1e-12], sols[1e-18]
    assert met.status == "Solve_Succeeded" and unmet.status == "Solved_To_Acceptable_Level" in ACCEPTED_STATUSES
    assert met.iterations < unmet.iterations <= met.iterations + 3 * CONVERGED_STALL_ITER, (met.iterations, unmet.iterations)
    assert abs(unmet.cost - met.cost) <= 1e-9 * abs(met.cost), (met.cost, unmet.cost)


# -- one build per driver parameter set, whatever the merge area's shape (issue 36) ----------------


def test_merge_area_shape_is_a_parameter_of_each_solve_not_of_the_build():
    """A planner built for the default road solves another merge area's problem (lane width 3.2 m,
    a 150 m merge lane, a 600 m road) exactly as a planner built for that area: the shape travels in
    the parameter vector, and drivers on areas of any shape share one build."""
    from dataclasses import replace

    from cei_sumo.model.planner import TRACK_FIELDS, shape_free
    from cei_sumo.model.planners import shared_planner
    from cei_sumo.params import TrackParams

    short = PlannerParams(horizon_s=2.0)
    area = TrackParams(lane_width_m=3.2, merge_lane_length_m=150.0, road_length_m=600.0)
    through = replace(THROUGH, planner=short)
    own_track = replace(through, track=area)
    shared = shared_planner(through)
    assert shared_planner(replace(own_track, rho=0.7)) is shared  # no rebuild for another area or rho
    assert shared.params.track == TrackParams()
    # a merging driver's planner is shared across merge-lane and road lengths (its incentive keeps lw)
    merge = replace(MERGE, planner=short)
    assert shared_planner(replace(merge, track=replace(area, lane_width_m=3.5))) is shared_planner(merge)
    assert shape_free(replace(merge, track=area)).track.lane_width_m == 3.2

    built = Planner(own_track)
    own = np.array([0.1, 140.0, ALONG, VD])
    b = belief_of(observation(3.2, 150.0, 22.0, heading=ALONG + 0.03), own_track, built.t_s)
    args = (own, b.mu_m, b.sigma_m, b.gamma, 0.6 * through.rho, np.zeros(3))
    p = shared.parameters(*args, track=area)
    assert np.array_equal(p, built.parameters(*args))
    assert np.array_equal(p[-len(TRACK_FIELDS):], [3.2, 150.0])
    states, inputs = vehicle.rollout(own, built.n_points, 0.0, 0.0, 0.0, VEH, PURSUIT)
    w0 = built.pack(states[0], inputs[0])
    a, c = shared.solve(p, own, w0), built.solve(p, own, w0)
    assert a.status == c.status and a.iterations == c.iterations
    assert np.array_equal(a.w, c.w)
    # and the shape is really used: the default road's parameters give another plan
    d = shared.solve(shared.parameters(*args), own, w0)
    assert not np.array_equal(d.w, a.w)
