"""Benchmarks (commands, not tests): ``python -m cei_sumo.bench planner | traffic | optimality | closed-loop``.

``closed-loop``: the paper scenario's runs with its drivers and with the optimality benchmark's
reference planner: does the same vehicle go first, with the same headway (:mod:`cei_sumo.analysis.solver_independence`)?

``optimality``: recorded replans re-solved by the production planner, a tightly converged IPOPT
reference and IPOPT at the production tolerance (:mod:`cei_sumo.analysis.optimality`).

``traffic``: steps/s of a traffic scenario (default ``scenarios/traffic.toml``: ~200 SUMO-driven
vehicles, 5 CEI merges) with the CEI plugin driving the ``cei`` vehicles and with SUMO driving
them (``--no-cei``), plus the CEI merges' solver times and hand-back jumps.

``planner``: the NLP build time; the distribution of replan wall times (all solves of one
replan together) and of single solves over the replans of a set of seeded runs in SUMO;
the evaluator's time per step (risk of a 350-point plan against a belief), and a whole
non-replanning driver step (observe, believe, continue the plan, evaluate).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
import timeit

import numpy as np


def _percentiles(values) -> str:
    v = np.asarray(values, dtype=float) * 1000.0
    if v.size == 0:
        return "none"
    p = np.percentile(v, [10, 50, 90, 99])
    return (f"n={v.size}  median {p[1]:.1f} ms  p10 {p[0]:.1f}  p90 {p[2]:.1f}  p99 {p[3]:.1f}  "
            f"max {v.max():.1f}  mean {v.mean():.1f}")


def _peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB (``ru_maxrss``: KiB on Linux, bytes on macOS)."""
    try:
        import resource
    except ImportError:  # Windows
        return float("nan")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def bench_planner(args: argparse.Namespace) -> int:
    from ..model.belief import believe
    from ..model.driver import CEIDriver
    from ..model.planners import shared_planner
    from ..model.vehicle import step as vehicle_step
    from .optimality import describe, production_params
    from ..params import DriverParams, override
    from ..runs.simulation import RunConfig, run

    roles = production_params(args.solver, args.scenario)
    if args.method:
        for params in roles.values():  # the same drivers with another numerical method
            params["planner"] = dict(params.get("planner", {}), method=args.method,
                                     **({"screen_max_iter": args.screen} if args.screen is not None else {}))
    merge_planner = override(DriverParams(is_merging=True), roles["merge"])
    for line in describe(roles):
        print(line)
    t0 = time.perf_counter()
    shared_planner(merge_planner)  # built once, as a run builds it (and reused by the runs below)
    print(f"planner build (merging driver, 350 inputs): {time.perf_counter() - t0:.2f} s")

    replans, solves, evals, sim_s, wall_s = [], [], [], 0.0, 0.0
    by_reason: dict[str, list[float]] = {}
    iterations = 0
    conditions = list(itertools.product(args.gaps, args.dvs))
    for seed in range(args.seeds):
        for gap, dv in conditions:
            res = run(RunConfig(gap_m=gap, dv_kmh=dv, seed=seed, merge_params=tuple(roles["merge"].items()),
                                through_params=tuple(roles["through"].items())))
            tr = res.trace
            rp = tr[tr["replanned"].astype(bool)]
            replans.extend(rp["solver_wall_s"].tolist())
            evals.extend(rp["solver_eval_wall_s"].tolist())
            solves.extend((rp["solver_wall_s"] / rp["solver_solves"].clip(lower=1)).tolist())
            iterations += int(rp["solver_iterations"].sum())
            for reason, times in rp.groupby("replan_reason")["solver_wall_s"]:
                by_reason.setdefault(str(reason), []).extend(times.tolist())
            s = res.summary
            sim_s += s["duration_s"]
            wall_s += s["wall_time_s"]
            print(f"  gap {gap:g} dv {dv:g} seed {seed}: {len(rp)} replans, "
                  f"emergencies {s['merge_emergency_plans']}+{s['through_emergency_plans']}, "
                  f"{s['duration_s']:.1f} s simulated in {s['wall_time_s']:.1f} s", flush=True)
    print(f"replan wall time:  {_percentiles(replans)}")
    print(f"mean solve time per replan (replan time / solves): {_percentiles(solves)}")
    for reason in sorted(by_reason):
        print(f"  replans for '{reason}': {_percentiles(by_reason[reason])}")
    if iterations:
        print(f"{merge_planner.planner.solver} iterations: {iterations} in {sum(replans):.1f} s = {sum(replans) / iterations * 1e3:.2f} ms per iteration")
    if replans:
        rest = np.asarray(replans) - np.asarray(evals)
        print(f"  of which NLP function evaluations (CasADi): {sum(evals) / sum(replans):.0%}; "
              f"the rest (the solver's own work) per replan: {_percentiles(rest)}")
    print(f"runs: {sim_s:.1f} s simulated in {wall_s:.1f} s wall (real-time factor {sim_s / max(wall_s, 1e-9):.2f})")
    print(f"peak memory (RSS) of this process, one worker's worth: {_peak_rss_mb():.0f} MB")

    driver = CEIDriver(DriverParams(rho=0.625, is_merging=True), np.random.default_rng(0), 27.8)
    own = np.array([3.5, 170.0, np.pi / 2, 19.5])
    other = np.array([0.0, 135.0, np.pi / 2, 27.8])
    driver.step(own, other, 0.0)
    obs = driver.observer.observe(*other, 0.0)
    belief = believe(obs, driver.t_s, False, driver.params.belief, driver.params.track, 27.8)
    # Per-solve start-up: a warm-started solve stopped at iteration 0 (IPOPT's set-up, MUMPS's
    # initialisation, the first evaluations), i.e. what any replan costs before its first step.
    pl, sol = driver.planner, driver._last_solution
    if sol is not None:
        p0 = pl.parameters(own, belief.mu_m, belief.sigma_m, belief.gamma, 0.75 * driver.params.rho, driver.phi_hist,
                           track=driver.params.track)
        lam = (sol.lam_x, sol.lam_g)
        starts = [pl.solve(p0, own, sol.w, lam, max_iter=0).wall_s for _ in range(20)]
        print(f"solve start-up (warm start, stopped at iteration 0): median {np.median(starts) * 1e3:.1f} ms over 20")
    plan = driver.plan_states[1:]
    n = 2000
    per = timeit.timeit(lambda: driver.evaluate(plan, belief), number=n) / n
    print(f"evaluator (3 risk parts, {len(plan)} plan points): {per * 1e6:.0f} us per step")
    state = own.copy()
    steps = []
    for _ in range(200):
        t1 = time.perf_counter()
        u = driver.step(state, other, 0.0)
        if not driver.trace()["replanned"]:
            steps.append(time.perf_counter() - t1)
        state = vehicle_step(state, u, driver.params.vehicle)
        other = vehicle_step(other, np.zeros(3), driver.params.vehicle)
    if steps:
        print(f"driver step without replan (observe, believe, continue, evaluate): "
              f"median {np.median(steps) * 1e6:.0f} us over {len(steps)} steps")
    return 0


