"""A merger waiting at the end of a short acceleration lane (issue 36; the traffic behaviours of
:class:`~cei_sumo.params.TrafficBehaviourParams`), on the CEI driver alone: real CasADi/IPOPT
solves, no SUMO.

The merger stands where eq. (9)'s lane-end risk reaches its planner's bound (65 m along
netconvert's default 94.2 m lane, 3.2 m lanes); the through lane beside it is clear, a vehicle
stands 10 m behind. With its own threshold no plan leaves the merge lane: every path to the
through lane crosses more of the lane end's risk. The traffic behaviours' impatience raises the
thresholds of the plans that leave the lane (the road-boundary part most), not of those that
stay, so that it merges without creeping on towards the lane end.
"""

from __future__ import annotations

import math

import numpy as np

from cei_sumo.model.driver import CEIDriver
from cei_sumo.model.risk import road_boundary_risk
from cei_sumo.params import DriverParams, TrackParams

LW = 3.2
TRACK = TrackParams(lane_width_m=LW, merge_lane_length_m=94.2, road_length_m=400.0)
RHO = 0.625
STOP_Y = 65.0


def waiting_driver() -> tuple[CEIDriver, np.ndarray]:
    """A merger at a standstill at ``STOP_Y`` in the merge-lane centre, after its first plan
    (which keeps it standing there); returns the driver and the other vehicle's state."""
    driver = CEIDriver(DriverParams(rho=RHO, is_merging=True, track=TRACK), np.random.default_rng(0), 0.0)
    other = np.array([0.0, STOP_Y - 10.0, math.pi / 2, 0.0])
    driver.step(np.array([LW, STOP_Y, math.pi / 2, 0.0]), other, 0.0)
    assert np.max(driver.plan_states[:, 1]) < STOP_Y + 0.5  # the first plan stands: trapped
    return driver, other


def look_for_a_gap(driver: CEIDriver, other: np.ndarray, lane_end_raise: float) -> np.ndarray:
    """One replan the caller requests (the waiting merger's), under a raised lane-end threshold."""
    driver.lane_end_raise = lane_end_raise
    driver.replan_requested = True
    driver.step(driver.plan_states[1].copy(), other, 0.0)
    assert driver.trace()["replan_reason"] == "requested"
    return driver.plan_states


def test_with_its_own_threshold_a_merger_standing_where_the_lane_end_binds_never_leaves():
    driver, other = waiting_driver()
    plan = look_for_a_gap(driver, other, 0.0)
    assert not driver.leaves_merge_lane(plan)
    assert np.max(plan[:, 1]) < STOP_Y + 0.5


def test_an_impatient_merger_leaves_under_the_raised_lane_end_threshold_and_its_own_collision_one():
    driver, other = waiting_driver()
    plan = look_for_a_gap(driver, other, 0.6)
    assert driver.leaves_merge_lane(plan)
    assert plan[-1, 0] < LW / 2  # in the through lane at the horizon's end
    col, boundary, cross = driver.evaluate(plan[1:], driver.last_belief)
    assert col <= RHO and cross <= RHO  # only the lane end's threshold was raised
    assert RHO < boundary <= RHO + 0.6
    assert list(driver.limits(True)) == [RHO, RHO + 0.6, RHO]
    # the continued plan is checked against the thresholds it was accepted under: no risk replan
    driver.step(plan[1].copy(), other, 0.0)
    assert driver.trace()["replan_reason"] != "risk"
    driver.clear_raise()
    assert not driver.impatient and list(driver.limits()) == [RHO] * 3


def test_a_raise_too_small_to_leave_does_not_let_the_waiting_merger_creep_towards_the_lane_end():
    driver, other = waiting_driver()
    plan = look_for_a_gap(driver, other, 0.2)
    assert not driver.leaves_merge_lane(plan)
    # the plan that stays keeps to the driver's own bound (standing here is already at it): no
    # creeping on to where the raised threshold would bind
    standing = float(road_boundary_risk(LW, STOP_Y, TRACK))
    assert 0.75 * RHO < standing < RHO
    assert driver.evaluate(plan[1:], driver.last_belief)[1] <= standing + 1e-3
    assert np.max(plan[:, 1]) < STOP_Y + 0.5
