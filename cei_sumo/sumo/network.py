"""The merge network: read it with sumolib, derive the merge frame, build it with netconvert.

Frames (``shared/SPEC.md`` section 1; all lengths in m, angles in rad):

- **Network frame**: SUMO's network coordinates ``(x_net, y_net)`` as in the ``.net.xml``
  (netconvert run with ``--offset.disable-normalization``, so they equal the node coordinates
  of the sources). Headings ``theta_net`` are counter-clockwise from ``+x_net``. (SUMO's own
  vehicle angle, degrees clockwise from north, is the bridge's business, SPEC section 1.)
- **Merge frame** (the paper's): ``y`` longitudinal along the driving direction, ``y = 0`` at the
  start of the merge lane; ``x`` lateral, through-lane centre at ``x = 0``, merge-lane centre at
  ``x = +lw`` (the merge lane is on the driver's right). Headings ``theta`` counter-clockwise
  from merge ``+x``; ``theta = pi/2`` drives along the road.

The frames are derived from the network itself, never from constants (SPEC sections 1 and 10),
so a rotated or shifted copy of the network gives the same merge-frame results. A network holds
one or more **merge areas** (:func:`read_merge_areas`), each with its own :class:`MergeFrame`:

1. **Merge lane**: the rightmost lane (SUMO index 0) of a normal edge with ``k >= 2`` lanes that
   has no onward connection while its left neighbour (index 1, the **through lane**) continues:
   an acceleration lane (``netconvert --ramps.guess`` builds an ``...-AddedOnRampEdge`` with one
   lane more than the road) or a lane drop. Lanes further left stay SUMO's.
2. **Through road**: the through lane's connections followed downstream (the straightest one
   where there are several; through internal lanes where the network has them), until the road
   ends, the next area's merge edge starts, or ``MAX_AREA_BEYOND_MERGE_M`` beyond the merge lane;
   its normal edges are ``route_edges``. The area ends there (``road_length_m``).
3. **Reference line**: the through lane's centre line from ``APPROACH_M`` upstream of the merge
   edge (its straightest predecessors) to ``BEYOND_END_M`` beyond the area's end, normal and
   internal lanes as SUMO has them. If every point lies within ``STRAIGHT_TOLERANCE_M`` (1 cm)
   of the line from the through lane's first point to the area's end, the frame is that straight
   line (affine: ``along_net`` from start to end, ``lateral_net`` turned -90 degrees); otherwise
   it is the curvilinear frame of :mod:`.frame`, refused below ``MIN_RADIUS_M`` (250 m).
4. ``origin_net`` is the foot of the merge lane's first shape point on the reference line;
   ``lane_width_m`` the merge lane's measured offset (checked against the lanes' ``width``
   attributes: the model's lane width follows the network, 3.2 m with netconvert's defaults);
   ``merge_lane_length_m`` the ``y`` of its last point.
5. ``perceived_edges`` (the plugin reads vehicles there) and ``ramp_edges`` (edges leading onto
   the merge lane) are the ids the plugin needs, so it never reads the network again.

Candidates that give no usable area are skipped with a warning when others are usable; without
any, ``NetworkError`` names the first ``LISTED_CANDIDATES`` candidates and why.
"""

from __future__ import annotations

import math
import subprocess
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .frame import MIN_RADIUS_M, STRAIGHT_TOLERANCE_M, MergeFrame

CURVED_TOLERANCE_M = 0.05
"""Largest scatter of the merge lane's offset from the through lane on a curved road, m
(netconvert offsets lane shapes at the polyline's vertices, the frame's normal is smoothed)."""
NETCONVERT_OPTIONS: tuple[str, ...] = (
    "--offset.disable-normalization", "true",  # keep node coordinates as written (SPEC 9)
    "--no-internal-links", "true",  # no 0.1 m internal lane with a zero-length shape
    "--no-turnarounds", "true",  # one-way road: no U-turn connections
    "--junctions.corner-detail", "0",  # no rounded junction corners
    "--default.lanewidth", "3.5",  # lane width where an edge gives none (Table I)
    "--precision", "6",  # the default 2 decimals round a rotated network's shapes to 1 cm
)
"""netconvert options used by ``build_network`` for ``*.nod.xml``/``*.edg.xml`` sources; the same
as ``networks/merge/merge.netccfg``. The merge node itself needs ``radius="0"`` in the sources.
Networks built otherwise (netconvert's defaults, internal links, ``--ramps.guess``) are read as
well: these options only reproduce the packaged networks."""

