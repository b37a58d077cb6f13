"""Is the closed loop a property of the model or of its solver? ``python -m cei_sumo.bench closed-loop``.

The paper scenario's runs (``scenarios/paper.toml``, its seeds and risk thresholds) of the nine
conditions, the first ``--seeds`` repetitions of each, are run twice: with the scenario's own
drivers (production) and with the same drivers whose planner is the optimality benchmark's
reference (:data:`cei_sumo.analysis.optimality.REFERENCE_IPOPT`: the full-rate NLP, ``planner.method``
``full``, whatever method the production drivers use; IPOPT converged to ``tol`` 1e-10 or the
scenario's tolerance when that is tighter, complementarity products below 1e-13 or the scenario's
bound when that is tighter, no acceptable-level stop, IPOPT's own gradient-based
scaling and monotone barrier update, eq. 1 unscaled, no unconverged fallback; the caps, the
guesses and the pick rule are the scenario's). A run has the *same
outcome* when the same vehicle goes first and the headways at the crossing are within 1 m
(issue 14: in at least 95 % of runs). It ends with one line:
``closed loop: N runs; same outcome in K (P %); merged first: production A, reference B``.

Measured with the paper scenario's drivers (round twelve: IPOPT at its own barrier, ``tol`` 1e-9
and complementarity products below 1e-12, caps of 1000, so the reference differs only in its
tolerance, 1e-10, and its bound, 1e-13): ``--seeds 10`` (90 pairs) took 39 minutes on 2 otherwise
idle cores (2000 s of production runs, 2619 s of reference runs). Result: the same
outcome in 86 of 90 (96 %), the same vehicle first in 89 (round eleven's drivers, at IPOPT's own
bound and caps of 300/200/300: 81 of 90; round nine's fatrop-then-IPOPT drivers: 83; round
seven's, fatrop alone: 74; round six's adaptive-barrier reference at 1e-8: 45 of 90 with round
six's drivers).
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

HEADWAY_TOLERANCE_M = 1.0
"""Two runs have the same outcome when their headways at the crossing differ by at most this, m."""

OUTCOME_FIELDS = ("merged_first", "headway_at_crossing_m", "collision", "wall_time_s")
"""The summary fields kept of each run (those compared and printed)."""


def reference_planner(planner: dict) -> dict:
    """A scenario's planner table with the optimality benchmark's reference solver (module docstring)."""
    from .optimality import reference_complementarity_tol, reference_tol
    from ..params import IPOPT_NLP, DriverParams, override

    production = override(DriverParams(), {"planner": planner}).planner  # unset: the solver's default
    return dict(planner, **IPOPT_NLP, tol=reference_tol(production.tol),
                complementarity_tol=reference_complementarity_tol(production.complementarity_tol),
                unconverged_fallback=False, method="full")


def same_outcome(a: dict, b: dict) -> bool:
    """The same vehicle first and the headways at the crossing within :data:`HEADWAY_TOLERANCE_M`
    (two runs without a crossing count as the same)."""
    if a["merged_first"] != b["merged_first"]:
        return False
    ha, hb = a["headway_at_crossing_m"], b["headway_at_crossing_m"]
    if ha is None or hb is None or ha != ha or hb != hb:
        return (ha is None or ha != ha) and (hb is None or hb != hb)
    return abs(ha - hb) <= HEADWAY_TOLERANCE_M


def _run(job: tuple) -> tuple[str, str, dict]:
    """One run ``(run_id, RunConfig, reference)``: its id, which drivers, its :data:`OUTCOME_FIELDS`."""
    from ..params import freeze, thaw
    from ..runs.simulation import run

    run_id, config, reference = job
    if reference:
        roles = {}
        for role in ("merge", "through"):
            params = thaw(getattr(config, f"{role}_params"))
            params["planner"] = reference_planner(params.get("planner", {}))
            roles[f"{role}_params"] = freeze(params)
        config = replace(config, **roles)
    summary = run(config).summary
    return run_id, "reference" if reference else "production", {k: summary.get(k) for k in OUTCOME_FIELDS}


def _cell(outcome: dict) -> str:
    """A run's outcome in the table: who went first and the headway (and a collision)."""
    h = outcome["headway_at_crossing_m"]
    if h is None:
        return "no crossing"
    return f"{outcome['merged_first']}, {h:+.1f}" + (" collision" if outcome["collision"] else "")


def main(args: argparse.Namespace) -> int:
    from ..runs.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    runs = [r for r in scenario.runs if r.repetition < args.seeds]
    jobs = [(r.run_id, r.config, ref) for r in runs for ref in (False, True)]
    print(f"closed loop: {len(runs)} runs of {scenario.name} ({args.seeds} per condition), each with its own "
          f"drivers and with the reference planner, {args.workers} worker{'s' if args.workers != 1 else ''}")
    results: dict[str, dict[str, dict]] = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for done, (run_id, which, outcome) in enumerate(pool.map(_run, jobs), start=1):
            results.setdefault(run_id, {})[which] = outcome
            print(f"  {done}/{len(jobs)} runs done ({run_id}, {which})", file=sys.stderr, flush=True)
    same = 0
    print("| run | production: first, headway m | reference: first, headway m | same | wall s: production / reference |")
    print("| --- | --- | --- | --- | --- |")
    for r in runs:
        p, q = results[r.run_id]["production"], results[r.run_id]["reference"]
        ok = same_outcome(p, q)
        same += ok
        print(f"| {r.run_id} | {_cell(p)} | {_cell(q)} | {'yes' if ok else 'no'} | "
              f"{p['wall_time_s']:.1f} / {q['wall_time_s']:.1f} |")
    firsts = [sum(bool(results[r.run_id][w]["merged_first"]) for r in runs) for w in ("production", "reference")]
    print(f"closed loop: {len(runs)} runs; same outcome in {same} ({100.0 * same / max(len(runs), 1):.0f} %); "
          f"merged first: production {firsts[0]}, reference {firsts[1]}")
    return 0
