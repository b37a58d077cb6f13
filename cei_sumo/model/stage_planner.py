"""The planner's NLP in stage form, solved by fatrop (``planner.solver = "fatrop"``).

The same problem as :class:`.planner.Planner` (eq. 1 under the risk constraints of eqs. 8-10,
SPEC section 6): the same cost terms, risk formulas, RK4 dynamics, bounds and parameter
vector. Only the layout differs, so that fatrop's Riccati-based interior-point method can
exploit the optimal-control structure:

- stage ``k = 0..N``: state ``z_k = (x, y, theta, v, s_{k-1}, s_{k-2}, s_{k-3})``, the
  vehicle state of plan point ``k`` and the three previous normalised steering inputs (the
  steering history that eq. 1's jerk term needs becomes part of the state, so that every cost
  and constraint term depends on one stage only); input ``u_k = (a_k, s_k)`` for ``k < N``;
- decision vector ``[z_0, u_0, z_1, u_1, ..., z_N]``; ``z_0`` is fixed by its bounds to the
  initial state and the executed steering history;
- per stage: the dynamics row ``z_{k+1} - F(z_k, u_k)``, then the risk rows of plan point
  ``k`` (none at ``k = 0``).

One input per 50 Hz step only (``planner.block_s`` = the step). fatrop in CasADi 3.8.2 takes no
multipliers (no dual warm start): every solve starts from the primal guess alone, and the
continued plan's multipliers are ignored. Each iteration cap gets its own solver (fatrop's
``max_iter`` is fixed when a solver is created), built on first use.
"""

from __future__ import annotations

import time
from dataclasses import replace

import casadi as ca
import numpy as np

from ..params import IPOPT_NLP, SOLVER_DEFAULTS
from .mathns import CASADI
from .planner import ACCEPTED_STATUSES, Planner, PlanSolution, SymbolicTrack, net_accel_mps2, pedals
from .vehicle import rk4

FATROP_FLAGS = {0: "Solve_Succeeded", 1: "Maximum_Iterations_Exceeded", 2: "Search_Direction_Becomes_Too_Small",
                3: "Stopped_At_Acceptable_Point", 4: "Infeasible_Problem_Detected", 5: "Feasible_Point_Found",
                6: "Diverging_Iterates", 7: "Error_In_Step_Computation", 8: "Invalid_Option", 9: "Internal_Error"}
"""fatrop's return flags (``stats["fatrop"]["return_flag"]``, in the order of its ``IpSolverReturnFlag``;
checked on CasADi 3.8.2's fatrop: 1 at the iteration cap, 4 on local infeasibility) under IPOPT's
status names, which the driver reads. Only ``Solve_Succeeded`` (converged to ``planner.tol``) counts as converged: fatrop's stop at an
"acceptable" point is not one of IPOPT's accepted statuses."""

FATROP_PLANNER = dict(solver="fatrop", **SOLVER_DEFAULTS["fatrop"])
"""``planner`` overrides that select fatrop with its caps and tolerance (the benchmarks' ``--solver
fatrop``; the caps and tolerance are also what ``solver = "fatrop"`` alone gives)."""

N_STATE = 7
"""Stage state: vehicle state (4) and the last three normalised steering inputs."""
N_CONTROL = 2
"""Stage input: net acceleration (m/s^2) and normalised steering ``u_s``."""


