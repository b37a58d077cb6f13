"""The CEI driver's satisficing loop (SPEC section 6): cei_sumo.model.driver.CEIDriver.

Real CasADi/IPOPT solves, no SUMO: the closed loops here integrate both vehicles with the
simulator's own step (``vehicle.step``), like a miniature ``simulation.run``.

- the first step always plans;
- below ``rho`` the driver continues its plan open loop (the input of step ``k+1`` is
  ``plan_inputs[1]`` of step ``k``), above ``rho`` it replans;
- with no feasible plan it executes the best emergency candidate and retries at ``0.95 rho``;
- two driver pairs with the same seeds are bit-identical (also when one pair reuses the
  other's planners); other seeds give other observation noise;
- ``summary()`` counts agree with the per-step trace.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cei_sumo.model import risk, vehicle
from cei_sumo.model.belief import believe
from cei_sumo.model.communication import Observation
from cei_sumo.model.driver import CEIDriver
from cei_sumo.model.planner import Planner
from cei_sumo.params import STEP_S, CommunicationParams, DriverParams

ALONG = math.pi / 2
VD = 27.8
MERGE = DriverParams(rho=0.625, is_merging=True)
THROUGH = DriverParams(rho=0.65, is_merging=False)
NOISE_FREE = CommunicationParams(alpha_v=0.0, alpha_a=0.0)
VEH, TRACK, PURSUIT = THROUGH.vehicle, THROUGH.track, THROUGH.pure_pursuit
LW = TRACK.lane_width_m
N = 350
BOUND_INDEX = 4 + 4 * N
"""Index of the risk bound in the planner's parameter vector (x0, mu, sigma, gamma x 2, bound, ...)."""
LOOP_STEPS = 100
SUMMARY_KEYS = ("replans", "emergency_plans", "solver_failures", "solves", "solver_time_median_s",
                "solver_time_max_s")


@pytest.fixture(scope="module")
def planners() -> dict[str, Planner]:
    return {"merge": Planner(MERGE), "through": Planner(THROUGH)}


def belief_of(obs: Observation, params: DriverParams):
    t_s = STEP_S * np.arange(1, N + 1)
    return believe(obs, t_s, not params.is_merging, params.belief, params.track, params.desired_speed_mps)


def observation(state: np.ndarray) -> Observation:
    """What a noise-free driver observes of a vehicle at constant speed since the start."""
    x, y, th, v = (float(s) for s in state)
    return Observation(x, y, th, v, 0.0, v, 0.0, 0.0, 0.0)


def max_risk(states: np.ndarray, b) -> tuple[float, float, float]:
    parts = risk.risk_per_point(states[:, 0], states[:, 1], states[:, 2], b.mu_m, b.sigma_m, b.gamma, VEH, TRACK)
    return tuple(float(p.max()) for p in parts)


def finite_trace(tr: dict) -> bool:
    return all(math.isfinite(v) for v in tr.values() if isinstance(v, float))


# -- a miniature closed loop -----------------------------------------------------------------------


def closed_loop(seed: int, planners: dict[str, Planner] | None = None, n_steps: int = LOOP_STEPS) -> dict:
    """The paper's default condition (gap 30 m, dv 30 km/h) for ``n_steps``, pure numpy + CasADi.

    Seeds as in ``simulation.run``: one SeedSequence spawned into one stream per driver.
    Returns per step both drivers' inputs, traces and (copied) plan inputs, and the drivers.
    """
    rng_m, rng_t = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    m = np.array([LW + 0.03, 170.0, ALONG, VD - 30.0 / 3.6])
    t = np.array([-0.02, 170.0 - 30.0 - VEH.length_m, ALONG, VD])
    planners = planners or {}
    drivers = {"merge": CEIDriver(MERGE, rng_m, t[3], planner=planners.get("merge")),
               "through": CEIDriver(THROUGH, rng_t, m[3], planner=planners.get("through"))}
    acc = {"merge": 0.0, "through": 0.0}
    out = {role: {"inputs": [], "trace": [], "plan_inputs": [], "states": []} for role in drivers}
    for _ in range(n_steps):
        u = {"merge": drivers["merge"].step(m, t, acc["through"]),
             "through": drivers["through"].step(t, m, acc["merge"])}
        for role, own in (("merge", m), ("through", t)):
            rec = out[role]
            rec["inputs"].append(u[role].copy())
            rec["trace"].append(drivers[role].trace())
            rec["plan_inputs"].append(drivers[role].plan_inputs.copy())
            rec["states"].append(own.copy())
        new_m, new_t = vehicle.step(m, u["merge"], VEH), vehicle.step(t, u["through"], VEH)
        acc = {"merge": (new_m[3] - m[3]) / STEP_S, "through": (new_t[3] - t[3]) / STEP_S}
        m, t = new_m, new_t
    for role in drivers:
        out[role]["inputs"] = np.array(out[role]["inputs"])
        out[role]["states"] = np.array(out[role]["states"])
    out["drivers"] = drivers
    return out


