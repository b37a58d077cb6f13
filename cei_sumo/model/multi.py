"""A CEI driver that perceives several other vehicles (up to ``K``), for traffic.

The paper's model has one other vehicle. In traffic a merging driver has a through-lane
leader and follower and maybe a slower vehicle ahead in its own lane. The extension keeps
every part of the model per other vehicle and combines them only where the model combines
plan points:

- **communication** (eq. 2): one :class:`~.communication.Observer` per other vehicle, created
  when the vehicle is first perceived (its memory filled with its speed then), with its own
  noise streams spawned from the driver's generator in the order the vehicles are first seen;
- **belief** (eqs. 3-7): one belief per other vehicle; the role that rules 2 and 4 of SPEC
  section 4 need ("is the observed vehicle the merging one?") is given by the caller per
  vehicle (the plugin: it has been seen in the merge lane);
- **risk** (eq. 8): the collision risk of a plan point is the **maximum over the other
  vehicles** (as it is the max over plan points and lanes); boundary and lane-crossing risk
  do not depend on others;
- **planning**: one NLP with ``K`` fixed slots (:class:`~.planner.Planner` with
  ``n_others = K``), built once; each perceived vehicle keeps its slot while it is perceived
  (so warm-start multipliers stay with it), free slots get ``gamma = 0``. With more than ``K``
  candidates the caller chooses which ``K`` (the plugin: the nearest ones by role). The
  tactical initial guesses (ahead / behind / follow) are built against the *primary* other:
  the one whose collision risk on the current plan is highest (before any plan: the nearest).

With one other vehicle and ``K = 1`` this is exactly :class:`~.driver.CEIDriver`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..params import STEP_S, DriverParams
from .belief import Belief, believe
from .communication import Observer
from .driver import CEIDriver
from .planner import Planner
from .planners import shared_planner
from .risk import collision_per_point, lane_crossing_risk, road_boundary_risk

DEFAULT_MAX_OTHERS = 3
"""``K``: through-lane leader, through-lane follower, one vehicle in the merge lane."""


@dataclass(frozen=True)
class OtherVehicle:
    """One perceived vehicle, merge frame: centre ``(x, y)`` m, heading rad, speed m/s."""

    key: str
    state: np.ndarray
    """``(x, y, heading, speed)``."""
    accel_mps2: float
    is_merging: bool
    """Whether it is a merging vehicle (belief rules 2 and 4)."""


@dataclass(frozen=True)
class SlotBelief:
    """Beliefs about ``K`` slots at the plan points' times; inactive slots have ``gamma = 0``."""

    t_s: np.ndarray
    mu_m: np.ndarray
    """``(K, N)``."""
    sigma_m: np.ndarray
    """``(K, N)``."""
    gamma: np.ndarray
    """``(K, N, 2)`` lane weights (through lane, merge lane)."""
    keys: tuple
    """Vehicle key per slot (``None`` = inactive)."""

    def slot(self, k: int) -> Belief:
        return Belief(t_s=self.t_s, mu_m=self.mu_m[k], sigma_m=self.sigma_m[k], gamma=self.gamma[k],
                      lane_centres_m=(0.0, 0.0))


