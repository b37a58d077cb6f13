"""Merge areas of any SUMO network: discovery of every candidate, the areas found and the
candidates skipped with their reason (SPEC section 10). :mod:`.network` reads the file and
raises; this module only looks at a ``sumolib`` network.

Two kinds of area, both with one :class:`~.frame.MergeFrame` (curvilinear along the through
lane, ``x`` positive toward the merge lane, mirrored for a merge lane on the left):

- ``"lane_end"``: an edge with ``k >= 2`` lanes whose outermost lanes end (no onward connection)
  while the next lane inward continues: an acceleration lane (``netconvert --ramps.guess``), a
  lane drop, a ramp of several lanes. The **merge lane** is the inner ending lane, its
  continuing neighbour the **through lane**; the outer ending lanes (``outer_lane_ids``) stay
  SUMO's until their vehicles are in the merge lane. The block of ending lanes may be on either
  side (lane 0 up, or the highest index down); the side (``"right"``/``"left"``) is measured from
  the geometry, so ``lefthand="true"`` networks need nothing special.
- ``"node"``: two lanes of normal edges with connections into the same lane of a following
  edge (zipper ``state="Z"`` or merge connections; an OpenStreetMap on-ramp without an
  acceleration lane, a lane reduction). The **merge lane** is the joining lane: the edge of lower
  ``priority``, on a tie the one that enters from the side (its end lies further from the target
  lane's start). The other is the through lane. The merge lane's centre, mapped into the
  through lane's frame, has the lateral offset ``c(y)``; the area's merge lane reaches from where
  ``c <= NODE_BAND_LANES * lw`` (upstream of the node) to the end of its connection into the
  target lane (the node when the network has no internal lanes), ``merge_lane_length_m``. In
  between, the frame scales the merge lane's side laterally by ``k(y) = clip(c(y) / lw, 1,
  NODE_BAND_LANES)`` (:class:`~.frame.MergeFrame` ``warp_*``): the model sees the merge lane at
  ``x = lw`` exactly, as on an acceleration lane, and a vehicle it holds at ``x = lw`` is placed
  on the merge lane's real centre. **What the model approximates** there: lateral distances on the
  merge lane's side are shrunk by up to ``NODE_BAND_LANES`` (the real lanes are further apart than
  the model believes, never closer: ``k >= 1``), headings by the convergence angle; where the
  real lanes converge closer than ``lw`` (inside the junction) the model still holds the merge
  lane at ``x = lw``, placing the vehicle off its lane's centre outward, never onto the through
  lane.

Skipped candidates (:class:`Skipped`) keep their reason: a curve tighter than ``MIN_RADIUS_M``,
a merge lane shorter than ``MIN_MERGE_LANE_M``, lanes not parallel, lane widths that do not
match the lane spacing, a middle lane that ends, lanes joining at an angle (an intersection),
a joining lane taken by a nearer through lane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .frame import MIN_RADIUS_M, STRAIGHT_TOLERANCE_M, MergeFrame

CURVED_TOLERANCE_M = 0.05
"""Largest scatter of the merge lane's offset from the through lane on a curved road, m
(netconvert offsets lane shapes at the polyline's vertices, the frame's normal is smoothed)."""
APPROACH_M = 250.0
"""How far upstream of a merge lane's start the frame's reference line and the perceived edges
reach (through road and ramp), m."""
BEYOND_END_M = 250.0
"""How far the reference line and the perceived edges reach beyond the end of an area, m."""
MAX_AREA_BEYOND_MERGE_M = 1000.0
"""An area ends at most this far beyond the end of its merge lane (on a long road), m."""
MIN_MERGE_LANE_M = 30.0
"""Shortest merge lane (``merge_lane_length_m``) of an area; shorter ones are skipped, m. The
model needs a few seconds beside the through lane: 30 m are 1.1 s at 27.8 m/s."""
NODE_BAND_LANES = 3.0
"""A ``"node"`` area's merge lane starts where the joining lane's centre comes within this many
lane widths of the through lane's centre (module docstring); also the largest lateral scale."""
NODE_MAX_ANGLE_DEG = 30.0
"""Two lanes joining at a node whose directions differ by more than this form an intersection,
not a merge, deg."""
NODE_SAMPLE_M = 1.0
"""Spacing of the samples of a joining lane's offset ``c(y)``, m."""