def bench_traffic(args: argparse.Namespace) -> int:
    from ..runs.traffic import describe, load_traffic, run_traffic

    config = load_traffic(args.scenario)
    for use_cei in (False, True):
        s = run_traffic(config, use_cei=use_cei)
        print(describe(s))
        if use_cei:
            print(f"  planner build at attach {s['planner_build_s']:.1f} s (not in steps/s); solve time median "
                  f"{s.get('solver_time_median_s', float('nan')) * 1000:.0f} ms, max {s.get('solver_time_max_s', float('nan')) * 1000:.0f} ms")
    return 0


def _bench_optimality(args: argparse.Namespace) -> int:
    from .optimality import main as optimality_main

    return optimality_main(args)


def _bench_closed_loop(args: argparse.Namespace) -> int:
    from .solver_independence import main as closed_loop_main

    return closed_loop_main(args)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m cei_sumo.bench`` (its help text as :mod:`cei_sumo.cli`'s)."""
    from ..helptext import plain, use_help_formatter

    parser = argparse.ArgumentParser(prog="python -m cei_sumo.bench", description=plain(__doc__.splitlines()[0]))
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("planner", help="planner build/solve times and evaluator time")
    p.add_argument("--seeds", type=int, default=1, help="seeds per condition (default 1)")
    p.add_argument("--gaps", type=float, nargs="+", default=[20.0, 30.0, 40.0], metavar="M",
                   help="initial gaps of the conditions, m (default 20 30 40)")
    p.add_argument("--dvs", type=float, nargs="+", default=[20.0, 30.0, 40.0], metavar="KMH",
                   help="speed differences of the conditions, km/h (default 20 30 40)")
    p.add_argument("--solver", choices=["paper", "ipopt", "fatrop"], default="paper",
                   help="the drivers' planner (default: paper, the drivers of scenarios/paper.toml; ipopt: the "
                        "default planner, early-stopped; fatrop: fatrop with its defaults); the step timings "
                        "below use the default planner")
    p.add_argument("--scenario", default="paper",
                   help="with --solver paper: the scenario whose drivers are benchmarked (default: the packaged paper "
                        "scenario; paper-coarse: its drivers with the fast planner); the runs are the bench's own")
    p.add_argument("--method", choices=["full", "coarse"], default=None,
                   help="the drivers' planner.method (default: the drivers' own; full: the full-rate NLP, the "
                        "reference; coarse: the fast planner, cei_sumo/model/coarse_planner.py)")
    p.add_argument("--screen", type=int, default=None, metavar="N",
                   help="with --method coarse: planner.screen_max_iter (iterations per tactical guess before "
                        "only the most promising is converged; 0: off; default: the drivers' own)")
    p.set_defaults(func=bench_planner)
    o = sub.add_parser("optimality", help="plans against a converged reference (cost gap, acceptance, speed-up)")
    o.add_argument("--seeds", type=int, default=3,
                   help="repetitions of each condition of the paper scenario recorded first (default 3: about 140 "
                        "replans); more follow until --per-reason is met")
    o.add_argument("--gaps", type=float, nargs="+", default=[20.0, 30.0, 40.0], metavar="M",
                   help="initial gaps of the conditions, m (default 20 30 40)")
    o.add_argument("--dvs", type=float, nargs="+", default=[20.0, 30.0, 40.0], metavar="KMH",
                   help="speed differences of the conditions, km/h (default 20 30 40)")
    o.add_argument("--replans", type=int, default=0,
                   help="re-solve a seeded sample of at least this many replans, every reason kept (default: all)")
    o.add_argument("--per-reason", type=int, default=100,
                   help="record further repetitions (of every condition, one at a time) until every replan reason "
                        "has this many replans, then re-solve a seeded sample of this many of each (all of a reason "
                        "that has fewer at --max-seeds; default 100; 0: the --seeds only, every replan)")
    o.add_argument("--max-seeds", type=int, default=40,
                   help="at most this many repetitions of each condition in all (default 40)")
    o.add_argument("--workers", type=int, default=2,
                   help="worker processes for the runs and the re-solves (default 2; the results do not depend on it)")
    o.add_argument("--scenario", default="paper",
                   help="scenario name or file whose runs are recorded and, with --solver paper, whose drivers are "
                        "production (default: the packaged paper scenario); its cells need gap_m and dv_kmh")
    o.add_argument("--solver", choices=["paper", "ipopt", "fatrop"], default="paper",
                   help="production planner of the recorded runs and of the re-solves (default: paper, the "
                        "drivers of --scenario, scenarios/paper.toml unless set; ipopt: the default planner, early-stopped; fatrop: "
                        "fatrop with its defaults)")
    o.set_defaults(func=_bench_optimality)
    c = sub.add_parser("closed-loop", help="the paper scenario's runs with its drivers and with the reference planner")
    c.add_argument("--seeds", type=int, default=10, help="repetitions per condition (default 10: 90 runs, about 16 minutes on 2 idle cores with the paper scenario's drivers)")
    c.add_argument("--scenario", default="paper", help="scenario name or file (default: the packaged paper scenario)")
    c.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    c.set_defaults(func=_bench_closed_loop)
    t = sub.add_parser("traffic", help="steps/s of a traffic scenario with and without CEI merging")
    t.add_argument("scenario", nargs="?", default="scenarios/traffic.toml",
                   help="traffic scenario file (default scenarios/traffic.toml)")
    t.set_defaults(func=bench_traffic)
    return use_help_formatter(parser)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