@pytest.fixture(scope="module")
def loops(planners) -> dict[str, dict]:
    """Seed 11 on this module's planners (a) and on other planner objects (b: the drivers'
    default, ``Planner.shared``); seed 12 (c) and seed 11 again (d) on a's planners, which by
    then have solved other problems."""
    a = closed_loop(11, planners)
    b = closed_loop(11)  # the drivers' own (process-shared) planners, not a's
    c = closed_loop(12, planners)
    d = closed_loop(11, planners)
    return {"a": a, "b": b, "c": c, "d": d}


def without_wall(tr: dict) -> dict:
    return {k: v for k, v in tr.items() if "wall" not in k}


# -- first step ------------------------------------------------------------------------------------


def test_first_step_always_replans_even_when_nothing_is_at_risk(planners):
    params = DriverParams(rho=0.65, communication=NOISE_FREE)
    own = np.array([0.05, 150.0, ALONG, VD])
    other = np.array([LW, 60.0, ALONG, 19.5])  # merging vehicle 90 m behind: no conflict
    keep, _ = vehicle.rollout(own, N, 0.0, 0.0, 0.0, VEH, PURSUIT)
    assert max(max_risk(keep[0, 1:], belief_of(observation(other), params))) < 0.1
    driver = CEIDriver(params, np.random.default_rng(0), other[3], planner=planners["through"])
    u = driver.step(own, other, 0.0)
    tr = driver.trace()
    assert tr["replanned"] is True and tr["emergency"] is False
    assert isinstance(tr["solver_status"], str) and tr["solver_status"]
    assert tr["solver_iterations"] > 0 and tr["solver_solves"] >= 1 and tr["solver_wall_s"] > 0
    # CasADi's own timing of the NLP's function evaluations is a part of the solve's wall time
    assert 0 < tr["solver_eval_wall_s"] < tr["solver_wall_s"]
    assert all(math.isfinite(tr[k]) and 0 <= tr[k] <= params.rho
               for k in ("risk_collision", "risk_boundary", "risk_crossing"))
    assert finite_trace(tr) and np.all(np.isfinite(u))
    assert driver.plan_states.shape == (N + 1, 4) and driver.plan_inputs.shape == (N, 3)
    np.testing.assert_array_equal(driver.plan_states[0], own)


# -- continuing the plan ---------------------------------------------------------------------------


def test_below_rho_the_plan_is_continued_open_loop_and_above_rho_it_is_replaced(planners):
    """Noise-free observation of a vehicle at constant speed: the test knows the belief exactly."""
    params = DriverParams(rho=0.65, communication=NOISE_FREE)
    own = np.array([0.05, 150.0, ALONG, VD])
    other = np.array([LW, 60.0, ALONG, 19.5])
    driver = CEIDriver(params, np.random.default_rng(0), other[3], planner=planners["through"])
    u = driver.step(own, other, 0.0)
    assert driver.trace()["replanned"]
    for k in range(1, 60):
        planned_next = driver.plan_inputs[1].copy()
        own = vehicle.step(own, u, VEH)
        other = vehicle.step(other, np.zeros(3), VEH)
        u = driver.step(own, other, 0.0)
        tr = driver.trace()
        b = belief_of(observation(other), params)
        perceived = max_risk(driver.plan_states[1:], b)
        assert max(perceived) <= params.rho
        assert not tr["replanned"], (k, perceived, tr)
        assert tr["solver_solves"] == 0 and tr["solver_status"] == ""
        assert np.array_equal(u, planned_next), k  # open loop: the plan's next input, bit for bit
        np.testing.assert_array_equal(driver.plan_states[0], own)  # the plan restarts from the true state
        np.testing.assert_allclose((tr["risk_collision"], tr["risk_boundary"], tr["risk_crossing"]), perceived,
                                   rtol=0, atol=1e-12)

    # Now the merging vehicle is suddenly 12 m ahead in the through lane: the continued plan
    # runs into it (risk > rho), so the driver must replan on this very step.
    ahead = np.array([0.0, own[1] + 12.0, ALONG, 19.5])
    continued = np.vstack([driver.plan_states[2:], driver.plan_states[-1:]])  # next step's plan, ~tail
    continued_risk = max_risk(continued, belief_of(observation(ahead), params))
    assert max(continued_risk) > params.rho
    driver.step(vehicle.step(own, u, VEH), ahead, 0.0)
    assert driver.trace()["replanned"]


