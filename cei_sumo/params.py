"""Typed, frozen parameter sets of the CEI merging model and its simulation.

Defaults are the paper's values (Siebinga et al., IV 2025, Table I and section II) or,
where the paper gives none, the defaults recorded in ``shared/SPEC.md``. Every field's
unit is in its name or its docstring. All quantities are SI (m, s, m/s, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal, get_args, get_type_hints

STEP_S = 0.02
"""Simulation and planning step of the paper (50 Hz), s."""

DESIRED_SPEED_MPS = 27.8
"""Shared desired speed of both drivers (100 km/h), m/s."""


POSITIVE = (0.0, math.inf, True)
"""``> 0``: an interval ``(low, high, low_open)`` of :data:`LIMITS` (``high`` is closed)."""
NON_NEGATIVE = (0.0, math.inf, False)
"""``>= 0``."""
FRACTION = (0.0, 1.0, True)
"""``(0, 1]``."""

LIMITS: dict[str, dict[str, tuple[float, float, bool]]] = {
    "VehicleParams": {"length_m": POSITIVE, "width_m": POSITIVE, "wheelbase_m": POSITIVE,
                      "max_accel_mps2": POSITIVE, "max_decel_mps2": POSITIVE,
                      "max_steer_rad": (0.0, math.pi / 2, True)},
    "TrackParams": {"lane_width_m": POSITIVE, "merge_lane_length_m": POSITIVE, "road_length_m": POSITIVE},
    "PurePursuitParams": {"min_lookahead_m": POSITIVE, "lookahead_time_s": NON_NEGATIVE},
    "CommunicationParams": {"memory_s": NON_NEGATIVE, "alpha_v": NON_NEGATIVE, "alpha_a": NON_NEGATIVE,
                            "ou_reversion_per_s": NON_NEGATIVE},
    "BeliefParams": {"comfortable_accel_mps2": POSITIVE, "heading_threshold_rad": NON_NEGATIVE,
                     "lane_change_duration_s": POSITIVE, "lane_change_duration_not_started_s": POSITIVE,
                     "merge_probability_scale": POSITIVE},
    "CostWeights": {"speed": NON_NEGATIVE, "heading": NON_NEGATIVE, "steer_jerk": NON_NEGATIVE,
                    "merge_incentive": NON_NEGATIVE, "accel": NON_NEGATIVE},
    "PlannerParams": {"horizon_s": POSITIVE, "block_s": POSITIVE, "constraint_fraction": FRACTION,
                      "retry_fraction": FRACTION, "max_iter": (1, math.inf, False),
                      "first_max_iter": (1, math.inf, False), "retry_max_iter": (1, math.inf, False),
                      "tol": POSITIVE, "complementarity_tol": POSITIVE, "objective_scale": POSITIVE, "mu_init": POSITIVE, "unconverged_plan_s": POSITIVE,
                      "coarse_step_s": POSITIVE, "screen_max_iter": NON_NEGATIVE,
                      "coarse_accept_margin": (0.0, 1.0, False),
                      "retry_delay_s": NON_NEGATIVE},
    "DriverParams": {"rho": FRACTION, "desired_speed_mps": POSITIVE},
    "TrafficBehaviourParams": {"waiting_speed_mps": POSITIVE, "yield_after_s": NON_NEGATIVE,
                               "yield_decel_mps2": POSITIVE, "yield_time_headway_s": NON_NEGATIVE,
                               "yield_space_m": NON_NEGATIVE, "yield_hold_s": POSITIVE, "yield_range_m": POSITIVE,
                               "waiting_replan_s": POSITIVE,
                               "impatience_after_s": NON_NEGATIVE, "rho_raise_per_s": NON_NEGATIVE,
                               "lane_end_raise_per_s": NON_NEGATIVE,
                               "rho_max": FRACTION, "lane_end_rho_max": POSITIVE},
}
"""The admissible range of each numeric parameter, per class and field: ``(low, high, low_open)``.
:func:`override` and the classes themselves reject a value outside it (a scenario file's
``planner.tol = -1`` is one line naming the field and the value, not a failed run)."""


def out_of_range(cls_name: str, name: str, value: Any) -> str | None:
    """Why ``value`` is outside the :data:`LIMITS` of ``cls_name.name`` (``None`` if it is not)."""
    limits = LIMITS.get(cls_name, {}).get(name)
    if limits is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    low, high, low_open = limits
    if (value > low if low_open else value >= low) and value <= high:
        return None
    kind = "an integer" if isinstance(value, int) else "a number"
    if not math.isfinite(high):
        return f"expected {kind} {'>' if low_open else '>='} {low:g}, got {value!r}"
    return f"expected {kind} in {'(' if low_open else '['}{low:g}, {high:g}], got {value!r}"


class _Checked:
    """Frozen parameter classes reject numeric fields outside :data:`LIMITS` when built."""

    def __post_init__(self):
        for f in fields(self):
            problem = out_of_range(type(self).__name__, f.name, getattr(self, f.name))
            if problem:
                raise ValueError(f"{type(self).__name__}.{f.name}: {problem}")


@dataclass(frozen=True)
class VehicleParams(_Checked):
    """Vehicle geometry and limits, Table I. The reference point is the vehicle centre."""

    length_m: float = 4.4
    width_m: float = 1.8
    wheelbase_m: float = 3.0
    max_accel_mps2: float = 1.5
    """Acceleration at ``u_a = 1``."""
    max_decel_mps2: float = 6.0
    """Deceleration at ``u_d = 1`` (positive number)."""
    max_steer_rad: float = math.radians(10.0)
    """Steering angle at ``|u_s| = 1``."""

    @property
    def l_r_m(self) -> float:
        """Centre to rear axle (``l_r = l_f = wheelbase / 2``), m."""
        return self.wheelbase_m / 2.0

    @property
    def l_f_m(self) -> float:
        """Centre to front axle, m."""
        return self.wheelbase_m / 2.0


@dataclass(frozen=True)
class TrackParams(_Checked):
    """The merge road in the merge frame (SPEC section 1).

    ``y`` is longitudinal (0 at the start of the merge lane), ``x`` lateral: through-lane
    centre at 0, merge-lane centre at ``+lane_width_m``.
    """

    lane_width_m: float = 3.5
    merge_lane_length_m: float = 300.0
    """``l_ml``: the merge lane ends at ``y = l_ml``."""
    road_length_m: float = 450.0
    """The through road ends at ``y = road_length_m``."""

    @property
    def lane_centres_m(self) -> tuple[float, float]:
        """Lateral centres of (through lane, merge lane), m."""
        return (0.0, self.lane_width_m)


@dataclass(frozen=True)
class PurePursuitParams(_Checked):
    """Pure-pursuit lateral controller (SPEC section 2), rear-axle reference."""

    min_lookahead_m: float = 10.0
    """Lower bound of the look-ahead distance ``L_d``, m."""
    lookahead_time_s: float = 1.4
    """``L_d = max(min_lookahead_m, lookahead_time_s * v)``, s."""


@dataclass(frozen=True)
class CommunicationParams(_Checked):
    """Observation of the other vehicle, eq. (2) and SPEC section 3."""

    memory_s: float = 0.25
    """Length of the velocity/acceleration memory; 12 samples at 50 Hz incl. the current one."""
    alpha_v: float = 0.3
    """Scale of the Wiener noise on observed velocity, m/s per unit W. Varied (issue 5, with
    ``a_c = 0.5``): 0.6 gave more variability within a condition but a rear-end collision in
    54 runs (a through driver closing to contact on a merger it saw 0.9 m/s too fast); 0.3 gave
    no collision in 108 runs."""
    alpha_a: float = 0.1
    """Scale of the Wiener noise on observed acceleration, m/s^2 per unit W."""
    noise: Literal["wiener", "ou"] = "wiener"
    """``wiener`` (eq. 2 as printed: the bias on the observed speed grows as ``alpha_v sqrt(t)``) or
    ``ou``: a mean-reverting Ornstein-Uhlenbeck variant, whose bias stays near
    ``alpha_v / sqrt(2 k_ou)`` (0.3 m/s at the defaults). ``scenarios/paper.toml`` uses ``ou``:
    the observer of the paper's reference [15] (Siebinga et al.'s published 1-D CEI code) adds
    Wiener increments to a lagging observation that relaxes to the true speed at 0.5/s, which
    is this process (``analysis/paper_notes.md``, round six)."""
    ou_reversion_per_s: float = 0.5
    """Mean-reversion rate of the ``ou`` variant, 1/s (unused for ``wiener``): 0.5/s, the relaxation
    rate of [15]'s observer (a gain of 0.5 dt per step)."""