def _normal_onward(lane: Any) -> list[Any]:
    """Connections of a lane that lead to a lane of a normal (non-internal) edge."""
    return [c for c in lane.getOutgoing() if c.getToLane().getEdge().getFunction() == ""]


def _normal_incoming(lane: Any) -> list[Any]:
    """Connections onto a lane from lanes of normal edges."""
    return [c for c in lane.getIncomingConnections() if c.getFromLane().getEdge().getFunction() == ""]


def _shape(lane: Any) -> np.ndarray:
    return np.asarray(lane.getShape(), dtype=float).reshape(-1, 2)


def _via_lanes(net: Any, conn: Any) -> list[Any]:
    """The internal lanes a connection passes (in driving order; empty without internal links)."""
    lanes, via = [], conn.getViaLaneID()
    while via:
        lane = net.getLane(via)
        lanes.append(lane)
        nxt = [c for c in lane.getOutgoing() if c.getViaLaneID()]
        via = nxt[0].getViaLaneID() if nxt else ""
    return lanes


def _pick(conns: list[Any], heading: float, lane_of) -> Any:
    """The straightest of several connections (``dir="s"`` first, then the smallest turn)."""
    def turn(c):
        pts = _shape(lane_of(c))
        d = pts[-1] - pts[0]
        return abs(math.remainder(math.atan2(d[1], d[0]) - heading, 2 * math.pi))

    return min(conns, key=lambda c: (c.getDirection() != "s", turn(c), lane_of(c).getID()))


def _heading(lane: Any) -> float:
    pts = _shape(lane)
    d = pts[-1] - pts[-2] if len(pts) > 1 else np.array([1.0, 0.0])
    return math.atan2(d[1], d[0])


def _forward(net: Any, through_lane: Any, stop_edges: set[str], reach_m: float):
    """The through road from ``through_lane`` on: ``(lanes, area_lanes)``.

    ``lanes`` (normal and internal, in driving order) reach ``reach_m`` beyond the merge edge's
    start or the end of the road; ``area_lanes`` is the prefix up to the first lane of an edge in
    ``stop_edges`` (the next area's merge edge) or the end.
    """
    lanes, area_end, seen, length = [through_lane], None, {through_lane.getEdge().getID()}, through_lane.getLength()
    while length < reach_m:
        onward = _normal_onward(lanes[-1])
        if not onward:
            break
        conn = _pick(onward, _heading(lanes[-1]), lambda c: c.getToLane())
        nxt = conn.getToLane()
        if nxt.getEdge().getID() in seen:
            break
        seen.add(nxt.getEdge().getID())
        if area_end is None and nxt.getEdge().getID() in stop_edges:
            area_end = len(lanes)
        for lane in _via_lanes(net, conn) + [nxt]:
            lanes.append(lane)
            length += lane.getLength()
    return lanes, lanes[:area_end] if area_end is not None else lanes


def _backward(net: Any, lane: Any, reach_m: float, first: bool = True) -> list[Any]:
    """Lanes (normal and internal, driving order) leading onto ``lane`` over ``reach_m``; with
    ``first`` only the straightest predecessor at each step, else all of them (for edge sets)."""
    out, frontier, length = [], [(lane, 0.0)], 0.0
    seen = {lane.getID()}
    while frontier:
        cur, dist = frontier.pop()
        if dist >= reach_m:
            continue
        conns = _normal_incoming(cur)
        if first and conns:
            conns = [_pick(conns, _heading(cur), lambda c: c.getFromLane())]
        for conn in conns:
            prev = conn.getFromLane()
            if prev.getID() in seen:
                continue
            seen.add(prev.getID())
            chain = [prev] + _via_lanes(net, conn)
            out[:0] = chain
            frontier.append((prev, dist + sum(lane.getLength() for lane in chain)))
    return out


JOIN_M = 1.0
"""Consecutive lane shapes whose end and start are closer than this are joined at the midpoint
(netconvert leaves gaps and overlaps of a few cm at nodes without internal lanes), m."""