def test_closed_loop_executes_plan_inputs_between_replans(loops):
    for role in ("merge", "through"):
        rec = loops["a"][role]
        assert rec["trace"][0]["replanned"]
        continued = [k for k in range(1, LOOP_STEPS) if not rec["trace"][k]["replanned"]]
        assert len(continued) >= LOOP_STEPS // 2, (role, LOOP_STEPS - 1 - len(continued))
        for k in continued:
            assert np.array_equal(rec["inputs"][k], rec["plan_inputs"][k - 1][1]), (role, k)
            tr = rec["trace"][k]
            rho = (MERGE if role == "merge" else THROUGH).rho
            assert max(tr["risk_collision"], tr["risk_boundary"], tr["risk_crossing"]) <= rho, (role, k, tr)


# -- emergency -------------------------------------------------------------------------------------


def test_no_feasible_plan_gives_the_best_emergency_candidate_then_a_retry_at_095_rho(planners, monkeypatch):
    """The other vehicle overlaps the driver's own (3 m centre to centre, same lane, same speed):
    the collision risk of the very first plan point is ~1 whatever the plan, so nothing is
    acceptable (also not at 0.95 rho)."""
    params = THROUGH
    planner = planners["through"]
    bounds: list[float] = []
    real_solve = planner.solve

    def recording_solve(p, *args, **kwargs):  # records the bound, then the real IPOPT solve
        bounds.append(float(p[BOUND_INDEX]))
        return real_solve(p, *args, **kwargs)

    monkeypatch.setattr(planner, "solve", recording_solve)
    own = np.array([0.0, 200.0, ALONG, 25.0])
    other = np.array([0.0, 203.0, ALONG, 25.0])
    driver = CEIDriver(params, np.random.default_rng(5), other[3], planner=planner)
    u = driver.step(own, other, 0.0)
    tr = driver.trace()
    assert tr["replanned"] and tr["emergency"], tr
    assert bounds and all(b == pytest.approx(0.75 * params.rho) for b in bounds), bounds
    assert np.all(np.isfinite(u)) and finite_trace(tr)
    assert driver.plan_inputs.shape == (N, 3) and np.all(np.isfinite(driver.plan_states))

    # The input is the first input of the best of the four candidates {full accel, full brake}
    # x {through lane, merge lane} (pure pursuit), scored by max(R_col, R_bound, R_cross).
    b = belief_of(observation(other), params)  # first observation: noise-free
    candidates = []
    for ua, ud in ((1.0, 0.0), (0.0, 1.0)):
        for target in TRACK.lane_centres_m:
            states, inputs = vehicle.rollout(own, N, ua, ud, target, VEH, PURSUIT)
            candidates.append((max(max_risk(states[0, 1:], b)), inputs[0, 0]))
    best = min(score for score, _ in candidates)
    assert (u[0], u[1]) in {(1.0, 0.0), (0.0, 1.0)}
    assert -1.0 <= u[2] <= 1.0
    assert any(score <= best + 1e-6 and np.allclose(u, first, rtol=0, atol=1e-9) for score, first in candidates), (
        u, candidates)
    assert tr["risk_collision"] == pytest.approx(best, abs=1e-6)

    # The next step retries (emergency_last) with the looser bound 0.95 rho, whatever the risk.
    bounds.clear()
    own2, other2 = vehicle.step(own, u, VEH), vehicle.step(other, np.zeros(3), VEH)
    u2 = driver.step(own2, other2, 0.0)
    tr2 = driver.trace()
    assert tr2["replanned"], tr2
    assert bounds and all(b == pytest.approx(0.95 * params.rho) for b in bounds), bounds
    assert tr2["solver_solves"] == len(bounds) >= 1
    assert np.all(np.isfinite(u2)) and finite_trace(tr2)
    if tr2["emergency"]:
        assert (u2[0], u2[1]) in {(1.0, 0.0), (0.0, 1.0)}
    s = driver.summary()
    assert s["replans"] == 2 and s["emergency_plans"] == 1 + int(tr2["emergency"])
    assert s["solves"] == tr["solver_solves"] + tr2["solver_solves"]


