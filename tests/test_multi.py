"""The multi-other CEI driver (cei_sumo/model/multi.py): the one-other case is the paper's driver
exactly, and the perceived collision risk is the max over the others."""

from __future__ import annotations

import math

import numpy as np

from cei_sumo.model.belief import believe
from cei_sumo.model.communication import Observation
from cei_sumo.model.driver import CEIDriver
from cei_sumo.model.multi import MultiCEIDriver, OtherVehicle, SlotBelief
from cei_sumo.model.vehicle import step as vehicle_step
from cei_sumo.params import DriverParams

P = DriverParams(rho=0.625, is_merging=True)


def test_one_other_with_one_slot_is_the_paper_driver_bit_for_bit():
    a = CEIDriver(P, np.random.default_rng(3), 27.8)
    b = MultiCEIDriver(P, np.random.default_rng(3), max_others=1)
    own_a = own_b = np.array([3.5, 170.0, math.pi / 2, 19.5])
    other = np.array([0.0, 135.6, math.pi / 2, 27.8])
    for _ in range(60):
        ua = a.step(own_a, other, 0.0)
        ub = b.step_others(own_b, [OtherVehicle("t", other, 0.0, False)])
        assert np.array_equal(ua, ub)
        own_a, own_b = vehicle_step(own_a, ua, P.vehicle), vehicle_step(own_b, ub, P.vehicle)
        other = vehicle_step(other, np.zeros(3), P.vehicle)
    assert a.replans == b.replans


def _obs(x, y, v):
    return Observation(x, y, math.pi / 2, v, 0.0, v, 0.0, 0.0, 0.0)


def test_collision_risk_is_the_max_over_the_others():
    d = MultiCEIDriver(P, np.random.default_rng(0), max_others=1)
    t = d.t_s
    beliefs = [believe(_obs(0.0, 150.0, 27.8), t, False, P.belief, P.track, 27.8),
               believe(_obs(0.0, 200.0, 20.0), t, False, P.belief, P.track, 27.8)]
    slots = SlotBelief(t_s=t, mu_m=np.stack([b.mu_m for b in beliefs]), sigma_m=np.stack([b.sigma_m for b in beliefs]),
                       gamma=np.stack([b.gamma for b in beliefs]), keys=("f", "l"))
    plan = np.column_stack([np.full(t.size, 0.0), 170.0 + 24.0 * t, np.full(t.size, math.pi / 2), np.full(t.size, 24.0)])
    single = [CEIDriver.evaluate(d, plan, b) for b in beliefs]
    multi = d.evaluate(plan, slots)
    assert multi[0] == max(s[0] for s in single) and multi[0] > 0.1
    assert multi[1:] == single[0][1:]
