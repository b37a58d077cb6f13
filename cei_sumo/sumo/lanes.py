"""Walking a SUMO network's lanes for the merge areas (:mod:`.areas`, :mod:`.node_areas`): lanes
onward and upstream (normal and internal), centre lines joined into one polyline, the bare merge
frame along a through road, and what a skipped candidate keeps. Lengths in m."""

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


def _road(path: Path, net: Any, through_lane: Any, stop_edges: set[str], reach_m: float, back_m: float = APPROACH_M):
    """The through road of an area: ``(lanes, area_lanes, upstream, ref, start, end)``: lanes
    downstream of the through lane (and the prefix up to the next area), straightest lanes
    ``back_m`` upstream, the reference polyline, the through lane's first point and the area's
    end point."""
    lanes, area_lanes = _forward(net, through_lane, stop_edges, reach_m)
    upstream = _backward(net, through_lane, back_m)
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
