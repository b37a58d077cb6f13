"""Merge frame of SUMO networks (SPEC sections 1 and 9): cei_sumo.sumo.network.

Fast: sumolib and netconvert only, no simulation. Networks other than the committed ones are
generated in tmp_path with netconvert (``write_sources`` + ``build_network``).
"""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from cei_sumo.params import TrackParams
from cei_sumo.sumo.network import (
    MergeFrame,
    NetworkError,
    build_network,
    default_network,
    read_merge_network,
)

REPO = Path(__file__).resolve().parents[1]
ROTATED = REPO / "networks" / "merge-rotated" / "merge-rotated.net.xml"
ROT_DEG = 37.0
ROT_SHIFT = (1234.5, -678.9)


def write_sources(
    folder: Path,
    merge_len: float = 300.0,
    exit_len: float = 150.0,
    lanes: tuple[int, int] = (2, 1),
    lane_width: float = 3.5,
    bend_m: float = 0.0,
    name: str = "net",
) -> Path:
    """Write ``<name>.nod.xml``/``<name>.edg.xml`` of a merge-like road into ``folder``.

    Two edges along +x: ``lanes[0]`` lanes of ``merge_len`` m, then ``lanes[1]`` lanes of
    ``exit_len`` m; the end node is moved by ``bend_m`` in y (a non-straight road if non-zero).
    """
    folder.mkdir(parents=True, exist_ok=True)
    y = lane_width / 2.0
    (folder / f"{name}.nod.xml").write_text(
        "<nodes>\n"
        f'  <node id="a" x="0" y="{y}" type="priority"/>\n'
        f'  <node id="b" x="{merge_len}" y="{y}" type="priority" radius="0"/>\n'
        f'  <node id="c" x="{merge_len + exit_len}" y="{y + bend_m}" type="priority"/>\n'
        "</nodes>\n"
    )
    (folder / f"{name}.edg.xml").write_text(
        "<edges>\n"
        f'  <edge id="e1" from="a" to="b" numLanes="{lanes[0]}" width="{lane_width}" '
        'speed="33.33" spreadType="right"/>\n'
        f'  <edge id="e2" from="b" to="c" numLanes="{lanes[1]}" width="{lane_width}" '
        'speed="33.33" spreadType="right"/>\n'
        "</edges>\n"
    )
    return folder


@pytest.fixture(scope="module")
def default_frame() -> MergeFrame:
    return read_merge_network(default_network())


@pytest.fixture(scope="module")
def rotated_frame() -> MergeFrame:
    return read_merge_network(ROTATED)


def _lane_shapes(path: Path) -> dict[str, np.ndarray]:
    import sumolib

    net = sumolib.net.readNet(str(path))
    return {
        lane.getID(): np.asarray(lane.getShape(), dtype=float)
        for edge in net.getEdges(withInternal=False)
        for lane in edge.getLanes()
    }