APPROACH_M = 250.0
"""How far upstream of a merge lane's start the frame's reference line and the perceived edges
reach (through road and ramp), m."""
BEYOND_END_M = 250.0
"""How far the reference line and the perceived edges reach beyond the end of an area, m."""
MAX_AREA_BEYOND_MERGE_M = 1000.0
"""An area ends at most this far beyond the end of its merge lane (on a long road), m."""
LISTED_CANDIDATES = 5
"""How many candidate edges an error message names at most."""


class NetworkError(ValueError):
    """A network file that cannot be read or has no usable merge area.

    The message is one line: ``<file>: <what is wrong>``.
    """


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


def _read_net(path: Path) -> Any:
    if not path.is_file():
        raise NetworkError(f"{path}: network file not found")
    import sumolib  # deferred: keep ``import cei_sumo`` cheap

    try:
        return sumolib.net.readNet(str(path), withInternal=True)
    except Exception as exc:  # sax parse errors, truncated files, wrong content
        detail = " ".join(str(exc).split())
        raise NetworkError(
            f"{path}: cannot read as a SUMO network ({type(exc).__name__}: {detail})"
        ) from None


def _candidates(net: Any) -> list[Any]:
    """Normal edges with >= 2 lanes whose rightmost lane ends while its left neighbour continues."""
    found = []
    for edge in net.getEdges(withInternal=False):
        lanes = edge.getLanes()
        if edge.getFunction() == "" and len(lanes) >= 2 and not _normal_onward(lanes[0]) and _normal_onward(lanes[1]):
            found.append(edge)
    return sorted(found, key=lambda e: e.getID())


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
    """A candidate edge that gives no merge area (the reason is the message)."""


def _area(path: Path, net: Any, edge: Any, stop_edges: set[str]) -> MergeFrame:
    merge_lane, through_lane = edge.getLanes()[0], edge.getLanes()[1]
    reach = merge_lane.getLength() + MAX_AREA_BEYOND_MERGE_M + BEYOND_END_M
    lanes, area_lanes = _forward(net, through_lane, stop_edges, reach)
    upstream = _backward(net, through_lane, APPROACH_M)
    ref = _polyline(upstream + lanes)
    start, merge_pts = _shape(through_lane)[0], _shape(merge_lane)
    nxt = [lane for lane in lanes[len(area_lanes):] if lane.getEdge().getID() in stop_edges]
    # the area ends where the next area's merge lane starts, else at the end of the road
    end = _shape(nxt[0].getEdge().getLanes()[0])[0] if nxt else _polyline(area_lanes)[-1]
    axis = end - start
    axis_len = float(np.hypot(*axis))
    if axis_len < 1e-6:
        raise _Unusable(f"the through road starting at lane {through_lane.getID()} has no length")
    along = axis / axis_len
    lateral = np.array([along[1], -along[0]])  # along turned by -90 deg: the driver's right
    straight = np.abs((ref - start) @ lateral).max() <= STRAIGHT_TOLERANCE_M
    if straight:
        origin = start + float((merge_pts[0] - start) @ along) * along
        extra = {}
    else:
        probe = MergeFrame(str(path), (0.0, 0.0), (1.0, 0.0), (0.0, -1.0), 1.0, 1.0, 1.0, edge.getID(),
                           merge_lane.getID(), through_lane.getID(), (), tuple(map(tuple, ref)))
        s0, _ = probe._curve.project(merge_pts[:1])
        s0 = float(s0[0])
        phi = float(probe._curve.phi(np.array([s0]))[0])
        origin = probe._curve.point(np.array([s0]))[0]
        along = np.array([math.cos(phi), math.sin(phi)])
        lateral = np.array([along[1], -along[0]])
        extra = {"reference_net": tuple((float(a), float(b)) for a, b in ref), "origin_s_m": s0}
    frame = MergeFrame(str(path), (float(origin[0]), float(origin[1])), (float(along[0]), float(along[1])),
                       (float(lateral[0]), float(lateral[1])), 1.0, 1.0, 1.0, edge.getID(), merge_lane.getID(),
                       through_lane.getID(), (), **extra)
    radius = math.inf
    if not straight:
        kappa = frame._curve.max_curvature(frame.origin_s_m, frame.origin_s_m + float(frame.to_merge(end)[1]))
        radius = 1.0 / kappa if kappa > 0 else math.inf
        if radius < MIN_RADIUS_M:
            raise _Unusable(f"the through road curves with a radius of {radius:.0f} m; the merge frame needs "
                            f">= {MIN_RADIUS_M:g} m (cei_sumo.sumo.frame.MIN_RADIUS_M)")
    offsets_y = frame.to_merge(merge_pts)
    measured = float(offsets_y[:, 0].mean() if straight else np.median(offsets_y[:, 0]))
    nominal = 0.5 * (merge_lane.getWidth() + through_lane.getWidth())
    tol = STRAIGHT_TOLERANCE_M if straight else CURVED_TOLERANCE_M
    if np.abs(offsets_y[:, 0] - measured).max() > tol:
        raise _Unusable(f"merge lane {merge_lane.getID()} is not parallel to the through lane "
                        f"(offsets {offsets_y[:, 0].min():.3f} to {offsets_y[:, 0].max():.3f} m)")
    if measured <= 0.0:
        raise _Unusable(f"merge lane {merge_lane.getID()} lies left of the through lane; the merge frame needs "
                        "right-hand traffic (merge lane on the driver's right)")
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
    route = []
    for lane in area_lanes:
        e = lane.getEdge()
        if e.getFunction() == "" and e.getID() not in route:
            route.append(e.getID())
    ramp = _backward(net, merge_lane, APPROACH_M, first=False)
    onto_merge = {c.getFromLane().getEdge().getID() for c in merge_lane.getIncomingConnections()}
    perceived = []
    for lane in upstream + lanes + ramp + [merge_lane]:
        if lane.getEdge().getID() not in perceived:
            perceived.append(lane.getEdge().getID())
    return MergeFrame(
        net_file=str(path), origin_net=frame.origin_net, along_net=frame.along_net,
        lateral_net=frame.lateral_net, lane_width_m=spacing, merge_lane_length_m=merge_len,
        road_length_m=road_len, merge_edge_id=edge.getID(), merge_lane_id=merge_lane.getID(),
        through_lane_id=through_lane.getID(), route_edges=tuple(route), min_radius_m=radius,
        perceived_edges=tuple(perceived),
        ramp_edges=tuple(sorted(onto_merge | {lane.getEdge().getID() for lane in ramp} | {edge.getID()})),
        **extra,
    )


