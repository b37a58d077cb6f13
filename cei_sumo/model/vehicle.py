"""Kinematic bicycle model and pure-pursuit steering (SPEC section 2).

Merge frame: ``x`` lateral, ``y`` longitudinal, heading ``theta`` counter-clockwise from
``+x`` (``pi/2`` = along the road). The reference point is the vehicle centre with
``l_r = l_f = wheelbase / 2``. State ``(x, y, theta, v)``; inputs, each normalised and held
over one step: ``u_a in [0, 1]`` (``a = a_max u_a``), ``u_d in [0, 1]`` (``a = -d_max u_d``),
``u_s in [-1, 1]`` (``phi = u_s phi_max``).

The same RK4 function integrates the simulated vehicles (numpy) and the planner's
prediction (CasADi): it is written once against an array namespace (:mod:`.mathns`).
"""

from __future__ import annotations

import numpy as np

from ..params import STEP_S, PurePursuitParams, VehicleParams
from .mathns import NUMPY

STATE_FIELDS = ("x", "y", "heading", "speed")
INPUT_FIELDS = ("u_accel", "u_brake", "u_steer")


def derivatives(state, inputs, vehicle: VehicleParams, xp=NUMPY):
    """Time derivative of ``state = (x, y, theta, v)`` under ``inputs = (u_a, u_d, u_s)``.

    ``v' = a_max u_a - d_max u_d``; slip ``beta = atan(tan(phi) l_r / (l_f + l_r))``;
    ``x' = v cos(theta + beta)``, ``y' = v sin(theta + beta)``, ``theta' = v sin(beta) / l_r``.
    Works element-wise on numpy arrays or CasADi symbols; returns a tuple of four.
    """
    _, _, theta, v = state
    u_a, u_d, u_s = inputs
    phi = u_s * vehicle.max_steer_rad
    beta = xp.atan(xp.tan(phi) * vehicle.l_r_m / (vehicle.l_f_m + vehicle.l_r_m))
    return (
        v * xp.cos(theta + beta),
        v * xp.sin(theta + beta),
        v * xp.sin(beta) / vehicle.l_r_m,
        vehicle.max_accel_mps2 * u_a - vehicle.max_decel_mps2 * u_d,
    )


def rk4(state, inputs, vehicle: VehicleParams, dt_s: float = STEP_S, xp=NUMPY):
    """One classical fourth-order Runge-Kutta step of :func:`derivatives`, inputs held.

    No clamping: the planner enforces ``v >= 0`` as a constraint; :func:`step` clamps.
    """

    def shifted(k, factor):
        return tuple(s + factor * d for s, d in zip(state, k))

    k1 = derivatives(state, inputs, vehicle, xp)
    k2 = derivatives(shifted(k1, dt_s / 2), inputs, vehicle, xp)
    k3 = derivatives(shifted(k2, dt_s / 2), inputs, vehicle, xp)
    k4 = derivatives(shifted(k3, dt_s), inputs, vehicle, xp)
    return tuple(
        s + dt_s / 6.0 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)
    )


def clipped_step(state, inputs, vehicle: VehicleParams, dt_s: float = STEP_S, xp=NUMPY):
    """What the simulator does in one step, on tuples (numpy arrays or CasADi symbols).

    Inputs are clipped to their ranges, braking is limited to the deceleration that stops
    the vehicle at the end of the step, the state is advanced by :func:`rk4` and the speed
    is clamped at 0 after the step (a vehicle braking to a stop stays stopped; it never
    reverses).
    """
    u_a, u_d, u_s = inputs
    u_a = xp.fmin(xp.fmax(u_a, 0.0), 1.0)
    u_d = xp.fmin(xp.fmax(u_d, 0.0), 1.0)
    # Never reverse, not even inside the step: braking is limited to what stops the vehicle
    # exactly at the end of the step (clamping v afterwards alone lets RK4 integrate a
    # negative speed into the position: a stopped vehicle kept braking crept backwards).
    u_d = xp.fmin(u_d, xp.fmax(vehicle.max_accel_mps2 * u_a + state[3] / dt_s, 0.0) / vehicle.max_decel_mps2)
    u = (u_a, u_d, xp.fmin(xp.fmax(u_s, -1.0), 1.0))
    x, y, th, v = rk4(state, u, vehicle, dt_s, xp)
    return (x, y, th, xp.fmax(v, 0.0))


def step(state: np.ndarray, inputs: np.ndarray, vehicle: VehicleParams, dt_s: float = STEP_S) -> np.ndarray:
    """Advance numpy states ``(..., 4)`` by one step under inputs ``(..., 3)``: :func:`clipped_step`."""
    s = np.asarray(state, dtype=float)
    u = np.asarray(inputs, dtype=float)
    new = clipped_step(tuple(np.moveaxis(s, -1, 0)), tuple(np.moveaxis(u, -1, 0)), vehicle, dt_s)
    return np.stack(new, axis=-1)


def pure_pursuit_steer(
    state,
    target_x_m,
    vehicle: VehicleParams,
    pursuit: PurePursuitParams,
    xp=NUMPY,
):
    """Normalised steering ``u_s`` that pursues the lateral line ``x = target_x_m``.

    Rear-axle reference; look-ahead point on the target line at distance
    ``L_d = max(L_min, t_la v)`` from the rear axle (straight sideways if the line is
    farther than ``L_d``); ``phi = atan(2 wheelbase sin(alpha) / L_d)`` clipped to the
    steering limit. Element-wise over arrays (numpy) or symbols (CasADi).
    """
    x, y, theta, v = state
    x_rear = x - vehicle.l_r_m * xp.cos(theta)
    lookahead = xp.fmax(pursuit.min_lookahead_m, pursuit.lookahead_time_s * v)
    dx = target_x_m - x_rear
    ahead = xp.sqrt(xp.fmax(lookahead**2 - dx**2, 0.0))
    alpha = xp.atan2(ahead, dx) - theta
    phi = xp.atan(2.0 * vehicle.wheelbase_m * xp.sin(alpha) / lookahead)
    u_s = phi / vehicle.max_steer_rad
    return xp.fmin(xp.fmax(u_s, -1.0), 1.0)


