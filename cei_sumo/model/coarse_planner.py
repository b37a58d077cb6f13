"""The fast planner (``planner.method = "coarse"``): eq. (1) over the 50 Hz plan, optimised on a 0.1 s grid.

The same driver problem as :class:`.planner.Planner` (SPEC section 6: eq. 1 under the risk
constraints of eqs. 8-10, the same parameter vector), with fewer decision variables and rows:

- grid: ``K = T / coarse_step_s`` intervals (70 at the defaults) of ``G`` 50 Hz steps (5);
  decision variables: the state at the end of each interval ``X`` (4 x K, multiple shooting),
  one net acceleration per interval ``A`` (K) and the ``K + 3`` control points ``C`` of a uniform
  cubic B-spline steering ``u_s`` with knots every ``coarse_step_s`` (in ``[-1, 1]``: the spline
  stays in the convex hull of its control points);
- between grid points the plan points are the simulator's own RK4 steps (:func:`.vehicle.rk4`)
  under the interval's acceleration and the spline's steering at each step: the plan is a 50 Hz
  plan, exactly what the vehicle executes;
- cost: eq. (1) over all ``N`` = 350 plan points and the 50 Hz third difference of the steering
  (:meth:`.planner.Planner._cost` with one block per step): the reference's cost of that plan;
- risk rows (:meth:`.planner.Planner._risk_rows`) only at the grid points. Between them the risk
  can rise above the NLP's bound (porosity); the driver's 50 Hz evaluator judges every returned
  plan (:meth:`.driver.CEIDriver.judge`), so a plan over ``rho`` there is never taken, and with
  ``planner.full_rate_fallback`` the driver re-plans on the full-rate NLP when no coarse plan is
  acceptable.
- IPOPT without its gradient-based NLP scaling (``nlp_scaling_method none``: issue 35 measured
  that on this grid the scaling decides the tactic, the merger's first plan reaching the
  reference optimum from its guess in 5 of 13 problems with it, 11 of 13 without), and the NLP's
  functions compiled (:mod:`.compiled`; evaluation is ~3/4 of an iteration on this grid).

Every solve is capped by iterations, never by wall time (determinism).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from . import compiled
from .mathns import CASADI
from .planner import _BASE_IPOPT, CONVERGED_STALL_ITER, IterationCap, Planner, PlanSolution, SymbolicTrack, net_accel_mps2, pedals
from .vehicle import rk4


def spline_basis(n_steps: int, sub: int) -> np.ndarray:
    """``(n_steps, n_steps / sub + 3)``: the steering at each 50 Hz step as a uniform cubic B-spline of
    control points with knots every ``sub`` steps (step ``j`` of interval ``k`` at ``tau = j / sub``
    weighs control points ``k .. k + 3``)."""
    K = n_steps // sub
    B = np.zeros((n_steps, K + 3))
    for k in range(K):
        for j in range(sub):
            t = j / sub
            row = k * sub + j
            B[row, k:k + 4] = [(1 - t) ** 3 / 6, (3 * t**3 - 6 * t**2 + 4) / 6, (-3 * t**3 + 3 * t**2 + 3 * t + 1) / 6,
                               t**3 / 6]
    return B


class CoarsePlanner(Planner):
    """:class:`.planner.Planner`'s problem on a coarse grid with exact 50 Hz steps (module docstring)."""

    screens = True
    """The driver screens the tactical guesses (``planner.screen_max_iter``) on this planner."""

    def _build(self) -> None:
        veh, pp = self.params.vehicle, self.params.planner
        N, dt = self.n_points, self.step_s
        G = int(round(pp.coarse_step_s / dt))
        if G < 1 or abs(G * dt - pp.coarse_step_s) > 1e-9 or N % G:
            raise ValueError(f"planner.coarse_step_s: expected a multiple of the step {dt} s that divides the "
                             f"horizon, got {pp.coarse_step_s!r}")
        K = N // G
        self.sub_steps, self.n_intervals = G, K
        self.n_blocks = K  # shift_multipliers' unit of shift: one interval
        self._basis = spline_basis(N, G)
        self._fit = np.linalg.pinv(self._basis)
        A = ca.SX.sym("A", 1, K)
        C = ca.SX.sym("C", 1, K + 3)
        X = ca.SX.sym("X", 4, K)
        x0, mu, sigma, gamma_through, gamma_merge, bound, phi_hist = self._parameter_symbols()
        self._track_sym = SymbolicTrack.make()
        steer = ca.mtimes(C, ca.DM(self._basis.T))  # (1, N): u_s at each 50 Hz step
        # all intervals at once: sub-step j of every interval from the interval's start state
        start = ca.horzcat(x0, X[:, : K - 1])
        state = tuple(start[i, :] for i in range(4))
        zero = ca.SX.zeros(1, K)
        sub = []
        for j in range(G):
            u = (A / veh.max_accel_mps2, zero, steer[0, j::G])
            state = rk4(state, u, veh, dt, CASADI)
            sub.append(ca.vertcat(*state))
        g_dyn = X - sub[-1]
        cols = []
        for k in range(K):
            cols += [sub[j][:, k] for j in range(G - 1)] + [X[:, k]]
        P = ca.horzcat(*cols)  # (4, N) plan points; grid points are the variables
        self._grid = np.arange(G - 1, N, G)  # plan-point indices of the grid points
        xg, yg, thg = X[0, :], X[1, :], X[2, :]
        idx = list(self._grid)
        g_risk, extra_p = self._risk_rows(xg, yg, thg, mu[:, idx], sigma[:, idx], gamma_through[:, idx],
                                          gamma_merge[:, idx], bound)
        phi = ca.horzcat(phi_hist.T, steer * veh.max_steer_rad)
        jerk = (phi[:, 3:] - 3 * phi[:, 2:-1] + 3 * phi[:, 1:-2] - phi[:, :-3]) / dt**3
        accel = ca.repmat(A, G, 1).reshape((1, N)) if self.params.planner.weights.accel else A
        cost = self._scaled(self._cost(P[0, :], P[2, :], P[3, :], jerk, dt, accel))

        params = (x0, mu, sigma, gamma_through, gamma_merge, bound, phi_hist)
        self._w_sym = ca.vertcat(A.T, C.T, ca.vec(X))
        self._p_sym = self._parameter_vector(params, extra_p)
        self._g_sym = ca.vertcat(ca.vec(g_dyn), ca.vec(g_risk.T))
        self.n_w = self._w_sym.numel()
        self.n_risk_rows = int(g_risk.shape[0])
        self._lbw, self._ubw = self._variable_bounds(self.params.track.lane_width_m)
        self._lbg = np.concatenate([np.zeros(4 * K), np.full(self.n_risk_rows * K, -np.inf)])
        self._ubg = np.zeros(4 * K + self.n_risk_rows * K)
        self._points_fn = ca.Function("coarse_points", [self._w_sym, x0], [P])
        nlp = {"x": self._w_sym, "p": self._p_sym, "f": cost, "g": self._g_sym}
        self._cap = IterationCap(self.n_w, self._g_sym.numel(), self._p_sym.numel())
        common = dict(_BASE_IPOPT, max_iter=max(pp.max_iter, pp.first_max_iter, pp.retry_max_iter), tol=pp.tol,
                      mu_init=pp.mu_init, mu_strategy=pp.mu_strategy, compl_inf_tol=pp.complementarity_tol,
                      nlp_scaling_method="none")
        if not pp.early_stop:
            common["acceptable_iter"] = CONVERGED_STALL_ITER
        common.update(self._ipopt_options)
        if not pp.early_stop:
            common["acceptable_tol"] = common["tol"]
        opts = {"ipopt": common, "print_time": False, "error_on_fail": False, "iteration_callback": self._cap}
        role = "merging" if self.params.is_merging else "through"
        name = f"cei_coarse_{role}_k{self.n_others}_n{N}_g{G}"
        build = dict(compiled=pp.compiled, describe=f"coarse {role}-driver ({self.n_others} other{'s' * (self.n_others > 1)})",
                     expected_s=240.0)
        warm_ipopt = dict(common, warm_start_init_point="yes", mu_init=1e-4, warm_start_bound_push=1e-6,
                          warm_start_mult_bound_push=1e-6, warm_start_slack_bound_push=1e-6)
        solvers = compiled.nlpsols(name, nlp, {"cold": opts, "warm": dict(opts, ipopt=warm_ipopt)}, **build)
        self._cold, self._warm = solvers["cold"], solvers["warm"]
        self._full: Planner | None = None

    def _extra_collision_rows(self, xp_, yp_, bound):
        """The extra slots' collision rows at the grid points; their parameters at all ``N`` points
        (the reference's parameter vector)."""
        N, idx = self.n_points, list(self._grid)
        rows, params = [], []
        for k in range(1, self.n_others):
            mu_k, sigma_k = ca.SX.sym(f"mu_{k}", 1, N), ca.SX.sym(f"sigma_{k}", 1, N)
            gt_k, gm_k = ca.SX.sym(f"g_through_{k}", 1, N), ca.SX.sym(f"g_merge_{k}", 1, N)
            rows.append(self._collision_row(xp_, yp_, mu_k[:, idx], sigma_k[:, idx], gt_k[:, idx], gm_k[:, idx]) - bound)
            params += [mu_k.T, sigma_k.T, gt_k.T, gm_k.T]
        return ca.vertcat(*rows), params

    def _variable_bounds(self, lane_width_m: float) -> tuple[np.ndarray, np.ndarray]:
        lo_state, hi_state, lo_input, hi_input = self._bounds(lane_width_m)
        K = self.n_intervals
        return (np.concatenate([np.full(K, lo_input[0]), np.full(K + 3, lo_input[1]), np.tile(lo_state, K)]),
                np.concatenate([np.full(K, hi_input[0]), np.full(K + 3, hi_input[1]), np.tile(hi_state, K)]))

    # -- packing -----------------------------------------------------------------------------

    def pack(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Decision vector from a 50 Hz plan (states ``(N+1, 4)``, pedal inputs ``(N, 3)``): each
        interval's mean net acceleration, the steering's least-squares spline and the states at the
        grid points."""
        G, K = self.sub_steps, self.n_intervals
        a = net_accel_mps2(inputs, self.params.vehicle).reshape(K, G).mean(axis=1)
        c = np.clip(self._fit @ inputs[:, 2], -1.0, 1.0)
        return np.concatenate([a, c, states[self._grid + 1].reshape(-1)])

    def unpack(self, w: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K, G = self.n_intervals, self.sub_steps
        a = np.repeat(w[:K], G)
        steer = self._basis @ w[K:2 * K + 3]
        points = np.asarray(self._points_fn(w, x0)).T
        return np.vstack([x0, points]), pedals(a, steer, self.params.vehicle)

    def shift_multipliers(self, solution: PlanSolution, steps: int = 1):
        """A solution's multipliers moved ``steps // sub_steps`` intervals earlier (``None`` for a
        solution of another layout, e.g. the full-rate fallback's)."""
        K, nr = self.n_intervals, self.n_risk_rows
        if solution.w.size != self.n_w or not 0 <= steps < self.n_points:
            return None
        b = steps // self.sub_steps

        def shift(m):
            return np.vstack([m[b:], np.repeat(m[-1:], b, axis=0)]) if b else m

        lx, lg = solution.lam_x, solution.lam_g
        a, c, x = lx[:K].reshape(K, 1), lx[K:2 * K + 3].reshape(K + 3, 1), lx[2 * K + 3:].reshape(K, 4)
        dyn, risk = lg[:4 * K].reshape(K, 4), lg[4 * K:].reshape(nr, K).T
        return (np.concatenate([shift(a).ravel(), shift(c).ravel(), shift(x).ravel()]),
                np.concatenate([shift(dyn).ravel(), shift(risk).T.ravel()]))

    def full_rate(self) -> Planner:
        """The full-rate planner of the same driver (``planner.full_rate_fallback``), built on first use."""
        if self._full is None:
            from dataclasses import replace

            params = replace(self.params, planner=replace(self.params.planner, method="full"))
            self._full = Planner.shared(params, self.step_s, self.n_others)
        return self._full

    def solve(self, p, x0, w0, lam=None, max_iter=None, slack=None) -> PlanSolution:
        if lam is not None and (len(lam[0]) != self.n_w or len(lam[1]) != self._lbg.size):
            lam = None
        return super().solve(p, x0, w0, lam, max_iter, slack)