def _polyline(lanes: list[Any]) -> np.ndarray:
    """The lanes' centre lines joined into one polyline, in driving order.

    Ends closer than ``JOIN_M`` are joined at their midpoint; points that do not advance along
    the line (repeated points, a lane starting a few cm behind the previous one's end, a
    zero-length internal lane) are dropped.
    """
    out: list[np.ndarray] = []
    for lane in lanes:
        pts = list(_shape(lane))
        if out and np.hypot(*(pts[0] - out[-1])) < JOIN_M:
            out[-1] = 0.5 * (out[-1] + pts[0])
            pts = pts[1:]
        for q in pts:
            if len(out) >= 2:
                d_prev, d_new = out[-1] - out[-2], q - out[-1]
                if np.hypot(*d_new) < 1e-3 or d_new @ d_prev <= 0.0:
                    continue
            elif out and np.hypot(*(q - out[-1])) < 1e-3:
                continue
            out.append(np.asarray(q, dtype=float))
    return np.asarray(out)


class _Unusable(Exception):
    """A candidate that gives no merge area (the reason is the message)."""


@dataclass(frozen=True)
class Skipped:
    """A candidate that gives no merge area, and why."""

    kind: str
    """``"lane_end"`` or ``"node"``."""
    where: str
    """The candidate: the edge (``"lane_end"``) or ``"<merge lane> + <through lane> -> <target lane>"``."""
    reason: str


@dataclass(frozen=True)
class NetworkAreas:
    """What :func:`find_areas` found in one network."""

    net_file: str
    areas: tuple[MergeFrame, ...]
    """The usable merge areas, upstream first."""
    skipped: tuple[Skipped, ...]
    lefthand: bool = False
    """Whether the network declares ``lefthand="true"``."""


@dataclass(frozen=True)
class _Candidate:
    key: str
    kind: str
    through_edge_id: str
    where: str
    args: tuple


def _route(lanes: list[Any]) -> tuple[str, ...]:
    out: list[str] = []
    for lane in lanes:
        e = lane.getEdge()
        if e.getFunction() == "" and e.getID() not in out:
            out.append(e.getID())
    return tuple(out)


def _edges_of(lanes: list[Any]) -> list[str]:
    out: list[str] = []
    for lane in lanes:
        if lane.getEdge().getID() not in out:
            out.append(lane.getEdge().getID())
    return out


def _road(path: Path, net: Any, through_lane: Any, stop_edges: set[str], reach_m: float):
    """The through road of an area: ``(lanes, area_lanes, upstream, ref, start, end)``: lanes
    downstream of the through lane (and the prefix up to the next area), straightest lanes
    upstream, the reference polyline, the through lane's first point and the area's end point."""
    lanes, area_lanes = _forward(net, through_lane, stop_edges, reach_m)
    upstream = _backward(net, through_lane, APPROACH_M)
    ref = _polyline(upstream + lanes)
    start = _shape(through_lane)[0]
    nxt = [lane for lane in lanes[len(area_lanes):] if lane.getEdge().getID() in stop_edges]
    # the area ends where the next area's through edge starts, else at the end of the road
    end = _shape(nxt[0].getEdge().getLanes()[0])[0] if nxt else _polyline(area_lanes)[-1]
    return lanes, area_lanes, upstream, ref, start, end


def _frame(path: Path, ref: np.ndarray, start: np.ndarray, end: np.ndarray, origin_pt: np.ndarray, ids: tuple,
           side: str = "right") -> tuple[MergeFrame, bool, dict]:
    """A bare frame (unit lengths) with ``y = 0`` at the foot of ``origin_pt``: affine if every
    reference point lies within ``STRAIGHT_TOLERANCE_M`` of the line start -> end, else
    curvilinear. Returns ``(frame, straight, extra)`` (``extra``: the curvilinear fields)."""
    axis = end - start
    axis_len = float(np.hypot(*axis))
    if axis_len < 1e-6:
        raise _Unusable(f"the through road starting at lane {ids[2]} has no length")
    along = axis / axis_len
    right = np.array([along[1], -along[0]])  # along turned by -90 deg: the driver's right
    straight = np.abs((ref - start) @ right).max() <= STRAIGHT_TOLERANCE_M
    if straight:
        origin = start + float((origin_pt - start) @ along) * along
        extra = {}
    else:
        probe = MergeFrame(str(path), (0.0, 0.0), (1.0, 0.0), (0.0, -1.0), 1.0, 1.0, 1.0, *ids, (),
                           tuple(map(tuple, ref)))
        s0, _ = probe._curve.project(np.asarray(origin_pt, dtype=float).reshape(1, 2))
        s0 = float(s0[0])
        phi = float(probe._curve.phi(np.array([s0]))[0])
        origin = probe._curve.point(np.array([s0]))[0]
        along = np.array([math.cos(phi), math.sin(phi)])
        extra = {"reference_net": tuple((float(a), float(b)) for a, b in ref), "origin_s_m": s0}
    lateral = np.array([along[1], -along[0]]) if side == "right" else np.array([-along[1], along[0]])
    frame = MergeFrame(str(path), (float(origin[0]), float(origin[1])), (float(along[0]), float(along[1])),
                       (float(lateral[0]), float(lateral[1])), 1.0, 1.0, 1.0, *ids, (), side=side, **extra)
    return frame, straight, extra