def read_merge_areas(path: str | Path) -> tuple[MergeFrame, ...]:
    """Every merge area of a SUMO ``.net.xml`` (module docstring), upstream areas first.

    Candidates that give no usable area (a curve tighter than ``MIN_RADIUS_M``, lanes not
    parallel, left-hand traffic) are skipped with a ``UserWarning`` when others are usable.
    Raises ``NetworkError`` (one line naming the file) for a missing or unreadable file or a
    network without a usable merge area.
    """
    path = Path(path).resolve()
    net = _read_net(path)
    candidates = _candidates(net)
    if not candidates:
        raise NetworkError(f"{path}: no merge lane found (expected an edge with >= 2 lanes whose rightmost lane "
                           f"ends while its left neighbour continues onto a following edge){_no_merge_hint(net)}")
    usable, reasons = {e.getID() for e in candidates}, {}
    for _ in range(2):  # the second pass ends areas only at the next *usable* area
        areas = []
        for edge in candidates:
            if edge.getID() not in usable:
                continue
            try:
                areas.append(_area(path, net, edge, usable - {edge.getID()}))
            except _Unusable as why:
                reasons[edge.getID()] = str(why)
        if not reasons.keys() & usable:
            break
        usable -= reasons.keys()
    if not areas:
        listed = "; ".join(f"{eid}: {why}" for eid, why in list(reasons.items())[:LISTED_CANDIDATES])
        more = f" (and {len(reasons) - LISTED_CANDIDATES} more)" if len(reasons) > LISTED_CANDIDATES else ""
        raise NetworkError(f"{path}: no usable merge area among {len(candidates)} candidate edge(s): {listed}{more}")
    if reasons:
        warnings.warn(f"{path}: merge area(s) skipped: " + "; ".join(f"{k}: {v}" for k, v in reasons.items()),
                      stacklevel=2)
    downstream = {a.merge_edge_id: sum(a.merge_edge_id in b.route_edges[1:] for b in areas) for a in areas}
    return tuple(sorted(areas, key=lambda a: (downstream[a.merge_edge_id], a.merge_edge_id)))


def read_merge_network(path: str | Path) -> MergeFrame:
    """The first (most upstream) merge area of a SUMO ``.net.xml``: the frame of a pair run.

    See :func:`read_merge_areas` (the plugin uses every area) for the errors raised.
    """
    return read_merge_areas(path)[0]


