"""The on-ramp network (networks/onramp) and the error for a network without a merge area."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cei_sumo.sumo.network import NetworkError, build_network, read_merge_areas, read_merge_network

ONRAMP = Path(__file__).resolve().parents[1] / "networks" / "onramp"


def test_onramp_merge_frame_is_derived_from_the_lane_shapes():
    f = read_merge_network(ONRAMP / "onramp.net.xml")
    assert (f.merge_edge_id, f.merge_lane_id, f.through_lane_id) == ("acc", "acc_0", "acc_1")
    assert f.route_edges == ("acc", "down")
    assert f.lane_width_m == pytest.approx(3.5, abs=1e-6)
    assert f.merge_lane_length_m == pytest.approx(300.0, abs=1e-6)
    assert f.road_length_m == pytest.approx(600.0, abs=1e-6)
    # by hand from onramp.nod.xml: driving east, acceleration lane at y_net = -3.5
    np.testing.assert_allclose(f.to_merge([[150.0, -3.5], [0.0, 0.0]]), [[3.5, 150.0], [0.0, 0.0]], atol=1e-9)


def test_onramp_sources_rebuild_to_the_same_frame(tmp_path):
    out = build_network(ONRAMP, tmp_path / "onramp.net.xml")
    assert read_merge_network(out) == read_merge_network(ONRAMP / "onramp.net.xml").__class__(
        **{**read_merge_network(ONRAMP / "onramp.net.xml").__dict__, "net_file": str(out.resolve())})


def test_a_ramp_joining_at_a_junction_is_a_node_area(tmp_path):
    (tmp_path / "j.nod.xml").write_text(
        '<nodes><node id="a" x="-300" y="0"/><node id="r" x="-200" y="-40"/>'
        '<node id="j" x="0" y="0" radius="0"/><node id="e" x="300" y="0"/></nodes>')
    (tmp_path / "j.edg.xml").write_text(
        '<edges><edge id="main" from="a" to="j" numLanes="1"/><edge id="ramp" from="r" to="j" numLanes="1"/>'
        '<edge id="out" from="j" to="e" numLanes="1"/></edges>')
    net = build_network(tmp_path)
    # no acceleration lane: a node merge (SPEC section 10). The ramp comes in at 11.3 degrees; its
    # centre is within 3 lane widths (10.5 m) of main_0's over the last 35.2 m before it ends
    # 3.47 m beside main_0 at the node
    (area,) = read_merge_areas(net)
    assert (area.kind, area.side, area.node_id) == ("node", "right", "j")
    assert (area.merge_lane_ids, area.through_lane_ids) == (("ramp_0",), ("main_0",))
    assert area.lane_width_m == pytest.approx(3.5)
    assert area.merge_lane_length_m == pytest.approx((10.5 - 3.466) / math.tan(math.atan2(36.5, 182.5)), abs=0.3)