def _radius(frame: MergeFrame, straight: bool, end: np.ndarray) -> float:
    if straight:
        return math.inf
    kappa = frame._curve.max_curvature(frame.origin_s_m, frame.origin_s_m + float(frame.to_merge(end)[1]))
    radius = 1.0 / kappa if kappa > 0 else math.inf
    if radius < MIN_RADIUS_M:
        raise _Unusable(f"the through road curves with a radius of {radius:.0f} m; the merge frame needs "
                        f">= {MIN_RADIUS_M:g} m (cei_sumo.sumo.frame.MIN_RADIUS_M)")
    return radius


def _lane_end_area(path: Path, net: Any, edge: Any, merge_idx: int, through_idx: int, outer: tuple[int, ...],
                   stop_edges: set[str]) -> MergeFrame:
    """A ``"lane_end"`` area (module docstring): merge lane ``merge_idx`` of ``edge`` ends beside
    its continuing neighbour ``through_idx``."""
    merge_lane, through_lane = edge.getLanes()[merge_idx], edge.getLanes()[through_idx]
    reach = merge_lane.getLength() + MAX_AREA_BEYOND_MERGE_M + BEYOND_END_M
    lanes, area_lanes, upstream, ref, start, end = _road(path, net, through_lane, stop_edges, reach)
    before = _side_by_side_upstream(net, merge_lane, through_lane)
    merge_path = [lane for p in before for lane in (p[0], *p[2])] + [merge_lane]
    merge_pts = _polyline(merge_path) if before else _shape(merge_lane)
    ids = (edge.getID(), merge_lane.getID(), through_lane.getID())
    frame, straight, extra = _frame(path, ref, start, end, merge_pts[0], ids)
    radius = _radius(frame, straight, end)
    offsets_y = frame.to_merge(merge_pts)
    side = "right"
    if np.median(offsets_y[:, 0]) < 0.0:  # the merge lane is on the left: mirror the frame
        side = "left"
        frame, straight, extra = _frame(path, ref, start, end, merge_pts[0], ids, side)
        offsets_y = frame.to_merge(merge_pts)
    measured = float(offsets_y[:, 0].mean() if straight else np.median(offsets_y[:, 0]))
    nominal = 0.5 * (merge_lane.getWidth() + through_lane.getWidth())
    tol = STRAIGHT_TOLERANCE_M if straight else CURVED_TOLERANCE_M
    if np.abs(offsets_y[:, 0] - measured).max() > tol:
        raise _Unusable(f"merge lane {merge_lane.getID()} is not parallel to the through lane "
                        f"(offsets {offsets_y[:, 0].min():.3f} to {offsets_y[:, 0].max():.3f} m)")
    if abs(measured - nominal) > tol:
        raise _Unusable(f"lane centres are {measured:.3f} m apart but the lane widths are "
                        f"{merge_lane.getWidth():g} and {through_lane.getWidth():g} m")
    spacing = measured if straight else nominal  # straight: today's measured value; curves: as in the file
    merge_len = float(offsets_y[-1, 1])
    area_end_y = float(frame.to_merge(end)[1])
    road_len = min(area_end_y, merge_len + MAX_AREA_BEYOND_MERGE_M)
    if merge_len <= 0.0 or road_len < merge_len:
        raise _Unusable(f"merge lane {merge_lane.getID()} has length {merge_len:.3f} m and the through road "
                        f"{road_len:.3f} m; expected 0 < merge lane <= through road")
    if merge_len < MIN_MERGE_LANE_M:
        raise _Unusable(f"merge lane {merge_lane.getID()} is {merge_len:.1f} m long; the model needs "
                        f">= {MIN_MERGE_LANE_M:g} m (cei_sumo.sumo.areas.MIN_MERGE_LANE_M)")
    ramp = _backward(net, merge_path[0], APPROACH_M, first=False) + merge_path[:-1]
    onto_merge = {c.getFromLane().getEdge().getID() for c in merge_path[0].getIncomingConnections()}
    outer_lanes = [edge.getLanes()[i] for i in outer]
    for lane in outer_lanes:
        ramp += _backward(net, lane, APPROACH_M, first=False)
    perceived = _edges_of(upstream + lanes + ramp + [merge_lane])
    return MergeFrame(
        net_file=str(path), origin_net=frame.origin_net, along_net=frame.along_net,
        lateral_net=frame.lateral_net, lane_width_m=spacing, merge_lane_length_m=merge_len,
        road_length_m=road_len, merge_edge_id=edge.getID(), merge_lane_id=merge_lane.getID(),
        through_lane_id=through_lane.getID(), route_edges=_route(area_lanes), min_radius_m=radius,
        perceived_edges=tuple(perceived),
        ramp_edges=tuple(sorted(onto_merge | {lane.getEdge().getID() for lane in ramp} | {edge.getID()})),
        kind="lane_end", side=side, merge_lane_index=merge_idx, through_lane_index=through_idx,
        outer_lane_ids=tuple(lane.getID() for lane in outer_lanes),
        merge_lane_ids=tuple(p[0].getID() for p in before) + (merge_lane.getID(),),
        through_lane_ids=tuple(p[1].getID() for p in before) + (through_lane.getID(),),
        merge_lane_width_m=float(merge_lane.getWidth()), through_lane_width_m=float(through_lane.getWidth()),
        **extra,
    )


