"""The optimality benchmark (cei_sumo.analysis.optimality): recorded replans of a real run in SUMO,
re-solved by real IPOPT with the driver's own acceptance and pick rule.

- recording changes nothing in the run;
- re-solving a record with the production planner reproduces the driver's decision exactly
  (the benchmark applies the driver's rule, not a copy of it);
- the report's last line has the contract's form, and its gap compares with the reference.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from cei_sumo.analysis import optimality
from cei_sumo.model.driver import CEIDriver
from cei_sumo.runs.simulation import RunConfig, run

pytestmark = pytest.mark.sumo

CONFIG = RunConfig(gap_m=30.0, dv_kmh=30.0, seed=0, max_time_s=0.1)


@pytest.fixture(scope="module")
def recorded():
    logs: dict = {}
    result = run(CONFIG, replan_logs=logs)
    return result, logs


def test_recording_changes_nothing_and_records_every_replan(recorded):
    result, logs = recorded
    plain = run(CONFIG)
    timing = [c for c in plain.trace.columns if "wall" in c]  # wall times differ run to run
    assert result.trace.drop(columns=timing).equals(plain.trace.drop(columns=timing))
    for role in ("merge", "through"):
        n_replans = int(result.trace[result.trace.vehicle == role].replanned.astype(bool).sum())
        assert n_replans >= 1 and len(logs[role]) == n_replans
        first = logs[role][0]
        assert first["reason"] == "first" and first["guesses"] and first["cap"] > 0


def test_production_resolve_reproduces_the_drivers_decision(recorded):
    _, logs = recorded
    for role, records in logs.items():
        rec = records[0]
        driver = CEIDriver(rec["params"], np.random.default_rng(0), 27.8)
        res = optimality.resolve(rec, driver, driver.planner)
        assert res.accepted == rec["accepted"]
        if rec["accepted"]:
            assert res.label == rec["label"] and res.cost == rec["cost"]
        assert res.iterations > 0 and res.solve_s > 0.0


def test_report_line_and_gap(recorded):
    _, logs = recorded
    records = [dict(rec, role=role, run="r", index=i) for role, recs in logs.items() for i, rec in enumerate(recs)]
    prod = [optimality.Resolved(True, "continued", 101.0, 0.010, 5), optimality.Resolved(False, "", math.nan, 0.5, 30)]
    ref = [optimality.Resolved(True, "continued", 100.0, 0.100, 50), optimality.Resolved(True, "ahead", 7.0, 0.2, 40)]
    same = [optimality.Resolved(True, "continued", 100.5, 0.040, 20), optimality.Resolved(False, "", math.nan, 0.3, 9)]
    lines: list[str] = []
    optimality.report(records[:2], {"production": prod, "reference": ref, "same tol": same}, out=lines.append)
    last = lines[-1]
    m = re.fullmatch(r"optimality: 2 replans; max relative cost gap (\S+); median solve (\S+) ms vs (\S+) ms: speed-up (\S+)x", last)
    assert m, last
    assert float(m.group(1)) == pytest.approx(0.01)  # (101 - 100) / 100, the only replan both accept
    assert float(m.group(2)) == pytest.approx(255.0) and float(m.group(3)) == pytest.approx(170.0)
    assert any("worse than the reference by 1.00e-02" in line for line in lines)


def test_same_guess_compares_the_optima_of_each_guess_apart_from_the_pick():
    """The per-guess line: only guesses both solvers converged from in the same replan count; a
    gap within 1e-3 is the same optimum, and a higher cost is split off when the reference's
    cost is on the cruising floor (below 1e-4)."""
    prod = [optimality.Resolved(True, "ahead", 100.0, 0.0, 0, (("continued", True, 100.05), ("ahead", True, 100.0))),
            optimality.Resolved(True, "behind", 300.0, 0.0, 0, (("ahead", False, 9e5), ("behind", True, 300.0))),
            optimality.Resolved(True, "ahead", 3e-9, 0.0, 0, (("ahead", True, 3e-9), ("follow", True, 2.0)))]
    ref = [optimality.Resolved(True, "ahead", 100.0, 0.0, 0, (("continued", True, 100.0), ("ahead", True, 100.0))),
           optimality.Resolved(True, "ahead", 250.0, 0.0, 0, (("ahead", True, 250.0), ("behind", True, 600.0))),
           optimality.Resolved(True, "ahead", 1e-9, 0.0, 0, (("ahead", True, 1e-9), ("follow", False, 1.0)))]
    counts = optimality.same_guess(prod, ref)
    assert counts == dict(solved=4, same=2, lower=1, higher=1, higher_floor=1)
    assert optimality.same_guess_line(prod, ref) == (
        "same guess, both converged: 4 solves; the same optimum in 2, production's lower in 1, higher in 1 "
        "(1 of them with a reference cost below 1e-4)")


def test_a_solver_with_another_layout_resolves_the_same_guesses(recorded):
    """``bench optimality --solver fatrop``: recorded IPOPT-layout guesses are re-packed for the
    stage-form planner as the same plans (states and per-step inputs), then solved by fatrop."""
    from dataclasses import replace

    from cei_sumo.model.stage_planner import FATROP_PLANNER, StagePlanner

    _, logs = recorded
    rec = logs["through"][0]
    params = replace(rec["params"], planner=replace(rec["params"].planner, **FATROP_PLANNER))
    stage = StagePlanner(params)
    for (_, w0, _), (states, inputs) in zip(rec["guesses"], rec["guess_plans"]):
        assert len(w0) != stage.n_w
        back_states, back_inputs = stage.unpack(stage.pack(states, inputs), rec["own"])
        np.testing.assert_allclose(back_states, states, atol=1e-12)
        np.testing.assert_allclose(back_inputs, inputs, atol=1e-12)
    driver = CEIDriver(params, np.random.default_rng(0), 27.8, planner=stage)
    res = optimality.resolve(rec, driver, stage)
    assert res.accepted and res.iterations > 0


def test_sample_keeps_every_reason_with_its_minimum():
    records = [{"reason": r, "i": i} for i, r in enumerate(["retry"] * 500 + ["risk"] * 30 + ["first"] * 2 + ["plan_end"] * 150)]
    chosen = optimality.select(records, 0, per_reason=100)
    counts = {r: sum(c["reason"] == r for c in chosen) for r in optimality.REASONS}
    assert counts == {"retry": 100, "risk": 30, "first": 2, "plan_end": 100}  # all of a reason with fewer
    assert len({c["i"] for c in chosen}) == len(chosen)
    assert optimality.select(records, 0, per_reason=100) == chosen  # seeded
    shares = optimality.select(records, 400)  # no minimum: each reason's share of 400, at least one
    assert {r: sum(c["reason"] == r for c in shares) for r in optimality.REASONS} == {
        "retry": 293, "risk": 18, "first": 1, "plan_end": 88}


def test_the_default_production_planner_is_the_paper_scenarios_drivers():
    from cei_sumo.params import DriverParams, override
    from cei_sumo.runs.scenario import load_scenario

    roles = optimality.production_params("paper")
    paper = load_scenario("paper").runs[0].config
    for role in ("merge", "through"):
        assert override(DriverParams(), roles[role]).planner == paper.driver_params(role).planner
    assert optimality.production_params("ipopt") == {"merge": {}, "through": {}}


def test_the_references_are_ipopt_at_its_own_barrier_and_never_looser_than_production():
    """The benchmark's reference: IPOPT's monotone barrier update and its barrier start, at 1e-10 or
    at the production tolerance when that is tighter; IPOPT at the production tolerance is the
    reference itself when the tolerances agree, and the production planner itself when that is IPOPT
    at its own barrier (the paper scenario's, round eleven): each solved once."""
    from cei_sumo.params import DriverParams, override

    paper = override(DriverParams(), optimality.production_params("paper")["merge"])
    ref = optimality.ipopt(paper).planner
    assert (ref.solver, ref.mu_strategy, ref.objective_scale, ref.fallback_solver) == ("ipopt", "monotone", 1.0, "none")
    assert ref == paper.planner  # the paper's drivers plan with that IPOPT
    assert optimality.reference_ipopt(paper)["tol"] == 1e-10 < paper.planner.tol == 1e-9
    assert optimality.same_tol_ipopt(paper)["tol"] == 1e-9
    # the complementarity bound likewise: the reference's 1e-13, IPOPT at the production tolerance the production's
    assert optimality.reference_ipopt(paper)["compl_inf_tol"] == 1e-13 < paper.planner.complementarity_tol == 1e-12
    assert optimality.same_tol_ipopt(paper)["compl_inf_tol"] == 1e-12
    from dataclasses import replace

    tight = replace(paper, planner=replace(paper.planner, complementarity_tol=1e-14))
    assert optimality.reference_ipopt(tight)["compl_inf_tol"] == 1e-14  # never looser than production
    assert optimality.reference_ipopt(DriverParams())["compl_inf_tol"] == 1e-13  # IPOPT's 1e-4: the reference's
    solvers = optimality._solvers("merge", paper)
    assert solvers["same tol"] is solvers["production"] is not solvers["reference"]
    fatrop = override(DriverParams(), {"planner": {"solver": "fatrop", "tol": 1e-10}})
    assert optimality.same_tol_ipopt(fatrop)["tol"] == optimality.reference_ipopt(fatrop)["tol"]
    assert optimality.same_tol_ipopt(fatrop) != optimality.reference_ipopt(fatrop)  # complementarity 1e-4 and 1e-13
    tight = override(DriverParams(), {"planner": {"solver": "fatrop", "tol": 1e-10, "complementarity_tol": 1e-13}})
    assert optimality.same_tol_ipopt(tight) == optimality.reference_ipopt(tight)
    default = DriverParams()  # the early-stopped IPOPT planner at 1e-4
    assert default.planner.early_stop and optimality.ipopt(default).planner.early_stop is False  # references converge to tol
    assert optimality.reference_ipopt(default)["tol"] == 1e-10 and optimality.same_tol_ipopt(default)["tol"] == 1e-4


def test_closed_loop_reference_drivers_and_what_counts_as_the_same_outcome():
    """``bench closed-loop``: the reference planner keeps the scenario's caps and pick rule and
    swaps the solver for the optimality reference; the same outcome is the same vehicle first with
    headways within 1 m."""
    from cei_sumo.params import SOLVER_DEFAULTS, DriverParams, override
    from cei_sumo.analysis.solver_independence import reference_planner, same_outcome

    paper = optimality.production_params("paper")["merge"]["planner"]
    ref = reference_planner(paper)
    # tighter than the production solver: the paper's IPOPT converges to 1e-9, the reference to 1e-10
    assert ref["solver"] == "ipopt" and ref["tol"] == optimality.REFERENCE_IPOPT["tol"] == 1e-10 < paper["tol"]
    assert reference_planner({"solver": "ipopt"})["tol"] == 1e-10  # IPOPT's 1e-4: the reference's 1e-10
    assert reference_planner({"solver": "fatrop", "tol": 1e-12})["tol"] == 1e-12  # never looser than production
    assert ref["early_stop"] is False and ref["unconverged_fallback"] is False and ref["objective_scale"] == 1.0
    assert ref["complementarity_tol"] == 1e-13  # the optimality reference's bound (the paper's drivers': 1e-12)
    assert reference_planner(dict(paper, complementarity_tol=1e-14))["complementarity_tol"] == 1e-14
    assert reference_planner({"solver": "ipopt"})["complementarity_tol"] == 1e-13
    assert ref["mu_init"] == SOLVER_DEFAULTS["ipopt"]["mu_init"]  # IPOPT's own barrier start
    assert ref["mu_strategy"] == "monotone" != DriverParams().planner.mu_strategy  # and its own barrier update
    assert ref["fallback_solver"] == "none"  # IPOPT alone
    assert all(ref[k] == paper[k] for k in paper if k not in ("tol", "complementarity_tol"))  # the paper's drivers are that IPOPT
    fatrop = {"solver": "fatrop", "tol": 1e-10, "mu_init": 1e-3, "objective_scale": 1e-2, "fallback_solver": "ipopt"}
    assert {k: reference_planner(fatrop)[k] for k in fatrop} == {
        "solver": "ipopt", "tol": 1e-10, "mu_init": SOLVER_DEFAULTS["ipopt"]["mu_init"], "objective_scale": 1.0,
        "fallback_solver": "none"}
    planner = override(DriverParams(is_merging=True), {"planner": ref}).planner
    assert planner.solver == "ipopt" and planner.early_stop is False and planner.max_iter == paper["max_iter"]

    a = {"merged_first": False, "headway_at_crossing_m": -8.0}
    assert same_outcome(a, {"merged_first": False, "headway_at_crossing_m": -8.9})
    assert not same_outcome(a, {"merged_first": False, "headway_at_crossing_m": -9.1})
    assert not same_outcome(a, {"merged_first": True, "headway_at_crossing_m": -8.0})
    none = {"merged_first": None, "headway_at_crossing_m": None}
    assert same_outcome(none, dict(none)) and not same_outcome(none, a)
    assert not same_outcome({"merged_first": False, "headway_at_crossing_m": float("nan")}, a)


def test_recording_goes_on_repetition_by_repetition_and_does_not_depend_on_the_workers():
    """``--per-reason``: whole repetitions of the paper scenario's runs are added until every
    reason has its minimum or ``max_repetitions`` is reached (0.1 s runs have only first replans,
    so all three are recorded); the records and their order are the same with two worker
    processes as with one."""
    key = lambda recs: [(r["run"], r["role"], r["index"], r["reason"], r["label"], repr(r["cost"])) for r in recs]  # noqa: E731
    runs = optimality.paper_runs([30.0], [30.0], max_time_s=0.1)
    assert [rep for rep, _, _ in runs] == list(range(100)) and runs[0][2].max_time_s == 0.1
    base = optimality.record_until(runs, 1)
    assert {r["run"] for r in base} == {"c04_gap30_dv30_r000"}
    seen = []
    more = optimality.record_until(runs, 1, 3, max_repetitions=3, workers=2,
                                   progress=lambda n, c: seen.append((n, c["first"])))
    assert seen == [(1, 2), (2, 4), (3, 6)]
    assert [r["run"] for r in more if r["role"] == "merge"] == [f"c04_gap30_dv30_r{k:03d}" for k in range(3)]
    assert key(more[:len(base)]) == key(base)
    assert key(optimality.record_until(runs, 1, 3, max_repetitions=3)) == key(more)


def test_another_scenario_gives_its_runs_and_its_drivers(tmp_path):
    """``bench optimality --scenario F``: the runs and, with ``--solver paper``, the drivers are F's."""
    from cei_sumo.resources import scenario_path

    text = scenario_path("paper").read_text()
    assert text.count("tol = 1e-9,") == 2
    variant = tmp_path / "variant.toml"
    variant.write_text(text.replace("tol = 1e-9,", "tol = 1e-8,"))
    roles = optimality.production_params("paper", str(variant))
    assert {role: roles[role]["planner"]["tol"] for role in ("merge", "through")} == {"merge": 1e-8, "through": 1e-8}
    runs = optimality.paper_runs([40.0], [20.0], roles, scenario=str(variant))
    paper = optimality.paper_runs([40.0], [20.0])
    assert [(rep, run_id, c.seed, c.rho_merge) for rep, run_id, c in runs] == [
        (rep, run_id, c.seed, c.rho_merge) for rep, run_id, c in paper]
    assert dict(dict(runs[0][2].merge_params)["planner"])["tol"] == 1e-8


def test_a_solver_that_is_another_takes_its_result_and_a_distinct_one_is_solved():
    """``_resolve_all``: for the paper's drivers (IPOPT at its own barrier) "same tol" is the
    production planner, so it takes production's result; the reference is solved on its own."""
    _, run_id, config = optimality.paper_runs([30.0], [30.0], optimality.production_params("paper"), max_time_s=0.1)[0]
    rec = next(r for r in optimality._record_run((run_id, config)) if r["role"] == "through")
    prod, ref, same = optimality._resolve_all(rec)
    assert same is prod and ref is not prod
    assert prod.accepted == rec["accepted"] and ref.accepted and ref.iterations > 0
