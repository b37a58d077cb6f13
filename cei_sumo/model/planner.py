"""Satisficing planner: the CasADi NLP of eq. (1) under the risk constraints (SPEC section 6).

Multiple shooting over the horizon ``T`` at the simulation step: the states at the ends of
the input blocks ``X`` (4 x M) and the blocks ``U`` (2 x M, each held for ``h = block_s``; by
default one step, so M = N) are decision variables; the
dynamics are the simulator's own RK4 (:func:`.vehicle.rk4` called with CasADi symbols);
every plan point carries one inequality per risk part (collision per lane, road boundary,
lane crossing) ``r <= bound``, the risk formulas being those of :mod:`.risk` (one
definition, numeric and symbolic). The NLP is built once per driver as SX and solved many
times with new parameters (initial state, belief, bound, steering history).

Cost, summed over plan points as an integral over time (``dt`` per point):
``lambda_1 (v - v_d)^2 + lambda_2 (theta - theta_d)^2 + lambda_4 incentive(x)`` (merging
driver only; ``incentive = 1/2 + 1/2 tanh((x - lw)/lw)``, SPEC's reading of eq. 1's
``tanh(y)``), plus ``lambda_3 (d^3 phi / dt^3)^2`` with the jerk taken as the third
difference of the steering angle over input blocks divided by ``h^3`` (the last three
executed steering angles prepended), integrated over ``h`` per block.

Inputs: one *net* longitudinal acceleration ``a`` (m/s^2, in ``[-d_max, a_max]``) and the
steering ``u_s`` per block. The vehicle model's two pedals enter the dynamics only through
``a_max u_a - d_max u_d``, so two pedal variables made the optimum non-unique, and the small
``u_a u_d`` penalty that picked one (SPEC section 6) was a non-convex term: IPOPT corrected its
indefinite Hessian in most iterations and stopped far from converged. The plan's pedals are
read back from ``a`` (throttle *or* brake, :meth:`Planner.unpack`); the trace keeps
``u_accel`` and ``u_brake``.

Every solve is capped by iterations, never by wall time (determinism).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from typing import get_args, get_type_hints

# One BLAS thread for IPOPT's linear algebra (MUMPS): the KKT systems here are small and banded,
# and a batch runs one simulation per core. Replaying 132 recorded solves on this 2-core machine
# with other jobs running: 67 ms median with one thread, 91 ms with OpenBLAS's default. Read by
# CasADi's OpenBLAS when IPOPT is first loaded; a value the user set is kept.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca  # noqa: E402
import numpy as np

from ..params import STEP_S, DriverParams, PlannerParams, TrackParams
from .mathns import CASADI
from .risk import collision_risk, lane_crossing_risk, road_boundary_risk
from .vehicle import rk4

SOLVERS = get_args(get_type_hints(PlannerParams)["solver"])
"""The values of ``planner.solver``."""

N_INPUTS = 2
"""Decision inputs per block: net acceleration (m/s^2) and steering ``u_s``."""

ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
"""Solver statuses of a converged solve (an optimum of eq. 1 under the risk constraints to the
solver's tolerance); a solve stopped by its iteration cap, or failed, is not one.
``Solved_To_Acceptable_Level`` is IPOPT's early stop (the default planner only); without the early
stop it is a solve converged to ``tol`` whose complementarity products round-off kept above
``planner.complementarity_tol`` (:data:`CONVERGED_STALL_ITER`)."""

CONVERGED_STALL_ITER = 10
"""Without an early stop (``planner.early_stop`` off, the optimality references): a solve whose
iterates are converged to ``tol`` (IPOPT's ``acceptable_tol`` is then ``tol``) but whose
complementarity products round-off keeps above ``planner.complementarity_tol`` (plans whose cost
is 1e5 or more) ends after this many such iterates (IPOPT's ``acceptable_iter``), converged to
``tol``, instead of running to its cap. Replaying the optimality benchmark's 400 replans (round
twelve) with the bound at 1e-12 and no such stop, 8 solves ran to their cap of 1000."""

STATE_HEADING_BOUND_RAD = 0.6
"""Plan headings are kept within this of ``pi/2`` (a lane change needs < 0.15 rad)."""

_BASE_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
    "hessian_approximation": "exact",
    # Stop as soon as two consecutive iterates are acceptable (feasible to 1e-4, loosely
    # optimal): every result is re-checked by the evaluator anyway, and probes showed IPOPT's
    # adaptive barrier update often throwing a nearly converged iterate far off (cost 1e6,
    # restoration failure) a few iterations later. On 16 cold lane-change solves this cut
    # failures from 10 to 2 and the median solve from 300 ms to 89 ms.
    # acceptable_iter 1 (was 2): replaying 46 recorded replans of the 9 conditions, the median
    # solve fell from 28.5 to 13 iterations, 27 instead of 23 converged, the same 33 passed the
    # evaluator, and the summed cost of the accepted plans changed by < 1e-5.
    "acceptable_iter": 1,
    "acceptable_tol": 1e-2,
    "acceptable_constr_viol_tol": 1e-4,
}


@dataclass
class PlanSolution:
    """One solve: the plan (states incl. the initial one, per-step inputs) and solver facts."""

    states: np.ndarray
    """``(N + 1, 4)``: the initial state then the ``N`` plan points."""
    inputs: np.ndarray
    """``(N, 3)`` per-step pedal inputs ``(u_a, u_d, u_s)`` (blocks expanded; one pedal at a time)."""
    status: str
    iterations: int
    wall_s: float
    cost: float
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    eval_wall_s: float = 0.0
    """Part of ``wall_s`` spent evaluating the NLP's CasADi functions (cost, constraints and
    their derivatives: CasADi's ``t_wall_nlp_*`` statistics); the rest is IPOPT and MUMPS."""


def net_accel_mps2(inputs: np.ndarray, vehicle) -> np.ndarray:
    """Net longitudinal acceleration ``a_max u_a - d_max u_d`` of pedal inputs ``(n, 3)``, m/s^2."""
    return vehicle.max_accel_mps2 * inputs[:, 0] - vehicle.max_decel_mps2 * inputs[:, 1]


def pedals(accel_mps2: np.ndarray, steer: np.ndarray, vehicle) -> np.ndarray:
    """Pedal inputs ``(n, 3)`` = ``(u_a, u_d, u_s)`` of a net acceleration: throttle *or* brake.

    The inverse of :func:`net_accel_mps2` (the same dynamics and risks), clipped to the
    pedals' ranges.
    """
    accel = np.asarray(accel_mps2, dtype=float)
    u_a = np.clip(np.where(accel > 0, accel / vehicle.max_accel_mps2, 0.0), 0.0, 1.0)
    u_d = np.clip(np.where(accel < 0, -accel / vehicle.max_decel_mps2, 0.0), 0.0, 1.0)
    return np.column_stack([u_a, u_d, np.clip(steer, -1.0, 1.0)])


class IterationCap(ca.Callback):
    """IPOPT iteration callback that stops a solve after ``limit`` iterations.

    IPOPT's own ``max_iter`` is fixed when the solver is created; this lets one solver serve
    solves with different caps (e.g. the cheap retry after an emergency plan).
    """

    def __init__(self, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self.n_x, self.n_g, self.n_p = n_x, n_g, n_p
        self.limit = 10**9
        self.count = 0
        self.construct("iteration_cap", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n_x)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.n_g)
        if name == "lam_p":
            return ca.Sparsity.dense(self.n_p)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.count += 1
        return [1 if self.count > self.limit else 0]


TRACK_FIELDS = ("lane_width_m", "merge_lane_length_m")
"""The :class:`~cei_sumo.params.TrackParams` fields the NLP depends on, in the order they end its
parameter vector: a merge area's shape is a parameter of each solve, not of the build (the road
length enters no cost or risk term)."""


def track_values(track: TrackParams) -> np.ndarray:
    """A merge area's shape as the last entries of the NLP's parameter vector (:data:`TRACK_FIELDS`)."""
    return np.array([float(getattr(track, name)) for name in TRACK_FIELDS])


def shape_free(params: DriverParams) -> DriverParams:
    """The parameters a shared planner is built from: ``rho`` and the merge area's shape normalised
    (neither is part of the NLP's build; both are parameters of each solve, :data:`TRACK_FIELDS`).

    One exception keeps a merging driver's planner per lane width: eq. (1)'s merge incentive
    ``tanh((x - lw) / lw)`` keeps ``lw`` a build constant. With ``lw`` a parameter CasADi's
    derivative of the division is ``(0.5 (1 - tanh^2)) / lw`` instead of the constant-folded
    ``(0.5 / lw) (1 - tanh^2)``: the gradient differs by one rounding (2.8e-17), and a paper run
    by 2.5e-9 m, so the paper's results would no longer be bit-identical. The risk rows and the
    bounds take the lane width as a parameter bit-identically (same value, gradient and Hessian at
    every point). Merge areas of one network share their lane width as a rule; the merge lane's
    and the road's lengths never rebuild a planner."""
    track = TrackParams(lane_width_m=params.track.lane_width_m) if params.is_merging else TrackParams()
    return replace(params, rho=1.0, track=track)


@dataclass(frozen=True)
class SymbolicTrack:
    """The merge area's shape as CasADi parameters, read by the risk formulas of :mod:`.risk` as
    a :class:`~cei_sumo.params.TrackParams` is (the same attribute names)."""

    lane_width_m: ca.SX
    merge_lane_length_m: ca.SX

    @classmethod
    def make(cls) -> "SymbolicTrack":
        return cls(*(ca.SX.sym(name) for name in TRACK_FIELDS))

    @property
    def lane_centres_m(self):
        """Lateral centres of (through lane, merge lane), as :attr:`TrackParams.lane_centres_m`."""
        return (0.0, self.lane_width_m)

    def symbols(self) -> list:
        return [getattr(self, name) for name in TRACK_FIELDS]


_SHARED: dict = {}


class Planner:
    """The NLP of one driver, built once; :meth:`solve` re-solves it with new parameters."""

    @classmethod
    def shared(cls, params: DriverParams, step_s: float = STEP_S, n_others: int = 1) -> "Planner":
        """A planner of this class for these parameters, built once per process and then reused.

        The NLP does not depend on ``rho`` (the bound is a parameter of each solve) nor on the
        merge area's shape (``track``: the lane width and the merge lane's length are parameters
        of each solve, :data:`TRACK_FIELDS`), so drivers that differ only in their risk threshold
        or their merge area share one build (:func:`shape_free`). A planner keeps no
        state between solves that affects results (warm starts are passed in by the
        driver), so reuse does not change any run's outcome. ``n_others``: see :meth:`__init__`.

        Drivers take the solver that ``planner.solver`` names through
        :func:`.planners.shared_planner`; ``Planner.shared`` itself always builds this class
        (``Planner``: IPOPT, the optimality benchmark's reference).
        """
        key = (cls, shape_free(params), step_s, n_others)
        planner = _SHARED.get(key)
        if planner is None:
            planner = _SHARED[key] = cls(key[1], step_s, n_others)
        return planner

    def __init__(self, params: DriverParams, step_s: float = STEP_S, n_others: int = 1,
                 ipopt_options: dict | None = None):
        """``n_others``: number of other-vehicle slots ``K`` of the NLP (fixed when it is built).

        ``ipopt_options`` override the production IPOPT options (the optimality benchmark's
        reference solvers); drivers never pass them. Whether a solve stops early is
        ``planner.early_stop``'s alone (the references' :data:`~cei_sumo.params.IPOPT_NLP` turns
        it off).

        ``K = 1`` is the paper's two-driver problem, unchanged. With ``K > 1`` every extra slot
        adds its own belief parameters (``mu``, ``sigma``, two lane weights, after the
        steering history in the parameter vector) and one collision row per plan point (on the
        sum over its two lanes, as for slot 0); a slot given ``gamma = 0`` is inactive (its row
        is ``-bound <= 0``), so a varying number of others up to ``K`` never rebuilds the NLP.
        """
        if int(n_others) < 1:
            raise ValueError(f"n_others: expected an integer >= 1, got {n_others!r}")
        if params.planner.solver not in SOLVERS:
            raise ValueError(f"planner.solver: expected one of {', '.join(map(repr, SOLVERS))}, "
                             f"got {params.planner.solver!r}")
        self.params = params
        self.step_s = step_s
        self.n_others = int(n_others)
        self._ipopt_options = dict(ipopt_options or {})
        pp = params.planner
        self.n_points = int(round(pp.horizon_s / step_s))
        self.block_steps = max(1, int(round(pp.block_s / step_s)))
        if abs(self.block_steps * step_s - pp.block_s) > 1e-9:
            raise ValueError(f"planner.block_s: expected a multiple of the step {step_s} s, got {pp.block_s!r}")
        self.n_blocks = -(-self.n_points // self.block_steps)
        # plan-point index (of states incl. the initial one) at the end of each block
        self._block_ends = np.minimum((np.arange(self.n_blocks) + 1) * self.block_steps, self.n_points)
        self.t_s = step_s * np.arange(1, self.n_points + 1)
        self._bounds_cache: dict = {}
        t0 = time.perf_counter()
        self._build()
        self.build_s = time.perf_counter() - t0

    # -- construction ------------------------------------------------------------------------

    def _build(self) -> None:
        veh = self.params.vehicle
        N, M, nb, dt = self.n_points, self.n_blocks, self.block_steps, self.step_s
        h = nb * dt
        U = ca.SX.sym("U", N_INPUTS, M)  # (net acceleration m/s^2, u_s) per block
        X = ca.SX.sym("X", 4, M)  # the state at the end of each block
        x0, mu, sigma, gamma_through, gamma_merge, bound, phi_hist = self._parameter_symbols()
        self._track_sym = SymbolicTrack.make()

        # Multiple shooting over blocks: inside block b the 50 Hz plan points are the
        # simulator's RK4 steps from the block's start state under the block's inputs
        # (expressions); the block's end state is a variable, tied by one dynamics row.
        P, ends = self._points(x0, X, U)  # plan points (4, N), predicted block ends (4, M)
        g_dyn = X - ends
        xp_, yp_, th_ = P[0, :], P[1, :], P[2, :]
        params = (x0, mu, sigma, gamma_through, gamma_merge, bound, phi_hist)
        g_risk, extra_p = self._risk_rows(xp_, yp_, th_, *params[1:6])

        phi = ca.horzcat(phi_hist.T, U[1, :] * veh.max_steer_rad)
        jerk = (phi[:, 3:] - 3 * phi[:, 2:-1] + 3 * phi[:, 1:-2] - phi[:, :-3]) / h**3
        cost = self._scaled(self._cost(xp_, th_, P[3, :], jerk, h, U[0, :]))

        self._w_sym = ca.vertcat(ca.vec(U), ca.vec(X))
        self._p_sym = self._parameter_vector(params, extra_p)
        self._g_sym = ca.vertcat(ca.vec(g_dyn), ca.vec(g_risk.T))
        self.n_w = self._w_sym.numel()
        self._lbw, self._ubw = self._variable_bounds(self.params.track.lane_width_m)
        self.n_risk_rows = int(g_risk.shape[0])
        # v >= 0 is a bound on the block-end states; inside a block the acceleration is
        # constant, so the speed there lies between the speeds at the block's ends
        self._lbg = np.concatenate([np.zeros(4 * M), np.full(self.n_risk_rows * N, -np.inf)])
        self._ubg = np.zeros(4 * M + self.n_risk_rows * N)
        self._points_fn = ca.Function("points", [self._w_sym, x0], [P])
        nlp = {"x": self._w_sym, "p": self._p_sym, "f": cost, "g": self._g_sym}
        pp = self.params.planner
        self._cap = IterationCap(self.n_w, self._g_sym.numel(), self._p_sym.numel())
        # IPOPT's own cap is the largest of the per-solve caps; IterationCap sets each solve's.
        common = dict(_BASE_IPOPT, max_iter=max(pp.max_iter, pp.first_max_iter, pp.retry_max_iter), tol=pp.tol,
                      mu_init=pp.mu_init, mu_strategy=pp.mu_strategy, compl_inf_tol=pp.complementarity_tol)
        if not pp.early_stop:
            common["acceptable_iter"] = CONVERGED_STALL_ITER
        common.update(self._ipopt_options)
        if not pp.early_stop:  # IPOPT's acceptable level is then converged to tol (CONVERGED_STALL_ITER)
            common["acceptable_tol"] = common["tol"]
        opts = {"ipopt": common, "print_time": False, "error_on_fail": False, "iteration_callback": self._cap}
        self._cold = ca.nlpsol("cold", "ipopt", nlp, opts)
        warm_ipopt = dict(common, warm_start_init_point="yes", mu_init=1e-4, warm_start_bound_push=1e-6,
                          warm_start_mult_bound_push=1e-6, warm_start_slack_bound_push=1e-6)
        self._warm = ca.nlpsol("warm", "ipopt", nlp, dict(opts, ipopt=warm_ipopt))

    def _parameter_symbols(self):
        """The NLP's parameters (the order of :meth:`parameters`): initial state, belief of slot 0
        (mean, spread, through- and merge-lane weights per plan point), bound, and the last three
        executed steering angles (rad, oldest first)."""
        N = self.n_points
        return (ca.SX.sym("x0", 4), ca.SX.sym("mu", 1, N), ca.SX.sym("sigma", 1, N),
                ca.SX.sym("g_through", 1, N), ca.SX.sym("g_merge", 1, N), ca.SX.sym("bound"),
                ca.SX.sym("phi_hist", 3))

    def _parameter_vector(self, params, extra_p) -> ca.SX:
        """The parameter vector of :meth:`_parameter_symbols`, the extra slots' parameters and,
        last, the merge area's shape (:data:`TRACK_FIELDS`)."""
        x0, mu, sigma, gamma_through, gamma_merge, bound, phi_hist = params
        return ca.vertcat(x0, mu.T, sigma.T, gamma_through.T, gamma_merge.T, bound, phi_hist, *extra_p,
                          *self._track_sym.symbols())

    def _variable_bounds(self, lane_width_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``(lbw, ubw)`` of the decision vector for a lane width (:meth:`_bounds`)."""
        M = self.n_blocks
        lo_state, hi_state, lo_input, hi_input = self._bounds(lane_width_m)
        return (np.concatenate([np.tile(lo_input, M), np.tile(lo_state, M)]),
                np.concatenate([np.tile(hi_input, M), np.tile(hi_state, M)]))

    def bounds_of(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The decision vector's bounds ``(lbw, ubw)`` for the merge area whose shape the parameter
        vector ``p`` carries (its lane width: the lateral bounds of :meth:`_bounds`); cached."""
        lw = float(p[-len(TRACK_FIELDS)])
        cached = self._bounds_cache.get(lw)
        if cached is None:
            cached = self._bounds_cache[lw] = self._variable_bounds(lw)
        return cached

    def _risk_rows(self, xp_, yp_, th_, mu, sigma, gamma_through, gamma_merge, bound):
        """The risk constraints ``r - bound <= 0`` at the plan points ``(1, N)``: rows
        (collision, road boundary, lane crossing) plus one collision row per extra slot;
        returns ``(rows (n_risk_rows, N), the extra slots' parameters)``.

        Collision: one inequality per point on the *sum* over the two lanes. The evaluator
        takes the max over lanes (eq. 8); sum >= max, so a plan the optimiser accepts is
        never judged riskier by the evaluator, and the NLP has 3N instead of 4N risk rows
        (in practice one lane's term is ~0 at every point: f_lat of the other lane)."""
        track = self._track_sym
        r_col = self._collision_row(xp_, yp_, mu, sigma, gamma_through, gamma_merge)
        r_bound = road_boundary_risk(xp_, yp_, track, CASADI)
        r_cross = lane_crossing_risk(xp_, th_, track, CASADI)
        g_risk = ca.vertcat(r_col - bound, r_bound - bound, r_cross - bound)
        extra_p = []
        if self.n_others > 1:
            g_extra, extra_p = self._extra_collision_rows(xp_, yp_, bound)
            g_risk = ca.vertcat(g_risk, g_extra)
        return g_risk, extra_p

    def _bounds(self, lane_width_m: float | None = None):
        """Bounds ``(lo_state, hi_state, lo_input, hi_input)`` of a plan point's state
        ``(x, y, theta, v)`` and of an input block ``(a, u_s)``.

        State bounds keep the solver's steps on a plausible road (the risks are the model's
        constraints; these only cut off regions where their sigmoids are flat): lateral within
        one lane width beyond the road, heading within STATE_HEADING_BOUND_RAD of the road
        direction, 0 <= v <= 2 v_d. A through-lane driver keeps its centre in the through lane:
        in the paper its vehicle "did not attempt to drive into the merge lane", but with the
        merge lane's low boundary risk the optimiser otherwise used it to dodge a slower merged
        vehicle. ``lane_width_m``: the merge area's (default: ``params.track``'s)."""
        p, veh = self.params, self.params.vehicle
        lw = p.track.lane_width_m if lane_width_m is None else lane_width_m
        hb = STATE_HEADING_BOUND_RAD
        x_max = 2.5 * lw if p.is_merging else lw / 2
        return ([-1.5 * lw, -np.inf, np.pi / 2 - hb, 0.0], [x_max, np.inf, np.pi / 2 + hb, 2.0 * p.desired_speed_mps],
                [-veh.max_decel_mps2, -1.0], [veh.max_accel_mps2, 1.0])

    def _cost(self, xp_, th_, v, jerk, h, accel):
        """Eq. (1) summed over the plan points ``(1, N)`` as an integral over time:
        ``lambda_1 (v - v_d)^2 + lambda_2 (theta - theta_d)^2 + lambda_4 incentive(x)`` per point
        (``dt`` each; the incentive for the merging driver only) plus ``lambda_3 jerk^2`` per
        input block (``h`` each; ``jerk`` = the third difference of the steering angle / ``h^3``),
        plus ``weights.accel * a^2`` per block (``accel``: the net acceleration inputs ``(1, M)``;
        not in eq. (1), off by default)."""
        p, w, dt = self.params, self.params.planner.weights, self.step_s
        cost = dt * ca.sum2(w.speed * (v - p.desired_speed_mps) ** 2 + w.heading * (th_ - p.desired_heading_rad) ** 2)
        if p.is_merging:
            lw = p.track.lane_width_m  # a build constant: see shape_free
            cost += dt * w.merge_incentive * ca.sum2(0.5 + 0.5 * ca.tanh((xp_ - lw) / lw))
        cost += h * w.steer_jerk * ca.sum2(jerk**2)
        return cost + h * w.accel * ca.sum2(accel**2) if w.accel else cost  # the term is not built at 0

    def _points(self, x0, X, U):
        """Plan points ``(4, N)`` and block-end predictions ``(4, M)`` as expressions.

        Point ``k`` of block ``b`` is ``k`` RK4 steps (:func:`.vehicle.rk4`, the simulator's
        own integrator) from the state at the block's start (``x0`` or ``X[:, b - 1]``) under
        the block's inputs; the last point of a block is its predicted end, which the dynamics
        rows equate to ``X[:, b]``. With one step per block this is plain 50 Hz multiple shooting.
        """
        veh, N, M, nb, dt = self.params.vehicle, self.n_points, self.n_blocks, self.block_steps, self.step_s
        # all blocks at once, one row vector per state component: substep j of every block
        start = ca.horzcat(x0, X[:, : M - 1])
        state = tuple(start[i, :] for i in range(4))
        # the vehicle model's pedals with the net acceleration on the throttle (a_max u_a = a)
        u = (U[0, :] / veh.max_accel_mps2, ca.SX.zeros(1, M), U[1, :])
        sub = []
        for _ in range(nb):
            state = rk4(state, u, veh, dt, CASADI)
            sub.append(ca.vertcat(*state))
        last = N - (M - 1) * nb  # steps of the last block (fewer when N is not a multiple of nb)
        ends = ca.horzcat(sub[-1][:, : M - 1], sub[last - 1][:, M - 1]) if M > 1 else sub[last - 1]
        cols = []
        for b in range(M):
            steps = nb if b < M - 1 else last
            # the block's last point is the block-end *variable*, so that each point depends
            # only on its own block's start state and inputs
            cols += [sub[j][:, b] for j in range(steps - 1)] + [X[:, b]]
        return ca.horzcat(*cols), ends

    def _extra_collision_rows(self, xp_, yp_, bound):
        """Collision rows ``(K-1, N)`` of the slots 1..K-1 and their parameter vectors.

        Per slot (as slot 0): ``r_col,through + r_col,merge - bound <= 0`` at every point; the
        parameters of a slot are ``mu, sigma, gamma_through, gamma_merge`` (``N`` each).
        """
        N = self.n_points
        rows, params = [], []
        for k in range(1, self.n_others):
            mu_k = ca.SX.sym(f"mu_{k}", 1, N)
            sigma_k = ca.SX.sym(f"sigma_{k}", 1, N)
            gt_k = ca.SX.sym(f"g_through_{k}", 1, N)
            gm_k = ca.SX.sym(f"g_merge_{k}", 1, N)
            rows.append(self._collision_row(xp_, yp_, mu_k, sigma_k, gt_k, gm_k) - bound)
            params += [mu_k.T, sigma_k.T, gt_k.T, gm_k.T]
        return ca.vertcat(*rows), params

    def _collision_row(self, xp_, yp_, mu, sigma, gamma_through, gamma_merge):
        """Eq. (8) of one other vehicle per plan point, *summed* over its two lanes (see the
        collision constraint in :meth:`_build`)."""
        veh, track = self.params.vehicle, self._track_sym
        lanes = track.lane_centres_m
        r_t = collision_risk(xp_, yp_, mu, sigma, gamma_through, lanes[0], veh, track, CASADI)
        r_m = collision_risk(xp_, yp_, mu, sigma, gamma_merge, lanes[1], veh, track, CASADI)
        return r_t + r_m

    # -- packing -----------------------------------------------------------------------------

    def pack(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Decision vector from plan states ``(N+1, 4)`` (first = initial) and per-step pedal
        inputs ``(N, 3)`` (their net acceleration, :func:`net_accel_mps2`)."""
        blocks = inputs[:: self.block_steps][: self.n_blocks]
        u = np.column_stack([net_accel_mps2(blocks, self.params.vehicle), blocks[:, 2]])
        return np.concatenate([u.reshape(-1), states[self._block_ends].reshape(-1)])

    def unpack(self, w: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plan states ``(N+1, 4)`` and per-step pedal inputs ``(N, 3)`` from a decision vector."""
        M, N = self.n_blocks, self.n_points
        blocks = w[: N_INPUTS * M].reshape(M, N_INPUTS)
        points = np.asarray(self._points_fn(w, x0)).T
        states = np.vstack([x0, points])
        per_step = blocks[np.minimum(np.arange(N) // self.block_steps, M - 1)]
        return states, pedals(per_step[:, 0], per_step[:, 1], self.params.vehicle)

    def parameters(self, x0, mu, sigma, gamma, bound, phi_hist, track: TrackParams | None = None) -> np.ndarray:
        """The NLP's parameter vector; ``track``: the merge area's shape (default ``params.track``;
        a shared planner's is the default track, so drivers pass their own).

        One other vehicle: ``mu``, ``sigma`` of shape ``(N,)``, ``gamma`` ``(N, 2)``. With
        ``n_others = K > 1``: ``mu``, ``sigma`` ``(K, N)`` and ``gamma`` ``(K, N, 2)``, one row
        per slot (an inactive slot has ``gamma = 0``); a single other is also accepted there
        and fills slot 0, the other slots inactive.
        """
        shape = track_values(self.params.track if track is None else track)
        if self.n_others > 1 or np.ndim(mu) == 2:
            return np.concatenate([self._slot_parameters(x0, mu, sigma, gamma, bound, phi_hist), shape])
        return np.concatenate([x0, mu, sigma, gamma[:, 0], gamma[:, 1], [bound], phi_hist, shape])

    def _slot_parameters(self, x0, mu, sigma, gamma, bound, phi_hist) -> np.ndarray:
        K, N = self.n_others, self.n_points
        mu = np.asarray(mu, dtype=float).reshape(-1, N)
        sigma = np.asarray(sigma, dtype=float).reshape(-1, N)
        gamma = np.asarray(gamma, dtype=float).reshape(-1, N, 2)
        if mu.shape[0] > K:
            raise ValueError(f"mu: expected at most {K} other-vehicle slots, got {mu.shape[0]}")
        n = mu.shape[0]
        if n == 0:
            raise ValueError("mu: expected at least one other-vehicle slot (inactive ones with gamma = 0)")
        if n < K:  # inactive slots: gamma 0, a harmless mean far behind and the same spread
            mu = np.vstack([mu, np.full((K - n, N), float(x0[1]) - 1.0e4)])
            sigma = np.vstack([sigma, np.repeat(sigma[:1], K - n, axis=0)])
            gamma = np.concatenate([gamma, np.zeros((K - n, N, 2))])
        parts = [x0, mu[0], sigma[0], gamma[0, :, 0], gamma[0, :, 1], [bound], phi_hist]
        for k in range(1, K):
            parts += [mu[k], sigma[k], gamma[k, :, 0], gamma[k, :, 1]]
        return np.concatenate(parts)

    def shift_multipliers(self, solution: PlanSolution, steps: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """A solution's multipliers ``(lam_x, lam_g)``, moved ``steps`` plan points earlier.

        In the order :meth:`solve` takes them (warm start). ``steps`` must be below the
        number of plan points (older solutions carry no information about the current
        horizon: do not warm-start from them).
        """
        N, M = self.n_points, self.n_blocks
        if not 0 <= steps < N:
            raise ValueError(f"steps: expected 0 <= steps < {N}, got {steps}")
        dyn = solution.lam_g[: 4 * M].reshape(M, 4)
        risk = solution.lam_g[4 * M :].reshape(self.n_risk_rows, N)
        risk = np.hstack([risk[:, steps:], np.repeat(risk[:, -1:], steps, axis=1)])
        ux = solution.lam_x[: N_INPUTS * M].reshape(M, N_INPUTS)
        xx = solution.lam_x[N_INPUTS * M :].reshape(M, 4)
        bsteps = steps // self.block_steps
        if bsteps:
            ux = np.vstack([ux[bsteps:], np.repeat(ux[-1:], bsteps, axis=0)])
            xx = np.vstack([xx[bsteps:], np.repeat(xx[-1:], bsteps, axis=0)])
            dyn = np.vstack([dyn[bsteps:], np.repeat(dyn[-1:], bsteps, axis=0)])
        return np.concatenate([ux.reshape(-1), xx.reshape(-1)]), np.concatenate([dyn.reshape(-1), risk.reshape(-1)])

    # -- solving -----------------------------------------------------------------------------

    def solve(self, p: np.ndarray, x0: np.ndarray, w0: np.ndarray, lam=None, max_iter: int | None = None,
              slack=None) -> PlanSolution:
        """One IPOPT solve from the guess ``w0`` (warm-started with multipliers ``lam = (lam_x, lam_g)``).

        ``slack = (collision, road boundary, lane crossing)``: added to the parameter ``bound`` of
        that part's rows (``r - bound <= slack``) through the constraints' upper bounds, so that
        the NLP's functions are the same (a waiting merger's raised thresholds,
        :class:`~cei_sumo.params.TrafficBehaviourParams`); ``None``: every row ``r <= bound``.

        Without multipliers the guess is still warm-started (zero multipliers, small barrier
        parameter, no bound push) when ``planner.warm_start_primal`` is set; otherwise IPOPT's
        cold start pushes it into the interior first.

        ``max_iter`` caps this solve below the planner's ``max_iter`` (an iteration count,
        never a wall time: determinism).
        """
        self._cap.limit = max_iter if max_iter is not None else self.params.planner.max_iter
        self._cap.count = 0
        lbw, ubw = self.bounds_of(p)
        args = dict(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=self._lbg, ubg=self._risk_ubg(slack))
        solver = self._cold
        if lam is None and self.params.planner.warm_start_primal:
            lam = (np.zeros(self.n_w), np.zeros(self._lbg.size))
        if lam is not None:
            args.update(lam_x0=lam[0], lam_g0=lam[1])
            solver = self._warm
        t0 = time.perf_counter()
        sol = solver(**args)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        return self._solution(sol, stats, x0, wall, str(stats.get("return_status", "unknown")))

    def _risk_ubg(self, slack) -> np.ndarray:
        """The constraints' upper bounds: 0 for the dynamics; per risk row ``slack`` of its part
        (rows: collision, road boundary, lane crossing, then one collision row per extra slot)."""
        if slack is None or not any(slack):
            return self._ubg
        n_risk = int(np.isinf(self._lbg).sum())
        per_row = n_risk // self.n_risk_rows
        parts = [slack[0], slack[1], slack[2]] + [slack[0]] * (self.n_risk_rows - 3)
        ubg = self._ubg.copy()
        ubg[self._ubg.size - n_risk:] = np.repeat(np.asarray(parts, dtype=float), per_row)
        return ubg

    def _scaled(self, cost):
        """Eq. (1) as the solver sees it: times ``planner.objective_scale`` (:meth:`_solution` unscales it)."""
        scale = self.params.planner.objective_scale
        return cost if scale == 1.0 else cost * scale

    def _solution(self, sol: dict, stats: dict, x0: np.ndarray, wall_s: float, status: str) -> PlanSolution:
        """A :class:`PlanSolution` from an ``nlpsol`` result and its statistics."""
        self.last_stats = stats
        w = np.asarray(sol["x"]).ravel()
        states, inputs = self.unpack(w, x0)
        return PlanSolution(
            states=states,
            inputs=inputs,
            status=status,
            iterations=int(stats.get("iter_count", -1)),
            wall_s=wall_s,
            cost=float(sol["f"]) / self.params.planner.objective_scale,  # eq. (1), unscaled
            w=w,
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            eval_wall_s=float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_"))),
        )