@pytest.mark.parametrize("fallback", [True, False])
def test_a_solve_stopped_by_its_cap_gives_a_plan_only_with_the_unconverged_fallback(planners, fallback):
    """SPEC section 6: a solve stopped by its iteration cap found no plan (the emergency plan
    follows), even when the evaluator would accept its iterate; ``unconverged_fallback`` (the
    IPOPT planner's legacy default) takes such an iterate instead. Real IPOPT solves, capped at
    one iteration; the other vehicle is far ahead, so the guesses themselves are acceptable."""
    params = replace(THROUGH, planner=replace(THROUGH.planner, first_max_iter=1, unconverged_fallback=fallback))
    own = np.array([0.0, 100.0, ALONG, 25.0])
    other = np.array([0.0, 250.0, ALONG, 25.0])
    driver = CEIDriver(params, np.random.default_rng(5), other[3], planner=planners["through"])
    driver.step(own, other, 0.0)
    tr = driver.trace()
    assert tr["replanned"] and tr["solver_status"] == "User_Requested_Stop"  # IterationCap
    assert tr["emergency"] is (not fallback)
    if fallback:
        assert tr["plan_guess"] != ""


def test_tiny_rho_makes_every_plan_an_emergency_without_raising(planners):
    """rho = 0.01 is below the merge lane's own boundary risk (0.014 at its centre): the
    merging driver cannot satisfy it anywhere on the road."""
    params = DriverParams(rho=0.01, is_merging=True)
    driver = CEIDriver(params, np.random.default_rng(1), VD, planner=planners["merge"])
    own = np.array([LW, 170.0, ALONG, 19.47])
    other = np.array([0.0, 135.6, ALONG, VD])
    for k in range(3):
        u = driver.step(own, other, 0.0)
        tr = driver.trace()
        assert tr["replanned"] and tr["emergency"], (k, tr)
        assert (u[0], u[1]) in {(1.0, 0.0), (0.0, 1.0)} and np.all(np.isfinite(u)) and finite_trace(tr)
        own, other = vehicle.step(own, u, VEH), vehicle.step(other, np.zeros(3), VEH)
    assert driver.summary()["emergency_plans"] == 3


# -- determinism -----------------------------------------------------------------------------------


def test_same_seeds_give_bit_identical_closed_loops(loops):
    a = loops["a"]
    assert loops["b"]["drivers"]["merge"].planner is not loops["a"]["drivers"]["merge"].planner
    for other in ("b", "d"):  # b: other planner objects; d: a's planners reused after other solves
        o = loops[other]
        for role in ("merge", "through"):
            assert np.array_equal(a[role]["inputs"], o[role]["inputs"]), (other, role)
            assert np.array_equal(a[role]["states"], o[role]["states"]), (other, role)
            for k, (ta, to) in enumerate(zip(a[role]["trace"], o[role]["trace"])):
                assert without_wall(ta) == without_wall(to), (other, role, k)
    # Not a trivial loop: both drivers planned, the merging vehicle accelerated or steered.
    assert any(tr["replanned"] for tr in a["merge"]["trace"]) and any(tr["replanned"] for tr in a["through"]["trace"])
    assert np.ptp(a["merge"]["inputs"], axis=0).max() > 0


