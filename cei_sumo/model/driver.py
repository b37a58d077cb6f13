"""The CEI driver: observe → believe → evaluate the continued plan → (re)plan → act.

The satisficing loop of the paper's section II-A and SPEC section 6, one call of
:meth:`CEIDriver.step` per 50 Hz step:

1. **observe** the other vehicle (eq. 2, :mod:`.communication`);
2. **believe**: belief points at the plan's times (eqs. 3-7, :mod:`.belief`);
3. **evaluate** the continued plan (its remaining inputs, the tail extended with "hold speed,
   hold lateral position") against the belief (eqs. 8-10, :mod:`.risk`);
4. **replan** if any risk part exceeds ``rho`` (and on the first step, on the step after
   an emergency plan, and once the last solved plan has run out: its whole horizon, or
   ``unconverged_plan_s`` for a plan the evaluator accepted from an unconverged solve;
   ``replan_at_plan_end``; the trace's ``replan_reason`` says which): solve eq. (1) with
   every risk part ``<= 0.75 rho`` (``0.95 rho`` after an emergency). A solve gives a plan
   when it converged (:meth:`CEIDriver.judge`) and the evaluator, re-checking the plan as it
   will be executed (its inputs rolled out at 50 Hz by the simulator's own step), finds every
   part ``<= rho``; with ``planner.unconverged_fallback`` (the IPOPT planner's default, not
   fatrop's) an acceptable unconverged solve is the fallback. Guesses are tried in order: the
   continued plan warm-started with the previous multipliers, then (``multi_start``) one
   pure-pursuit manoeuvre per tactical side (``ahead``, ``behind``, ``follow``), least risky first;
5. if nothing is accepted, the **emergency plan**: the best of four pure-pursuit roll-outs
   {full accel, full brake} x {through lane, merge lane} by ``max(R_col, R_bound, R_cross)``;
6. **act**: apply the plan's first input (open loop).
"""

from __future__ import annotations

import math
import statistics

import numpy as np

from ..params import STEP_S, DriverParams
from .belief import Belief, believe
from .communication import Observer
from .planner import ACCEPTED_STATUSES, Planner
from .planners import shared_planner
from .risk import risk_per_point
from .vehicle import CasadiRollouts, clipped_step, pursuit_inputs

OFF_PLAN_TOL = 1e-6
"""Largest difference (m, rad, m/s) between the actual state and the plan's prediction for a
continued plan to be shifted as it is (:meth:`CEIDriver._continue_plan`)."""
STAY_BOUND_TOL = 1e-3
"""Tolerance on the driver's own NLP bound for a plan solved under raised thresholds that stays in
the merge lane (:meth:`CEIDriver._solve_judged`): the solver's constraint tolerance, generously."""
BEHIND_MARGIN_M = 5.0
"""Clearance the ``behind`` initial guess waits for before it merges, m (guess only)."""


def belief_speed(belief: Belief, dt_s: float) -> float:
    """The other vehicle's believed speed now, from the first two belief points, m/s."""
    if len(belief.mu_m) < 2:
        return 0.0
    return (belief.mu_m[1] - belief.mu_m[0]) / dt_s