class MultiCEIDriver(CEIDriver):
    """A CEI driver perceiving up to ``max_others`` other vehicles; see the module docstring.

    Call :meth:`step_others` once per step (instead of :meth:`CEIDriver.step`).
    """

    def __init__(self, params: DriverParams, rng: np.random.Generator, step_s: float = STEP_S,
                 max_others: int = DEFAULT_MAX_OTHERS, planner: Planner | None = None):
        planner = planner if planner is not None else shared_planner(params, step_s, n_others=max_others)
        if planner.n_others != max_others:
            raise ValueError(f"planner: expected {max_others} other-vehicle slots, got {planner.n_others}")
        self._rng = rng
        super().__init__(params, np.random.default_rng(0), 0.0, step_s, planner)
        self.observer = None  # one observer per other vehicle instead
        self.max_others = max_others
        self.observers: dict[str, Observer] = {}
        self.slots: list[str | None] = [None] * max_others
        self.last_belief: SlotBelief | None = None

    # -- beliefs -----------------------------------------------------------------------------

    def _assign_slots(self, keys: Sequence[str]) -> None:
        keep = set(keys)
        self.slots = [k if k in keep else None for k in self.slots]
        for key in keys:
            if key not in self.slots:
                self.slots[self.slots.index(None)] = key

    def _believe(self, others: Sequence[OtherVehicle]) -> SlotBelief:
        p = self.params
        K, N = self.max_others, self.n_points
        if len(others) > K:
            raise ValueError(f"others: expected at most {K} vehicles, got {len(others)}")
        by_key = {o.key: o for o in others}
        for key in list(self.observers):
            if key not in by_key:
                del self.observers[key]  # out of sight: a new observation memory if it returns
        self._assign_slots([o.key for o in others])
        sigma0 = 0.5 * p.belief.comfortable_accel_mps2 * self.t_s**2
        mu = np.full((K, N), -1.0e4)
        sigma = np.tile(sigma0, (K, 1))
        gamma = np.zeros((K, N, 2))
        obs_row = {}
        for k, key in enumerate(self.slots):
            if key is None:
                continue
            o = by_key[key]
            observer = self.observers.get(key)
            if observer is None:
                observer = self.observers[key] = Observer(p.communication, self._rng, float(o.state[3]), self.step_s)
            s = o.state
            obs = observer.observe(float(s[0]), float(s[1]), float(s[2]), float(s[3]), float(o.accel_mps2))
            b = believe(obs, self.t_s, o.is_merging, p.belief, p.track, p.desired_speed_mps)
            mu[k], sigma[k], gamma[k] = b.mu_m, b.sigma_m, b.gamma
            obs_row[k] = obs
        belief = SlotBelief(t_s=self.t_s, mu_m=mu, sigma_m=sigma, gamma=gamma, keys=tuple(self.slots))
        self._obs_row = obs_row
        return belief

    # -- evaluation: max over others ---------------------------------------------------------

    def collision_per_point(self, states: np.ndarray, belief: SlotBelief) -> np.ndarray:
        """``(K, N)`` collision risk (eq. 8, max over lanes) of plan points per slot."""
        return collision_per_point(states[:, 0], states[:, 1], belief.mu_m, belief.sigma_m, belief.gamma,
                                   self.params.vehicle, self.params.track)

    def evaluate(self, states: np.ndarray, belief) -> tuple[float, float, float]:
        """Perceived risk ``(R_col, R_bound, R_cross)``; ``R_col`` is the max over the others too."""
        if isinstance(belief, Belief):
            return super().evaluate(states, belief)
        track = self.params.track
        col = self.collision_per_point(states, belief)
        bound = road_boundary_risk(states[:, 0], states[:, 1], track)
        cross = lane_crossing_risk(states[:, 0], states[:, 2], track)
        return float(col.max()), float(bound.max()), float(cross.max())

    def _primary_slot(self, own: np.ndarray, belief: SlotBelief) -> int | None:
        active = [k for k, key in enumerate(belief.keys) if key is not None]
        if not active:
            return None
        if self.plan_states is not None:
            col = self.collision_per_point(self.plan_states[1:], belief).max(axis=1)
            best = max(active, key=lambda k: col[k])
            if col[best] > 1e-6:
                return best
        return min(active, key=lambda k: abs(belief.mu_m[k, 0] - own[1]))

    def _tactical_guesses(self, own: np.ndarray, belief):
        if isinstance(belief, Belief):
            yield from super()._tactical_guesses(own, belief)
            return
        k = self._primary_slot(own, belief)
        if k is None:
            far = Belief(belief.t_s, belief.mu_m[0], belief.sigma_m[0], belief.gamma[0], (0.0, 0.0))
            yield from super()._tactical_guesses(own, far)
            return
        yield from super()._tactical_guesses(own, belief.slot(k))

    # -- the loop ----------------------------------------------------------------------------

    def step_others(self, own: np.ndarray, others: Sequence[OtherVehicle]) -> np.ndarray:
        """One satisficing step against up to ``K`` others; returns ``(u_a, u_d, u_s)``."""
        own = np.asarray(own, dtype=float)
        belief = self._believe(others)
        self.last_belief = belief
        self._row = {"n_others": sum(k is not None for k in belief.keys), "replanned": False, "emergency": False,
                     "solver_status": "", "solver_iterations": 0, "solver_solves": 0, "solver_wall_s": 0.0,
                     "solver_eval_wall_s": 0.0, "plan_guess": ""}
        return self._satisfice(own, belief)

    def perceived_risk(self) -> float:
        """``max(R_col, R_bound, R_cross)`` of the plan executed in the last step."""
        r = self._row
        return max(r.get("risk_collision", np.inf), r.get("risk_boundary", np.inf), r.get("risk_crossing", np.inf))