def test_different_seeds_give_different_observation_noise(loops):
    a, c = loops["a"], loops["c"]
    for role in ("merge", "through"):
        na = np.array([tr["noise_speed"] for tr in a[role]["trace"]])
        nc = np.array([tr["noise_speed"] for tr in c[role]["trace"]])
        assert na[0] == nc[0] == 0.0  # W_0 = 0 for every seed
        assert np.all(na[1:] != nc[1:]), role
        assert np.std(na[1:]) > 0 and np.std(nc[1:]) > 0
        aa = np.array([tr["noise_accel"] for tr in a[role]["trace"]])
        ac = np.array([tr["noise_accel"] for tr in c[role]["trace"]])
        assert np.all(aa[1:] != ac[1:]), role
    # The merging and through drivers of one run have independent streams.
    nm = np.array([tr["noise_speed"] for tr in a["merge"]["trace"]])
    nt = np.array([tr["noise_speed"] for tr in a["through"]["trace"]])
    assert not np.array_equal(nm, nt)


# -- summary ---------------------------------------------------------------------------------------


def test_summary_before_any_step_has_zero_counts_and_nan_times(planners):
    s = CEIDriver(THROUGH, np.random.default_rng(0), VD, planner=planners["through"]).summary()
    assert set(SUMMARY_KEYS) <= set(s)
    assert s["replans"] == s["emergency_plans"] == s["solver_failures"] == s["solves"] == 0
    assert math.isnan(s["solver_time_median_s"]) and math.isnan(s["solver_time_max_s"])


def test_summary_counts_agree_with_the_trace(loops):
    for role in ("merge", "through"):
        driver, traces = loops["a"]["drivers"][role], loops["a"][role]["trace"]
        s = driver.summary()
        assert set(SUMMARY_KEYS) <= set(s), sorted(s)
        assert s["replans"] == sum(tr["replanned"] for tr in traces) >= 1
        assert s["emergency_plans"] == sum(tr["emergency"] for tr in traces)
        assert s["solves"] == sum(tr["solver_solves"] for tr in traces) >= s["replans"]
        assert 0 <= s["solver_failures"] <= s["solves"]
        assert all(tr["solver_solves"] >= 1 for tr in traces if tr["replanned"])
        assert all(tr["solver_solves"] == 0 for tr in traces if not tr["replanned"])
        assert all(tr["solver_eval_wall_s"] == 0 for tr in traces if not tr["replanned"])
        walls = [tr["solver_wall_s"] for tr in traces]
        assert 0 < s["solver_time_median_s"] <= s["solver_time_max_s"] <= sum(walls) + 1e-12
        if "solver_time_total_s" in s:
            assert s["solver_time_total_s"] == pytest.approx(sum(walls), rel=1e-9)


# -- when the plan runs out ------------------------------------------------------------------------


@pytest.mark.parametrize("replan_at_plan_end", [True, False])
def test_a_plan_executed_to_its_horizon_end_is_replaced_only_with_replan_at_plan_end(planners, replan_at_plan_end):
    """No risk anywhere: the first step plans; then the plan is continued; once all N steps of
    the solved plan have been executed, ``replan_at_plan_end`` replans (reason ``plan_end``)."""
    base = DriverParams(rho=0.65, communication=NOISE_FREE)
    params = DriverParams(rho=0.65, communication=NOISE_FREE,
                          planner=type(base.planner)(replan_at_plan_end=replan_at_plan_end))
    own = np.array([0.0, 100.0, ALONG, VD])
    other = np.array([LW, 20.0, ALONG, 19.5])  # merging vehicle far behind, slower: no conflict
    driver = CEIDriver(params, np.random.default_rng(0), other[3], planner=planners["through"])
    reasons = []
    for _ in range(N + 2):
        u = driver.step(own, other, 0.0)
        reasons.append(driver.trace()["replan_reason"])
        own = vehicle.step(own, u, VEH)
        other = vehicle.step(other, np.zeros(3), VEH)
    assert reasons[0] == "first"
    assert set(reasons[1:N]) == {""}  # continued while the solved plan lasts (steps 0..N-1)
    assert reasons[N] == ("plan_end" if replan_at_plan_end else "")