@dataclass(frozen=True)
class BeliefParams(_Checked):
    """Belief about the other vehicle, eqs. (3)-(7) and SPEC section 4."""

    comfortable_accel_mps2: float = 0.5
    """``a_c`` of eq. (4), ``sigma = a_c t^2 / 2``; a calibration parameter, not in the paper.
    Calibrated (issue 5), 9 conditions x 4-8 seeds: at 1.0 a collision 3 s ahead is perceived
    below 0.47 (= 0.75 rho), so mergers went ahead of much faster through vehicles: 4 collisions
    in 36 runs, no gap effect. 0.7: 1/36 collisions; 0.5: 0/108 collisions, gap effect positive
    and speed-difference effect negative; 0.4: 1/72 collisions and fewer merges first."""
    heading_threshold_rad: float = 0.02
    """``theta_t``: a lane change is believed in progress when ``|theta - pi/2| > theta_t``."""
    lane_change_duration_s: float = 3.0
    """``dt_lc`` of eq. (5) for a lane change in progress, s."""
    lane_change_duration_not_started_s: float = 5.0
    """``dt_lc`` for a merging vehicle that has not started its lane change, s."""
    merge_probability_scale: float = 4.0
    """The factor 4 of eq. (7)."""


@dataclass(frozen=True)
class CostWeights(_Checked):
    """Weights of the planning cost, eq. (1) (SPEC section 6). Calibration parameters."""

    speed: float = 1.0
    """``lambda_1``, on ``(v - v_d)^2`` [(m/s)^-2]."""
    heading: float = 10.0
    """``lambda_2``, on ``(theta - theta_d)^2`` [rad^-2]."""
    steer_jerk: float = 0.1
    """``lambda_3``, on ``(Delta^3 phi)^2``, the third difference of the steering angle per
    input block [rad^-2]; scaled to the block length ``h`` by the planner."""
    merge_incentive: float = 1.0
    """``lambda_4``, on the leave-the-merge-lane sigmoid (merging vehicle only)."""
    accel: float = 0.0
    """On the squared net acceleration ``a^2`` [(m/s^2)^-2 per s]; not in eq. (1), whose
    longitudinal inputs are free (0, the paper's cost)."""


