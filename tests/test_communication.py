"""Communication, eq. (2) and SPEC section 3: memory lag, Wiener noise, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cei_sumo.model.communication import Observation, Observer, memory_samples
from cei_sumo.params import STEP_S, CommunicationParams

NOISELESS = CommunicationParams(alpha_v=0.0, alpha_a=0.0)


def _run(observer: Observer, n: int, speed: float = 20.0, accel: float = 0.0) -> list[Observation]:
    return [observer.observe(1.0, 2.0 + i, math.pi / 2, speed, accel) for i in range(n)]


def test_memory_has_12_samples_at_50hz():
    assert memory_samples(0.25, 0.02) == 12
    assert Observer(CommunicationParams(), np.random.default_rng(0), 20.0).n_memory == 12
    assert memory_samples(0.0, 0.02) == 1


def test_position_and_heading_are_exact_and_truth_is_kept():
    obs = Observer(CommunicationParams(), np.random.default_rng(3), 20.0)
    _run(obs, 5)
    o = obs.observe(3.3, 171.5, 1.6, 21.0, 0.7)
    assert (o.x_m, o.y_m, o.heading_rad) == (3.3, 171.5, 1.6)
    assert (o.true_speed_mps, o.true_accel_mps2) == (21.0, 0.7)
    # observed = memory mean + the recorded noise terms
    assert o.speed_mps == pytest.approx((11 * 20.0 + 21.0) / 12 + o.noise_speed, abs=1e-12)
    assert o.accel_mps2 == pytest.approx(0.7 / 12 + o.noise_accel, abs=1e-12)


def test_buffer_starts_with_initial_speed_and_zero_accel():
    obs = Observer(NOISELESS, np.random.default_rng(0), 15.0)
    o = obs.observe(0.0, 0.0, math.pi / 2, 27.0, 1.2)
    assert o.speed_mps == pytest.approx((11 * 15.0 + 27.0) / 12, abs=1e-12)
    assert o.accel_mps2 == pytest.approx(1.2 / 12, abs=1e-12)


def test_step_change_appears_as_a_12_sample_ramp():
    obs = Observer(NOISELESS, np.random.default_rng(0), 20.0)
    before = _run(obs, 20, speed=20.0)
    assert all(o.speed_mps == pytest.approx(20.0, abs=1e-12) for o in before)
    after = _run(obs, 15, speed=26.0)
    for k, o in enumerate(after):
        expected = 20.0 + 6.0 * min(k + 1, 12) / 12
        assert o.speed_mps == pytest.approx(expected, abs=1e-12), k
    # the accel memory lags the same way
    obs = Observer(NOISELESS, np.random.default_rng(0), 20.0)
    ramp = [o.accel_mps2 for o in _run(obs, 13, accel=1.2)]
    assert ramp == pytest.approx([1.2 * min(k + 1, 12) / 12 for k in range(13)], abs=1e-12)


def test_first_observation_uses_w0_zero():
    for seed in range(5):
        o = Observer(CommunicationParams(), np.random.default_rng(seed), 20.0).observe(0, 0, 1.57, 20.0, 0.0)
        assert o.noise_speed == 0.0 and o.noise_accel == 0.0
        assert o.speed_mps == pytest.approx(20.0, abs=1e-12)


def _wiener_paths(n_seeds: int, n_steps: int, params: CommunicationParams) -> tuple[np.ndarray, np.ndarray]:
    """(n_seeds, n_steps) of W_v and W_a recovered from the recorded noise terms."""
    wv = np.empty((n_seeds, n_steps))
    wa = np.empty((n_seeds, n_steps))
    for s in range(n_seeds):
        obs = Observer(params, np.random.default_rng(s), 20.0)
        for k, o in enumerate(_run(obs, n_steps)):
            wv[s, k] = o.noise_speed / params.alpha_v
            wa[s, k] = o.noise_accel / params.alpha_a
    return wv, wa


def test_wiener_increments_have_variance_dt():
    n_seeds, n_steps = 400, 101
    wv, wa = _wiener_paths(n_seeds, n_steps, CommunicationParams())
    for w in (wv, wa):
        inc = np.diff(w, axis=1).ravel()  # 40 000 increments
        # relative standard error of a variance estimate: sqrt(2/n) = 0.7 %
        assert inc.var() == pytest.approx(STEP_S, rel=0.04)
        assert abs(inc.mean()) < 4 * math.sqrt(STEP_S / inc.size)
        # W_100 over seeds: variance 100 dt = 2 (relative s.e. sqrt(2/400) = 7 %)
        assert w[:, -1].var() == pytest.approx((n_steps - 1) * STEP_S, rel=0.3)
    # velocity and acceleration streams are independent
    r = np.corrcoef(np.diff(wv, axis=1).ravel(), np.diff(wa, axis=1).ravel())[0, 1]
    assert abs(r) < 4 / math.sqrt(wv.size)


def test_same_seed_same_stream_different_seed_different_stream():
    a = _run(Observer(CommunicationParams(), np.random.default_rng(42), 20.0), 50)
    b = _run(Observer(CommunicationParams(), np.random.default_rng(42), 20.0), 50)
    c = _run(Observer(CommunicationParams(), np.random.default_rng(43), 20.0), 50)
    assert [o.speed_mps for o in a] == [o.speed_mps for o in b]
    assert [o.accel_mps2 for o in a] == [o.accel_mps2 for o in b]
    assert [o.speed_mps for o in a] != [o.speed_mps for o in c]


def test_two_observers_from_one_generator_are_independent_of_call_interleaving():
    rng = np.random.default_rng(7)
    o1, o2 = Observer(CommunicationParams(), rng, 20.0), Observer(CommunicationParams(), rng, 20.0)
    seq1 = [o1.observe(0, 0, 1.57, 20.0, 0.0).noise_speed for _ in range(30)]  # o1 runs alone first
    seq2 = [o2.observe(0, 0, 1.57, 20.0, 0.0).noise_speed for _ in range(30)]
    rng = np.random.default_rng(7)
    p1, p2 = Observer(CommunicationParams(), rng, 20.0), Observer(CommunicationParams(), rng, 20.0)
    inter = [(p1.observe(0, 0, 1.57, 20.0, 0.0).noise_speed, p2.observe(0, 0, 1.57, 20.0, 0.0).noise_speed) for _ in range(30)]
    assert [a for a, _ in inter] == seq1 and [b for _, b in inter] == seq2
    assert seq1 != seq2
    # independent streams: increments uncorrelated over many steps
    q1 = Observer(CommunicationParams(), rng, 20.0)
    q2 = Observer(CommunicationParams(), rng, 20.0)
    w1 = np.array([q1.observe(0, 0, 1.57, 20.0, 0.0).noise_speed for _ in range(20001)])
    w2 = np.array([q2.observe(0, 0, 1.57, 20.0, 0.0).noise_speed for _ in range(20001)])
    assert abs(np.corrcoef(np.diff(w1), np.diff(w2))[0, 1]) < 4 / math.sqrt(20000)


def test_ou_variant_uses_the_same_draws_with_mean_reversion():
    k = 0.5
    wiener = CommunicationParams()
    ou = CommunicationParams(noise="ou", ou_reversion_per_s=k)
    ww, wwa = _wiener_paths(1, 200, wiener)
    wo, woa = _wiener_paths(1, 200, ou)
    assert wo[0, 0] == 0.0
    for w_w, w_o in ((ww[0], wo[0]), (wwa[0], woa[0])):
        xi_sqrt_dt = np.diff(w_w)  # sqrt(dt) xi_k of the same stream
        expected = np.empty_like(w_o)
        expected[0] = 0.0
        for i in range(1, w_o.size):
            expected[i] = expected[i - 1] - k * expected[i - 1] * STEP_S + xi_sqrt_dt[i - 1]
        assert w_o == pytest.approx(expected, abs=1e-12)


def test_rejects_unknown_noise():
    with pytest.raises(ValueError, match="noise"):
        Observer(CommunicationParams(noise="pink"), np.random.default_rng(0), 20.0)  # type: ignore[arg-type]


def test_ou_bias_stays_bounded_where_the_wiener_bias_grows():
    """The ``ou`` variant (``scenarios/paper.toml``): after 20 s the speed bias has the stationary
    spread ``alpha_v / sqrt(2 k)`` (0.3 m/s at k = 0.5/s), where the Wiener bias has spread
    ``alpha_v sqrt(t)`` (1.34 m/s)."""
    n_seeds, n_steps = 300, 1001  # 20 s at 50 Hz
    k, t = 0.5, 20.0
    ou = CommunicationParams(noise="ou", ou_reversion_per_s=k)
    wo, _ = _wiener_paths(n_seeds, n_steps, ou)
    ww, _ = _wiener_paths(n_seeds, n_steps, CommunicationParams())
    sd_ou = ou.alpha_v * wo[:, -1].std()
    sd_wiener = ou.alpha_v * ww[:, -1].std()
    stationary = ou.alpha_v / math.sqrt(2 * k) * math.sqrt(1 - math.exp(-2 * k * t))
    assert sd_ou == pytest.approx(stationary, rel=0.15)
    assert sd_wiener == pytest.approx(ou.alpha_v * math.sqrt(t), rel=0.15)