MAX_SPLIT_LANE_M = 1000.0
"""How far upstream a ``"lane_end"`` merge lane is followed across nodes while it runs beside its
through lane on one edge (an acceleration lane split into several edges), m."""


def _side_by_side_upstream(net: Any, merge_lane: Any, through_lane: Any) -> list[tuple[Any, Any, list]]:
    """The lanes before a merge lane and its through lane while they are neighbours on one
    normal edge and lead only into them (an acceleration lane mapped across several edges, as
    OpenStreetMap imports split roads at every node): ``[(merge part, through part, via lanes of
    the merge part's connection), ...]``, upstream first; empty for an acceleration lane that
    starts at its edge (``--ramps.guess``)."""
    out: list[tuple[Any, Any, list]] = []
    m, t, length = merge_lane, through_lane, 0.0
    while length < MAX_SPLIT_LANE_M:
        into_m = _normal_incoming(m)
        if len(into_m) != 1:
            break
        p = into_m[0].getFromLane()
        qs = [c.getFromLane() for c in _normal_incoming(t) if c.getFromLane().getEdge() is p.getEdge()]
        if (not qs or abs(qs[0].getIndex() - p.getIndex()) != 1 or p.getEdge() is m.getEdge()
                or len(_normal_onward(p)) != 1 or any(q[0].getEdge() is p.getEdge() for q in out)):
            break
        out.insert(0, (p, qs[0], _via_lanes(net, into_m[0])))
        length += p.getLength()
        m, t = p, qs[0]
    return out


def _resample(poly: np.ndarray, step_m: float) -> np.ndarray:
    seg = np.hypot(*np.diff(poly, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.unique(np.concatenate([np.arange(0.0, s[-1], step_m), [s[-1]]]))
    return np.column_stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])])


def _lanes_in(lanes: list[Any], frame: MergeFrame, y_from: float, y_to: float) -> tuple[str, ...]:
    """Normal lanes among ``lanes`` that reach into ``[y_from, y_to)`` of ``frame``."""
    out = []
    for lane in lanes:
        if lane.getEdge().getFunction() != "":
            continue
        ys = frame.to_merge(_shape(lane))[:, 1]
        if ys.max() > y_from + 0.5 and ys.min() < y_to - 0.5 and lane.getID() not in out:
            out.append(lane.getID())
    return tuple(out)


