"""Communication: what one driver observes of the other vehicle, eq. (2) and SPEC section 3.

Position ``(x, y)`` and heading are observed exactly (merge frame). Longitudinal velocity and
acceleration are the mean of a short memory of true values plus scaled noise::

    v_o = mean(V_m) + alpha_v W_v
    a_o = mean(A_m) + alpha_a W_a

Decisions recorded here (the paper and SPEC are silent on them):

- **Memory length.** The memory holds ``floor(memory_s / step_s)`` samples *including the
  current one*: 12 samples for 0.25 s at 50 Hz, as SPEC section 3 says. (``round(0.25/0.02)
  + 1`` would give 13, contradicting the 12 of SPEC; SPEC wins.) The buffer starts filled
  with the initial speed and zero acceleration, so a step change of the true speed appears
  in the observation as a ramp over 12 samples.
- **Wiener process.** ``W_0 = 0``, ``W_{k+1} = W_k + sqrt(dt) xi_k``, ``xi_k ~ N(0, 1)``.
  The ``k``-th call of :meth:`Observer.observe` (``k = 0, 1, ...``) uses ``W_k``: the very
  first observation is noise-free (``W_0 = 0``, the textbook start of a Wiener process), and
  each later call first advances ``W`` by one increment. The optional ``ou`` variant uses the
  Euler-Maruyama step ``W_{k+1} = W_k - k_ou W_k dt + sqrt(dt) xi_k`` of
  ``dW = -k_ou W dt + dB`` (mean-reverting; ``k_ou = ou_reversion_per_s``). The paper says its
  noise follows [15]; [15]'s published observer adds Wiener increments to an observed speed
  that relaxes toward the true speed at 0.5/s, so its error is this process at ``k_ou`` =
  0.5/s, not a bias that grows as ``sqrt(t)``. ``scenarios/paper.toml`` uses it; the default
  stays the process as printed in eq. (2) (SPEC section 3).
- **Streams and draw order.** At construction the observer draws exactly four ``uint32``
  words from the given generator (``rng.integers(0, 2**32, size=4, dtype=uint32)``) and
  seeds a :class:`numpy.random.SeedSequence` with them; its two spawned children seed two
  private generators, stream 0 for velocity and stream 1 for acceleration. Each call after
  the first draws one ``standard_normal()`` from each stream (velocity first). So the noise
  is a deterministic function of the seed and of the order in which observers are
  *constructed*; it does not depend on how calls of different observers interleave, and
  the two quantities' streams are independent.
- The observed speed is *not* clamped: noise can make it slightly negative near a stop; the
  belief (``belief.believe``) clamps the believed speed at 0.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..params import STEP_S, CommunicationParams


@dataclass(frozen=True)
class Observation:
    """One observation of the other vehicle, merge frame, SI units.

    ``x_m``, ``y_m`` (vehicle centre) and ``heading_rad`` are exact; ``speed_mps`` and
    ``accel_mps2`` are the memory means plus noise. The true values and the noise terms
    actually added (``alpha W``) are kept for the trace.
    """

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    accel_mps2: float
    true_speed_mps: float
    true_accel_mps2: float
    noise_speed: float
    """``alpha_v W_v`` added to the memory mean of the speed, m/s."""
    noise_accel: float
    """``alpha_a W_a`` added to the memory mean of the acceleration, m/s^2."""


def memory_samples(memory_s: float, step_s: float = STEP_S) -> int:
    """Number of memory samples including the current one: ``floor(memory_s / step_s)``.

    12 for the default 0.25 s at 50 Hz (SPEC section 3). At least 1 (no memory = the
    current value only). A tiny tolerance keeps exact multiples from flooring down.
    """
    return max(1, int(math.floor(memory_s / step_s + 1e-9)))


class Observer:
    """One driver's observation channel of one other vehicle (eq. 2).

    Call :meth:`observe` exactly once per simulation step with the other vehicle's *true*
    state. See the module docstring for the memory, the noise and the draw order.
    """

    __slots__ = (
        "params",
        "step_s",
        "n_memory",
        "_speeds",
        "_accels",
        "_w_speed",
        "_w_accel",
        "_rng_speed",
        "_rng_accel",
        "_sqrt_dt",
        "_decay",
        "_started",
    )

    def __init__(
        self,
        params: CommunicationParams,
        rng: np.random.Generator,
        initial_speed_mps: float,
        step_s: float = STEP_S,
    ) -> None:
        if params.noise not in ("wiener", "ou"):
            raise ValueError(f"communication.noise: expected 'wiener' or 'ou', got {params.noise!r}")
        if step_s <= 0.0:
            raise ValueError(f"step_s: expected a positive step, got {step_s!r}")
        self.params = params
        self.step_s = float(step_s)
        self.n_memory = memory_samples(params.memory_s, step_s)
        self._speeds: deque[float] = deque([float(initial_speed_mps)] * self.n_memory, maxlen=self.n_memory)
        self._accels: deque[float] = deque([0.0] * self.n_memory, maxlen=self.n_memory)
        self._w_speed = 0.0
        self._w_accel = 0.0
        entropy = rng.integers(0, 2**32, size=4, dtype=np.uint32)
        child_speed, child_accel = np.random.SeedSequence([int(e) for e in entropy]).spawn(2)
        self._rng_speed = np.random.default_rng(child_speed)
        self._rng_accel = np.random.default_rng(child_accel)
        self._sqrt_dt = math.sqrt(self.step_s)
        # Euler-Maruyama drift factor of the OU variant; 1 for the plain Wiener process
        self._decay = 1.0 - params.ou_reversion_per_s * self.step_s if params.noise == "ou" else 1.0
        self._started = False

    @property
    def wiener_state(self) -> tuple[float, float]:
        """Current ``(W_v, W_a)`` (unscaled), i.e. the values used by the last observation."""
        return (self._w_speed, self._w_accel)

    def _advance_noise(self) -> None:
        xi_v = self._rng_speed.standard_normal()
        xi_a = self._rng_accel.standard_normal()
        self._w_speed = self._decay * self._w_speed + self._sqrt_dt * xi_v
        self._w_accel = self._decay * self._w_accel + self._sqrt_dt * xi_a

    def observe(
        self,
        x_m: float,
        y_m: float,
        heading_rad: float,
        speed_mps: float,
        accel_mps2: float,
    ) -> Observation:
        """Observe the other vehicle's true state of this step; returns the noisy observation."""
        if self._started:
            self._advance_noise()
        else:
            self._started = True  # first observation uses W_0 = 0
        v = float(speed_mps)
        a = float(accel_mps2)
        self._speeds.append(v)
        self._accels.append(a)
        n = self.n_memory
        noise_v = self.params.alpha_v * self._w_speed
        noise_a = self.params.alpha_a * self._w_accel
        return Observation(
            x_m=float(x_m),
            y_m=float(y_m),
            heading_rad=float(heading_rad),
            speed_mps=math.fsum(self._speeds) / n + noise_v,
            accel_mps2=math.fsum(self._accels) / n + noise_a,
            true_speed_mps=v,
            true_accel_mps2=a,
            noise_speed=noise_v,
            noise_accel=noise_a,
        )