def test_default_network_frame(default_frame: MergeFrame) -> None:
    f = default_frame
    assert default_network() == REPO / "networks" / "merge" / "merge.net.xml"
    assert Path(f.net_file) == default_network()
    np.testing.assert_allclose(f.origin_net, (0.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(f.along_net, (1.0, 0.0), atol=1e-12)  # driving east
    np.testing.assert_allclose(f.lateral_net, (0.0, -1.0), atol=1e-12)  # the right is south
    assert abs(f.lane_width_m - 3.5) < 1e-6
    assert abs(f.merge_lane_length_m - 300.0) < 1e-3
    assert abs(f.road_length_m - 450.0) < 1e-3
    assert (f.merge_edge_id, f.merge_lane_id, f.through_lane_id) == ("merge", "merge_0", "merge_1")
    assert f.route_edges == ("merge", "exit")
    assert f.track() == TrackParams()  # the paper's road, Table I
    # merge-frame lane centres: through lane x = 0, merge lane x = +3.5, y from 0
    np.testing.assert_allclose(f.to_merge([[0.0, 0.0], [300.0, -3.5], [450.0, 0.0]]),
                               [[0.0, 0.0], [3.5, 300.0], [0.0, 450.0]], atol=1e-12)


def test_frame_is_a_proper_rotation(default_frame: MergeFrame, rotated_frame: MergeFrame) -> None:
    for f in (default_frame, rotated_frame):
        lat, along = np.asarray(f.lateral_net), np.asarray(f.along_net)
        assert abs(np.linalg.norm(lat) - 1.0) < 1e-12 and abs(np.linalg.norm(along) - 1.0) < 1e-12
        np.testing.assert_allclose([-lat[1], lat[0]], along, atol=1e-12)  # lateral turned +90 deg


def test_rotated_network_gives_the_same_frame(default_frame: MergeFrame, rotated_frame: MergeFrame) -> None:
    f = rotated_frame
    th = math.radians(ROT_DEG)
    np.testing.assert_allclose(f.origin_net, ROT_SHIFT, atol=1e-5)
    np.testing.assert_allclose(f.along_net, (math.cos(th), math.sin(th)), atol=1e-6)
    assert abs(f.lane_width_m - default_frame.lane_width_m) < 1e-5
    assert abs(f.merge_lane_length_m - default_frame.merge_lane_length_m) < 1e-4
    assert abs(f.road_length_m - default_frame.road_length_m) < 1e-4
    assert f.route_edges == default_frame.route_edges
    # every lane shape lands on its merge-frame line: x = 0 (through road) or x = 3.5 (merge lane)
    shapes = _lane_shapes(ROTATED)
    for lane_id, expected_x in (("merge_1", 0.0), ("exit_0", 0.0), ("merge_0", 3.5)):
        xy = f.to_merge(shapes[lane_id])
        np.testing.assert_allclose(xy[:, 0], expected_x, atol=1e-5)
    np.testing.assert_allclose(f.to_merge(shapes["merge_0"])[[0, -1], 1], [0.0, 300.0], atol=1e-4)
    np.testing.assert_allclose(f.to_merge(shapes["exit_0"])[-1, 1], 450.0, atol=1e-4)
    # same merge-frame pose, same result in both networks
    pts = np.array([[0.1, 170.0], [3.4, 12.0], [1.75, 299.0]])
    np.testing.assert_allclose(rotated_frame.to_merge(rotated_frame.to_net(pts)),
                               default_frame.to_merge(default_frame.to_net(pts)), atol=1e-9)
    assert [rotated_frame.lane_index_at(x) for x in pts[:, 0]] == [1, 0, 1]


def test_rotated_nodes_follow_the_documented_formula() -> None:
    src = (REPO / "networks" / "merge-rotated" / "merge-rotated.nod.xml").read_text()
    base = (REPO / "networks" / "merge" / "merge.nod.xml").read_text()
    node = re.compile(r'<node id="(\w+)"\s+x="([-\d.]+)"\s+y="([-\d.]+)"')
    rotated = {m[0]: (float(m[1]), float(m[2])) for m in node.findall(src)}
    th = math.radians(ROT_DEG)
    assert len(rotated) == 3
    for nid, x, y in node.findall(base):
        x, y = float(x), float(y)
        expected = (ROT_SHIFT[0] + x * math.cos(th) - y * math.sin(th),
                    ROT_SHIFT[1] + x * math.sin(th) + y * math.cos(th))
        np.testing.assert_allclose(rotated[nid], expected, atol=1e-8)


@pytest.mark.parametrize("frame_name", ["default_frame", "rotated_frame"])
def test_round_trips(frame_name: str, request: pytest.FixtureRequest) -> None:
    f: MergeFrame = request.getfixturevalue(frame_name)
    rng = np.random.default_rng(0)
    p_net = np.asarray(f.origin_net) + rng.uniform(-500.0, 500.0, size=(4, 5, 2))
    np.testing.assert_allclose(f.to_net(f.to_merge(p_net)), p_net, atol=1e-9)
    p_merge = rng.uniform(-10.0, 460.0, size=(7, 2))
    np.testing.assert_allclose(f.to_merge(f.to_net(p_merge)), p_merge, atol=1e-9)
    assert f.to_merge((1.0, 2.0)).shape == (2,)
    with pytest.raises(ValueError):
        f.to_merge([1.0, 2.0, 3.0])

    theta = rng.uniform(-math.pi, math.pi, size=(3, 4))
    np.testing.assert_allclose(f.heading_to_merge(f.heading_to_net(theta)), theta, atol=1e-12)
    # "along the road" in the merge frame is the driving direction in the network
    along_angle = math.atan2(f.along_net[1], f.along_net[0])
    assert abs(f.heading_to_net(math.pi / 2) - along_angle) < 1e-12
    assert abs(f.heading_to_merge(along_angle) - math.pi / 2) < 1e-12
    # a heading vector maps like a displacement
    th_m = 1.7
    d_net = f.to_net([math.cos(th_m), math.sin(th_m)]) - np.asarray(f.origin_net)
    assert abs(math.atan2(d_net[1], d_net[0]) - f.heading_to_net(th_m)) < 1e-12


def test_lane_index_at(default_frame: MergeFrame) -> None:
    f = default_frame
    assert [f.lane_index_at(x) for x in (-1.0, 0.0, 1.7, 1.75, 1.8, 3.5, 5.0)] == [1, 1, 1, 1, 0, 0, 0]


def test_longer_merge_lane(tmp_path: Path) -> None:
    net = build_network(write_sources(tmp_path / "ml400", merge_len=400.0, exit_len=150.0))
    f = read_merge_network(net)
    assert abs(f.merge_lane_length_m - 400.0) < 1e-6
    assert abs(f.road_length_m - 550.0) < 1e-6
    assert abs(f.lane_width_m - 3.5) < 1e-6
    assert f.route_edges == ("e1", "e2") and f.merge_lane_id == "e1_0"
    assert f.track() == TrackParams(merge_lane_length_m=400.0, road_length_m=550.0)


def test_other_lane_width(tmp_path: Path) -> None:
    f = read_merge_network(build_network(write_sources(tmp_path / "w", lane_width=3.2)))
    assert abs(f.lane_width_m - 3.2) < 1e-6
    np.testing.assert_allclose(f.origin_net, (0.0, 0.0), atol=1e-9)


@pytest.mark.parametrize(
    "lanes", [(1, 1), (2, 2)], ids=["one-lane road", "both lanes continue"]
)
def test_no_merge_lane(tmp_path: Path, lanes: tuple[int, int]) -> None:
    net = build_network(write_sources(tmp_path / "plain", lanes=lanes))
    with pytest.raises(NetworkError, match="no merge lane found") as err:
        read_merge_network(net)
    message = str(err.value)
    assert str(net) in message and "\n" not in message


def test_gently_bent_road_gets_a_curvilinear_frame(tmp_path: Path) -> None:
    f = read_merge_network(build_network(write_sources(tmp_path / "bent", bend_m=5.0)))
    assert not f.straight and f.min_radius_m > 1000.0
    assert abs(f.lane_width_m - 3.5) < 1e-9 and abs(f.merge_lane_length_m - 300.0) < 0.1


def test_sharply_bent_road_is_refused(tmp_path: Path) -> None:
    net = build_network(write_sources(tmp_path / "bent", bend_m=60.0))  # 22 degrees at one node
    with pytest.raises(NetworkError, match=r"no usable merge area .*e1: the through road curves with a radius "
                                           r"of \d+ m; the merge frame needs >= 250 m") as err:
        read_merge_network(net)
    assert str(net) in str(err.value) and "\n" not in str(err.value)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    missing = tmp_path / "nope.net.xml"
    with pytest.raises(NetworkError, match="not found") as err:
        read_merge_network(missing)
    assert str(missing) in str(err.value)

    broken = tmp_path / "broken.net.xml"
    broken.write_text("<net><edge id='a'>")
    with pytest.raises(NetworkError) as err:
        read_merge_network(broken)
    assert str(broken) in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value, ValueError)


def test_build_network_reproduces_committed_net(tmp_path: Path, default_frame: MergeFrame) -> None:
    # from the folder's merge.netccfg
    out = build_network(REPO / "networks" / "merge", tmp_path / "rebuilt.net.xml")
    assert out == tmp_path / "rebuilt.net.xml"
    assert _lane_shapes(out).keys() == _lane_shapes(default_network()).keys()
    rebuilt = read_merge_network(out)
    for name in ("origin_net", "along_net", "lateral_net", "lane_width_m", "merge_lane_length_m",
                 "road_length_m", "merge_edge_id", "merge_lane_id", "through_lane_id", "route_edges"):
        assert getattr(rebuilt, name) == getattr(default_frame, name), name
    # from the plain sources with the module's own options: the same frame
    plain = tmp_path / "plain"
    plain.mkdir()
    for src in ("merge.nod.xml", "merge.edg.xml"):
        shutil.copy(REPO / "networks" / "merge" / src, plain / src)
    f = read_merge_network(build_network(plain))
    assert (plain / "merge.net.xml").is_file()
    assert f.track() == default_frame.track() and f.origin_net == default_frame.origin_net


def test_build_network_errors(tmp_path: Path) -> None:
    with pytest.raises(NetworkError, match="no network sources"):
        build_network(tmp_path)
    bad = write_sources(tmp_path / "bad")
    (bad / "net.edg.xml").write_text('<edges><edge id="x" from="a" to="missing"/></edges>')
    with pytest.raises(NetworkError, match="netconvert failed") as err:
        build_network(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
