"""The stage-form NLP solved by fatrop (``planner.solver = "fatrop"``), with real solves.

Pinned here:

- it is the same NLP as the IPOPT planner's: on the same plan (a simulator roll-out) the
  cost and the risk rows are equal, and its dynamics rows vanish;
- it converges to the tightly converged IPOPT reference's optimum of the paper's merging
  problem (where the production IPOPT planner's early stop does not);
- ``shared_planner`` builds it when ``planner.solver`` says so, and a driver plans with it;
- a bad solver name and input blocks are refused.
"""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from cei_sumo.model import vehicle
from cei_sumo.model.driver import CEIDriver
from cei_sumo.model.planner import Planner
from cei_sumo.model.planners import shared_planner
from cei_sumo.model.stage_planner import StagePlanner
from cei_sumo.analysis.optimality import REFERENCE_IPOPT
from cei_sumo.params import MU_INIT_FATROP, PlannerParams, override

from test_planner import LW, MERGE, N, PURSUIT, VD, VEH, paper_merge_problem

FATROP = replace(MERGE, planner=replace(MERGE.planner, solver="fatrop", early_stop=False, first_max_iter=300, max_iter=100))
"""fatrop converges (no early stop) in 50-150 iterations from the tactical guesses: higher caps."""

CONVERGED = replace(MERGE, planner=replace(MERGE.planner, early_stop=False))
"""The merging driver without IPOPT's early stop: with :data:`REFERENCE_IPOPT`, the tight reference."""


@pytest.fixture(scope="module")
def stage() -> StagePlanner:
    return StagePlanner(FATROP)


@pytest.fixture(scope="module")
def reference() -> Planner:
    return Planner(CONVERGED, ipopt_options=REFERENCE_IPOPT)


def test_same_cost_and_risk_rows_as_the_ipopt_nlp_and_dynamics_rows_vanish(stage, reference):
    p, own, _ = paper_merge_problem(reference, MERGE)
    # a plan with real steering (a lane change) and a nonzero executed steering history
    phi_hist = np.array([0.002, 0.004, 0.005])
    nr = 4 + 4 * N + 1  # x0, mu, sigma, two lane weights, the bound: then the history
    p = p.copy()
    p[nr: nr + 3] = phi_hist
    states, inputs = vehicle.rollout(own, N, 0.6, 0.0, 0.0, VEH, PURSUIT)
    states, inputs = states[0], inputs[0]
    w_ref = reference.pack(states, inputs)
    w_stage = stage.pack(states, inputs)
    # the steering history enters the first stages as solve() fills them in
    hist = phi_hist[::-1] / VEH.max_steer_rad
    w_stage[stage._z_idx[0]] = np.r_[own, hist]
    w_stage[stage._z_idx[1][5:7]] = hist[:2]
    w_stage[stage._z_idx[2][6]] = hist[0]
    f_ref = float(reference._cold.get_function("nlp_f")(w_ref, p)[0])
    f_stage = float(ca.Function("f", [stage._w_sym, stage._p_sym], [stage._nlp["f"]])(w_stage, p))
    assert f_ref > 1.0  # the jerk and speed terms are really there
    assert f_stage == pytest.approx(f_ref, rel=1e-9)
    g_stage = np.asarray(ca.Function("g", [stage._w_sym, stage._p_sym], [stage._g_sym])(w_stage, p)).ravel()
    eq = np.asarray(stage._equality)
    assert np.max(np.abs(g_stage[eq])) < 1e-9  # the simulator's RK4 and the history shift
    g_ref = np.asarray(ca.Function("g", [reference._w_sym, reference._p_sym], [reference._g_sym])(w_ref, p)).ravel()
    risk_ref = g_ref[4 * N:].reshape(3, N).T.ravel()  # per point: collision, boundary, crossing
    np.testing.assert_allclose(g_stage[~eq], risk_ref, atol=1e-12)