class CEIDriver:
    """One CEI driver controlling one vehicle and perceiving one other vehicle.

    ``rng`` seeds the driver's observation noise (a run spawns one stream per driver).
    ``other_initial_speed_mps`` fills the observation memory at the start (SPEC section 3).
    The NLP is built once per process for each parameter set (:func:`.planners.shared_planner`); a
    prebuilt ``planner`` for the same parameters may also be passed in.
    """

    def __init__(
        self,
        params: DriverParams,
        rng: np.random.Generator,
        other_initial_speed_mps: float,
        step_s: float = STEP_S,
        planner: Planner | None = None,
    ):
        self.params = params
        self.step_s = step_s
        self._retry_delay_steps = int(round(params.planner.retry_delay_s / step_s))
        """``planner.retry_delay_s`` in steps: a failed replan is retried this many steps later (0: every step)."""
        self.observer = Observer(params.communication, rng, other_initial_speed_mps, step_s)
        self.planner = planner if planner is not None else shared_planner(params, step_s)
        self.n_points = self.planner.n_points
        self.t_s = self.planner.t_s
        self.rollouts = CasadiRollouts(params.vehicle, params.pure_pursuit, self.n_points, step_s)
        self.plan_states: np.ndarray | None = None
        self.plan_inputs: np.ndarray | None = None
        self.tail_target_x_m = 0.0
        self.phi_hist = np.zeros(3)
        self.emergency_last = False
        self.off_plan_steps = 0
        """Steps whose continued plan was re-rolled from an actual state off the plan's."""
        self._last_solution = None
        self._steps_since_solve = 0
        self._plan_life_steps = self.n_points
        self._steps_since_failed_replan = math.inf
        """Steps since the last replan that ended in an emergency plan (``planner.retry_delay_s``)."""
        self.t = 0.0
        self.replans = 0
        self.emergencies = 0
        self.solver_failures = 0
        self.solves = 0
        self.solve_times_s: list[float] = []
        self._row: dict = {}
        self.last_belief: Belief | None = None
        """The belief formed in the last :meth:`step` (read-only, for viewers; not used by the model)."""
        self.replan_requested = False
        """Set by the caller to replan in the next step whatever the risk (the plugin's waiting
        merger looking for a gap, :class:`~cei_sumo.params.TrafficBehaviourParams`); reset by the
        replan. Never set in the paper's model."""
        self.rho_raise = 0.0
        """Added by the caller to ``params.rho`` for the collision and lane-crossing parts of plans
        that leave the merge lane (the plugin's impatience of a waiting merger,
        :class:`~cei_sumo.params.TrafficBehaviourParams`); 0 in the paper's model."""
        self.lane_end_raise = 0.0
        """Added by the caller to ``params.rho`` for the road-boundary part of plans that leave the
        merge lane (the same impatience: the lane end's risk it accepts to take a gap); 0 in the
        paper's model."""
        self._plan_limits: np.ndarray | None = None
        """Thresholds ``(collision, road boundary, lane crossing)`` the current plan was accepted
        under (:meth:`limits`); ``None``: the driver's own ``rho`` for each part."""
        self._accepted_under: dict = {}
        """This replan's solutions accepted under raised thresholds: ``id(solution) -> thresholds``."""
        self._bound_fraction = params.planner.constraint_fraction
        """This replan's NLP bound over ``rho`` (``constraint_fraction``, or ``retry_fraction``)."""
        self._looking = False
        """Whether this replan is one the caller requested (a waiting merger looking for a gap)."""
        self.replan_log: list | None = None
        """Set to a list to record every replan's problem (parameters, initial guesses, belief,
        reason) and outcome, for ``python -m cei_sumo.bench optimality``; ``None``: off."""

    @property
    def rho(self) -> float:
        """The highest collision threshold in force: ``params.rho`` plus :attr:`rho_raise` (the paper:
        ``rho``)."""
        return self.params.rho + self.rho_raise

    @property
    def impatient(self) -> bool:
        """Whether the caller raised the thresholds of plans that leave the merge lane."""
        return self.rho_raise > 0.0 or self.lane_end_raise > 0.0

    def limits(self, raised: bool = False) -> np.ndarray:
        """Thresholds ``(collision, road boundary, lane crossing)`` a plan is judged by: ``rho``
        for each (the paper); ``raised`` (a plan that leaves the merge lane, while
        :attr:`impatient`): plus :attr:`rho_raise`, :attr:`lane_end_raise`, :attr:`rho_raise`."""
        r = self.params.rho
        if not raised:
            return np.full(3, r)
        return np.array([r + self.rho_raise, r + self.lane_end_raise, r + self.rho_raise])

    def leaves_merge_lane(self, states: np.ndarray) -> bool:
        """Whether a plan's points reach the lane marking (``x <= lw / 2``): it merges."""
        return bool(np.min(states[:, 0]) <= 0.5 * self.params.track.lane_width_m)

    def clear_raise(self) -> None:
        """Back to the driver's own thresholds (the caller's impatience ends: merged)."""
        self.rho_raise = self.lane_end_raise = 0.0
        self._plan_limits = None

    # -- evaluation --------------------------------------------------------------------------

    def evaluate(self, states: np.ndarray, belief: Belief) -> tuple[float, float, float]:
        """Perceived risk ``(R_col, R_bound, R_cross)`` of plan points ``states (N, 4)`` (exact max)."""
        col, bound, cross = risk_per_point(
            states[:, 0], states[:, 1], states[:, 2], belief.mu_m, belief.sigma_m, belief.gamma,
            self.params.vehicle, self.params.track,
        )
        return float(col.max()), float(bound.max()), float(cross.max())

    def _continue_plan(self, own: np.ndarray) -> None:
        """Drop the executed step, extend the tail by one hold-speed, hold-lateral step.

        When the vehicle is not where the plan predicted (more than :data:`OFF_PLAN_TOL` in
        any state component: in traffic the plugin's car-following guard braked instead of the
        plan's input), the plan from here is its remaining inputs rolled out from the actual
        state, so that the evaluator judges what the vehicle will do, not where the old plan
        would have been. The paper's runs execute the plan's inputs exactly: never re-rolled.
        """
        last = self.plan_states[-1]
        u = pursuit_inputs(tuple(last), 0.0, 0.0, self.tail_target_x_m, self.params.vehicle, self.params.pure_pursuit)
        new_last = np.array(clipped_step(tuple(last), u, self.params.vehicle, self.step_s), dtype=float)
        self.plan_inputs = np.vstack([self.plan_inputs[1:], np.array(u, dtype=float)])
        if np.max(np.abs(np.asarray(own, dtype=float) - self.plan_states[1])) > OFF_PLAN_TOL:
            self.off_plan_steps += 1
            self.plan_states = self.rollouts.open_loop(np.asarray(own, dtype=float), self.plan_inputs)
        else:
            self.plan_states = np.vstack([own, self.plan_states[2:], new_last])

    # -- planning ----------------------------------------------------------------------------

    def _tactical_guesses(self, own: np.ndarray, belief: Belief):
        """One pure-pursuit manoeuvre per tactical side, as initial guesses ``(label, states, inputs)``.

        The problem is non-convex in one choice, ahead of the other vehicle or behind it
        (SPEC section 6), so each side gets its own guess:

        - ``ahead``: full acceleration until the desired speed, then hold; merge (or keep the
          through lane) at once;
        - ``behind``: brake moderately (``u_d = 0.25``, -1.5 m/s^2) in the current lane until
          the believed position of the other vehicle is a car length plus ``BEHIND_MARGIN_M``
          ahead, then full acceleration and (for the merging driver) the lane change;
        - ``follow`` (only when closing on a slower vehicle believed ahead): brake at -3 m/s^2
          to its believed speed, then hold speed and lane.
        """
        p = self.params
        n, dt = self.n_points, self.step_s
        t = self.t_s
        v0 = float(own[3])
        n_acc = int(np.clip(np.ceil((p.desired_speed_mps - v0) / (p.vehicle.max_accel_mps2 * dt)), 0, n))
        ua_ahead = (np.arange(n) < n_acc).astype(float)
        yield ("ahead",) + self.rollouts.pursuit(own, ua_ahead, 0.0, 0.0)
        decel = 0.25 * p.vehicle.max_decel_mps2
        t_stop = v0 / decel
        tb = np.minimum(t, t_stop)
        y_brake = own[1] + v0 * tb - 0.5 * decel * tb**2
        clear = belief.mu_m - y_brake > p.vehicle.length_m + BEHIND_MARGIN_M
        k = int(np.argmax(clear)) if clear.any() else n
        in_merge_lane = own[0] >= p.track.lane_width_m / 2
        lane_now = p.track.lane_width_m if in_merge_lane else 0.0
        steps = np.arange(n)
        target = np.where(steps < k, lane_now, 0.0)
        yield ("behind",) + self.rollouts.pursuit(own, (steps >= k).astype(float), 0.25 * (steps < k), target)
        v_other = max(float(belief_speed(belief, dt)), 0.0)
        if v0 > v_other and belief.mu_m[0] > own[1]:
            # closing on a slower vehicle ahead: brake at -3 m/s^2 to its believed speed, then hold
            n_brake = int(np.clip(np.ceil((v0 - v_other) / (0.5 * p.vehicle.max_decel_mps2 * dt)), 1, n))
            yield ("follow",) + self.rollouts.pursuit(own, 0.0, 0.5 * (steps < n_brake), lane_now)

    def _guesses(self, own: np.ndarray, belief: Belief):
        """Initial guesses ``(w0, lam, label)`` in the order they are tried.

        The continued plan first (with the previous solution's multipliers, shifted, when it
        came from a solve). With ``multi_start``, on a normal replan, then one guess per
        tactical side (:meth:`_tactical_guesses`). On the retry after an emergency plan only
        the continued (emergency) plan is tried, so that a conflict with no feasible way out
        costs one capped solve per step rather than three (the failure spiral of SPEC
        section 6).
        """
        planner = self.planner
        if self.plan_states is not None:
            lam = None
            if (self._last_solution is not None and self._steps_since_solve < planner.n_points
                    and self._last_solution.w.size == planner.n_w):  # not a plan of another planner's layout
                lam = planner.shift_multipliers(self._last_solution, self._steps_since_solve)
            yield planner.pack(self.plan_states, self.plan_inputs), lam, "continued"
            if not self.params.planner.multi_start or (self.emergency_last and not self._looking):
                return
        guesses = list(self._tactical_guesses(own, belief))
        if not self.params.planner.best_of_guesses:
            # most promising first: the manoeuvre whose own roll-out is least risky
            guesses.sort(key=lambda g: max(self.evaluate(g[1][1:], belief)))
        for label, states, inputs in guesses:
            yield planner.pack(states, inputs), None, label

    def judge(self, sol, own: np.ndarray, belief: Belief, rho: float):
        """Whether a solve gives a plan: ``(converged, acceptable, executed states or None)``.

        *Converged*: the solver reports an optimum of eq. (1) under the risk constraints to its
        tolerance (``ACCEPTED_STATUSES``; a solve stopped by its iteration cap is not).
        *Acceptable*: the evaluator finds every risk part ``<= rho`` on the plan as it will be
        executed (its inputs rolled out at 50 Hz by the simulator's own step).
        """
        converged = sol.status in ACCEPTED_STATUSES
        if not np.all(np.isfinite(sol.inputs)):
            return converged, False, None
        states = self.rollouts.open_loop(own, sol.inputs)
        return converged, bool(np.all(np.asarray(self.evaluate(states[1:], belief)) <= rho)), states

    def stop_after(self, label: str, verdict, reason: str = "") -> bool:
        """The pick rule's early stop: a converged, acceptable continued plan is kept at once
        (the driver refines its current manoeuvre; with ``planner.reconsider_on_risk``, not on a
        replan for risk, whose tactical guesses are solved and compared with it); the tactical
        guesses are all solved and compared (or, without ``best_of_guesses``, the first
        converged acceptable one is taken)."""
        converged, acceptable, _ = verdict
        pp = self.params.planner
        # a replan the caller requested (a waiting merger looking for a gap) solves and compares
        # every tactical guess: the continued standstill plan alone re-converges where it stands,
        # and the least risky guess is the one that keeps standing
        looking = reason == "requested"
        if label == "continued":
            return converged and acceptable and not (looking or (pp.reconsider_on_risk and reason == "risk"))
        return converged and acceptable and not (pp.best_of_guesses or looking)

    def pick(self, tried):
        """The plan taken from the solves ``[(label, solution, verdict)]`` tried so far:
        ``(label, solution, states, converged)`` of the lowest-cost converged acceptable one,
        else (with ``planner.unconverged_fallback``) of the lowest-cost acceptable unconverged
        one; ``None`` if there is none (the failure path)."""
        best = None
        fallback = self.params.planner.unconverged_fallback
        for label, sol, (converged, acceptable, states) in tried:
            rank = (not converged, sol.cost)
            if acceptable and (converged or fallback) and (best is None or rank < best[0]):
                best = (rank, (label, sol, states, converged))
        return None if best is None else best[1]

    def _replan(self, own: np.ndarray, belief: Belief, reason: str = "") -> tuple[str, int]:
        """Solve for a new plan; fall back to the emergency plan. Returns (status, iterations).

        Guesses are tried in the order of :meth:`_guesses`; :meth:`judge` says whether a solve
        gives a plan, :meth:`stop_after` when to stop trying and :meth:`pick` which plan is taken.
        An acceptable but unconverged solution is the fallback before the emergency plan; it
        is executed for ``unconverged_plan_s`` only, then replaced by a normal replan.
        """
        pp = self.params.planner
        rho = self.params.rho
        self._looking = reason == "requested"
        self._bound_fraction = pp.retry_fraction if self.emergency_last else pp.constraint_fraction
        bound = self._bound_fraction * rho
        self._accepted_under = {}
        p = self.planner.parameters(own, belief.mu_m, belief.sigma_m, belief.gamma, bound, self.phi_hist,
                                    track=self.params.track)
        iterations = 0
        self.replans += 1
        if self.plan_states is None:
            cap = pp.first_max_iter
        else:
            cap = pp.retry_max_iter if self.emergency_last else pp.max_iter
        guesses = self._guesses(own, belief)
        if self.replan_log is not None:
            guesses = list(guesses)  # all of them, for the record (the same order is tried)
            record = {"reason": reason, "own": own.copy(), "p": p, "cap": cap, "params": self.params,
                      "belief": belief, "guesses": [(label, w0, lam) for w0, lam, label in guesses],
                      # the same guesses as plans (states, inputs): for a solver with another layout
                      "guess_plans": [self.planner.unpack(w0, own) for w0, _, _ in guesses]}
        # planner.coarse_accept_margin: a coarse plan (risk rows at grid points only) is taken only with
        # this share of the margin from the NLP's bound to rho left at every 50 Hz point
        limit = bound + pp.coarse_accept_margin * (rho - bound) if getattr(self.planner, "screens", False) else rho
        full_rate = False
        if self.plan_states is None and pp.method != "full" and pp.full_rate_first:
            # planner.full_rate_first: the first plan (which side to merge on) on the full-rate NLP
            coarse, full_rate = self.planner, True
            self.planner = coarse.full_rate()
            try:
                tried, iterations = self._try_guesses(p, own, belief, self._guesses(own, belief), cap, reason)
            finally:
                self.planner = coarse
        else:
            tried, iterations = self._try_guesses(p, own, belief, guesses, cap, reason, limit)
        best = self.pick(tried)
        if best is None and pp.method != "full" and pp.full_rate_fallback and not full_rate:
            # planner.full_rate_fallback: no coarse plan is acceptable; the same guesses on the full-rate NLP
            coarse = self.planner
            self.planner = coarse.full_rate()
            try:
                more, n = self._full_rate_guesses(p, own, belief, tried, cap, reason)
            finally:
                self.planner = coarse
            tried += more
            iterations += n
            best = self.pick(more)
            full_rate = True
        if self.replan_log is not None:
            record.update(accepted=best is not None, label=best[0] if best else "",
                          cost=best[1].cost if best else float("nan"))
            self.replan_log.append(record)
        if best is None:
            self._emergency(own, belief)
            return tried[-1][1].status, iterations  # the last solve's status
        label, sol, states, converged = best
        self._plan_limits = self._accepted_under.get(id(sol))
        self.plan_states, self.plan_inputs = states, sol.inputs
        self.tail_target_x_m = self._nearest_lane_centre(states[-1, 0])
        self._last_solution = sol
        self._steps_since_solve = 0
        # how long this plan lasts before the plan-end replan (replan_at_plan_end)
        hold_s = pp.horizon_s if converged else pp.unconverged_plan_s
        self._plan_life_steps = min(self.n_points, max(1, int(round(hold_s / self.step_s))))
        self.emergency_last = False
        self._row["plan_guess"] = f"{label} (full rate)" if full_rate else label
        return sol.status, iterations

    def _full_rate_guesses(self, p, own, belief, tried, cap, reason):
        """``planner.full_rate_fallback`` on ``self.planner`` (the full-rate planner): with
        ``planner.full_rate_polish``, first the cheapest converged coarse plan the evaluator rejected
        (its executed 50 Hz roll-out as the guess: the full-rate optimum nearby); then, if that gives
        no plan, the driver's guesses as :meth:`_try_guesses` solves them."""
        more, iterations = [], 0
        rejected = [(sol.cost, label, states, sol) for label, sol, (converged, acceptable, states) in tried
                    if converged and not acceptable and states is not None]
        if self.params.planner.full_rate_polish and rejected:
            _, label, states, sol = min(rejected, key=lambda t: t[0])
            w0 = self.planner.pack(states, sol.inputs)
            polished, verdict = self._solve_one(p, own, w0, None, cap, belief, self.params.rho)
            iterations += polished.iterations
            more.append((label, polished, verdict))
            if verdict[0] and verdict[1]:
                return more, iterations
        rest, n = self._try_guesses(p, own, belief, self._guesses(own, belief), cap, reason)
        return more + rest, iterations + n

    def _solve_one(self, p, own, w0, lam, cap, belief, rho, slack=None):
        """One solve from a guess and its verdict (:meth:`judge`), counted in the trace row."""
        if slack is None:
            sol = self.planner.solve(p, own, w0, lam, max_iter=cap)
        else:
            sol = self.planner.solve(p, own, w0, lam, max_iter=cap, slack=slack)
        self.solves += 1
        self.solve_times_s.append(sol.wall_s)
        self._row["solver_wall_s"] += sol.wall_s
        self._row["solver_eval_wall_s"] += sol.eval_wall_s
        self._row["solver_solves"] += 1
        verdict = self.judge(sol, own, belief, rho)
        if not verdict[0]:
            self.solver_failures += 1
        return sol, verdict

    def _try_guesses(self, p, own, belief, guesses, cap, reason, limit=None):
        """Solve the guesses in order until :meth:`stop_after`; ``([(label, solution, verdict)], iterations)``.

        With ``planner.screen_max_iter`` (the coarse planner), the tactical guesses are first solved
        that many iterations each, and only the most promising (the lowest cost among the screened
        plans the evaluator accepts, else the lowest cost) is then converged, warm-started from its
        screened iterate."""
        rho, pp = (self.params.rho if limit is None else limit), self.params.planner
        tried, iterations, screened = [], 0, []
        screen = pp.screen_max_iter if getattr(self.planner, "screens", False) else 0
        raised = self._raised(rho)
        for w0, lam, label in guesses:
            how = None if label == "continued" else raised
            if screen and label != "continued" and cap > screen:
                sol, verdict = self._solve_judged(p, own, w0, lam, screen, belief, rho, how)
                iterations += sol.iterations
                (tried if verdict[0] else screened).append((label, sol, verdict))
                continue
            sol, verdict = self._solve_judged(p, own, w0, lam, cap, belief, rho, how)
            iterations += sol.iterations
            tried.append((label, sol, verdict))
            if self.stop_after(label, verdict, reason):
                return tried, iterations
        if screened:
            label, first, _ = min(screened, key=lambda t: (not t[2][1], t[1].cost))
            how = None if label == "continued" else raised
            sol, verdict = self._solve_judged(p, own, first.w, (first.lam_x, first.lam_g), cap - screen, belief,
                                              rho, how)
            iterations += sol.iterations
            tried.append((label, sol, verdict))
        return tried, iterations

    def _raised(self, limit: float):
        """With :attr:`impatient`: ``(slack, judge limits, thresholds)`` for the tactical guesses,
        whose plans may leave the merge lane under the raised thresholds (:meth:`limits`): the
        NLP's bound and the judge's limit (``limit``, e.g. a coarse plan's) raised in proportion
        to each part's threshold. ``None``: not impatient (the paper's drivers)."""
        if not self.impatient:
            return None
        rho = self.params.rho
        raised = self.limits(True)
        slack = self._bound_fraction * (raised - rho)
        return slack, limit * raised / rho, raised

    def _solve_judged(self, p, own, w0, lam, cap, belief, limit, raised):
        """:meth:`_solve_one`; with ``raised`` (:meth:`_raised`) under the raised thresholds, a plan
        that does not leave the merge lane then judged by the driver's own. Records the thresholds
        each accepted solution was accepted under (for the continued plan's risk check)."""
        if raised is None:
            return self._solve_one(p, own, w0, lam, cap, belief, limit)
        slack, judge_limits, thresholds = raised
        sol, verdict = self._solve_one(p, own, w0, lam, cap, belief, judge_limits, tuple(slack))
        converged, acceptable, states = verdict
        if acceptable and not self.leaves_merge_lane(states):
            # a plan that stays must keep the driver's own NLP bound: with the raised one it would
            # creep towards the lane end (where the lane end's risk binds) while it waits
            own_bound = self._bound_fraction * self.params.rho + STAY_BOUND_TOL
            acceptable = bool(np.all(np.asarray(self.evaluate(states[1:], belief)) <= min(limit, own_bound)))
            verdict = (converged, acceptable, states)
            thresholds = None
        if acceptable and thresholds is not None:
            self._accepted_under[id(sol)] = thresholds
        return sol, verdict

    def _nearest_lane_centre(self, x_m: float) -> float:
        """The lane centre the continued plan's tail holds: the one nearest the plan's end.

        "Continue the plan" = keep speed and lateral position (section II-A); holding the
        lane rather than an off-centre end point keeps the tail's lane-crossing risk (eq. 10,
        high anywhere > 0.26 m off a lane centre while driving straight) from triggering
        replans mid-manoeuvre.
        """
        centres = np.asarray(self.params.track.lane_centres_m)
        return float(centres[np.argmin(np.abs(centres - x_m))])

    def _emergency(self, own: np.ndarray, belief: Belief) -> None:
        """Best of {full accel, full brake} x {through lane, merge lane} pure-pursuit roll-outs.

        Scored by ``max(R_col, R_bound, R_cross)`` (section II-A); ties, which are common
        because every pure-pursuit lane completion carries the same lane-crossing risk, go to
        the lowest sum of the three parts.
        """
        best = None
        for ua, ud in ((1.0, 0.0), (0.0, 1.0)):
            for target in self.params.track.lane_centres_m:
                states, inputs = self.rollouts.pursuit(own, ua, ud, target)
                risk = self.evaluate(states[1:], belief)
                score = (max(risk), sum(risk))  # ties (e.g. equal lane-crossing risk) by the total
                if best is None or score < best[0]:
                    best = (score, states, inputs, target)
        _, self.plan_states, self.plan_inputs, self.tail_target_x_m = best
        self._last_solution = None
        self._plan_limits = None
        self.emergency_last = True
        self.emergencies += 1

    # -- the loop ----------------------------------------------------------------------------

    def step(self, own: np.ndarray, other: np.ndarray, other_accel_mps2: float) -> np.ndarray:
        """One satisficing step; returns the inputs ``(u_a, u_d, u_s)`` for the coming step."""
        own = np.asarray(own, dtype=float)
        obs = self.observer.observe(float(other[0]), float(other[1]), float(other[2]), float(other[3]),
                                    float(other_accel_mps2))
        belief = believe(obs, self.t_s, not self.params.is_merging, self.params.belief, self.params.track,
                         self.params.desired_speed_mps)
        self.last_belief = belief
        self._row = {"obs_speed": obs.speed_mps, "obs_accel": obs.accel_mps2, "noise_speed": obs.noise_speed,
                     "noise_accel": obs.noise_accel, "replanned": False, "replan_reason": "", "emergency": False,
                     "solver_status": "", "solver_iterations": 0, "solver_solves": 0, "solver_wall_s": 0.0,
                     "solver_eval_wall_s": 0.0, "plan_guess": ""}
        return self._satisfice(own, belief)

    def _satisfice(self, own: np.ndarray, belief: Belief) -> np.ndarray:
        """Steps 3-6 of the loop on a belief already formed (``self._row`` holds this step's row)."""
        if self.plan_states is not None:
            self._continue_plan(own)
            self._steps_since_solve += 1
            risk = self.evaluate(self.plan_states[1:], belief)
            if self.emergency_last and self.replan_requested:
                reason = "requested"  # the caller's waiting merger looks for a gap, emergency or not
            elif self.emergency_last:
                reason = "retry"
            elif np.any(np.asarray(risk) > (self.limits() if self._plan_limits is None else self._plan_limits)):
                reason = "risk"
            elif self.params.planner.replan_at_plan_end and self._steps_since_solve >= self._plan_life_steps:
                reason = "plan_end"
            elif self.replan_requested:
                reason = "requested"
            else:
                reason = ""
        else:
            reason = "first"
        must = bool(reason)
        self._steps_since_failed_replan += 1
        if must and self.emergency_last and self._steps_since_failed_replan < self._retry_delay_steps:
            must = False  # planner.retry_delay_s: the emergency plan continues until the next retry
        if must:
            self.replan_requested = False
            status, iterations = self._replan(own, belief, reason)
            if self.emergency_last:
                self._steps_since_failed_replan = 0
            risk = self.evaluate(self.plan_states[1:], belief)
            self._row.update(replanned=True, replan_reason=reason, emergency=self.emergency_last,
                             solver_status=status, solver_iterations=iterations)
        self._row.update(risk_collision=risk[0], risk_boundary=risk[1], risk_crossing=risk[2])
        inputs = self.plan_inputs[0].copy()
        self.phi_hist = np.array([self.phi_hist[1], self.phi_hist[2], inputs[2] * self.params.vehicle.max_steer_rad])
        self.t += self.step_s
        return inputs

    def trace(self) -> dict:
        """Diagnostics of the last step, for the run's trace."""
        return dict(self._row)

    def summary(self) -> dict:
        """Counts and solver times over the run so far."""
        times = self.solve_times_s
        return {
            "replans": self.replans,
            "emergency_plans": self.emergencies,
            "solver_failures": self.solver_failures,
            "solves": self.solves,
            "solver_time_median_s": statistics.median(times) if times else math.nan,
            "solver_time_max_s": max(times) if times else math.nan,
            "solver_time_total_s": sum(times),
        }
