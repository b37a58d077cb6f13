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


def test_a_ramp_joining_steeply_at_a_junction_is_a_node_candidate_too_short(tmp_path):
    (tmp_path / "j.nod.xml").write_text(
        '<nodes><node id="a" x="-300" y="0"/><node id="r" x="-200" y="-40"/>'
        '<node id="j" x="0" y="0" radius="0"/><node id="e" x="300" y="0"/></nodes>')
    (tmp_path / "j.edg.xml").write_text(
        '<edges><edge id="main" from="a" to="j" numLanes="1"/><edge id="ramp" from="r" to="j" numLanes="1"/>'
        '<edge id="out" from="j" to="e" numLanes="1"/></edges>')
    net = build_network(tmp_path)
    # no acceleration lane: a node merge candidate (SPEC section 10), but the ramp comes in at
    # 11.3 degrees: its centre is within 2 lane widths (7 m) of main_0's over the last
    # (7 - 3.466) / tan(11.3 deg) = 17.7 m only before it ends 3.47 m beside main_0 at the node
    with pytest.raises(NetworkError, match=r"no usable merge area among 1 candidate\(s\): ramp_0 \+ main_0 -> out_0: "
                                           r"lane ramp_0 runs within 2 lane widths of main_0 over 17\.7 m before the "
                                           r"node; the model needs >= 30 m"):
        read_merge_areas(net)
    assert (7.0 - 3.466) / math.tan(math.atan2(36.5, 182.5)) == pytest.approx(17.7, abs=0.05)
