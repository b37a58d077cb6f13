"""Are the plans the drivers take converged optima of eq. (1)? (``python -m cei_sumo.bench optimality``)

Replans are recorded in closed-loop runs in SUMO (:attr:`.model.driver.CEIDriver.replan_log`:
the NLP's parameters, every initial guess the driver tries, the belief, the replan's reason): the
paper scenario's own runs (its seeds and risk thresholds, :func:`paper_runs`), repetition by
repetition until every replan reason has its minimum (:func:`record_until`).
Each recorded replan is then re-solved, from the same initial guesses and with the driver's
own acceptance and pick rule (:meth:`.model.driver.CEIDriver.pick`), by three solvers:

- ``production``: the shipped planner;
- ``reference``: IPOPT converged tightly (``tol`` 1e-10 and complementarity products below 1e-13,
  or the production solver's bounds when tighter; no acceptable-level stop, default scaling,
  IPOPT's own monotone barrier update, a high iteration cap);
- ``same tol``: IPOPT converged to the production solver's own tolerance and complementarity
  bound (no early stop), the baseline of the speed-up; the reference itself when both bounds are
  the reference's or tighter, and the production solve itself when the production planner is that IPOPT (the paper
  scenario's since round eleven: the speed-up is then 1.0 by definition).

The cost gap of a replan that production and reference both accept is
``(J_production - J_reference) / max(|J_reference|, 1e-6)``: a production plan may be better
than the reference (another local optimum), never more than 1e-3 worse.

G mixes two things: the solvers' optima and the pick among them. The line before the summary
(:func:`same_guess_line`) separates them: guess by guess, of the initial guesses both solvers
converged from, how often they reached the same optimum, and whose was lower when they did not.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from ..params import IPOPT_NLP

REASONS = ("first", "risk", "retry", "plan_end")

REFERENCE_MAX_ITER = 3000
"""Iteration cap of the reference solves (high: a reference solve is not cut short)."""
REFERENCE_IPOPT = {"tol": 1.0e-10, "compl_inf_tol": 1.0e-13, "nlp_scaling_method": "gradient-based",
                   "max_iter": REFERENCE_MAX_ITER}
"""The tightly converged reference: IPOPT defaults but for the tolerance (1e-10, and never
looser than the production solver's: :func:`reference_tol`), the complementarity bound (1e-13,
never looser than the production solver's ``planner.complementarity_tol``: the barrier is driven
down until a plan's cost is within about 1e-12 of the optimum, which the 1e-6 floor of the cost
gap needs; round twelve); with :data:`IPOPT_NLP`, IPOPT's own barrier and no early stop (IPOPT's
acceptable level is then converged to ``tol``: :data:`.model.planner.CONVERGED_STALL_ITER`)."""


def reference_tol(production_tol: float) -> float:
    """The reference's tolerance: 1e-10, or the production solver's own when that is tighter.

    Issue 14 asks for at most 1e-8; at 1e-8 IPOPT's optimum of a merging first plan lay up to 8e-4
    above the one it reaches at 1e-10 (round eight), too close to the 1e-3 the gap is held to, so
    the reference converges to 1e-10 (round eleven; until then 1e-8, or the production fatrop's
    1e-10, which was the paper scenario's reference)."""
    return min(REFERENCE_IPOPT["tol"], production_tol)


def reference_complementarity_tol(production: float) -> float:
    """The reference's complementarity bound: 1e-13, or the production solver's when that is tighter."""
    return min(REFERENCE_IPOPT["compl_inf_tol"], production)


def reference_ipopt(params) -> dict:
    """The IPOPT options of the reference for a production planner's ``params``."""
    return dict(REFERENCE_IPOPT, tol=reference_tol(params.planner.tol),
                compl_inf_tol=reference_complementarity_tol(params.planner.complementarity_tol))


def ipopt(params):
    """The same driver parameters with the IPOPT solver on the full-rate NLP (the references' NLP,
    :data:`IPOPT_NLP`, ``planner.method`` full)."""
    return replace(params, planner=replace(params.planner, **IPOPT_NLP, method="full"))


def same_tol_ipopt(params) -> dict:
    """IPOPT at the production planner's tolerance and complementarity bound, otherwise the
    reference (no acceptable-level stop)."""
    return dict(REFERENCE_IPOPT, tol=params.planner.tol, compl_inf_tol=params.planner.complementarity_tol)


@dataclass
class Resolved:
    """One replan re-solved by one solver with the driver's rule."""

    accepted: bool
    label: str
    cost: float
    solve_s: float
    """Sum of the solve times of the guesses tried (as the driver tries them)."""
    iterations: int
    tried: tuple = ()
    """Each initial guess solved, in the order tried: ``(label, converged, cost)``."""


SAME_GUESS_TOL = 1e-3
"""Two converged solves from the same initial guess reach the same optimum when their costs are
within this relative gap (:func:`relative_gap`), the bound that G is held to."""


def _record_run(job: tuple) -> list[dict]:
    """One closed-loop run ``(run_id, RunConfig)``: every CEI replan of both drivers, with its run."""
    from ..runs.simulation import run

    run_id, config = job
    logs: dict = {}
    run(config, replan_logs=logs)
    out = []
    for role, replans in logs.items():
        for i, rec in enumerate(replans):
            rec.update(role=role, run=run_id, index=i)
            out.append(rec)
    return out


def _pool(workers: int):
    """``workers`` spawned processes (libsumo and CasADi are not forked), or None for one."""
    if workers <= 1:
        return None
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def paper_runs(gaps, dvs, role_params: dict | None = None, max_time_s: float | None = None,
               scenario: str = "paper") -> list:
    """The runs of ``scenario`` (default: the packaged paper scenario, ``scenarios/paper.toml``: its
    seeds and risk thresholds, the ones the committed batch ran) of the conditions ``gaps`` ×
    ``dvs``, as ``(repetition, run_id, RunConfig)`` in the scenario's order, with each role's
    driver parameters replaced by ``role_params`` (:func:`production_params`) when given."""
    from ..params import freeze
    from ..runs.scenario import load_scenario

    out = []
    for r in load_scenario(scenario).runs:
        config = r.config
        if config.gap_m not in gaps or config.dv_kmh not in dvs:
            continue
        changes = {} if max_time_s is None else {"max_time_s": max_time_s}
        if role_params is not None:
            changes.update({f"{role}_params": freeze(role_params.get(role, {})) for role in ("merge", "through")})
        out.append((r.repetition, r.run_id, replace(config, **changes)))
    return out


def counts(records: list[dict]) -> dict:
    """Replans per reason (:data:`REASONS` first, then any other)."""
    out = {r: 0 for r in REASONS}
    for rec in records:
        out[rec["reason"]] = out.get(rec["reason"], 0) + 1
    return out


def record_until(runs: list, repetitions: int, per_reason: int = 0, max_repetitions: int | None = None,
                 workers: int = 1, progress=None) -> list[dict]:
    """Every CEI replan of both drivers of ``runs`` (:func:`paper_runs`), repetition by repetition:
    the first ``repetitions`` of every condition, then one more repetition of every condition at a
    time until every replan reason of :data:`REASONS` has ``per_reason`` replans or
    ``max_repetitions`` is reached.

    Deterministic: the records come in the runs' order, and which repetitions are kept depends only
    on the replans of the repetitions before, not on the number of ``workers`` or on the order in
    which runs finish (runs started beyond the last repetition kept are dropped)."""
    last = repetitions if not per_reason else (max_repetitions if max_repetitions is not None else math.inf)
    last = max(last, repetitions)
    by_rep: dict = {}
    for rep, run_id, config in runs:
        if rep < last:
            by_rep.setdefault(rep, []).append((run_id, config))
    reps = sorted(by_rep)
    order = [(rep, job) for rep in reps for job in by_rep[rep]]
    out: list[dict] = []
    pool = _pool(workers)
    try:
        # results in the runs' order; on an early stop the runs not yet started are cancelled
        results = zip((rep for rep, _ in order),
                      (map if pool is None else pool.map)(_record_run, [job for _, job in order]))
        left = {rep: len(by_rep[rep]) for rep in reps}
        for rep, recs in results:
            out += recs
            left[rep] -= 1
            if left[rep] == 0:
                c = counts(out)
                if progress:
                    progress(rep + 1, c)
                if rep + 1 >= repetitions and all(c[r] >= per_reason for r in REASONS):
                    break
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return out


def production_params(solver: str, scenario: str = "paper") -> dict:
    """Each role's driver parameter overrides (tables, as in a scenario) of a production planner.

    ``paper``: the drivers of ``scenario`` (default: the packaged paper scenario,
    ``scenarios/paper.toml``, whatever planner it sets; since round four converged drivers, since
    round eleven IPOPT at its own barrier); ``fatrop``: fatrop with its defaults; ``ipopt``: the default planner (IPOPT with its
    early stop)."""
    if solver == "paper":
        from ..runs.scenario import load_scenario
        from ..params import thaw

        config = load_scenario(scenario).runs[0].config
        return {"merge": thaw(config.merge_params), "through": thaw(config.through_params)}
    if solver == "fatrop":
        from ..model.stage_planner import FATROP_PLANNER

        return {"merge": {"planner": dict(FATROP_PLANNER)}, "through": {"planner": dict(FATROP_PLANNER)}}
    return {"merge": {}, "through": {}}


def describe(roles: dict) -> list[str]:
    """One line per role naming the planner parameters of :func:`production_params`, and the other
    tables the role overrides (the paper scenario's drivers also set their observation noise)."""
    def fields(values: dict) -> str:
        return ", ".join(f"{k} {v}" for k, v in values.items())

    lines = []
    for role, params in roles.items():
        parts = [f"planner ({role}): " + (fields(params.get("planner", {})) or "the default (IPOPT)")]
        parts += [f"{table}: {fields(values)}" for table, values in params.items()
                  if table != "planner" and isinstance(values, dict)]
        lines.append("; ".join(parts))
    return lines


def resolve(rec: dict, driver, planner, cap: int | None = None) -> Resolved:
    """Re-solve one recorded replan with ``planner`` and the driver's pick rule."""
    solve_s, iterations = 0.0, 0
    tried = []
    for (label, w0, lam), plan in zip(rec["guesses"], rec["guess_plans"]):
        if len(w0) != planner.n_w:  # recorded by a solver with another layout: the same guess
            w0, lam = planner.pack(*plan), None
        sol = planner.solve(rec["p"], rec["own"], w0, lam, max_iter=cap if cap is not None else rec["cap"])
        solve_s += sol.wall_s
        iterations += sol.iterations
        verdict = driver.judge(sol, rec["own"], rec["belief"], rec["params"].rho)
        tried.append((label, sol, verdict))
        if driver.stop_after(label, verdict, rec["reason"]):
            break
    best = driver.pick(tried)
    per_guess = tuple((label, verdict[0], sol.cost) for label, sol, verdict in tried)
    if best is None:
        return Resolved(False, "", math.nan, solve_s, iterations, per_guess)
    label, sol, _, _ = best
    return Resolved(True, label, sol.cost, solve_s, iterations, per_guess)


def relative_gap(j_prod: float, j_ref: float) -> float:
    return (j_prod - j_ref) / max(abs(j_ref), 1e-6)


_SOLVERS: dict = {}
"""Per process: the solvers of each recording driver's (role, parameters but ``rho``), built once
(:func:`_solvers`)."""
_DRIVERS: dict = {}
"""Per process: the driver of the last record's (role, parameters), on the shared solvers."""

SOLVER_NAMES = ("production", "reference", "same tol")


def _solvers(role: str, params) -> dict:
    """The driver of ``params`` and its three planners: production (the driver's own), the tight
    reference and IPOPT at the production tolerance (the reference itself when that is the same,
    the production planner itself when that is IPOPT at its own barrier without an early stop).

    The NLP does not depend on the risk threshold ``rho`` (:meth:`.model.planner.Planner.shared`),
    which the paper scenario draws per run: the planners are built once for all thresholds, and
    only the driver, whose verdicts take the record's ``rho``, is made per run."""
    from ..model.driver import CEIDriver
    from ..model.planner import Planner
    from ..model.planners import shared_planner

    key = (role, replace(params, rho=1.0))
    if key not in _SOLVERS:
        production = shared_planner(params)
        solvers = {"production": production,
                   "reference": Planner(ipopt(params), ipopt_options=reference_ipopt(params))}
        # IPOPT at the production tolerance is the reference itself when the production solver
        # converges as tightly (tolerance and complementarity bound), and the production planner itself when that is IPOPT at
        # its own barrier without an early stop (only the cap would differ): then solved once
        same = same_tol_ipopt(params)
        if same == reference_ipopt(params):
            solvers["same tol"] = solvers["reference"]
        elif ipopt(params) == params and not params.planner.early_stop:
            solvers["same tol"] = production
        else:
            solvers["same tol"] = Planner(ipopt(params), ipopt_options=same)
        _SOLVERS[key] = solvers
    solvers = _SOLVERS[key]
    if _DRIVERS.get(role, (None,))[0] != params:
        _DRIVERS[role] = (params, CEIDriver(params, np.random.default_rng(0), 27.8, planner=solvers["production"]))
    return dict(solvers, driver=_DRIVERS[role][1])


def _resolve_all(rec: dict) -> tuple:
    """One record re-solved by the three solvers (:data:`SOLVER_NAMES`), each from the same guesses;
    a solver that is one of those before it (:func:`_solvers`) takes that one's result."""
    solvers = _solvers(rec["role"], rec["params"])
    out: dict = {}
    for name in SOLVER_NAMES:
        twin = next((n for n in out if solvers[n] is solvers[name]), None)
        out[name] = out[twin] if twin else resolve(rec, solvers["driver"], solvers[name],
                                                   None if name == "production" else REFERENCE_MAX_ITER)
    return tuple(out[name] for name in SOLVER_NAMES)


def run_benchmark(records: list[dict], out=print, workers: int = 1) -> int:
    """Re-solve every record with the three solvers; print the table and the summary line.

    The production solver is the recording drivers' own (``planner.solver`` of the records'
    parameters); the two references are always IPOPT (:class:`.model.planner.Planner`). With
    ``workers`` > 1 the records are shared among spawned processes: each record is solved by all
    three solvers in one process, one after the other, so their times are measured alike."""
    pool = _pool(workers)
    try:
        solved = list(map(_resolve_all, records) if pool is None else pool.map(_resolve_all, records))
    finally:
        if pool is not None:
            pool.shutdown()
    results = {name: [s[i] for s in solved] for i, name in enumerate(SOLVER_NAMES)}
    return report(records, results, out)


def report(records, results, out=print) -> int:
    prod, ref, same = results["production"], results["reference"], results["same tol"]
    reasons = [r for r in REASONS if any(rec["reason"] == r for rec in records)]
    reasons += sorted({rec["reason"] for rec in records} - set(reasons))
    out(f"{'reason':<10}{'replans':>8}{'accepted prod/ref/same':>24}{'max gap':>10}{'median gap':>12}"
        f"{'prod ms':>9}{'ref ms':>9}{'same ms':>9}")
    gaps_all = []
    for reason in reasons + ["all"]:
        idx = [i for i, rec in enumerate(records) if reason == "all" or rec["reason"] == reason]
        both = [i for i in idx if prod[i].accepted and ref[i].accepted]
        gaps = [relative_gap(prod[i].cost, ref[i].cost) for i in both]
        if reason == "all":
            gaps_all = gaps
        acc = "/".join(str(sum(res[i].accepted for i in idx)) for res in (prod, ref, same))

        def med_ms(res):
            return 1e3 * statistics.median([res[i].solve_s for i in idx]) if idx else math.nan

        out(f"{reason:<10}{len(idx):>8}{acc:>24}{(max(gaps) if gaps else math.nan):>10.2e}"
            f"{(statistics.median(gaps) if gaps else math.nan):>12.2e}{med_ms(prod):>9.1f}{med_ms(ref):>9.1f}{med_ms(same):>9.1f}")
    n = len(records)
    g = max(gaps_all) if gaps_all else math.nan
    p_ms = 1e3 * statistics.median([r.solve_s for r in prod])
    s_ms = 1e3 * statistics.median([r.solve_s for r in same])
    worse = [(i, relative_gap(prod[i].cost, ref[i].cost)) for i in range(n)
             if prod[i].accepted and ref[i].accepted and relative_gap(prod[i].cost, ref[i].cost) > 1e-3]
    for i, gap in sorted(worse, key=lambda t: -t[1])[:10]:
        rec = records[i]
        out(f"  worse than the reference by {gap:.2e}: {rec['run']} {rec['role']} replan {rec['index']} "
            f"({rec['reason']}): production {prod[i].label} {prod[i].cost:.4f}, reference {ref[i].label} {ref[i].cost:.4f}")
    out(same_guess_line(prod, ref))
    out(f"accepted: production {sum(r.accepted for r in prod)}, reference {sum(r.accepted for r in ref)}, "
        f"same tol {sum(r.accepted for r in same)} of {n}")
    out(f"optimality: {n} replans; max relative cost gap {g:.2e}; median solve {p_ms:.1f} ms vs {s_ms:.1f} ms: "
        f"speed-up {s_ms / max(p_ms, 1e-9):.1f}x")
    return 0


def same_guess(prod: list[Resolved], ref: list[Resolved]) -> dict:
    """The solvers compared guess by guess, apart from the pick rule: of the initial guesses that
    production and reference both solved to convergence in the same replan, how many optima are
    the same (:data:`SAME_GUESS_TOL`), the production's lower, or the production's higher
    (``higher_floor``: of those, the ones whose reference cost is below 1e-4, the cruising plans
    whose gap is measured against the 1e-6 floor)."""
    counts = dict(solved=0, same=0, lower=0, higher=0, higher_floor=0)
    for p, r in zip(prod, ref):
        ref_costs = {label: cost for label, converged, cost in r.tried if converged}
        for label, converged, cost in p.tried:
            if not converged or label not in ref_costs:
                continue
            counts["solved"] += 1
            gap = relative_gap(cost, ref_costs[label])
            if abs(gap) <= SAME_GUESS_TOL:
                counts["same"] += 1
            elif gap < 0:
                counts["lower"] += 1
            else:
                counts["higher"] += 1
                counts["higher_floor"] += abs(ref_costs[label]) < 1e-4
    return counts


def same_guess_line(prod: list[Resolved], ref: list[Resolved]) -> str:
    c = same_guess(prod, ref)
    return (f"same guess, both converged: {c['solved']} solves; the same optimum in {c['same']}, production's lower in "
            f"{c['lower']}, higher in {c['higher']} ({c['higher_floor']} of them with a reference cost below 1e-4)")


def select(records: list[dict], n_min: int, rng_seed: int = 0, per_reason: int = 0) -> list[dict]:
    """A seeded sample, grouped by reason (recording order within one): of each reason its share
    of ``n_min`` records, at least one and at least ``per_reason`` (all of a reason that has fewer)."""
    rng = np.random.default_rng(rng_seed)
    by_reason: dict = {}
    for rec in records:
        by_reason.setdefault(rec["reason"], []).append(rec)
    chosen = []
    for reason, recs in by_reason.items():
        k = max(1, round(n_min * len(recs) / len(records)), per_reason)
        order = rng.permutation(len(recs))[:k]
        chosen += [recs[i] for i in sorted(order)]
    return chosen


def main(args) -> int:
    t0 = time.perf_counter()
    scenario = getattr(args, "scenario", "paper")
    roles = production_params(getattr(args, "solver", "paper"), scenario)
    for line in describe(roles):
        print("production " + line)
    per_reason = getattr(args, "per_reason", 0)
    max_reps = getattr(args, "max_seeds", None)

    def progress(n, c):
        print(f"  repetitions 0-{n - 1} recorded ({time.perf_counter() - t0:.0f} s): "
              + ", ".join(f"{r} {k}" for r, k in c.items()), file=sys.stderr, flush=True)

    runs = paper_runs(args.gaps, args.dvs, roles, scenario=scenario)
    records = record_until(runs, args.seeds, per_reason, max_reps, workers=getattr(args, "workers", 1),
                           progress=progress)
    c = counts(records)
    n_runs = len({rec["run"] for rec in records})
    print(f"recorded {len(records)} replans of {n_runs} runs of {scenario} in {time.perf_counter() - t0:.0f} s: "
          + ", ".join(f"{r} {k}" for r, k in c.items()))
    short = [r for r in REASONS if c[r] < per_reason]
    if short:
        print(f"fewer than {per_reason} replans of {', '.join(short)} in {max_reps} repetitions (--max-seeds): "
              "all of them are re-solved")
    if (args.replans and len(records) > args.replans) or per_reason:
        records = select(records, args.replans, per_reason=per_reason)
        print(f"re-solving a seeded sample of {len(records)}: "
              + ", ".join(f"{r} {k}" for r, k in counts(records).items()))
    return run_benchmark(records, workers=getattr(args, "workers", 1))