def _no_merge_hint(net: Any) -> str:
    """What the network has instead of a merge lane, for the error message ('' if nothing useful)."""
    for edge in net.getEdges(withInternal=False):
        if edge.getFunction() != "":
            continue
        feeders = sorted({c.getFrom().getID() for lane in edge.getLanes() for c in lane.getIncomingConnections()
                          if c.getFrom().getFunction() == ""})
        if len(feeders) >= 2 and len(edge.getLanes()) == 1:
            return (f"; edges {' and '.join(feeders)} join edge {edge.getID()} at node "
                    f"{edge.getFromNode().getID()} without an acceleration lane: vehicles on different edges "
                    "cannot change lanes into each other, so model the acceleration lane as the rightmost lane "
                    "of an edge that the ramp feeds (netconvert --ramps.guess builds one; see networks/onramp)")
    multi = sorted(e.getID() for e in net.getEdges(withInternal=False) if len(e.getLanes()) >= 2)
    if multi:
        more = f" and {len(multi) - LISTED_CANDIDATES} more" if len(multi) > LISTED_CANDIDATES else ""
        return (f"; edges with >= 2 lanes: {', '.join(multi[:LISTED_CANDIDATES])}{more}, "
                "but in none of them the rightmost lane ends")
    return ""


def netconvert_binary() -> str:
    """Path of the ``netconvert`` executable (``NETCONVERT_BINARY``, ``SUMO_HOME``, the
    ``eclipse-sumo`` wheel, then ``PATH``), via ``sumolib.checkBinary``."""
    import shutil

    import sumolib

    found = sumolib.checkBinary("netconvert")
    if Path(found).is_file():
        return found
    return shutil.which("netconvert") or found


def _one(source_dir: Path, pattern: str) -> Path | None:
    matches = sorted(source_dir.glob(pattern))
    if len(matches) > 1:
        names = ", ".join(m.name for m in matches)
        raise NetworkError(f"{source_dir}: several {pattern} files ({names}); expected one")
    return matches[0] if matches else None


def build_network(source_dir: str | Path, output: str | Path | None = None) -> Path:
    """Run netconvert on the network sources of a folder and return the ``.net.xml`` written.

    With a ``*.netccfg`` in the folder: ``netconvert -c <cfg> -o <output>``. Otherwise the folder
    needs one ``*.nod.xml`` and one ``*.edg.xml`` (optionally one ``*.con.xml`` and one
    ``*.typ.xml``), converted with ``NETCONVERT_OPTIONS``. ``output`` defaults to
    ``<folder>/<stem>.net.xml``, ``<stem>`` being the name of the config or node file without its
    suffix. Raises ``NetworkError`` (naming the folder) if sources are missing or netconvert fails.
    """
    source_dir = Path(source_dir).resolve()
    if not source_dir.is_dir():
        raise NetworkError(f"{source_dir}: network source folder not found")
    cfg = _one(source_dir, "*.netccfg")
    if cfg is not None:
        stem = cfg.name[: -len(".netccfg")]
        args = ["-c", cfg.name]
    else:
        nod, edg = _one(source_dir, "*.nod.xml"), _one(source_dir, "*.edg.xml")
        if nod is None or edg is None:
            raise NetworkError(
                f"{source_dir}: no network sources (expected a *.netccfg, or a *.nod.xml and a *.edg.xml)"
            )
        stem = nod.name[: -len(".nod.xml")]
        args = ["-n", nod.name, "-e", edg.name]
        for flag, pattern in (("-x", "*.con.xml"), ("-t", "*.typ.xml")):
            extra = _one(source_dir, pattern)
            if extra is not None:
                args += [flag, extra.name]
        args += list(NETCONVERT_OPTIONS)
    out = Path(output).resolve() if output is not None else source_dir / f"{stem}.net.xml"
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [netconvert_binary(), *args, "-o", str(out)]
    try:
        proc = subprocess.run(cmd, cwd=source_dir, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise NetworkError(f"{source_dir}: cannot run netconvert ({exc})") from None
    if proc.returncode != 0 or not out.is_file():
        lines = [ln.strip() for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        detail = "; ".join(lines[-3:]) or "no output"
        raise NetworkError(f"{source_dir}: netconvert failed (exit code {proc.returncode}): {detail}")
    return out


def default_network() -> Path:
    """The packaged merge network ``networks/merge/merge.net.xml`` (installed package data or the
    source tree, :mod:`cei_sumo.resources`); not checked for existence here."""
    from ..resources import network_path

    return network_path("default")
