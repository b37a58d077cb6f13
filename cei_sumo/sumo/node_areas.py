"""``"node"`` merge areas (:mod:`.areas` module docstring): two lanes of normal edges joined
into one lane at a node (zipper or merge connections, no acceleration lane), and the joining
lane's side of the frame scaled so the model sees it at ``x = lw``. Lengths in m, angles in deg."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .frame import MergeFrame
from .lanes import (
    APPROACH_M, BEYOND_END_M, MAX_AREA_BEYOND_MERGE_M, MIN_MERGE_LANE_M, Skipped, _backward, _Candidate, _edges_of,
    _frame, _heading, _normal_incoming, _polyline, _radius, _road, _route, _shape, _Unusable, _via_lanes,
)

NODE_BAND_LANES = 2.0
"""A ``"node"`` area's merge lane starts where the joining lane's centre comes within this many
lane widths of the through lane's centre (:mod:`.areas` module docstring); also the largest
lateral scale. While the model moves a vehicle across, SUMO has it off the network where it is
more than 2.5 m (half a lane and a vehicle width) from both lane centres: with a scale ``k`` for
model offsets ``x`` in ``(2.5 / k, lw - 2.5 / k)``, none for ``k <= 1.56``; 3 lane widths (a
wider window) let SUMO's drivers run into CEI mergers they could not see on an OpenStreetMap
interchange."""
NODE_MAX_ANGLE_DEG = 30.0
"""Two lanes joining at a node whose directions differ by more than this form an intersection,
not a merge, deg."""
NODE_SAMPLE_M = 1.0
"""Spacing of the samples of a joining lane's offset ``c(y)``, m."""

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
    through_ids = _lanes_in(through_path, frame, 0.0, merge_len)
    by_id = {lane.getID(): lane for lane in through_path}
    starts = tuple(float(frame.to_merge(_shape(by_id[i]))[:, 1].min()) for i in through_ids)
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
        through_lane_ids=through_ids, through_lane_starts_m=starts, target_edge_id=conn.getToLane().getEdge().getID(),
        merge_lane_width_m=float(merge_lane.getWidth()), through_lane_width_m=float(through_lane.getWidth()),
        warp_y_m=tuple(float(v) for v in warp_y), warp_scale=tuple(float(v) for v in warp_k), **extra,
    )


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