def rollout(
    state0: np.ndarray,
    n_steps: int,
    u_accel: np.ndarray | float,
    u_brake: np.ndarray | float,
    target_x_m: np.ndarray | float,
    vehicle: VehicleParams,
    pursuit: PurePursuitParams,
    dt_s: float = STEP_S,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll out constant longitudinal inputs with pure-pursuit steering, vectorised.

    ``state0`` is ``(4,)`` or ``(K, 4)`` for ``K`` candidates; ``u_accel``, ``u_brake`` and
    ``target_x_m`` broadcast to ``(K,)``. Returns ``states (K, n_steps + 1, 4)`` (the first is
    ``state0``) and ``inputs (K, n_steps, 3)``. Used for "continue the plan", the emergency
    candidates and the planner's initial guesses (one implementation, shared).
    """
    s = np.atleast_2d(np.asarray(state0, dtype=float))
    k = s.shape[0]
    ua = np.broadcast_to(np.asarray(u_accel, dtype=float), (k,))
    ud = np.broadcast_to(np.asarray(u_brake, dtype=float), (k,))
    tx = np.broadcast_to(np.asarray(target_x_m, dtype=float), (k,))
    states = np.empty((k, n_steps + 1, 4))
    inputs = np.empty((k, n_steps, 3))
    states[:, 0] = s
    for i in range(n_steps):
        cur = states[:, i]
        u = pursuit_inputs(tuple(cur.T), ua, ud, tx, vehicle, pursuit)
        inputs[:, i] = np.stack(u, axis=-1)
        states[:, i + 1] = np.stack(clipped_step(tuple(cur.T), u, vehicle, dt_s), axis=-1)
    return states, inputs


def pursuit_inputs(state, u_accel, u_brake, target_x_m, vehicle: VehicleParams, pursuit: PurePursuitParams,
                   xp=NUMPY):
    """Inputs of a pure-pursuit roll-out step: constant ``u_a``, ``u_d`` (no braking once
    stopped: no reversing, SPEC section 2) and pursuit steering toward ``target_x_m``."""
    u_s = pure_pursuit_steer(state, target_x_m, vehicle, pursuit, xp)
    stopped = state[3] <= 0.0
    u_d = u_brake * (1.0 - stopped) if xp is NUMPY else xp_if_else(stopped, 0.0, u_brake)
    return (u_accel + 0.0 * u_s, u_d + 0.0 * u_s, u_s)


def xp_if_else(cond, a, b):
    import casadi as ca

    return ca.if_else(cond, a, b)


class CasadiRollouts:
    """Compiled roll-outs of the same step (:func:`clipped_step`, :func:`pursuit_inputs`).

    The planner needs hundreds of steps rolled out many times per replan (initial guesses,
    emergency candidates, re-checking a solution as it will be executed); a Python loop
    costs ~10 ms, a CasADi ``mapaccum`` ~0.1 ms. Same formulas, evaluated in C.
    """

    def __init__(self, vehicle: VehicleParams, pursuit: PurePursuitParams, n_steps: int, dt_s: float = STEP_S):
        import casadi as ca

        from .mathns import CASADI

        self.n_steps = n_steps
        s = ca.SX.sym("s", 4)
        u = ca.SX.sym("u", 3)
        nxt = ca.vertcat(*clipped_step(tuple(s[i] for i in range(4)), tuple(u[i] for i in range(3)), vehicle, dt_s, CASADI))
        one = ca.Function("open_loop_step", [s, u], [nxt])
        self._open_loop = one.mapaccum("open_loop", n_steps)
        cmd = ca.SX.sym("cmd", 3)  # u_a, u_d, target x
        ui = pursuit_inputs(tuple(s[i] for i in range(4)), cmd[0], cmd[1], cmd[2], vehicle, pursuit, CASADI)
        ui_v = ca.vertcat(*ui)
        nxt_p = ca.vertcat(*clipped_step(tuple(s[i] for i in range(4)), ui, vehicle, dt_s, CASADI))
        pstep = ca.Function("pursuit_step", [s, cmd], [nxt_p, ui_v])
        self._pursuit = pstep.mapaccum("pursuit", n_steps, [0], [0])

    def open_loop(self, state0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """States ``(n+1, 4)`` (first = ``state0``) of inputs ``(n, 3)`` applied open loop."""
        out = np.asarray(self._open_loop(state0, inputs.T)).T
        return np.vstack([state0, out])

    def pursuit(self, state0: np.ndarray, u_accel, u_brake, target_x_m):
        """States ``(n+1, 4)`` and inputs ``(n, 3)`` of a pure-pursuit roll-out.

        ``u_accel``, ``u_brake`` and ``target_x_m`` are scalars (held) or per-step sequences
        of length ``n`` (a manoeuvre: e.g. brake in the merge lane, then accelerate and merge).
        """
        cmd = np.vstack([np.broadcast_to(np.asarray(c, dtype=float), (self.n_steps,))
                         for c in (u_accel, u_brake, target_x_m)])
        states, inputs = self._pursuit(state0, cmd)
        return np.vstack([state0, np.asarray(states).T]), np.asarray(inputs).T