MU_INIT_FATROP = 1.0e-3
"""fatrop's initial barrier parameter in the planner (fatrop's own default is 0.1). Every solve
starts from a primal guess that is already a plan (the continued plan, a pure-pursuit roll-out);
from 0.1 fatrop declared some of them locally infeasible after ~20 iterations where IPOPT
converged (round six). With 1e-3 and ``tol`` 1e-10, replaying 187 recorded replans of the paper
scenario's drivers (seeds 0-2): 170 accepted instead of 156 (the tight IPOPT reference: 158),
every cost gap to the reference at most 2e-2 instead of up to 2.3, for about 13 % more solve
time (analysis/paper_notes.md, round seven)."""


SOLVER_DEFAULTS = {
    "ipopt": {"first_max_iter": 100, "max_iter": 30, "retry_max_iter": 4, "tol": 1.0e-4, "unconverged_fallback": True,
              "objective_scale": 1.0, "early_stop": True, "mu_init": 0.1},
    # replaying 39 recorded replans, converged fatrop solves took 7-155 iterations (first plans
    # 63-155, plan-end 7-21), so IPOPT's caps are too small; at tol 1e-4 a through driver's plan
    # cost 4.7e-6 where the tight IPOPT reference (tol 1e-8) found 7e-11, 3e-2 off on plan-end
    # replans, at 1e-6 still 3.5e-2; at 1e-8 every gap of 12 replans was <= 2e-5, for 3-8 more
    # iterations per solve
    # replaying 149 recorded replans, fatrop's worst picks (7240 and 10794 against the
    # reference's 29.5 and 306) were unconverged fallbacks: SPEC section 6 takes none
    # round three (45 of the paper scenario's runs, analysis/paper_notes.md): at caps 100/20 without
    # the fallback, a merging driver whose replan needed 101-107 iterations lost its plan, and
    # its 0.95 rho retries from the emergency roll-out (which need 128-206 iterations) never
    # converged: 4126 emergency plans in 13 merging drivers, 5 never merged. At 200/300: 404
    # emergency plans, every driver merged
    # round seven: tol 1e-8 -> 1e-10 with mu_init 1e-3 (MU_INIT_FATROP): the through drivers'
    # cruising plans (costs ~1e-6) then end within ~2e-9 of the reference's cost instead of up to
    # 3.4e-6 above it (3.4 relative on the optimality metric's 1e-6 floor)
    "fatrop": {"first_max_iter": 300, "max_iter": 200, "retry_max_iter": 300, "tol": 1.0e-10,
               "unconverged_fallback": False, "objective_scale": 1.0e-2, "early_stop": False, "mu_init": MU_INIT_FATROP},
}
"""Per ``planner.solver``: the iteration caps, the tolerance and the unconverged fallback that apply
when a scenario does not set them (the early-stopped IPOPT planner's, and fatrop's for converged
plans)."""

IPOPT_NLP = {"solver": "ipopt", "objective_scale": 1.0, "mu_init": SOLVER_DEFAULTS["ipopt"]["mu_init"],
             "mu_strategy": "monotone", "fallback_solver": "none", "early_stop": False}
"""The planner fields that make a planner IPOPT at its own barrier, converged to ``tol`` (no early
stop; fatrop has none either): eq. (1) unscaled (IPOPT scales
the problem itself), IPOPT's own barrier start (a fatrop planner's ``mu_init`` is fatrop's), its
default monotone update (the default planner's is adaptive; round eight: from the merging drivers'
first-plan guesses the adaptive update converged in 17 of 36 solves, the monotone one in 31,
``planner.mu_strategy``), and no fallback of its own (``planner.fallback_solver`` is fatrop's). The
optimality benchmark's references, ``bench closed-loop``'s reference drivers and fatrop's fallback."""