def test_the_acceleration_weight_adds_its_term_to_both_nlps(reference):
    """``weights.accel`` (not in eq. 1, off by default) adds ``h * w * sum(a^2)`` to the cost."""
    w = 0.7
    params = replace(CONVERGED, planner=replace(CONVERGED.planner, weights=replace(CONVERGED.planner.weights, accel=w)))
    p, own, _ = paper_merge_problem(reference, MERGE)
    states, inputs = vehicle.rollout(own, N, 0.6, 0.0, 0.0, VEH, PURSUIT)
    states, inputs = states[0], inputs[0]
    accel = VEH.max_accel_mps2 * inputs[:, 0] - VEH.max_decel_mps2 * inputs[:, 1]
    assert np.abs(accel).max() > 0.5
    expected = float(reference._cold.get_function("nlp_f")(reference.pack(states, inputs), p)[0])
    expected += 0.02 * w * float(np.sum(accel**2))
    with_accel = Planner(params, ipopt_options=REFERENCE_IPOPT)
    f_ipopt = float(with_accel._cold.get_function("nlp_f")(with_accel.pack(states, inputs), p)[0])
    stage = StagePlanner(replace(params, planner=replace(params.planner, solver="fatrop", early_stop=False)))
    w_stage = stage.pack(states, inputs)
    w_stage[stage._z_idx[0]] = np.r_[own, np.zeros(3)]
    f_stage = float(ca.Function("f", [stage._w_sym, stage._p_sym], [stage._nlp["f"]])(w_stage, p))
    assert f_ipopt == pytest.approx(expected, rel=1e-9) and f_stage == pytest.approx(expected, rel=1e-9)


def test_fatrop_reaches_the_reference_optimum_of_the_paper_merge(stage, reference):
    p, own, w_ipopt = paper_merge_problem(reference, MERGE, dv_kmh=20.0, gap_m=20.0)
    states, inputs = reference.unpack(w_ipopt, own)
    ref = reference.solve(p, own, w_ipopt, max_iter=3000)
    assert ref.status == "Solve_Succeeded"
    sol = stage.solve(p, own, stage.pack(states, inputs), max_iter=300)
    assert sol.status == "Solve_Succeeded", sol.status
    assert sol.cost == pytest.approx(ref.cost, rel=1e-3), (sol.cost, ref.cost)
    np.testing.assert_allclose(sol.states[:, 1], ref.states[:, 1], atol=0.5)
    # the plan the driver would execute (its inputs on the simulator) is the solver's plan
    driver = CEIDriver(FATROP, np.random.default_rng(0), VD, planner=stage)
    out = driver.rollouts.open_loop(own, sol.inputs)
    np.testing.assert_allclose(out, sol.states, atol=1e-6)


def test_the_objective_scale_changes_no_optimum_and_the_cost_is_reported_unscaled(reference):
    """``planner.objective_scale`` multiplies eq. (1) inside the solver only. (It changes the solver's
    path: on this first plan, gap 40 m / dv 40 km/h, fatrop unscaled reports local infeasibility.)"""
    p, own, w_ipopt = paper_merge_problem(reference, MERGE, dv_kmh=40.0, gap_m=40.0)
    states, inputs = reference.unpack(w_ipopt, own)
    ref = reference.solve(p, own, w_ipopt, max_iter=3000)
    assert ref.status == "Solve_Succeeded"
    scaled = StagePlanner(replace(FATROP, planner=replace(FATROP.planner, objective_scale=1e-2, tol=1e-8)))
    sol = scaled.solve(p, own, scaled.pack(states, inputs), max_iter=300)
    assert sol.status == "Solve_Succeeded", sol.status
    # the reported cost is eq. (1) of the plan, unscaled: the IPOPT NLP's cost of the same plan
    f_plan = float(reference._cold.get_function("nlp_f")(reference.pack(sol.states, sol.inputs), p)[0])
    assert sol.cost == pytest.approx(f_plan, rel=1e-6)
    assert sol.cost == pytest.approx(ref.cost, rel=1e-4), (sol.cost, ref.cost)