def _node_area(path: Path, net: Any, merge_lane: Any, through_lane: Any, conn: Any, node_id: str,
               stop_edges: set[str]) -> MergeFrame:
    """A ``"node"`` area (module docstring): ``merge_lane`` joins ``through_lane``'s target lane
    through connection ``conn`` at node ``node_id``."""
    path_lanes = _backward(net, merge_lane, APPROACH_M) + [merge_lane] + _via_lanes(net, conn)
    merge_poly = _polyline(path_lanes + [conn.getToLane()])
    target_start = _shape(conn.getToLane())[0]
    reach = merge_lane.getLength() + MAX_AREA_BEYOND_MERGE_M + BEYOND_END_M
    lanes, area_lanes, upstream, ref, start, end = _road(path, net, through_lane, stop_edges, reach)
    if conn.getToLane() not in lanes:
        raise _Unusable(f"the through road from {through_lane.getID()} does not run on into {conn.getToLane().getID()}")
    ids = (merge_lane.getEdge().getID(), merge_lane.getID(), through_lane.getID())
    node_end = _polyline(path_lanes)[-1]  # the end of the joining lane's connection (or the node)
    probe, straight, _ = _frame(path, ref, start, end, node_end, ids)
    pts = _resample(merge_poly, NODE_SAMPLE_M)
    xy = probe.to_merge(pts)
    lw = 0.5 * (merge_lane.getWidth() + through_lane.getWidth())
    at_node = xy[np.argmin(np.abs(xy[:, 1]))]
    near = xy[(xy[:, 1] <= 0.0) & (xy[:, 1] > -50.0) & (np.abs(xy[:, 0]) > 0.25 * lw)]
    side_x = float(np.median(near[:, 0])) if len(near) else float(at_node[0])
    side = "right" if side_x > 0.0 else "left"
    sign = 1.0 if side == "right" else -1.0
    keep = xy[:, 1] <= 1e-6  # up to the end of the connection
    c, y = sign * xy[keep, 0], xy[keep, 1]
    # the monotone tail: the joining lane runs along the through lane
    tail = len(y) - 1
    while tail > 0 and y[tail - 1] < y[tail] and c[tail - 1] > -0.5 * lw:
        tail -= 1
    c, y = c[tail:], y[tail:]
    outside = np.nonzero(c > NODE_BAND_LANES * lw)[0]
    if len(outside):
        i = int(outside[-1])
        if i + 1 >= len(c):
            raise _Unusable(f"lane {merge_lane.getID()} ends {c[-1]:.1f} m beside the through lane; it is not a merge")
        w = (c[i] - NODE_BAND_LANES * lw) / (c[i] - c[i + 1])
        y0 = float(y[i] + w * (y[i + 1] - y[i]))
    else:
        y0 = float(y[0])
    merge_len = -y0
    if merge_len < MIN_MERGE_LANE_M:
        raise _Unusable(f"lane {merge_lane.getID()} runs within {NODE_BAND_LANES:g} lane widths of "
                        f"{through_lane.getID()} over {merge_len:.1f} m before the node; the model needs "
                        f">= {MIN_MERGE_LANE_M:g} m (cei_sumo.sumo.areas.MIN_MERGE_LANE_M)")
    if float(np.min(c[y >= y0])) < -0.25 * lw:
        raise _Unusable(f"lane {merge_lane.getID()} crosses the through lane {through_lane.getID()} before the node")
    origin_pt = probe.to_net(np.array([0.0, y0]))
    frame, straight, extra = _frame(path, ref, start, end, origin_pt, ids, side)
    radius = _radius(frame, straight, end)
    y_rel = y - y0
    scale = np.clip(np.maximum(c, lw) / lw, 1.0, NODE_BAND_LANES)
    sel = np.unique(np.concatenate([np.arange(0, len(y_rel), 2), [len(y_rel) - 1]]))
    warp_y, warp_k = y_rel[sel], scale[sel]
    area_end_y = float(frame.to_merge(end)[1])
    road_len = min(area_end_y, merge_len + MAX_AREA_BEYOND_MERGE_M)
    if road_len < merge_len:
        raise _Unusable(f"the through road ends {road_len:.1f} m after the joining lane's start, before the node "
                        f"({merge_len:.1f} m)")
    through_path = upstream + lanes
    ramp = _backward(net, merge_lane, APPROACH_M, first=False)
    ramp_edges = set(_edges_of(ramp + path_lanes))
    perceived = _edges_of(upstream + lanes + ramp + path_lanes)
    return MergeFrame(
        net_file=str(path), origin_net=frame.origin_net, along_net=frame.along_net,
        lateral_net=frame.lateral_net, lane_width_m=lw, merge_lane_length_m=merge_len, road_length_m=road_len,
        merge_edge_id=merge_lane.getEdge().getID(), merge_lane_id=merge_lane.getID(),
        through_lane_id=through_lane.getID(), route_edges=_route(area_lanes),
        min_radius_m=radius, perceived_edges=tuple(perceived), ramp_edges=tuple(sorted(ramp_edges)),
        kind="node", side=side, merge_lane_index=merge_lane.getIndex(), through_lane_index=through_lane.getIndex(),
        through_edge_id=through_lane.getEdge().getID(), node_id=node_id,
        merge_lane_ids=_lanes_in(path_lanes, frame, 0.0, merge_len),
        through_lane_ids=_lanes_in(through_path, frame, 0.0, merge_len),
        merge_lane_width_m=float(merge_lane.getWidth()), through_lane_width_m=float(through_lane.getWidth()),
        warp_y_m=tuple(float(v) for v in warp_y), warp_scale=tuple(float(v) for v in warp_k), **extra,
    )