@dataclass(frozen=True)
class PlannerParams(_Checked):
    """Satisficing CasADi planner, SPEC section 6."""

    horizon_s: float = 7.0
    """Plan horizon ``T``, s."""
    block_s: float = STEP_S
    """Input block length ``h``: one input triple is held for ``h`` seconds. The default, one
    input per 50 Hz step, is the paper's formulation; must be a multiple of the step."""
    constraint_fraction: float = 0.75
    """Risk constraint of a normal replan, as a fraction of ``rho``."""
    retry_fraction: float = 0.95
    """Looser constraint used on the step after an emergency plan, fraction of ``rho``."""
    max_iter: int = None  # type: ignore[assignment]
    """Iteration cap per solve (never a wall-time cap: determinism); unset: the solver's
    (:data:`SOLVER_DEFAULTS`). IPOPT's 30: probes found solves that converge do so in 6-14
    iterations (32 of 35); the rest ran to any cap."""
    first_max_iter: int = None  # type: ignore[assignment]
    """Iteration cap of a driver's very first plan (no plan to continue yet, so a failure there
    puts the driver on an emergency plan from the start); unset: the solver's. IPOPT's 100:
    probe: a cold first plan at gap 30 m / dv 40 km/h needed 103 iterations; with the
    30-iteration cap it ended in an emergency brake to a standstill in the merge lane."""
    retry_max_iter: int = None  # type: ignore[assignment]
    """Iteration cap of the retry solve on the step after an emergency plan (unset: the solver's):
    in a conflict with no feasible way out the paper's rule retries every step, so each retry
    must be cheap (SPEC section 6, the failure spiral). IPOPT's 8 -> 4, re-running the 96 runs
    of the 900-run experiment that had emergency plans: the same 6 collisions, 96 instead of 94
    merged (the two stalled merges now merge), 6 instead of 9 runs slower than real time, 16 %
    less wall time."""
    tol: float = None  # type: ignore[assignment]
    """Convergence tolerance of a solve (unset: the solver's; IPOPT's 1e-4)."""
    complementarity_tol: float = 1.0e-4
    """IPOPT only: the absolute bound on every complementarity product (slack times multiplier,
    IPOPT's ``compl_inf_tol``) that a converged solve must also meet (1e-4: IPOPT's default, which
    ``tol`` then decides). An interior-point plan lies off the optimum by about the barrier
    parameter times the number of inequalities, and IPOPT lowers its barrier only to about
    ``min(tol, complementarity_tol) / 11``: at ``tol`` 1e-9 a through driver's cruising plan, whose
    cost is about 1e-6, ended up to 3e-6 above the optimum (the optimality benchmark's largest gap
    of round eleven, 1.29 on its 1e-6 floor). 1e-12 takes the barrier below 1e-13, and every such gap
    falls below 1e-9, for 14 % more iterations on 100 plan-end replans (a merging first plan: 124
    instead of 86) (round twelve, analysis/paper_notes.md). Where round-off keeps the products above the bound although
    the solve converged to ``tol``, IPOPT ends at an acceptable point, which without ``early_stop``
    is one converged to ``tol`` (its ``acceptable_tol`` is then ``tol``)."""
    objective_scale: float = None  # type: ignore[assignment]
    """Constant factor on eq. (1) inside the solver (unset: the solver's). It changes no optimum
    (the plan's reported cost is unscaled) but the solver's path and what ``tol`` means. IPOPT's
    1.0: IPOPT scales the problem itself (gradient-based). fatrop has no scaling of its own, and
    eq. (1)'s gradient at a pure-pursuit guess reaches 1e6 (the steering-jerk term): unscaled,
    fatrop reported local infeasibility from guesses where the reference IPOPT converged in
    27 iterations. fatrop's 1e-2 (analysis/paper_notes.md)."""
    mu_init: float = None  # type: ignore[assignment]
    """Initial barrier parameter of a solve (unset: the solver's, :data:`SOLVER_DEFAULTS`): fatrop's
    :data:`MU_INIT_FATROP`. IPOPT's 0.1 is IPOPT's own default, passed on; the default planner's
    adaptive barrier update (``mu_strategy`` adaptive) does not use it, the monotone one does. Like ``objective_scale``
    it changes no optimum, only the solver's path: which local optimum a guess reaches, and
    whether fatrop declares a guess infeasible."""
    mu_strategy: Literal["adaptive", "monotone"] = "adaptive"
    """IPOPT's barrier update (IPOPT only; fatrop's is monotone). ``adaptive``: the default,
    early-stopped planner's (its committed results were made with it). ``monotone`` is IPOPT's own
    default, which the optimality benchmark's references and ``bench closed-loop``'s reference
    drivers use: replaying the merging drivers' first plans (9 conditions, seeds 0-1, 36 guesses),
    IPOPT at ``tol`` 1e-8 converged from 31 with ``monotone`` and from 17 with ``adaptive``
    (fatrop as shipped: 27), in 5311 instead of 12245 iterations (analysis/paper_notes.md,
    round eight)."""
    fallback_solver: Literal["none", "ipopt"] = "none"
    """fatrop only: when a fatrop solve does not converge (an infeasibility verdict, the iteration
    cap), re-solve the same initial guess with IPOPT at its own barrier (:data:`IPOPT_NLP`), the same
    tolerance and the same cap, and take that solve instead (the plan is still a converged optimum
    of eq. 1, or none). ``none``: fatrop's verdict stands. Replaying the optimality benchmark's 151
    replans (round eight): the largest cost gap to the reference 1.8e-2 instead of 8.12, 146
    instead of 142 accepted (the reference: 148), 80 IPOPT re-solves. ``scenarios/paper.toml``'s
    drivers use it since round nine (analysis/paper_notes.md)."""
    weights: CostWeights = field(default_factory=CostWeights)
    multi_start: bool = True
    """Also try the full-accel and full-brake pure-pursuit roll-outs as initial guesses
    when the warm-started solve is not accepted (one guess per tactical side)."""
    best_of_guesses: bool = False
    """Solve every initial guess and keep the lowest-cost acceptable plan (slower), instead of
    the first converged acceptable one in the order: continued plan, then the tactical
    guesses from the least to the most risky roll-out."""
    reconsider_on_risk: bool = False
    """On a replan for risk, also solve the tactical guesses when the continued plan's solve
    converged to an acceptable plan, and take the cheapest (``best_of_guesses`` decides among the
    tactical guesses themselves). Off: the continued plan is kept at once."""
    warm_start_primal: bool = False
    """Start IPOPT at an initial guess that has no multipliers (the tactical guesses, a
    continued plan whose solve is too old) as a warm start with zero multipliers
    (``mu_init = 1e-4``, bound pushes 1e-6) rather than IPOPT's cold start. Off: replaying 119
    recorded replans it saved iterations (median 9 -> 8) and converged more often (95 -> 97),
    but in closed loop (9 conditions x 6 seeds) the plans left their tactical guesses more
    often: merged first 0.28 -> 0.57, 3 collisions instead of 0, emergency plans in 15 runs
    instead of 3. The outcome depends on which local optimum the solver reaches."""
    replan_at_plan_end: bool = True
    """Also replan once the last solved plan has been executed to its end (the whole horizon
    ``T`` has passed without a replan). The paper replans only on risk, and "continuing" a plan
    means holding speed and lateral position; without this rule a driver whose plan ended in a
    standstill (an emergency brake in the merge lane, boundary risk 0.38 < rho at y = 268 m)
    stayed stopped for the rest of the run (1 of 9 runs at gap 40 m / dv 40 km/h, seed 0)."""
    unconverged_fallback: bool = None  # type: ignore[assignment]
    """Whether a plan the evaluator accepts from an *unconverged* solve (stopped by its cap, or
    failed) is taken when no converged one is acceptable, before the emergency plan (unset: the
    solver's, :data:`SOLVER_DEFAULTS`). SPEC section 6: an unconverged solve gives no plan
    (fatrop's default). The early-stopped IPOPT planner keeps the fallback its committed
    results were made with (held ``unconverged_plan_s`` only)."""
    early_stop: bool = None  # type: ignore[assignment]
    """IPOPT only: stop a solve at its first acceptable iterate (``acceptable_iter`` 1,
    ``acceptable_tol`` 1e-2: the early-stopped default planner) rather than at ``tol`` (unset: the
    solver's, :data:`SOLVER_DEFAULTS`). False with ``tol = 1e-10`` and ``objective_scale = 1`` is the
    optimality benchmark's reference, which ``python -m cei_sumo.bench closed-loop`` drives in
    closed loop. fatrop has no early stop (its "acceptable" point is not a converged plan)."""
    unconverged_plan_s: float = 1.0
    """With ``replan_at_plan_end``: a plan the evaluator accepted from an *unconverged* solve
    (typically the retry after an emergency plan, a few iterations from the emergency roll-out) is
    executed for this long, then replaced by a normal replan, s. In the 900-run experiment such
    a plan (an emergency brake to a standstill, accepted because standing still is safe) was
    otherwise kept for the whole 7 s horizon: 17 of 900 merging drivers stopped in the merge
    lane and never merged before the run ended."""
    retry_delay_s: float = 0.0
    """Time from a replan that ended in an emergency plan to its retry, s (rounded to whole steps;
    the emergency plan is executed meanwhile). 0: a retry every step, the paper's rule. In a
    conflict without a feasible plan every retry is a capped solve (fatrop: up to 300 iterations,
    2-4 s); on 45 of the paper scenario's runs 0.1 s gave the same outcome in all 45 at 39 % of
    the CPU (analysis/paper_notes.md, round four)."""
    solver: Literal["ipopt", "fatrop"] = "ipopt"
    """NLP solver of the drivers' plans: ``ipopt`` (:class:`.model.planner.Planner`, the
    reference) or ``fatrop`` (:class:`.model.stage_planner.StagePlanner`: the same NLP in
    stage form for fatrop's structure-exploiting interior point; one input per step only).
    The iteration caps, the tolerance and the unconverged fallback that are not set are the
    solver's (:data:`SOLVER_DEFAULTS`), also when a scenario changes the solver."""

    method: Literal["full", "coarse"] = "full"
    """The planner's numerical method (``solver = "ipopt"`` only). ``full``: the NLP of SPEC
    section 6 with every state and risk row at the 50 Hz plan points (:class:`.model.planner.Planner`,
    the reference). ``coarse``: :class:`.model.coarse_planner.CoarsePlanner`, the same eq. (1) over
    the same 350 points, but states, accelerations and risk rows every ``coarse_step_s`` with the
    simulator's own 50 Hz steps between them, the steering a cubic B-spline, IPOPT without its
    gradient-based scaling and its functions compiled (:mod:`.model.compiled`); every plan still
    passes the driver's 50 Hz evaluator or is not taken."""
    coarse_step_s: float = 0.1
    """``method = "coarse"``: the optimisation grid (states, acceleration blocks, risk rows and the
    steering spline's knots), s; a multiple of the step that divides the horizon."""
    screen_max_iter: int = 0
    """``method = "coarse"``: on a replan that solves several tactical guesses, solve each only this
    many iterations first and converge the most promising one alone (the lowest cost among the
    screened plans the evaluator accepts; 0: off, every guess converged)."""
    full_rate_fallback: bool = True
    """``method = "coarse"``: when no coarse plan is acceptable, re-plan on the full-rate NLP
    (``method = "full"``) before the emergency plan."""
    full_rate_polish: bool = True
    """``method = "coarse"`` with ``full_rate_fallback``: first re-solve the cheapest converged coarse plan
    that the 50 Hz evaluator rejected (porosity: its risk rose above ``rho`` between grid points) on the
    full-rate NLP, from its own 50 Hz roll-out, and re-plan from the guesses only if that gives no plan."""
    full_rate_first: bool = False
    """``method = "coarse"``: solve a driver's first plan (where the tactic, ahead or behind, is
    chosen) on the full-rate NLP. From the ``behind`` guess the coarse problem converges to another
    local optimum than the full-rate one (eq. 1 cost 465 against 208 on a recorded first plan), so
    the pick rule chose ``ahead`` where the reference merged behind."""
    coarse_accept_margin: float = 1.0
    """``method = "coarse"``: a coarse plan is taken only when its risk at every 50 Hz point is at most
    ``bound + coarse_accept_margin (rho - bound)`` (``bound``: the NLP's, e.g. ``constraint_fraction rho``);
    1: the evaluator's ``rho``, as for every plan. Below 1 a coarse plan that rides close to ``rho``
    between its grid points (porosity) goes to the full-rate fallback instead: such plans were
    replaced for risk every few steps (57 risk replans in one run)."""
    compiled: bool = True
    """``method = "coarse"``: evaluate the NLP's functions from C code compiled once and cached on
    disk (:mod:`.model.compiled`); without a C compiler, a warning and CasADi's own VM."""

    def __post_init__(self):
        for name, value in SOLVER_DEFAULTS.get(self.solver, SOLVER_DEFAULTS["ipopt"]).items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        super().__post_init__()

    def with_solver(self, solver: str, keep: tuple[str, ...] = ()) -> "PlannerParams":
        """These parameters with another solver: each field of :data:`SOLVER_DEFAULTS` that has
        the old solver's default gets the new solver's (those named in ``keep`` are kept)."""
        old = SOLVER_DEFAULTS.get(self.solver, {})
        changes = {name: None for name in SOLVER_DEFAULTS.get(solver, {})
                   if name not in keep and name in old and getattr(self, name) == old[name]}
        return replace(self, solver=solver, **changes)


