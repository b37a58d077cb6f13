"""Satisficing planner: the CasADi NLP of eq. (1) under the risk constraints (SPEC section 6).

Multiple shooting over the horizon ``T`` at the simulation step: states ``X`` (4 x N) and
input blocks ``U`` (3 x M, each held for ``h = block_s``) are decision variables; the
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
executed steering angles prepended), integrated over ``h`` per block, plus a tiny
``u_a u_d`` penalty.

Every solve is capped by iterations, never by wall time (determinism).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..params import STEP_S, DriverParams
from .mathns import CASADI
from .risk import collision_risk, lane_crossing_risk, road_boundary_risk
from .vehicle import rk4

STATE_HEADING_BOUND_RAD = 0.6
"""Plan headings are kept within this of ``pi/2`` (a lane change needs < 0.15 rad)."""

_BASE_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "mu_strategy": "adaptive",
    "linear_solver": "mumps",
    "hessian_approximation": "exact",
}


@dataclass
class PlanSolution:
    """One solve: the plan (states incl. the initial one, per-step inputs) and solver facts."""

    states: np.ndarray
    """``(N + 1, 4)``: the initial state then the ``N`` plan points."""
    inputs: np.ndarray
    """``(N, 3)`` per-step inputs ``(u_a, u_d, u_s)`` (blocks expanded)."""
    status: str
    iterations: int
    wall_s: float
    cost: float
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray


class Planner:
    """The NLP of one driver, built once; :meth:`solve` re-solves it with new parameters."""

    def __init__(self, params: DriverParams, step_s: float = STEP_S):
        self.params = params
        self.step_s = step_s
        pp = params.planner
        self.n_points = int(round(pp.horizon_s / step_s))
        self.block_steps = max(1, int(round(pp.block_s / step_s)))
        if abs(self.block_steps * step_s - pp.block_s) > 1e-9:
            raise ValueError(f"planner.block_s: expected a multiple of the step {step_s} s, got {pp.block_s!r}")
        self.n_blocks = -(-self.n_points // self.block_steps)
        self.t_s = step_s * np.arange(1, self.n_points + 1)
        t0 = time.perf_counter()
        self._build()
        self.build_s = time.perf_counter() - t0

    # -- construction ------------------------------------------------------------------------

    def _build(self) -> None:
        p = self.params
        veh, track, w = p.vehicle, p.track, p.planner.weights
        N, M, nb, dt = self.n_points, self.n_blocks, self.block_steps, self.step_s
        h = nb * dt
        U = ca.SX.sym("U", 3, M)
        X = ca.SX.sym("X", 4, N)
        x0 = ca.SX.sym("x0", 4)
        mu = ca.SX.sym("mu", 1, N)
        sigma = ca.SX.sym("sigma", 1, N)
        gamma_through = ca.SX.sym("g_through", 1, N)
        gamma_merge = ca.SX.sym("g_merge", 1, N)
        bound = ca.SX.sym("bound")
        phi_hist = ca.SX.sym("phi_hist", 3)  # last three executed steering angles, rad (oldest first)

        block_of_step = np.minimum(np.arange(N) // nb, M - 1)
        U_step = U[:, block_of_step.tolist()]
        X_prev = ca.horzcat(x0, X[:, : N - 1])
        nxt = rk4(tuple(X_prev[i, :] for i in range(4)), tuple(U_step[i, :] for i in range(3)), veh, dt, CASADI)
        g_dyn = ca.vertcat(*[X[i, :] - nxt[i] for i in range(4)])

        xp_, yp_, th_ = X[0, :], X[1, :], X[2, :]
        lanes = track.lane_centres_m
        r_col_t = collision_risk(xp_, yp_, mu, sigma, gamma_through, lanes[0], veh, track, CASADI)
        r_col_m = collision_risk(xp_, yp_, mu, sigma, gamma_merge, lanes[1], veh, track, CASADI)
        r_bound = road_boundary_risk(xp_, yp_, track, CASADI)
        r_cross = lane_crossing_risk(xp_, th_, track, CASADI)
        g_risk = ca.vertcat(r_col_t - bound, r_col_m - bound, r_bound - bound, r_cross - bound)

        v, th = X[3, :], X[2, :]
        cost = dt * ca.sum2(w.speed * (v - p.desired_speed_mps) ** 2 + w.heading * (th - p.desired_heading_rad) ** 2)
        if p.is_merging:
            incentive = 0.5 + 0.5 * ca.tanh((xp_ - track.lane_width_m) / track.lane_width_m)
            cost += dt * w.merge_incentive * ca.sum2(incentive)
        phi = ca.horzcat(phi_hist.T, U[2, :] * veh.max_steer_rad)
        jerk = (phi[:, 3:] - 3 * phi[:, 2:-1] + 3 * phi[:, 1:-2] - phi[:, :-3]) / h**3
        cost += h * w.steer_jerk * ca.sum2(jerk**2)
        cost += w.accel_brake_overlap * ca.sum2(U[0, :] * U[1, :])

        self._w_sym = ca.vertcat(ca.vec(U), ca.vec(X))
        self._p_sym = ca.vertcat(x0, mu.T, sigma.T, gamma_through.T, gamma_merge.T, bound, phi_hist)
        self._g_sym = ca.vertcat(ca.vec(g_dyn), ca.vec(g_risk.T))
        self.n_w = self._w_sym.numel()
        self.n_g_dyn = 4 * N
        # State bounds keep IPOPT's steps on a plausible road (the risks are the model's
        # constraints; these only cut off regions where their sigmoids are flat): lateral
        # within one lane width beyond the road, heading within STATE_HEADING_BOUND_RAD of
        # the road direction, 0 <= v <= 2 v_d.
        lw = track.lane_width_m
        hb = STATE_HEADING_BOUND_RAD
        lo_state = [-1.5 * lw, -np.inf, np.pi / 2 - hb, 0.0]
        hi_state = [2.5 * lw, np.inf, np.pi / 2 + hb, 2.0 * p.desired_speed_mps]
        lbw = np.concatenate([np.tile([0.0, 0.0, -1.0], M), np.tile(lo_state, N)])
        ubw = np.concatenate([np.tile([1.0, 1.0, 1.0], M), np.tile(hi_state, N)])
        self._lbw, self._ubw = lbw, ubw
        self._lbg = np.concatenate([np.zeros(4 * N), np.full(4 * N, -np.inf)])
        self._ubg = np.zeros(8 * N)
        nlp = {"x": self._w_sym, "p": self._p_sym, "f": cost, "g": self._g_sym}
        pp = p.planner
        common = dict(_BASE_IPOPT, max_iter=pp.max_iter, tol=pp.tol, acceptable_tol=10 * pp.tol)
        opts = {"ipopt": common, "print_time": False, "error_on_fail": False}
        self._cold = ca.nlpsol("cold", "ipopt", nlp, opts)
        warm_ipopt = dict(common, warm_start_init_point="yes", mu_init=1e-4, warm_start_bound_push=1e-6,
                          warm_start_mult_bound_push=1e-6, warm_start_slack_bound_push=1e-6)
        self._warm = ca.nlpsol("warm", "ipopt", nlp, {"ipopt": warm_ipopt, "print_time": False, "error_on_fail": False})

    # -- packing -----------------------------------------------------------------------------

    def pack(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Decision vector from plan states ``(N+1, 4)`` (first = initial) and per-step inputs ``(N, 3)``."""
        blocks = inputs[:: self.block_steps][: self.n_blocks]
        return np.concatenate([blocks.reshape(-1), states[1:].reshape(-1)])

    def unpack(self, w: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plan states ``(N+1, 4)`` and per-step inputs ``(N, 3)`` from a decision vector."""
        M, N = self.n_blocks, self.n_points
        blocks = w[: 3 * M].reshape(M, 3)
        states = np.vstack([x0, w[3 * M :].reshape(N, 4)])
        inputs = blocks[np.minimum(np.arange(N) // self.block_steps, M - 1)]
        return states, inputs

    def parameters(self, x0, mu, sigma, gamma, bound, phi_hist) -> np.ndarray:
        return np.concatenate([x0, mu, sigma, gamma[:, 0], gamma[:, 1], [bound], phi_hist])

    def shift_multipliers(self, lam_g: np.ndarray, lam_x: np.ndarray, steps: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Multipliers of a previous solution, moved ``steps`` plan points earlier (warm start)."""
        N, M = self.n_points, self.n_blocks
        lg = lam_g.copy()
        dyn = lg[: 4 * N].reshape(N, 4)
        risk = lg[4 * N :].reshape(4, N)
        dyn = np.vstack([dyn[steps:], np.repeat(dyn[-1:], steps, axis=0)])
        risk = np.hstack([risk[:, steps:], np.repeat(risk[:, -1:], steps, axis=1)])
        lx = lam_x.copy()
        ux = lx[: 3 * M].reshape(M, 3)
        xx = lx[3 * M :].reshape(N, 4)
        bsteps = steps // self.block_steps
        if bsteps:
            ux = np.vstack([ux[bsteps:], np.repeat(ux[-1:], bsteps, axis=0)])
        xx = np.vstack([xx[steps:], np.repeat(xx[-1:], steps, axis=0)])
        return np.concatenate([dyn.reshape(-1), risk.reshape(-1)]), np.concatenate([ux.reshape(-1), xx.reshape(-1)])

    # -- solving -----------------------------------------------------------------------------

    def solve(self, p: np.ndarray, x0: np.ndarray, w0: np.ndarray, lam=None) -> PlanSolution:
        """One IPOPT solve from the guess ``w0`` (warm-started with multipliers ``lam = (lam_x, lam_g)``)."""
        args = dict(x0=w0, p=p, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        solver = self._cold
        if lam is not None:
            args.update(lam_x0=lam[0], lam_g0=lam[1])
            solver = self._warm
        t0 = time.perf_counter()
        sol = solver(**args)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        self.last_stats = stats
        w = np.asarray(sol["x"]).ravel()
        states, inputs = self.unpack(w, x0)
        return PlanSolution(
            states=states,
            inputs=np.clip(inputs, [0.0, 0.0, -1.0], [1.0, 1.0, 1.0]),
            status=str(stats.get("return_status", "unknown")),
            iterations=int(stats.get("iter_count", -1)),
            wall_s=wall,
            cost=float(sol["f"]),
            w=w,
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            lam_g=np.asarray(sol["lam_g"]).ravel(),
        )
