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

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .frame import STRAIGHT_TOLERANCE_M, MergeFrame
from .lanes import (  # noqa: F401  (the constants are part of this module's interface)
    APPROACH_M, BEYOND_END_M, CURVED_TOLERANCE_M, MAX_AREA_BEYOND_MERGE_M, MIN_MERGE_LANE_M, Skipped, _backward,
    _Candidate, _edges_of, _frame, _normal_incoming, _normal_onward, _polyline, _radius, _road, _route, _shape,
    _Unusable, _via_lanes,
)
from .node_areas import NODE_BAND_LANES, NODE_MAX_ANGLE_DEG, _node_area, _node_candidates  # noqa: F401

@dataclass(frozen=True)
class NetworkAreas:
    """What :func:`find_areas` found in one network."""

    net_file: str
    areas: tuple[MergeFrame, ...]
    """The usable merge areas, upstream first."""
    skipped: tuple[Skipped, ...]
    lefthand: bool = False
    """Whether the network declares ``lefthand="true"``."""


def _lane_end_area(path: Path, net: Any, edge: Any, merge_idx: int, through_idx: int, outer: tuple[int, ...],
                   stop_edges: set[str]) -> MergeFrame:
    """A ``"lane_end"`` area (module docstring): merge lane ``merge_idx`` of ``edge`` ends beside
    its continuing neighbour ``through_idx``. The merge lane is followed upstream across nodes
    while it runs beside its through lane (:func:`_side_by_side_upstream`); if that longer lane
    gives no usable area (a curve upstream, lanes that part), the edge's own part is tried."""
    merge_lane, through_lane = edge.getLanes()[merge_idx], edge.getLanes()[through_idx]
    before = _side_by_side_upstream(net, merge_lane, through_lane)
    while True:
        try:
            return _lane_end_area_from(path, net, edge, merge_idx, through_idx, outer, stop_edges, before)
        except _Unusable:
            if not before:
                raise
            before = before[1:]


def _lane_end_area_from(path: Path, net: Any, edge: Any, merge_idx: int, through_idx: int, outer: tuple[int, ...],
                        stop_edges: set[str], before: list) -> MergeFrame:
    merge_lane, through_lane = edge.getLanes()[merge_idx], edge.getLanes()[through_idx]
    reach = merge_lane.getLength() + MAX_AREA_BEYOND_MERGE_M + BEYOND_END_M
    back = APPROACH_M + sum(p[0].getLength() for p in before)
    lanes, area_lanes, upstream, ref, start, end = _road(path, net, through_lane, stop_edges, reach, back)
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


MAX_SPLIT_LANE_M = 500.0
"""A ``"lane_end"`` merge lane is followed upstream across nodes while it runs beside its through
lane on one edge (an acceleration lane split into several edges) up to this length in all; the
outer lane of a long 2-lane ramp, side by side with the inner one from the ramp's start, is
cut there, m."""


def _side_by_side_upstream(net: Any, merge_lane: Any, through_lane: Any) -> list[tuple[Any, Any, list]]:
    """The lanes before a merge lane and its through lane while they are neighbours on one
    normal edge and lead only into them (an acceleration lane mapped across several edges, as
    OpenStreetMap imports split roads at every node): ``[(merge part, through part, via lanes of
    the merge part's connection), ...]``, upstream first; empty for an acceleration lane that
    starts at its edge (``--ramps.guess``)."""
    out: list[tuple[Any, Any, list]] = []
    m, t, length = merge_lane, through_lane, merge_lane.getLength()
    while True:
        into_m = _normal_incoming(m)
        if len(into_m) != 1:
            break
        p = into_m[0].getFromLane()
        if length + p.getLength() > MAX_SPLIT_LANE_M:
            break
        qs = [c.getFromLane() for c in _normal_incoming(t) if c.getFromLane().getEdge() is p.getEdge()]
        if (not qs or abs(qs[0].getIndex() - p.getIndex()) != 1 or p.getEdge() is m.getEdge()
                or len(_normal_onward(p)) != 1 or any(q[0].getEdge() is p.getEdge() for q in out)):
            break
        out.insert(0, (p, qs[0], _via_lanes(net, into_m[0])))
        length += p.getLength()
        m, t = p, qs[0]
    return out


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


def area_edges(areas) -> frozenset[str]:
    """Every normal edge a vehicle must pass to be taken over in one of ``areas``: the edges of
    their merge lanes' and through lanes' paths (merge edges, through edges)."""
    edges = set()
    for a in areas:
        edges.update((a.merge_edge_id, a.through_edge_id))
        edges.update(lane.rsplit("_", 1)[0] for lane in a.merge_lane_ids + a.through_lane_ids)
    return frozenset(edges)


def routes_without_area(areas, routes) -> int:
    """How many of ``routes`` (each a sequence of edge ids, e.g. ``vehicle.getRoute(id)``) pass no
    merge area of ``areas`` (:func:`area_edges`): their vehicles are never driven (the warning at
    attach, SPEC section 10)."""
    edges = area_edges(areas)
    return sum(1 for route in routes if edges.isdisjoint(route))
