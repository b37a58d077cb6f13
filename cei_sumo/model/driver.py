"""The CEI driver: observe → believe → evaluate the continued plan → (re)plan → act.

The satisficing loop of the paper's section II-A and SPEC section 6, one call of
:meth:`CEIDriver.step` per 50 Hz step:

1. **observe** the other vehicle (eq. 2, :mod:`.communication`);
2. **believe**: belief points at the plan's times (eqs. 3-7, :mod:`.belief`);
3. **evaluate** the continued plan (its remaining inputs, the tail extended with "hold speed,
   hold lateral position") against the belief (eqs. 8-10, :mod:`.risk`);
4. **replan** if any risk part exceeds ``rho`` (and on the first step, and on the step after
   an emergency plan): solve eq. (1) with every risk part ``<= 0.75 rho`` (``0.95 rho`` after an
   emergency). A solution is *accepted* when the evaluator, re-checking the plan as it will be
   executed (its inputs rolled out at 50 Hz by the simulator's own step), finds every part
   ``<= rho`` — whatever the solver's status said. Guesses are tried in order: the continued
   plan warm-started with the previous multipliers, then (``multi_start``) one pure-pursuit
   lane-change/keep-lane roll-out per tactical side (full accel, moderate brake, hold);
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
from .planner import Planner
from .risk import risk_per_point
from .vehicle import CasadiRollouts, clipped_step, pursuit_inputs

ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class CEIDriver:
    """One CEI driver controlling one vehicle and perceiving one other vehicle.

    ``rng`` seeds the driver's observation noise (a run spawns one stream per driver).
    ``other_initial_speed_mps`` fills the observation memory at the start (SPEC section 3).
    A prebuilt ``planner`` for the same parameters may be passed in to skip the build.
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
        self.observer = Observer(params.communication, rng, other_initial_speed_mps, step_s)
        self.planner = planner if planner is not None else Planner(params, step_s)
        self.n_points = self.planner.n_points
        self.t_s = self.planner.t_s
        self.rollouts = CasadiRollouts(params.vehicle, params.pure_pursuit, self.n_points, step_s)
        self.plan_states: np.ndarray | None = None
        self.plan_inputs: np.ndarray | None = None
        self.tail_target_x_m = 0.0
        self.phi_hist = np.zeros(3)
        self.emergency_last = False
        self._last_solution = None
        self._steps_since_solve = 0
        self._last_failed_replan_t = -math.inf
        self.t = 0.0
        self.replans = 0
        self.emergencies = 0
        self.solver_failures = 0
        self.solves = 0
        self.solve_times_s: list[float] = []
        self._row: dict = {}

    # -- evaluation --------------------------------------------------------------------------

    def evaluate(self, states: np.ndarray, belief: Belief) -> tuple[float, float, float]:
        """Perceived risk ``(R_col, R_bound, R_cross)`` of plan points ``states (N, 4)`` (exact max)."""
        col, bound, cross = risk_per_point(
            states[:, 0], states[:, 1], states[:, 2], belief.mu_m, belief.sigma_m, belief.gamma,
            self.params.vehicle, self.params.track,
        )
        return float(col.max()), float(bound.max()), float(cross.max())

    def _continue_plan(self, own: np.ndarray) -> None:
        """Drop the executed step, extend the tail by one hold-speed, hold-lateral step."""
        last = self.plan_states[-1]
        u = pursuit_inputs(tuple(last), 0.0, 0.0, self.tail_target_x_m, self.params.vehicle, self.params.pure_pursuit)
        new_last = np.array(clipped_step(tuple(last), u, self.params.vehicle, self.step_s), dtype=float)
        self.plan_states = np.vstack([own, self.plan_states[2:], new_last])
        self.plan_inputs = np.vstack([self.plan_inputs[1:], np.array(u, dtype=float)])

    # -- planning ----------------------------------------------------------------------------

    def _guesses(self, own: np.ndarray):
        """Initial guesses ``(w0, lam, label)`` in the order they are tried.

        The continued plan first (with the previous solution's multipliers, shifted, when it
        came from a solve). With ``multi_start``, on a normal replan, then one pure-pursuit
        roll-out per tactical side (full accel = go ahead, moderate brake = fall behind; both
        end in the through lane). On the retry after an emergency plan only the continued
        (emergency) plan is tried, so that a conflict with no feasible way out costs one
        capped solve per step rather than three (the failure spiral of SPEC section 6).
        """
        planner = self.planner
        if self.plan_states is not None:
            lam = None
            if self._last_solution is not None:
                lam_g, lam_x = planner.shift_multipliers(self._last_solution.lam_g, self._last_solution.lam_x,
                                                         self._steps_since_solve)
                lam = (lam_x, lam_g)
            yield planner.pack(self.plan_states, self.plan_inputs), lam, "continued"
            if not self.params.planner.multi_start or self.emergency_last:
                return
        target = 0.0  # both vehicles end up in the through lane
        for label, ua, ud in (("accel", 1.0, 0.0), ("brake", 0.0, 0.25)):
            states, inputs = self.rollouts.pursuit(own, ua, ud, target)
            yield planner.pack(states, inputs), None, label

    def _replan(self, own: np.ndarray, belief: Belief) -> tuple[str, int]:
        """Solve for a new plan; fall back to the emergency plan. Returns (status, iterations)."""
        pp = self.params.planner
        rho = self.params.rho
        bound = (pp.retry_fraction if self.emergency_last else pp.constraint_fraction) * rho
        p = self.planner.parameters(own, belief.mu_m, belief.sigma_m, belief.gamma, bound, self.phi_hist)
        status, iterations = "none", 0
        self.replans += 1
        for w0, lam, _label in self._guesses(own):
            sol = self.planner.solve(p, own, w0, lam)
            self.solves += 1
            self.solve_times_s.append(sol.wall_s)
            self._row["solver_wall_s"] += sol.wall_s
            status, iterations = sol.status, iterations + sol.iterations
            if sol.status not in ACCEPTED_STATUSES:
                self.solver_failures += 1
            if not np.all(np.isfinite(sol.inputs)):
                continue
            states = self.rollouts.open_loop(own, sol.inputs)
            risk = self.evaluate(states[1:], belief)
            if max(risk) <= rho:
                self.plan_states, self.plan_inputs = states, sol.inputs
                self.tail_target_x_m = self._nearest_lane_centre(states[-1, 0])
                self._last_solution = sol
                self._steps_since_solve = 0
                self.emergency_last = False
                return status, iterations
        self._emergency(own, belief)
        return status, iterations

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
        """Best of {full accel, full brake} x {through lane, merge lane} pure-pursuit roll-outs."""
        best = None
        for ua, ud in ((1.0, 0.0), (0.0, 1.0)):
            for target in self.params.track.lane_centres_m:
                states, inputs = self.rollouts.pursuit(own, ua, ud, target)
                score = max(self.evaluate(states[1:], belief))
                if best is None or score < best[0]:
                    best = (score, states, inputs, target)
        _, self.plan_states, self.plan_inputs, self.tail_target_x_m = best
        self._last_solution = None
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
        self._row = {"obs_speed": obs.speed_mps, "obs_accel": obs.accel_mps2, "noise_speed": obs.noise_speed,
                     "noise_accel": obs.noise_accel, "replanned": False, "emergency": False,
                     "solver_status": "", "solver_iterations": 0, "solver_wall_s": 0.0}
        if self.plan_states is not None:
            self._continue_plan(own)
            self._steps_since_solve += 1
            risk = self.evaluate(self.plan_states[1:], belief)
            must = self.emergency_last or max(risk) > self.params.rho
        else:
            must = True
        delay = self.params.planner.retry_delay_s
        if must and self.emergency_last and delay > 0 and self.t - self._last_failed_replan_t < delay:
            must = False  # documented option, off by default: wait before retrying
        if must:
            status, iterations = self._replan(own, belief)
            if self.emergency_last:
                self._last_failed_replan_t = self.t
            risk = self.evaluate(self.plan_states[1:], belief)
            self._row.update(replanned=True, emergency=self.emergency_last, solver_status=status,
                             solver_iterations=iterations)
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