class StagePlanner(Planner):
    """:class:`.planner.Planner`'s NLP in stage form, solved by fatrop (module docstring)."""

    def _build(self) -> None:
        if self.block_steps != 1:
            raise ValueError(f"planner.block_s: the fatrop solver takes one input per step "
                             f"({self.step_s} s), got {self.params.planner.block_s!r}")
        if self.params.planner.early_stop:
            raise ValueError("planner.early_stop: fatrop has no early stop (its acceptable point is not a "
                             "converged plan), got True")
        veh = self.params.vehicle
        N, dt = self.n_points, self.step_s
        Z = ca.SX.sym("Z", N_STATE, N + 1)
        U = ca.SX.sym("U", N_CONTROL, N)
        params = self._parameter_symbols()
        self._track_sym = SymbolicTrack.make()

        start = Z[:, :N]
        nxt = rk4(tuple(start[i, :] for i in range(4)),
                  (U[0, :] / veh.max_accel_mps2, ca.SX.zeros(1, N), U[1, :]), veh, dt, CASADI)
        g_dyn = Z[:, 1:] - ca.vertcat(*nxt, U[1, :], start[4, :], start[5, :])
        pts = Z[:, 1:]  # plan points 1..N
        xp_, yp_, th_, v = pts[0, :], pts[1, :], pts[2, :], pts[3, :]
        g_risk, extra_p = self._risk_rows(xp_, yp_, th_, *params[1:6])
        jerk = veh.max_steer_rad * (U[1, :] - 3 * start[4, :] + 3 * start[5, :] - start[6, :]) / dt**3
        cost = self._scaled(self._cost(xp_, th_, v, jerk, dt, U[0, :]))  # eq. (1), the IPOPT planner's definition

        nr = int(g_risk.shape[0])
        self.n_risk_rows = nr
        w_parts, g_parts, lbg, equality = [], [], [], []
        for k in range(N + 1):
            w_parts.append(Z[:, k])
            if k < N:
                w_parts.append(U[:, k])
                g_parts.append(g_dyn[:, k])
                lbg += [0.0] * N_STATE
                equality += [True] * N_STATE
            if k > 0:
                g_parts.append(g_risk[:, k - 1])
                lbg += [-np.inf] * nr
                equality += [False] * nr
        self._w_sym = ca.vertcat(*w_parts)
        self._p_sym = self._parameter_vector(params, extra_p)
        self._g_sym = ca.vertcat(*g_parts)
        self.n_w = self._w_sym.numel()
        self._lbw, self._ubw = self._variable_bounds(self.params.track.lane_width_m)
        self._lbg, self._ubg = np.array(lbg), np.zeros(len(lbg))
        self._equality = equality
        self._nlp = {"x": self._w_sym, "p": self._p_sym, "f": cost, "g": self._g_sym}
        self._solvers: dict[int, ca.Function] = {}
        self._fallback: Planner | None = None
        stride = N_STATE + N_CONTROL
        self._z_idx = np.array([k * stride + np.arange(N_STATE) for k in range(N + 1)])
        self._u_idx = np.array([k * stride + N_STATE + np.arange(N_CONTROL) for k in range(N)])
        self._solver_for(self.params.planner.max_iter)  # build once now, as the IPOPT planner does

    def _variable_bounds(self, lane_width_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``(lbw, ubw)`` of the stage-form decision vector for a lane width (:meth:`_bounds`)."""
        lo_state, hi_state, lo_u, hi_u = self._bounds(lane_width_m)
        lo_z, hi_z = lo_state + [-1.0] * 3, hi_state + [1.0] * 3  # the steering history in [-1, 1]
        lbw, ubw = [], []
        for k in range(self.n_points + 1):
            lbw += lo_z
            ubw += hi_z
            if k < self.n_points:
                lbw += lo_u
                ubw += hi_u
        return np.array(lbw), np.array(ubw)

    def _solver_for(self, cap: int) -> ca.Function:
        solver = self._solvers.get(cap)
        if solver is None:
            pp = self.params.planner
            fatrop = {"print_level": 0, "tol": pp.tol, "max_iter": int(cap), "mu_init": pp.mu_init}
            fatrop.update(self._ipopt_options)
            opts = {"structure_detection": "auto", "equality": self._equality, "print_time": False,
                    "error_on_fail": False, "fatrop": fatrop}
            solver = self._solvers[cap] = ca.nlpsol(f"fatrop_{cap}", "fatrop", self._nlp, opts)
        return solver

    # -- packing -----------------------------------------------------------------------------

    def _steer_history(self, p: np.ndarray) -> np.ndarray:
        """The executed steering ``(s_{-1}, s_{-2}, s_{-3})`` (normalised) from a parameter vector."""
        N = self.n_points
        phi = p[4 + 4 * N + 1: 4 + 4 * N + 4]  # oldest first, rad
        return phi[::-1] / self.params.vehicle.max_steer_rad

    def pack(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Decision vector from plan states ``(N+1, 4)`` and per-step pedal inputs ``(N, 3)``.

        The steering history of the first three stages is filled in by :meth:`solve` (from
        the parameter vector); here it is the plan's own inputs, zero before the plan."""
        N = self.n_points
        s = np.r_[np.zeros(3), inputs[:, 2]]
        w = np.empty(self.n_w)
        hist = np.column_stack([s[2:N + 3], s[1:N + 2], s[0:N + 1]])  # (s_{k-1}, s_{k-2}, s_{k-3})
        w[self._z_idx] = np.column_stack([states, hist])
        w[self._u_idx] = np.column_stack([net_accel_mps2(inputs, self.params.vehicle), inputs[:, 2]])
        return w

    def unpack(self, w: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = w[self._z_idx]
        u = w[self._u_idx]
        states = z[:, :4].copy()
        states[0] = x0
        return states, pedals(u[:, 0], u[:, 1], self.params.vehicle)

    def shift_multipliers(self, solution: PlanSolution, steps: int = 1):
        """``None``: fatrop takes no multipliers (module docstring)."""
        return None

    # -- solving -----------------------------------------------------------------------------

    def solve(self, p: np.ndarray, x0: np.ndarray, w0: np.ndarray, lam=None, max_iter: int | None = None,
              slack=None) -> PlanSolution:
        """One fatrop solve from the primal guess ``w0`` (``lam`` is ignored), capped at
        ``max_iter`` iterations (default ``planner.max_iter``). Raised thresholds (``slack``, a
        waiting merger's impatience in traffic) are the IPOPT planners' only."""
        if slack is not None and any(slack):
            raise NotImplementedError("planner.solver = 'fatrop' does not take per-part risk slack "
                                      "(the traffic behaviours' impatience): use solver = 'ipopt'")
        hist = self._steer_history(p)
        w0 = np.array(w0, dtype=float)
        lbw, ubw = (b.copy() for b in self.bounds_of(p))
        first = np.r_[x0, hist]
        lbw[self._z_idx[0]] = ubw[self._z_idx[0]] = w0[self._z_idx[0]] = first
        # the history entries of stages 1 and 2 that reach back before the plan
        w0[self._z_idx[1][5:7]] = hist[0:2]
        w0[self._z_idx[2][6]] = hist[0]
        cap = max_iter if max_iter is not None else self.params.planner.max_iter
        solver = self._solver_for(cap)
        t0 = time.perf_counter()
        sol = solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=self._lbg, ubg=self._ubg)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        flag = stats.get("fatrop", {}).get("return_flag", -1)
        status = "Solve_Succeeded" if stats.get("success") else FATROP_FLAGS.get(flag, f"fatrop_flag_{flag}")
        solution = self._solution(sol, stats, x0, wall, status)
        if status != "Solve_Succeeded" and self.params.planner.fallback_solver == "ipopt":
            return self._ipopt_after(solution, p, x0, w0, cap)
        return solution

    def fallback(self) -> Planner:
        """The IPOPT planner of ``planner.fallback_solver`` (built on first use, shared)."""
        if self._fallback is None:
            pp = self.params.planner
            params = replace(self.params, planner=replace(pp, **IPOPT_NLP))
            self._fallback = Planner.shared(params, self.step_s, self.n_others)
        return self._fallback

    def _ipopt_after(self, failed: PlanSolution, p, x0, w0, cap: int) -> PlanSolution:
        """``planner.fallback_solver``: the same guess re-solved by IPOPT; its solve if it converged
        (its ``w`` in IPOPT's layout), else fatrop's; wall time, iterations and evaluation time of both."""
        ipopt = self.fallback()
        states, inputs = self.unpack(w0, x0)  # the guess as a plan (unpack ignores the steering history)
        second = ipopt.solve(p, x0, ipopt.pack(states, inputs), None, max_iter=cap)
        out = second if second.status in ACCEPTED_STATUSES else failed
        return replace(out, wall_s=failed.wall_s + second.wall_s, iterations=failed.iterations + second.iterations,
                       eval_wall_s=failed.eval_wall_s + second.eval_wall_s)