def _lane_end_candidates(net: Any, skipped: list[Skipped]) -> list[_Candidate]:
    """Edges with >= 2 lanes where a block of outer lanes ends while the next lane inward goes on."""
    found = []
    for edge in sorted(net.getEdges(withInternal=False), key=lambda e: e.getID()):
        lanes = edge.getLanes()
        if edge.getFunction() != "" or len(lanes) < 2:
            continue
        ends = [not _normal_onward(lane) for lane in lanes]
        if all(ends) or not any(ends):
            continue
        lo = 0
        while ends[lo]:
            lo += 1
        hi = len(lanes) - 1
        while ends[hi]:
            hi -= 1
        if lo > 0:  # lanes 0 .. lo-1 end; lane lo goes on
            found.append(_Candidate(edge.getID(), "lane_end", edge.getID(), edge.getID(),
                                    (edge, lo - 1, lo, tuple(range(lo - 1)))))
        if hi < len(lanes) - 1:  # lanes hi+1 .. end; lane hi goes on
            key = edge.getID() if lo == 0 else f"{edge.getID()}#inner"
            found.append(_Candidate(key, "lane_end", edge.getID(), edge.getID(),
                                    (edge, hi + 1, hi, tuple(range(hi + 2, len(lanes))))))
        middle = [lane.getID() for lane, e in zip(lanes[lo:hi + 1], ends[lo:hi + 1]) if e]
        if middle:
            skipped.append(Skipped("lane_end", edge.getID(), f"lane(s) {', '.join(middle)} end between lanes that "
                                   "go on; a merge lane must be an outer lane of its edge"))
    return found


def _angle_deg(a: float, b: float) -> float:
    return abs(math.degrees(math.remainder(a - b, 2 * math.pi)))


