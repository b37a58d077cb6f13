"""The fast planner (``planner.method = "coarse"``, cei_sumo.model.coarse_planner) and its compiled cache.

What is pinned here, on real IPOPT solves (and real SUMO runs for the recorded problems):

- the coarse plan is a 50 Hz plan the simulator executes exactly, feasible under the driver's 50 Hz
  evaluator on the paper's first-plan problems, and its risk rows hold at every grid point;
- on recorded replans (the paper scenario's drivers, their first plans in three conditions), the
  driver's pick rule on the coarse planner takes a plan whose eq. (1) cost is within
  :data:`COST_BOUND` (relative, with the optimality benchmark's 1e-6 floor) of the full-rate
  reference's, with the same guess;
- the compiled path: a cold cache builds the library (or, without a compiler, warns and solves in
  CasADi's VM), a warm cache loads it, and both give the same plan as the VM.

Coarse planners here are built with ``compiled = false`` (CasADi's VM, ~1.5 s each) except in the
cache test, whose NLP has a 1 s horizon (a small C file).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cei_sumo.analysis import optimality
from cei_sumo.model import compiled, risk, vehicle
from cei_sumo.model.coarse_planner import CoarsePlanner, spline_basis
from cei_sumo.model.driver import CEIDriver
from cei_sumo.model.planner import Planner
from cei_sumo.model.planners import planner_class, shared_planner
from cei_sumo.params import DriverParams, PlannerParams, override

from test_planner import MERGE, PURSUIT, TRACK, VEH, paper_merge_problem, pursuit_plan

COST_BOUND = 1e-3
"""Largest relative eq. (1) cost gap of the coarse planner's pick to the full-rate reference's on the
recorded first plans (measured: at most 6e-6 on these problems)."""

COARSE = replace(MERGE, planner=replace(MERGE.planner, method="coarse", compiled=False, tol=1e-9,
                                        complementarity_tol=1e-12, early_stop=False, mu_strategy="monotone",
                                        first_max_iter=1000, max_iter=1000))


@pytest.fixture(scope="module")
def coarse() -> CoarsePlanner:
    return CoarsePlanner(COARSE)


def test_method_picks_the_coarse_planner_and_the_bspline_is_a_partition_of_unity():
    assert planner_class(COARSE) is CoarsePlanner and planner_class(MERGE) is Planner
    with pytest.raises(ValueError, match="planner.method"):
        planner_class(replace(COARSE, planner=replace(COARSE.planner, solver="fatrop")))
    with pytest.raises(ValueError, match="coarse_step_s"):
        CoarsePlanner(replace(COARSE, planner=replace(COARSE.planner, coarse_step_s=0.03)))
    B = spline_basis(350, 5)
    assert B.shape == (350, 73) and np.allclose(B.sum(axis=1), 1.0) and (B >= 0).all()


@pytest.mark.parametrize("target", [0.0, TRACK.lane_width_m])
def test_coarse_plan_is_executed_exactly_and_passes_the_50hz_evaluator(coarse, target):
    p, own, _ = paper_merge_problem(coarse, COARSE, bound_frac=0.6)
    states, inputs = pursuit_plan(own, 1.0 if target == 0.0 else 0.0, 0.0 if target == 0.0 else 0.25, target)
    sol = coarse.solve(p, own, coarse.pack(states, inputs), max_iter=1000)
    assert sol.status == "Solve_Succeeded"
    assert coarse.n_w == 70 + 73 + 4 * 70 and sol.inputs.shape == (350, 3)
    executed = [own]
    for u in sol.inputs:
        executed.append(vehicle.step(executed[-1], u, VEH))
    executed = np.array(executed)
    assert np.allclose(executed, sol.states, atol=1e-9)  # the plan is what the simulator does
    driver = CEIDriver(COARSE, np.random.default_rng(0), 27.8, planner=coarse)
    b = optimality_belief(coarse, own)
    col, bound, cross = risk.risk_per_point(*sol.states[1:, :3].T, b.mu_m, b.sigma_m, b.gamma, VEH, TRACK)
    grid = coarse._grid
    nlp_bound = 0.6 * COARSE.rho
    assert max(col[grid].max(), bound[grid].max(), cross[grid].max()) <= nlp_bound + 1e-6
    converged, acceptable, _ = driver.judge(sol, own, b, COARSE.rho)
    assert converged and acceptable


def optimality_belief(planner, own):
    from test_planner import belief_of, observation

    return belief_of(observation(0.0, 170.0 - 30.0 - VEH.length_m, 27.8), COARSE, planner.t_s)


@pytest.fixture(scope="module")
def recorded_first_plans():
    """The first replans of both drivers of the paper scenario in three conditions (recorded in SUMO)."""
    from cei_sumo.runs.scenario import load_scenario
    from cei_sumo.runs.simulation import run

    sc = load_scenario("paper")
    records = []
    for r in [sc.runs[i] for i in (0, 400, 800)]:  # gap 20 / dv 20, 30 / 30, 40 / 40 (repetition 0)
        logs: dict = {}
        run(replace(r.config, max_time_s=0.02), replan_logs=logs)
        records += [rec for recs in logs.values() for rec in recs]
    return records


@pytest.mark.sumo
def test_coarse_pick_on_recorded_replans_is_within_the_cost_bound_of_the_reference(recorded_first_plans):
    """Every recorded first plan: the coarse pick (the same guesses, repacked, the driver's 50 Hz judge)
    is the reference's guess, or ties it (through drivers' cruising plans cost ~1e-13 on every guess),
    and its cost is within COST_BOUND."""
    assert len(recorded_first_plans) == 6
    for rec in recorded_first_plans:
        params = rec["params"]
        full = shared_planner(params)
        fast = shared_planner(replace(params, planner=replace(params.planner, method="coarse", compiled=False)))
        driver = CEIDriver(params, np.random.default_rng(0), 27.8, planner=full)
        ref = optimality.resolve(rec, driver, full)
        got = optimality.resolve(rec, driver, fast)
        assert ref.accepted and got.accepted
        assert got.label == ref.label or abs(got.cost - ref.cost) <= 1e-9
        assert abs(optimality.relative_gap(got.cost, ref.cost)) <= COST_BOUND, (rec["reason"], got.cost, ref.cost)


def small(compiled_: bool) -> DriverParams:
    return replace(COARSE, planner=replace(COARSE.planner, horizon_s=1.0, compiled=compiled_))


def solve_small(planner):
    own = np.array([TRACK.lane_width_m, 100.0, math.pi / 2, 20.0])
    b = optimality_belief(planner, own)
    p = planner.parameters(own, b.mu_m, b.sigma_m, b.gamma, 0.6 * 0.625, np.zeros(3))
    states, inputs = vehicle.rollout(own, planner.n_points, 1.0, 0.0, 0.0, VEH, PURSUIT)
    return planner.solve(p, own, planner.pack(states[0], inputs[0]), max_iter=200)


def test_cold_and_warm_cache_give_the_same_plan(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    vm = solve_small(CoarsePlanner(small(False)))
    if compiled.compiler() is None:
        with pytest.warns(RuntimeWarning, match="no C compiler"):
            cold = solve_small(CoarsePlanner(small(True)))
        assert np.array_equal(cold.w, vm.w)
        pytest.skip("no C compiler: the VM path only (warned)")
    cold = solve_small(CoarsePlanner(small(True)))  # builds the library
    libs = list(tmp_path.glob("*.so"))
    assert len(libs) == 1 and "compiling the coarse merging-driver" in capsys.readouterr().err
    warm = solve_small(CoarsePlanner(small(True)))  # loads it
    assert list(tmp_path.glob("*.so")) == libs and "compiling" not in capsys.readouterr().err
    assert cold.status == warm.status == vm.status == "Solve_Succeeded"
    assert np.array_equal(cold.w, warm.w) and cold.iterations == warm.iterations == vm.iterations
    assert np.allclose(cold.w, vm.w, rtol=0, atol=1e-9)


def test_without_a_compiler_the_planner_warns_and_still_solves(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    compiled._WARNED.clear()
    with pytest.warns(RuntimeWarning, match="failed"):
        sol = solve_small(CoarsePlanner(small(True)))
    assert sol.status == "Solve_Succeeded" and not list(tmp_path.glob("*.so"))


def test_override_names_the_method_field():
    assert override(DriverParams(), {"planner": {"method": "coarse"}}).planner.method == "coarse"
    with pytest.raises(ValueError, match="method"):
        override(DriverParams(), {"planner": {"method": "fast"}})
    assert PlannerParams().method == "full"


def test_cache_build_command_builds_a_scenarios_planners_and_rejects_a_missing_scenario(tmp_path):
    import subprocess
    import sys

    env = dict(__import__("os").environ, **{compiled.CACHE_ENV: str(tmp_path)})
    out = subprocess.run([sys.executable, "-m", "cei_sumo.cli", "cache", "build", "--scenario", "smoke"],
                         capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert "merge driver, 1 other: Planner (planner.method full) ready" in out.stdout
    assert f"cache: {tmp_path}" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "cei_sumo.cli", "cache", "build", "--scenario", str(tmp_path / "no.toml")],
                         capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "no.toml" in bad.stderr


@pytest.mark.sumo
def test_a_pair_run_with_coarse_drivers_keeps_every_plan_under_rho_at_50hz():
    """Both drivers of a paper-condition run (SUMO) plan with the coarse planner (CasADi's VM here):
    every step's plan, as the evaluator sees it at 50 Hz, is within rho, and the plans are coarse or
    full-rate fallbacks."""
    from cei_sumo.runs.simulation import RunConfig, run

    planner = {"method": "coarse", "compiled": False, "tol": 1e-6, "complementarity_tol": 1e-8, "early_stop": False,
               "mu_strategy": "monotone", "unconverged_fallback": False, "constraint_fraction": 0.6,
               "best_of_guesses": True, "reconsider_on_risk": True, "screen_max_iter": 10,
               "coarse_accept_margin": 0.25, "first_max_iter": 1000, "max_iter": 1000, "retry_max_iter": 1000}
    frozen = (("planner", tuple(planner.items())),)
    res = run(RunConfig(gap_m=30.0, dv_kmh=30.0, seed=0, max_time_s=2.0, merge_params=frozen, through_params=frozen))
    tr = res.trace
    assert res.summary["merge_emergency_plans"] == 0 and res.summary["through_emergency_plans"] == 0
    rho = {"merge": 0.625, "through": 0.65}
    for role, rows in tr.groupby("vehicle"):
        worst = rows[["risk_collision", "risk_boundary", "risk_crossing"]].max(axis=1)
        assert (worst <= rho[role] + 1e-12).all(), role
    guesses = set(tr.loc[tr.replanned.astype(bool), "plan_guess"])
    assert guesses and guesses <= {"continued", "ahead", "behind", "follow", *(f"{g} (full rate)" for g in
                                                                           ("continued", "ahead", "behind", "follow"))}


@pytest.mark.sumo
def test_full_rate_first_plans_the_first_replan_on_the_full_rate_nlp_and_then_goes_coarse():
    from cei_sumo.runs.simulation import RunConfig, run

    planner = {"method": "coarse", "compiled": False, "full_rate_first": True, "early_stop": False,
               "mu_strategy": "monotone", "unconverged_fallback": False, "constraint_fraction": 0.6}
    frozen = (("planner", tuple(planner.items())),)
    tr = run(RunConfig(gap_m=40.0, dv_kmh=20.0, seed=0, max_time_s=0.1, merge_params=frozen,
                       through_params=frozen)).trace
    first = tr[tr.replanned.astype(bool) & (tr.replan_reason == "first")]
    assert len(first) == 2 and first.plan_guess.str.endswith("(full rate)").all()
