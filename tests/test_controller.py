"""The one control path (:mod:`cei_sumo.control.controller`): take over, drive, place, hand back, in SUMO."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cei_sumo.control.controller import ControlledVehicle, PairController
from cei_sumo.model.keep_lane import KeepLaneDriver
from cei_sumo.sumo.bridge import SumoBridge
from cei_sumo.sumo.network import default_network, read_merge_network

pytestmark = pytest.mark.sumo


def test_a_pair_taken_over_in_a_users_simulation_is_driven_and_handed_back_with_its_own_modes():
    import libsumo

    frame = read_merge_network(default_network())
    libsumo.start(SumoBridge(frame).command())
    try:
        veh = libsumo.vehicle
        libsumo.route.add("r", list(frame.route_edges))
        for vid, lane, pos in (("m", "0", "60"), ("t", "1", "40")):
            veh.add(vid, "r", departLane=lane, departPos=pos, departSpeed="15")
        libsumo.simulationStep()
        veh.setLaneChangeMode("m", 0b0101_0101)  # the user's own modes, to be restored
        veh.setSpeedMode("t", 0b11110)
        lw = frame.lane_width_m
        pair = PairController(SumoBridge.attach(libsumo, frame),
                              ControlledVehicle("m", KeepLaneDriver(lw), np.zeros(4)),
                              ControlledVehicle("t", KeepLaneDriver(0.0), np.zeros(4)))
        pair.take_over()
        assert pair.merging.state[0] == pytest.approx(lw, abs=0.01)  # the states SUMO reports
        assert (veh.getLaneChangeMode("m"), veh.getSpeedMode("m")) == (0, 0)
        y0 = pair.merging.state[1]
        for _ in range(50):
            pair.act()
            libsumo.simulationStep()
        # our model drove it 1 s at 15 m/s, and SUMO reports where it was placed (its getters
        # lag one step behind the last moveToXY, SPEC section 9)
        assert pair.merging.state[1] - y0 == pytest.approx(15.0, abs=0.05)
        assert pair.bridge.read("m").y_m == pytest.approx(pair.merging.state[1] - 15.0 * 0.02, abs=1e-6)
        pair.hand_back()
        assert pair.bridge.controlled == {}
        assert veh.getLaneChangeMode("m") == 0b0101_0101
        assert veh.getSpeedMode("t") == 0b11110
        assert veh.getLaneChangeMode("t") == 1621 and veh.getSpeedMode("m") == 31  # SUMO's defaults, as before
        libsumo.simulationStep()
        assert sorted(veh.getIDList()) == ["m", "t"]
        assert not math.isnan(veh.getSpeed("m"))
    finally:
        libsumo.close()