def _node_candidates(net: Any, skipped: list[Skipped]) -> list[_Candidate]:
    """Pairs of lanes of normal edges connected into the same lane of a following edge."""
    by_merge: dict[str, list[tuple[float, _Candidate]]] = {}
    for edge in sorted(net.getEdges(withInternal=False), key=lambda e: e.getID()):
        if edge.getFunction() != "":
            continue
        for target in edge.getLanes():
            conns = [c for c in _normal_incoming(target) if c.getDirection() not in ("t", "T")]
            froms = {c.getFromLane().getID(): c for c in conns}
            if len(froms) < 2:
                continue
            where_all = " + ".join(sorted(froms)) + f" -> {target.getID()}"
            if len(froms) > 2:
                skipped.append(Skipped("node", where_all, f"{len(froms)} lanes join lane {target.getID()}; "
                                       "a merge area joins two"))
                continue
            (ca, cb) = froms.values()
            la, lb = ca.getFromLane(), cb.getFromLane()
            t_start, t_dir = _shape(target)[0], _heading_start(target)
            if _angle_deg(_heading(la), _heading(lb)) > NODE_MAX_ANGLE_DEG:
                skipped.append(Skipped("node", where_all, f"lanes {la.getID()} and {lb.getID()} meet at "
                                       f"{_angle_deg(_heading(la), _heading(lb)):.0f} deg (more than "
                                       f"{NODE_MAX_ANGLE_DEG:g}): an intersection, not a merge"))
                continue

            def sideways(c):
                end = _shape(c.getFromLane())[-1]
                d = end - t_start
                return abs(d[0] * t_dir[1] - d[1] * t_dir[0])

            pa, pb = la.getEdge().getPriority(), lb.getEdge().getPriority()
            if pa != pb:
                merge_c, through_c = (ca, cb) if pa < pb else (cb, ca)
            else:
                merge_c, through_c = (ca, cb) if (sideways(ca), la.getID()) > (sideways(cb), lb.getID()) else (cb, ca)
            m, t = merge_c.getFromLane(), through_c.getFromLane()
            where = f"{m.getID()} + {t.getID()} -> {target.getID()}"
            cand = _Candidate(f"node:{m.getID()}->{target.getID()}", "node", t.getEdge().getID(), where,
                              (m, t, merge_c, edge.getFromNode().getID()))
            gap = float(np.hypot(*(_shape(m)[-1] - _shape(t)[-1])))
            by_merge.setdefault(m.getID(), []).append((gap, cand))
    found = []
    for mid, options in by_merge.items():
        options.sort(key=lambda o: (o[0], o[1].key))
        found.append(options[0][1])
        for _, other in options[1:]:
            skipped.append(Skipped("node", other.where, f"lane {mid} also joins through lane "
                                   f"{options[0][1].args[1].getID()}, which is nearer; one area per joining lane"))
    return found


def _heading_start(lane: Any) -> np.ndarray:
    pts = _shape(lane)
    d = pts[1] - pts[0] if len(pts) > 1 else np.array([1.0, 0.0])
    return d / max(float(np.hypot(*d)), 1e-9)


def find_areas(path: Path, net: Any) -> NetworkAreas:
    """Every merge area of a read network and every candidate skipped, with the reason."""
    skipped: list[Skipped] = []
    candidates = _lane_end_candidates(net, skipped) + _node_candidates(net, skipped)
    usable = {c.key for c in candidates}
    reasons: dict[str, str] = {}
    areas: list[MergeFrame] = []
    for _ in range(2):  # the second pass ends areas only at the next *usable* area
        areas = []
        for cand in candidates:
            if cand.key not in usable:
                continue
            stop = {c.through_edge_id for c in candidates if c.key in usable and c.key != cand.key
                    and c.through_edge_id != cand.through_edge_id}
            try:
                if cand.kind == "lane_end":
                    areas.append(_lane_end_area(path, net, *cand.args, stop))
                else:
                    areas.append(_node_area(path, net, *cand.args, stop))
            except _Unusable as why:
                reasons[cand.key] = str(why)
        if not reasons.keys() & usable:
            break
        usable -= reasons.keys()
    for cand in candidates:
        if cand.key in reasons:
            skipped.append(Skipped(cand.kind, cand.where, reasons[cand.key]))
    downstream = {a.merge_lane_id: sum(a.through_edge_id in b.route_edges[1:] for b in areas) for a in areas}
    ordered = tuple(sorted(areas, key=lambda a: (downstream[a.merge_lane_id], a.merge_edge_id, a.merge_lane_id)))
    lefthand = bool(getattr(net, "_lefthand", False)) if hasattr(net, "_lefthand") else False
    return NetworkAreas(str(path), ordered, tuple(skipped), lefthand)


def routes_without_area(areas: tuple[MergeFrame, ...] | list[MergeFrame], routes) -> int:
    """How many of ``routes`` (each a sequence of edge ids, e.g. ``vehicle.getRoute``) pass no
    merge area: neither an area's merge lane's edges nor the edge of its through lane (the warning
    at attach, SPEC section 10)."""
    edges = set()
    for a in areas:
        edges.add(a.merge_edge_id)
        edges.add(a.through_edge_id)
        edges.update(lane.rsplit("_", 1)[0] for lane in a.merge_lane_ids + a.through_lane_ids)
    return sum(1 for route in routes if not edges.intersection(route))