def test_the_first_plan_has_its_own_iteration_cap(planners, monkeypatch):
    """The very first solve of a driver is capped at ``first_max_iter``, later ones at ``max_iter``."""
    caps = []
    solve = Planner.solve

    def recording(self, p, x0, w0, lam=None, max_iter=None):
        caps.append(max_iter)
        return solve(self, p, x0, w0, lam, max_iter)

    monkeypatch.setattr(Planner, "solve", recording)
    params = DriverParams(rho=0.65, communication=NOISE_FREE)
    own = np.array([0.0, 100.0, ALONG, VD])
    other = np.array([LW, 20.0, ALONG, 19.5])
    driver = CEIDriver(params, np.random.default_rng(0), other[3], planner=planners["through"])
    driver.step(own, other, 0.0)
    assert caps and set(caps) == {params.planner.first_max_iter}
    caps.clear()
    driver._steps_since_solve = N  # force the plan-end replan on the next step
    driver.step(vehicle.step(own, driver.plan_inputs[0], VEH), other, 0.0)
    assert caps and set(caps) == {params.planner.max_iter}


def test_a_step_off_the_plan_rerolls_the_continued_plan_from_the_actual_state(planners, loops):
    """The paper's loop executes the plan's inputs: its continued plan is only ever shifted. When
    a step is not the plan's (in traffic the plugin's car-following guard brakes instead), the
    continued plan is the plan's remaining inputs from where the vehicle actually is, so the
    evaluator judges what it will do."""
    assert loops["a"]["drivers"]["merge"].off_plan_steps == 0
    assert loops["a"]["drivers"]["through"].off_plan_steps == 0
    params = DriverParams(rho=0.65, communication=NOISE_FREE)
    own = np.array([0.05, 150.0, ALONG, VD])
    other = np.array([LW, 60.0, ALONG, 19.5])
    driver = CEIDriver(params, np.random.default_rng(0), other[3], planner=planners["through"])
    u = driver.step(own, other, 0.0)
    braked = np.array([0.0, 0.5, u[2]])  # 3 m/s^2 instead of the plan's input
    own = vehicle.step(own, braked, VEH)
    other = vehicle.step(other, np.zeros(3), VEH)
    driver.step(own, other, 0.0)
    assert driver.off_plan_steps == 1 and not driver.trace()["replanned"]
    expected = driver.rollouts.open_loop(own, driver.plan_inputs)
    np.testing.assert_allclose(driver.plan_states, expected, rtol=0, atol=1e-9)
    assert driver.plan_states[-1, 1] < own[1] + VD * 7.0  # behind where the unbraked plan ends


def test_retry_delay_retries_a_failed_replan_every_whole_number_of_steps(planners):
    """``planner.retry_delay_s`` = 0.1 s: with no plan possible (rho below the merge lane's own
    boundary risk), the first plan and then every 5th step retry, the emergency plan running in
    between; 0 (the paper's rule) retries every step."""
    for delay, every in ((0.1, 5), (0.0, 1)):
        params = DriverParams(rho=0.01, is_merging=True, planner=replace(MERGE.planner, retry_delay_s=delay))
        driver = CEIDriver(params, np.random.default_rng(1), VD, planner=planners["merge"])
        own = np.array([LW, 170.0, ALONG, 19.47])
        other = np.array([0.0, 135.6, ALONG, VD])
        replanned = []
        for k in range(16):
            u = driver.step(own, other, 0.0)
            replanned.append(bool(driver.trace()["replanned"]))
            own, other = vehicle.step(own, u, VEH), vehicle.step(other, np.zeros(3), VEH)
        assert [k for k, r in enumerate(replanned) if r] == list(range(0, 16, every)), delay


def test_reconsider_on_risk_solves_the_tactical_guesses_beside_an_acceptable_continued_plan(planners):
    """The pick rule's early stop (``stop_after``): a converged acceptable continued plan ends the
    search, except on a risk replan with ``planner.reconsider_on_risk``; a tactical guess ends it
    only without ``best_of_guesses``; an unconverged or unacceptable solve never does."""
    ok, unconverged, risky = (True, True, None), (False, True, None), (True, False, None)
    for reconsider in (False, True):
        for best in (False, True):
            params = replace(THROUGH, planner=replace(THROUGH.planner, reconsider_on_risk=reconsider,
                                                      best_of_guesses=best))
            d = CEIDriver(params, np.random.default_rng(0), VD, planner=planners["through"])
            assert d.stop_after("continued", ok, "plan_end")
            assert d.stop_after("continued", ok, "risk") is (not reconsider)
            assert d.stop_after("ahead", ok, "risk") is (not best)
            assert not any(d.stop_after(label, v, "risk") for label in ("continued", "behind")
                           for v in (unconverged, risky))