@dataclass(frozen=True)
class DriverParams(_Checked):
    """One CEI driver: its risk threshold, goals and sub-model parameters."""

    rho: float = 0.65
    """Risk threshold ``rho`` in [0, 1]."""
    is_merging: bool = False
    """True for the merge-lane driver: only it gets the merge incentive of eq. (1)."""
    desired_speed_mps: float = DESIRED_SPEED_MPS
    """``v_d``, shared by both drivers."""
    desired_heading_rad: float = math.pi / 2
    """``theta_d``: along the road."""
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    track: TrackParams = field(default_factory=TrackParams)
    communication: CommunicationParams = field(default_factory=CommunicationParams)
    belief: BeliefParams = field(default_factory=BeliefParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    pure_pursuit: PurePursuitParams = field(default_factory=PurePursuitParams)


def freeze(value: Any) -> Any:
    """A (nested) parameter table as nested ``(name, value)`` tuples: hashable, for frozen run
    configurations (``RunConfig.merge_params``); :func:`thaw` undoes it."""
    if isinstance(value, dict):
        return tuple((k, freeze(v)) for k, v in value.items())
    return value


def thaw(value: Any) -> Any:
    """The (nested) table of :func:`freeze`'s tuples (a value that is not such a tuple, as is)."""
    if isinstance(value, tuple) and all(isinstance(x, tuple) and len(x) == 2 for x in value):
        return {k: thaw(v) for k, v in value}
    return value


def override(params: Any, values: dict[str, Any], where: str = "") -> Any:
    """Return a copy of a (nested) parameter dataclass with ``values`` replaced.

    ``values`` maps field names to values; a nested dataclass field takes a dict.
    Unknown names and wrong types raise ``ValueError`` naming ``where.field`` and the value.
    """
    known = {f.name: f for f in fields(params)}
    changes: dict[str, Any] = {}
    for key, value in values.items():
        path = f"{where}.{key}" if where else key
        if key not in known:
            raise ValueError(f"{path}: unknown parameter (expected one of {', '.join(sorted(known))})")
        current = getattr(params, key)
        if hasattr(current, "__dataclass_fields__"):
            if not isinstance(value, dict):
                raise ValueError(f"{path}: expected a table of parameters, got {value!r}")
            changes[key] = override(current, value, path)
            continue
        if isinstance(current, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{path}: expected true/false, got {value!r}")
        elif isinstance(current, (int, float)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{path}: expected a number, got {value!r}")
            value = type(current)(value) if isinstance(current, float) else value
            if isinstance(current, int) and not isinstance(value, int):
                raise ValueError(f"{path}: expected an integer, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"{path}: expected a finite number, got {value!r}")
            problem = out_of_range(type(params).__name__, key, value)
            if problem:
                raise ValueError(f"{path}: {problem}")
        elif isinstance(current, str) and not isinstance(value, str):
            raise ValueError(f"{path}: expected a string, got {value!r}")
        choices = get_args(get_type_hints(type(params)).get(key)) if isinstance(current, str) else ()
        if choices and value not in choices:
            raise ValueError(f"{path}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
        changes[key] = value
    if isinstance(params, PlannerParams) and "solver" in changes:  # the new solver's caps, unless set here
        params = params.with_solver(changes["solver"], keep=tuple(changes))
    result = replace(params, **changes)
    if isinstance(result, PlannerParams) and result.solver == "fatrop" and result.early_stop:
        path = f"{where}.early_stop" if where else "early_stop"
        raise ValueError(f"{path}: fatrop has no early stop (its acceptable point is not a converged plan), got true")
    return result


@dataclass(frozen=True)
class TrafficBehaviourParams(_Checked):
    """Behaviours of drivers in traffic that the paper's two-vehicle model does not have, for a
    merger *waiting* in the merge lane (slower than ``waiting_speed_mps``: it has braked for a
    gap that did not come, typically near the end of a short acceleration lane).

    The paper's merging driver keeps its risk threshold, and its through driver is the only
    other vehicle. On netconvert's default ~94 m acceleration lane in dense traffic that driver
    stops where the road-boundary risk of the lane end reaches its constraint (``y ~ 65 m``:
    eq. 9's end sigmoid starts 25 m before the end and rises over ~20 m) and then waits for a
    gap that an accelerating standstill start can take in front of 30 m/s traffic: in dense
    traffic there is none, and SUMO's through drivers never react (the plugin moves the merger;
    it makes no lane-change request they could cooperate with). Two behaviours that human
    drivers and SUMO's own lane-change models have:

    - **yielding** (SUMO's cooperative lane changing: the follower in the target lane adapts its
      speed to let a blocked lane changer in, ``lcCooperative``): once a merger has waited
      ``yield_after_s``, the nearest SUMO-driven through-lane vehicle behind it that can do so
      braking at most ``yield_decel_mps2`` (``v^2 / (2 (gap - yield_space_m)) <=
      yield_decel_mps2``, within ``yield_range_m``) keeps a gap to the merger as if it were its
      leader (SUMO's ``vehicle.openGap`` with the merger as reference vehicle: time headway
      ``yield_time_headway_s``, space ``yield_space_m``, held ``yield_hold_s`` once reached,
      braking at most ``yield_decel_mps2``). One yielding vehicle per merger at a time. The
      merger's belief sees a decelerating follower (eq. 3's stop rule) and its collision risk
      falls: it merges by its own plan;
    - **looking for a gap**: a waiting merger replans every ``waiting_replan_s`` (the paper's
      driver replans only when its risk exceeds ``rho`` or its plan ends), and such a replan
      solves and compares every tactical guess (the paper's pick rule would keep the continued
      standstill plan, or take the least risky guess, which is the one that keeps standing);
    - **impatience** (gap-acceptance studies: the accepted gap shrinks with the waiting time):
      after ``impatience_after_s`` of waiting, the thresholds of the plans that *leave the merge
      lane* rise: collision and lane crossing by ``rho_raise_per_s`` per second up to ``rho_max``,
      the road boundary (the lane end's risk, eq. 9) by ``lane_end_raise_per_s`` up to
      ``lane_end_rho_max``; the planner's bounds (``0.75 rho``) rise with them. Plans that stay
      in the merge lane keep the driver's own ``rho`` and bound. Back to its own ``rho`` once it
      has merged. Why the lane end: a merger stops where eq. 9's end sigmoid reaches its bound
      (``y ~ l_ml - 29 m``), and from there every path to the through lane crosses more of that
      risk (eq. 9's ``s_m,lat`` rises towards the lane marking, and the path moves on towards
      the end): with its own threshold no plan leaves, and raising every threshold only lets it
      creep on to the next such point (measured: from a standstill at 65 m of a 94 m lane,
      leaving needs a boundary threshold of ~1.0 at ``rho = 0.625``).

    Off (:data:`PAPER_BEHAVIOUR`) in the paper's experiment (``scenarios/paper.toml``: two
    vehicles, no one to yield, a 300 m merge lane); on (:data:`TRAFFIC_BEHAVIOUR`) in traffic
    runs (``cei-sumo traffic``, :class:`~cei_sumo.control.plugin.CEIPlugin` by default). The stall
    safety net (``HandBack.stall_s``) stays as the last resort.
    """

    yielding: bool = False
    """Through drivers yield to a waiting merger (class docstring)."""
    impatience: bool = False
    """A waiting merger's risk threshold rises with its waiting time (class docstring)."""
    waiting_speed_mps: float = 5.0
    """A merger in the merge lane slower than this is waiting, m/s."""
    yield_after_s: float = 1.0
    """Waiting time before a through driver is asked to yield, s."""
    yield_decel_mps2: float = 3.0
    """Largest braking of a yielding through driver (and the test of who can yield), m/s^2."""
    yield_time_headway_s: float = 1.0
    """Time headway the yielding driver keeps to the merger, s."""
    yield_space_m: float = 3.0
    """Bumper-to-bumper gap the yielding driver keeps to the merger at standstill, m."""
    yield_hold_s: float = 6.0
    """How long the yielding driver keeps that gap once reached (SUMO's openGap duration), s."""
    yield_range_m: float = 200.0
    """Farthest a yielding driver may be behind the merger (rear to front), m: at 30 m/s and
    3 m/s^2 a driver needs 150 m to yield to a standing merger."""
    waiting_replan_s: float = 1.0
    """A waiting merger replans at least this often, whatever its risk: it keeps looking for a
    gap (a standing plan below the threshold, raised by impatience, would otherwise last its
    whole horizon), s. Each look solves every tactical guess; on the dense 94 m lane (300 s,
    seed 1) 0.5 s gave 54 merged, 1 stalled at 0.41x real time, 1.0 s 58 merged, none stalled, 1.07x."""
    impatience_after_s: float = 2.0
    """Waiting time before the threshold starts rising, s."""
    rho_raise_per_s: float = 0.03
    """Rise of the waiting merger's threshold per second of waiting after ``impatience_after_s``, 1/s."""
    rho_max: float = 0.85
    """Highest collision and lane-crossing threshold impatience reaches (for plans that leave the
    merge lane)."""
    lane_end_raise_per_s: float = 0.2
    """Rise of the waiting merger's road-boundary threshold per second of impatience, for plans
    that leave the merge lane (the lane end's risk it accepts to take a gap), 1/s."""
    lane_end_rho_max: float = 1.3
    """Highest road-boundary threshold impatience reaches for plans that leave the merge lane. Above
    the lane end's risk (eq. 9 reaches ~1 at the end): a merger that has waited long enough is no
    longer held back by the lane end, only by the collision risk of the gap it takes."""


PAPER_BEHAVIOUR = TrafficBehaviourParams()
"""The paper's drivers: no yielding, no impatience."""
TRAFFIC_BEHAVIOUR = TrafficBehaviourParams(yielding=True, impatience=True)
"""Traffic runs' default: yielding through drivers and impatient waiting mergers."""
BEHAVIOURS = {"paper": PAPER_BEHAVIOUR, "traffic": TRAFFIC_BEHAVIOUR}
"""The named behaviour sets (``[cei] behaviour = "paper"`` in a traffic scenario,
``cei-sumo traffic --cei-behaviour paper``)."""