def test_the_initial_barrier_changes_the_path_not_the_optimum(reference):
    """``planner.mu_init`` reaches fatrop: from the same guess it takes another number of iterations
    to the same optimum (here gap 40 m / dv 40 km/h, a first plan)."""
    p, own, w_ipopt = paper_merge_problem(reference, MERGE, dv_kmh=40.0, gap_m=40.0)
    states, inputs = reference.unpack(w_ipopt, own)
    ref = reference.solve(p, own, w_ipopt, max_iter=3000)
    assert ref.status == "Solve_Succeeded"
    base = replace(FATROP.planner, objective_scale=1e-2, tol=1e-8)
    sols = {}
    for mu in (0.1, MU_INIT_FATROP):
        planner = StagePlanner(replace(FATROP, planner=replace(base, mu_init=mu)))
        sols[mu] = planner.solve(p, own, planner.pack(states, inputs), max_iter=300)
        assert sols[mu].status == "Solve_Succeeded", (mu, sols[mu].status)
        assert sols[mu].cost == pytest.approx(ref.cost, rel=1e-4), (mu, sols[mu].cost, ref.cost)
    assert sols[0.1].iterations != sols[MU_INIT_FATROP].iterations


def test_ipopts_barrier_update_is_a_planner_parameter(reference):
    """``planner.mu_strategy`` reaches IPOPT: from the same first-plan guess (gap 40 m / dv 40 km/h)
    the monotone update, IPOPT's own default and the references', takes another path than the
    adaptive one of the default planner, to the same optimum; another value is refused."""
    p, own, w = paper_merge_problem(reference, MERGE, dv_kmh=40.0, gap_m=40.0)
    adaptive = reference.solve(p, own, w, max_iter=3000)
    monotone = Planner(replace(CONVERGED, planner=replace(CONVERGED.planner, mu_strategy="monotone")),
                       ipopt_options=REFERENCE_IPOPT).solve(p, own, w, max_iter=3000)
    assert adaptive.status == monotone.status == "Solve_Succeeded"
    assert adaptive.iterations != monotone.iterations
    assert monotone.cost == pytest.approx(adaptive.cost, rel=1e-4)
    assert PlannerParams().mu_strategy == "adaptive"
    with pytest.raises(ValueError, match=r"^merge.cei.planner.mu_strategy: expected one of 'adaptive', 'monotone', "
                                         r"got 'probing'$"):
        override(MERGE, {"planner": {"mu_strategy": "probing"}}, "merge.cei")


ROUND_NINE_FATROP = {"solver": "fatrop", "first_max_iter": 300, "max_iter": 200, "retry_max_iter": 300, "tol": 1e-10,
                     "mu_init": 1e-3, "objective_scale": 1e-2, "early_stop": False, "unconverged_fallback": False,
                     "constraint_fraction": 0.6, "best_of_guesses": True, "reconsider_on_risk": True,
                     "retry_delay_s": 0.1, "fallback_solver": "ipopt"}
"""The paper scenario's planner of rounds nine and ten (fatrop, IPOPT after it; round eleven plans with IPOPT)."""


