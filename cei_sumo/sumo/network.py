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

The frame is derived from the network itself, never from constants (SPEC section 1), so a
rotated or shifted copy of the network gives the same merge-frame results:

1. The merge edge is the one normal edge with two lanes whose right lane (SUMO index 0, the
   merge lane) has no onward connection while its left lane (index 1, the through lane) has.
2. The through road follows the through lane's connections (preferring straight ``dir="s"``
   ones) until a lane has none: those edges are ``route_edges``.
3. ``along_net`` is the unit vector from the first point of the through lane's shape on the merge
   edge to the last point of the through road; ``lateral_net`` is ``along_net`` turned by
   -90 degrees (to the driver's right), so the frame is a proper rotation: turning
   ``lateral_net`` by +90 degrees gives ``along_net``.
4. Every shape point of the through road must lie on that line and every point of the merge lane
   on a parallel line, within ``STRAIGHT_TOLERANCE_M`` (1 cm); otherwise ``NetworkError``:
   the merge frame needs a straight road.
5. ``lane_width_m`` is the measured distance between the two centre lines (checked against
   the lanes' ``width`` attributes); ``origin_net`` is the through-lane centre line at the
   projection of the merge lane's first shape point; ``merge_lane_length_m`` and
   ``road_length_m`` are the projections of the merge lane's and the through road's last shape
   points on the road axis.

Internal (junction) lanes are ignored for the geometry: netconvert gives them degenerate shapes
on a ``radius="0"`` node, and the packaged networks are built without them
(``--no-internal-links``, see ``NETCONVERT_OPTIONS``).
"""

from __future__ import annotations

import math
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cei_sumo.params import TrackParams

STRAIGHT_TOLERANCE_M = 0.01
"""Largest lateral deviation of a lane-shape point from its straight centre line, m. Also the
largest allowed mismatch between the measured lane spacing and the lanes' width attributes."""

NETCONVERT_OPTIONS: tuple[str, ...] = (
    "--offset.disable-normalization", "true",  # keep node coordinates as written (SPEC 9)
    "--no-internal-links", "true",  # no 0.1 m internal lane with a zero-length shape
    "--no-turnarounds", "true",  # one-way road: no U-turn connections
    "--junctions.corner-detail", "0",  # no rounded junction corners
    "--default.lanewidth", "3.5",  # lane width where an edge gives none (Table I)
    "--precision", "6",  # the default 2 decimals round a rotated network's shapes to 1 cm
)
"""netconvert options used by ``build_network`` for ``*.nod.xml``/``*.edg.xml`` sources; the same
as ``networks/merge/merge.netccfg``. The merge node itself needs ``radius="0"`` in the sources."""


class NetworkError(ValueError):
    """A network file that cannot be read or has no usable merge frame.

    The message is one line: ``<file>: <what is wrong>``.
    """


@dataclass(frozen=True)
class MergeFrame:
    """The merge frame of a SUMO network (SPEC section 1), derived by ``read_merge_network``.

    Network-frame quantities end in ``_net``; lengths in m, headings in rad.
    """

    net_file: str
    """The ``.net.xml`` the frame was read from (resolved path)."""
    origin_net: tuple[float, float]
    """Network coordinates of merge-frame ``(x, y) = (0, 0)``: the through-lane centre line at the
    start of the merge lane."""
    along_net: tuple[float, float]
    """Unit vector (network frame) of merge-frame ``+y``: the driving direction."""
    lateral_net: tuple[float, float]
    """Unit vector (network frame) of merge-frame ``+x``: toward the merge lane (driver's right)."""
    lane_width_m: float
    """``lw``: distance between the through-lane and merge-lane centre lines, m."""
    merge_lane_length_m: float
    """``l_ml``: merge-frame ``y`` of the end of the merge lane, m."""
    road_length_m: float
    """Merge-frame ``y`` of the end of the through road, m."""
    merge_edge_id: str
    """The 2-lane edge that carries the merge lane and the through lane."""
    merge_lane_id: str
    """SUMO lane index 0 of the merge edge: ends at ``y = l_ml``."""
    through_lane_id: str
    """SUMO lane index 1 of the merge edge: continues onto the rest of the through road."""
    route_edges: tuple[str, ...]
    """Edges from the merge edge to the end of the through road, in driving order."""

    def _rotation(self) -> np.ndarray:
        """2x2 matrix whose rows are the merge axes (x, y) expressed in network coordinates."""
        return np.array([self.lateral_net, self.along_net], dtype=float)

    def to_merge(self, xy_net: Any) -> np.ndarray:
        """Network ``(..., 2)`` points ``(x_net, y_net)`` -> merge-frame ``(..., 2)`` ``(x, y)``, m."""
        p = _as_points(xy_net, "xy_net")
        return (p - np.asarray(self.origin_net)) @ self._rotation().T

    def to_net(self, xy_merge: Any) -> np.ndarray:
        """Merge-frame ``(..., 2)`` points ``(x, y)`` -> network ``(..., 2)`` ``(x_net, y_net)``, m."""
        p = _as_points(xy_merge, "xy_merge")
        return p @ self._rotation() + np.asarray(self.origin_net)

    @property
    def lateral_angle_net_rad(self) -> float:
        """Network heading (CCW from ``+x_net``) of merge-frame ``+x``, rad."""
        return math.atan2(self.lateral_net[1], self.lateral_net[0])

    def heading_to_net(self, theta: Any) -> Any:
        """Merge-frame heading (CCW from merge ``+x``) -> network heading (CCW from ``+x_net``).

        Vectorised; the result is wrapped to ``[-pi, pi]``, rad.
        """
        t = np.asarray(theta, dtype=float) + self.lateral_angle_net_rad
        return np.arctan2(np.sin(t), np.cos(t))

    def heading_to_merge(self, theta_net: Any) -> Any:
        """Network heading (CCW from ``+x_net``) -> merge-frame heading (CCW from merge ``+x``).

        Vectorised; the result is wrapped to ``[-pi, pi]``, rad.
        """
        t = np.asarray(theta_net, dtype=float) - self.lateral_angle_net_rad
        return np.arctan2(np.sin(t), np.cos(t))

    def track(self) -> TrackParams:
        """The road as ``TrackParams`` (lane width, merge-lane length, road length), m."""
        return TrackParams(
            lane_width_m=self.lane_width_m,
            merge_lane_length_m=self.merge_lane_length_m,
            road_length_m=self.road_length_m,
        )

    def lane_index_at(self, x_merge: float) -> int:
        """SUMO lane index of the merge edge whose centre is nearest to merge-frame ``x``, m.

        0 (merge lane, centre ``x = lw``) for ``x > lw / 2``, else 1 (through lane, ``x = 0``);
        the lane marking ``x = lw / 2`` itself counts as the through lane.
        """
        return 0 if float(x_merge) > self.lane_width_m / 2.0 else 1


def _as_points(xy: Any, name: str) -> np.ndarray:
    p = np.asarray(xy, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise ValueError(f"{name}: expected an array of shape (..., 2), got shape {p.shape}")
    return p


def _normal_onward(lane: Any) -> list[Any]:
    """Connections of a lane that lead to a lane of a normal (non-internal) edge."""
    return [c for c in lane.getOutgoing() if c.getToLane().getEdge().getFunction() == ""]


def _shape(lane: Any) -> np.ndarray:
    return np.asarray(lane.getShape(), dtype=float).reshape(-1, 2)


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


def _find_merge_edge(path: Path, net: Any) -> Any:
    candidates = []
    for edge in net.getEdges(withInternal=False):
        if edge.getFunction() != "" or len(edge.getLanes()) != 2:
            continue
        right, left = edge.getLanes()  # SUMO lane index 0 = rightmost
        if not _normal_onward(right) and _normal_onward(left):
            candidates.append(edge)
    if not candidates:
        raise NetworkError(
            f"{path}: no merge lane found (expected a 2-lane edge whose right lane ends "
            f"while its left lane continues onto a following edge){_no_merge_hint(net)}"
        )
    if len(candidates) > 1:
        ids = ", ".join(sorted(e.getID() for e in candidates))
        raise NetworkError(f"{path}: several candidate merge edges ({ids}); expected exactly one")
    return candidates[0]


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
                    "cannot change lanes into each other, so model the acceleration lane as the right lane "
                    "of a 2-lane edge that the ramp feeds (see networks/onramp)")
    counts = sorted({len(e.getLanes()) for e in net.getEdges(withInternal=False) if e.getFunction() == ""})
    if counts and max(counts) > 2:
        return f"; the network's edges have {', '.join(map(str, counts))} lanes (the CEI merge frame has two)"
    return ""


def _follow_through_road(path: Path, through_lane: Any) -> list[Any]:
    """The through lane and the lanes it continues onto, until one has no onward connection."""
    lanes = [through_lane]
    seen = {through_lane.getEdge().getID()}
    while True:
        onward = _normal_onward(lanes[-1])
        if not onward:
            return lanes
        if len(onward) > 1:
            onward = [c for c in onward if c.getDirection() == "s"]
        if len(onward) != 1:
            raise NetworkError(
                f"{path}: through lane {lanes[-1].getID()} does not continue onto exactly one "
                "straight lane; the merge frame needs a single through road"
            )
        nxt = onward[0].getToLane()
        if nxt.getEdge().getID() in seen:
            raise NetworkError(f"{path}: the through road loops back onto edge {nxt.getEdge().getID()}")
        seen.add(nxt.getEdge().getID())
        lanes.append(nxt)


def read_merge_network(path: str | Path) -> MergeFrame:
    """Read a SUMO ``.net.xml`` and derive its merge frame (SPEC section 1; module docstring).

    Raises ``NetworkError`` (one line naming the file) for a missing or unreadable file, a
    network without a merge lane, or a road that is not straight.
    """
    path = Path(path).resolve()
    net = _read_net(path)
    merge_edge = _find_merge_edge(path, net)
    merge_lane, through_lane = merge_edge.getLanes()
    through = _follow_through_road(path, through_lane)

    start = _shape(through_lane)[0]
    end = _shape(through[-1])[-1]
    axis = end - start
    axis_len = float(np.hypot(*axis))
    if axis_len < 1e-6:
        raise NetworkError(f"{path}: the through road starting at lane {through_lane.getID()} has no length")
    along = axis / axis_len
    lateral = np.array([along[1], -along[0]])  # along turned by -90 deg: the driver's right

    for lane in through:
        dev = np.abs((_shape(lane) - start) @ lateral).max()
        if dev > STRAIGHT_TOLERANCE_M:
            raise NetworkError(
                f"{path}: lane {lane.getID()} deviates {dev:.3f} m from the through road's axis; "
                "the merge frame needs a straight road"
            )
    merge_pts = _shape(merge_lane)
    offsets = (merge_pts - start) @ lateral
    spacing = float(offsets.mean())
    if np.abs(offsets - spacing).max() > STRAIGHT_TOLERANCE_M:
        raise NetworkError(
            f"{path}: merge lane {merge_lane.getID()} is not parallel to the through lane; "
            "the merge frame needs a straight road"
        )
    if spacing <= 0.0:
        raise NetworkError(
            f"{path}: merge lane {merge_lane.getID()} lies left of the through lane; the merge frame "
            "needs right-hand traffic (merge lane on the driver's right)"
        )
    nominal = 0.5 * (merge_lane.getWidth() + through_lane.getWidth())
    if abs(spacing - nominal) > STRAIGHT_TOLERANCE_M:
        raise NetworkError(
            f"{path}: lane centres are {spacing:.3f} m apart but the lane widths are "
            f"{merge_lane.getWidth():g} and {through_lane.getWidth():g} m"
        )

    along_pos = (merge_pts - start) @ along
    y0 = float(along_pos[0])
    origin = start + y0 * along
    merge_len = float(along_pos[-1]) - y0
    road_len = axis_len - y0
    if merge_len <= 0.0 or road_len < merge_len:
        raise NetworkError(
            f"{path}: merge lane {merge_lane.getID()} has length {merge_len:.3f} m and the through "
            f"road {road_len:.3f} m; expected 0 < merge lane <= through road"
        )
    return MergeFrame(
        net_file=str(path),
        origin_net=(float(origin[0]), float(origin[1])),
        along_net=(float(along[0]), float(along[1])),
        lateral_net=(float(lateral[0]), float(lateral[1])),
        lane_width_m=spacing,
        merge_lane_length_m=merge_len,
        road_length_m=road_len,
        merge_edge_id=merge_edge.getID(),
        merge_lane_id=merge_lane.getID(),
        through_lane_id=through_lane.getID(),
        route_edges=tuple(lane.getEdge().getID() for lane in through),
    )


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
    """The packaged merge network ``networks/merge/merge.net.xml`` of the source tree.

    Located relative to this file (``<repo>/cei_sumo/sumo/network.py``); not checked for
    existence here (``read_merge_network`` reports a missing file).
    """
    return Path(__file__).resolve().parents[2] / "networks" / "merge" / "merge.net.xml"