def test_ipopt_after_fatrop_re_solves_a_guess_fatrop_does_not_converge_from(reference):
    """``planner.fallback_solver = "ipopt"``: at the paper scenario's fatrop settings of rounds nine
    and ten, fatrop declares the ``ahead`` guess of the 30/30 first plan locally infeasible; IPOPT at
    its own barrier (same tolerance, same cap) converges from it, and that solve is taken, its time
    and iterations added to fatrop's. A guess fatrop converges from is fatrop's alone."""
    paper = override(MERGE, {"planner": ROUND_NINE_FATROP})
    assert paper.planner.fallback_solver == "ipopt"  # the paper scenario's drivers of rounds nine and ten
    p, own, w_ipopt = paper_merge_problem(reference, MERGE, dv_kmh=30.0, gap_m=30.0)
    states, inputs = reference.unpack(w_ipopt, own)
    alone = StagePlanner(replace(paper, planner=replace(paper.planner, fallback_solver="none")))
    hybrid = StagePlanner(paper)
    w0 = alone.pack(states, inputs)
    failed = alone.solve(p, own, w0, max_iter=300)
    assert failed.status == "Infeasible_Problem_Detected", failed.status
    sol = hybrid.solve(p, own, w0, max_iter=300)
    assert sol.status == "Solve_Succeeded" and sol.iterations > failed.iterations
    ipopt = hybrid.fallback()
    assert type(ipopt) is Planner and ipopt.params.planner.mu_strategy == "monotone"
    assert ipopt.params.planner.fallback_solver == "none"
    assert ipopt.params.planner.tol == paper.planner.tol
    direct = ipopt.solve(p, own, ipopt.pack(states, inputs), max_iter=300)
    assert sol.cost == direct.cost and sol.iterations == failed.iterations + direct.iterations
    assert sol.cost < 200.0  # the ahead optimum (~129), not the infeasible iterate (~3e6)
    p40, own40, w40 = paper_merge_problem(reference, MERGE, dv_kmh=40.0, gap_m=40.0)
    s40 = reference.unpack(w40, own40)
    converged = alone.solve(p40, own40, alone.pack(*s40), max_iter=300)
    assert converged.status == "Solve_Succeeded"
    assert hybrid.solve(p40, own40, hybrid.pack(*s40), max_iter=300).cost == converged.cost
    assert PlannerParams().fallback_solver == "none"


def test_the_initial_barrier_is_the_solvers_unless_set():
    assert PlannerParams().mu_init == 0.1  # IPOPT's own default: the default planner is unchanged
    assert PlannerParams(solver="fatrop").mu_init == MU_INIT_FATROP
    assert PlannerParams().with_solver("fatrop").mu_init == MU_INIT_FATROP
    assert PlannerParams(solver="fatrop", mu_init=1e-2).with_solver("ipopt").mu_init == 1e-2  # set: kept
    with pytest.raises(ValueError, match=r"^merge.cei.planner.mu_init: expected a number > 0, got 0.0"):
        override(MERGE, {"planner": {"mu_init": 0.0}}, "merge.cei")


def test_shared_builds_the_solver_the_parameters_name_and_a_driver_plans_with_it(stage):
    pl = shared_planner(FATROP)
    assert isinstance(pl, StagePlanner)
    assert type(shared_planner(MERGE)) is Planner
    driver = CEIDriver(FATROP, np.random.default_rng(0), VD)
    assert driver.planner is pl
    own = np.array([LW + 0.05, 170.0, math.pi / 2, VD - 20 / 3.6])
    other = np.array([0.0, 170.0 - 34.4, math.pi / 2, VD])
    driver.step(own, other, 0.0)
    tr = driver.trace()
    assert tr["replanned"] and not tr["emergency"], tr
    assert tr["solver_status"] == "Solve_Succeeded"


def test_a_bad_solver_and_input_blocks_are_refused():
    with pytest.raises(ValueError, match="planner.solver"):
        Planner(replace(MERGE, planner=PlannerParams(solver="snopt")))
    with pytest.raises(ValueError, match="planner.block_s"):
        StagePlanner(replace(FATROP, planner=replace(FATROP.planner, block_s=0.1)))
    with pytest.raises(ValueError, match="planner.early_stop"):
        StagePlanner(replace(FATROP, planner=replace(FATROP.planner, early_stop=True)))
    with pytest.raises(ValueError, match=r"^merge.cei.planner.early_stop: fatrop has no early stop"):
        override(MERGE, {"planner": {"solver": "fatrop", "early_stop": True}}, "merge.cei")
