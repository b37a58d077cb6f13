"""The merge frame of one merge area: a curvilinear frame along the through lane (SPEC section 10).

Pure numpy (no SUMO). :mod:`.network` derives a :class:`MergeFrame` from a network file; this
module only does the geometry.

**Reference line.** The centre line of the through lane as SUMO has it: the lane shapes of the
through road (normal and internal lanes) joined into one polyline ``P(s)``, ``s`` = arc length.
It is extended beyond both ends along the end segments' directions. A road whose reference
points all lie within ``STRAIGHT_TOLERANCE_M`` of one straight line is represented by that
line alone (two points), which is exactly the affine frame of a straight road.

**Frame.** ``y = s - s_origin`` (``s_origin``: the foot of the merge lane's first shape point);
``x`` = signed offset along the *smoothed* right normal ``n(s) = (sin phi(s), -cos phi(s))``,
positive toward the merge lane. ``phi(s)`` is the direction of the polyline averaged over a
window of ``SMOOTHING_WINDOW_M`` centred at ``s`` (exact integral of the piecewise-constant
segment directions): it is continuous in ``s``, so headings do not jump at shape points, and
it equals the polyline's direction away from its vertices. Points with ``x = 0`` lie exactly on
SUMO's lane centre line.

- world -> frame: ``p = P(s) + x n(s)``; the inverse solves ``(p - P(s)) . t(s) = 0`` for ``s``
  (``t`` the smoothed tangent) by Newton's method from the nearest point of the polyline.
- headings: ``theta = theta_net - phi(s) + pi/2`` (``theta = pi/2``: along the road).

**Left-side areas** (``side = "left"``: a merge lane left of its through lane, a ``lefthand``
network) mirror the frame: ``x`` is the offset along the *left* normal, so ``x`` stays positive
toward the merge lane, and ``theta = pi/2 - (theta_net - phi(s))``. The model is unchanged (its
physics is symmetric under the reflection).

**Lateral scale of ``"node"`` areas** (:mod:`.areas`): on the merge lane's side (``x > 0``) the
offset ``u`` along the normal is divided by ``k(y) >= 1`` (``warp_y_m``/``warp_scale``, linear in
between, ``k = 1`` beyond the table's end): ``x = u / k(y)``. ``k`` is the joining lane's real
offset over ``lw``, so that lane's centre is at ``x = lw``. ``y`` is unchanged, so the mapping
round-trips exactly; headings follow the Jacobian, ``dx = (du - x k'(y) dy) / k``.

**What the model approximates** (stated, not corrected): the CEI model (bicycle, beliefs,
risks) runs in ``(x, y)`` as if the road were straight. On a curve of radius ``R`` a lateral
offset ``x`` changes path lengths by the factor ``1 - x/R`` (0.35 % at ``R = 1 km``,
``x = 3.5 m``), and the curve's own lateral acceleration ``v^2/R`` (0.77 m/s^2 at 27.8 m/s,
``R = 1 km``) is not felt by the model. Radii below ``MIN_RADIUS_M`` are refused by
:mod:`.network`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..params import TrackParams

STRAIGHT_TOLERANCE_M = 0.01
"""Largest lateral deviation of a reference point from one straight line for the road to count as
straight (affine frame), m. Also the largest allowed scatter of the merge lane's offset."""
SMOOTHING_WINDOW_M = 20.0
"""Arc length over which the reference line's direction is averaged (module docstring), m."""
RADIUS_WINDOW_M = 50.0
"""Arc length over which a curve's radius is measured for the ``MIN_RADIUS_M`` check, m."""
MIN_RADIUS_M = 250.0
"""Smallest radius of the (smoothed) reference line accepted for a merge area, m."""
NEWTON_ITERATIONS = 6
"""Newton iterations of the world -> frame projection (converges to < 1e-9 m in 2-3)."""


class _Curve:
    """The reference polyline with its smoothed direction; arrays only, built once per frame."""

    def __init__(self, points: np.ndarray):
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        seg = np.diff(p, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        self.p = p
        self.s = np.concatenate([[0.0], np.cumsum(length)])
        self.t = seg / length[:, None]
        self.angle = np.unwrap(np.arctan2(self.t[:, 1], self.t[:, 0]))
        self.straight = len(p) == 2
        # F(s) = integral of the segment direction from 0 to s, at the vertices (linear in between)
        self.F = np.concatenate([[0.0], np.cumsum(self.angle * length)])
        self.h = 0.5 * SMOOTHING_WINDOW_M

    # -- along the line ----------------------------------------------------------------------

    def _segment(self, s: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.t) - 1)

    def point(self, s: np.ndarray) -> np.ndarray:
        """``P(s)`` (extended linearly beyond both ends), network frame."""
        i = self._segment(s)
        return self.p[i] + (s - self.s[i])[..., None] * self.t[i]

    def _F(self, s: np.ndarray) -> np.ndarray:
        f = np.interp(s, self.s, self.F)
        f = np.where(s < 0.0, s * self.angle[0], f)
        return np.where(s > self.s[-1], self.F[-1] + (s - self.s[-1]) * self.angle[-1], f)

    def phi(self, s: np.ndarray) -> np.ndarray:
        """Smoothed direction (CCW from ``+x_net``) at arc length ``s``, rad."""
        if self.straight:
            return np.full(np.shape(s), self.angle[0])
        return (self._F(s + self.h) - self._F(s - self.h)) / (2.0 * self.h)

    def raw_angle(self, s: np.ndarray) -> np.ndarray:
        return self.angle[self._segment(s)]

    def dphi(self, s: np.ndarray) -> np.ndarray:
        """``d phi / d s``: the smoothed curvature, 1/m."""
        if self.straight:
            return np.zeros(np.shape(s))
        return (self.raw_angle(s + self.h) - self.raw_angle(s - self.h)) / (2.0 * self.h)

    def max_curvature(self, s_from: float, s_to: float) -> float:
        """Largest mean curvature ``|phi(s + H) - phi(s - H)| / 2H`` over ``[s_from, s_to]`` (1 m
        grid, ``2H = RADIUS_WINDOW_M``), 1/m: a curve's radius, robust to coarse shape points."""
        if self.straight:
            return 0.0
        s = np.arange(s_from, s_to + 1.0, 1.0)
        h = 0.5 * RADIUS_WINDOW_M
        return float(np.abs(self.phi(s + h) - self.phi(s - h)).max() / (2.0 * h))

    # -- projection ----------------------------------------------------------------------------

    def nearest_s(self, q: np.ndarray) -> np.ndarray:
        """Arc length of the nearest point of the (extended) polyline to each point ``q (n, 2)``."""
        d = q[:, None, :] - self.p[None, :-1, :]
        u_free = np.einsum("nmk,mk->nm", d, self.t)
        hi = np.diff(self.s)
        u = np.clip(u_free, 0.0, hi)
        foot = self.p[None, :-1, :] + u[..., None] * self.t[None]
        dist = np.hypot(*(q[:, None, :] - foot).transpose(2, 0, 1))
        j = np.argmin(dist, axis=1)
        rows = np.arange(len(q))
        s = self.s[j] + u[rows, j]
        # the extensions beyond both ends, for points whose nearest point is an end of the line
        # (not for a point that is merely near the extended line of a far-away end segment)
        before = (j == 0) & (u_free[:, 0] < 0.0)
        after = (j == len(self.t) - 1) & (u_free[:, -1] > hi[-1])
        s = np.where(before, u_free[:, 0], s)
        return np.where(after, self.s[-2] + u_free[:, -1], s)

    def project(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s, x)`` of points ``q (n, 2)``: ``q = P(s) + x n(s)`` (module docstring)."""
        s = self.nearest_s(q)
        if not self.straight:
            for _ in range(NEWTON_ITERATIONS):
                phi = self.phi(s)
                tan = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
                r = q - self.point(s)
                f = np.einsum("nk,nk->n", r, tan)
                dtan = np.stack([-np.sin(phi), np.cos(phi)], axis=-1) * self.dphi(s)[:, None]
                df = -np.einsum("nk,nk->n", self.t[self._segment(s)], tan) + np.einsum("nk,nk->n", r, dtan)
                s = s - f / df
        phi = self.phi(s)
        r = q - self.point(s)
        x = r[:, 0] * np.sin(phi) - r[:, 1] * np.cos(phi)
        return s, x


@dataclass(frozen=True)
class MergeFrame:
    """The merge frame of one merge area (SPEC sections 1 and 10), derived by :mod:`.network`.

    Network-frame quantities end in ``_net``; lengths in m, headings in rad (module docstring
    for the curvilinear mapping). ``origin_net``, ``along_net`` and ``lateral_net`` describe the
    frame at ``y = 0``; on a straight road they are the whole (affine) frame.
    """

    net_file: str
    """The ``.net.xml`` the frame was read from (resolved path)."""
    origin_net: tuple[float, float]
    """Network coordinates of merge-frame ``(x, y) = (0, 0)``: the through-lane centre line at the
    start of the merge lane."""
    along_net: tuple[float, float]
    """Unit vector (network frame) of merge-frame ``+y`` at ``y = 0``: the driving direction."""
    lateral_net: tuple[float, float]
    """Unit vector (network frame) of merge-frame ``+x`` at ``y = 0``: toward the merge lane."""
    lane_width_m: float
    """``lw``: distance between the through-lane and merge-lane centre lines, m."""
    merge_lane_length_m: float
    """``l_ml``: merge-frame ``y`` of the end of the merge lane, m."""
    road_length_m: float
    """Merge-frame ``y`` of the end of the area: the next area's start or the end of the through
    road, whichever comes first, m."""
    merge_edge_id: str
    """The edge that carries the merge lane (its rightmost lane) and the through lane."""
    merge_lane_id: str
    """SUMO lane index 0 of the merge edge: ends at ``y = l_ml``."""
    through_lane_id: str
    """SUMO lane index 1 of the merge edge: continues onto the rest of the through road."""
    route_edges: tuple[str, ...]
    """Normal edges from the merge edge to the end of the area, in driving order."""
    reference_net: tuple[tuple[float, float], ...] = ()
    """The reference polyline (network frame; module docstring); empty: the straight line
    through ``origin_net`` along ``along_net``."""
    origin_s_m: float = 0.0
    """Arc length of ``origin_net`` along ``reference_net``, m."""
    min_radius_m: float = math.inf
    """Smallest radius of the smoothed reference line between the area's start and end, m."""
    perceived_edges: tuple[str, ...] = ()
    """Edges (normal and internal) whose vehicles can be in the area's two-lane band or approach
    it: the through road from ``APPROACH_M`` upstream to ``BEYOND_END_M`` beyond the end, and
    the ramp (:mod:`.network`)."""
    ramp_edges: tuple[str, ...] = ()
    """The merge edge and the edges (normal and internal) leading onto the merge lane."""
    kind: str = "lane_end"
    """``"lane_end"``: the merge lane ends on its edge beside the through lane (an acceleration
    lane, a lane drop); ``"node"``: the merge lane is a lane of another edge that joins the
    through lane at a node (zipper or merge connections, no acceleration lane)."""
    side: str = "right"
    """Side of the merge lane seen from the through lane, driving forward: ``"right"`` or
    ``"left"`` (the frame is mirrored, ``x`` stays positive toward the merge lane)."""
    merge_lane_index: int = 0
    """SUMO lane index of the merge lane on its edge."""
    through_lane_index: int = 1
    """SUMO lane index of the through lane on its edge."""
    through_edge_id: str = ""
    """The edge of the through lane at the area's start (``merge_edge_id`` for ``"lane_end"``)."""
    node_id: str = ""
    """``"node"`` areas: the node where the merge lane joins the through lane."""
    merge_lane_ids: tuple[str, ...] = ()
    """Normal lanes of the merge lane's path in the area (a vehicle in one of them is taken over
    as a merging vehicle); default ``(merge_lane_id,)``."""
    through_lane_ids: tuple[str, ...] = ()
    """Normal lanes of the through lane's path alongside the merge lane (taken over as
    through-lane vehicles); default ``(through_lane_id,)``."""
    outer_lane_ids: tuple[str, ...] = ()
    """Ending lanes beyond the merge lane (a ramp of several lanes): their vehicles stay SUMO's
    until they are in the merge lane."""
    merge_lane_width_m: float = math.nan
    """The merge lane's ``width`` in the network file, m."""
    through_lane_width_m: float = math.nan
    """The through lane's ``width`` in the network file, m."""
    target_edge_id: str = ""
    """``"node"`` areas: the edge of the lane the merge lane and the through lane join into."""
    through_lane_starts_m: tuple[float, ...] = ()
    """``"node"`` areas: merge-frame ``y`` where each of ``through_lane_ids`` starts, m."""
    warp_y_m: tuple[float, ...] = ()
    """``"node"`` areas: merge-frame ``y`` of the lateral scale table (module docstring), m."""
    warp_scale: tuple[float, ...] = ()
    """``"node"`` areas: the lateral scale ``k(y) >= 1`` on the merge lane's side at ``warp_y_m``."""
    _curve: Any = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        if self._curve is None:
            pts = self.reference_net
            if not pts:
                o, a = np.asarray(self.origin_net), np.asarray(self.along_net)
                pts = (tuple(o), tuple(o + a))
            object.__setattr__(self, "_curve", _Curve(np.asarray(pts, dtype=float)))
        if self.side not in ("right", "left"):
            raise ValueError(f"MergeFrame.side: expected 'right' or 'left', got {self.side!r}")
        if not self.through_edge_id:
            object.__setattr__(self, "through_edge_id", self.merge_edge_id)
        if not self.merge_lane_ids:
            object.__setattr__(self, "merge_lane_ids", (self.merge_lane_id,))
        if not self.through_lane_ids:
            object.__setattr__(self, "through_lane_ids", (self.through_lane_id,))

    # -- mirror and lateral scale (left-side and node areas) -----------------------------------

    @property
    def _sign(self) -> float:
        """+1 for a right-side area, -1 for a left-side one (``x`` toward the merge lane)."""
        return -1.0 if self.side == "left" else 1.0

    def _k(self, y: np.ndarray) -> np.ndarray:
        if not self.warp_y_m:
            return np.ones(np.shape(y))
        return np.interp(y, self.warp_y_m, self.warp_scale)

    def _dk(self, y: np.ndarray) -> np.ndarray:
        if not self.warp_y_m:
            return np.zeros(np.shape(y))
        ys, ks = np.asarray(self.warp_y_m), np.asarray(self.warp_scale)
        slope = np.diff(ks) / np.diff(ys)
        i = np.searchsorted(ys, y, side="right") - 1
        inside = (i >= 0) & (i < len(slope))
        return np.where(inside, slope[np.clip(i, 0, len(slope) - 1)], 0.0)

    def _scale_out(self, x_u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Unscaled lateral offset (toward the merge lane) -> merge-frame ``x``."""
        return np.where(x_u > 0.0, x_u / self._k(y), x_u) if self.warp_y_m else x_u

    def _scale_in(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Merge-frame ``x`` -> unscaled lateral offset (toward the merge lane)."""
        return np.where(x > 0.0, x * self._k(y), x) if self.warp_y_m else x

    def _theta_out(self, theta_u: Any, x: Any, y: Any) -> Any:
        """Heading in the unscaled (mirrored) frame -> merge-frame heading at merge ``(x, y)``."""
        if not self.warp_y_m or x is None:
            return theta_u
        theta_u, x, y = np.broadcast_arrays(np.asarray(theta_u, float), np.asarray(x, float), np.asarray(y, float))
        dx, dy = np.cos(theta_u), np.sin(theta_u)
        side = x > 0.0
        dxm = np.where(side, (dx - x * self._dk(y) * dy) / self._k(y), dx)
        return np.arctan2(dy, dxm)

    def _theta_in(self, theta: Any, x: Any, y: Any) -> Any:
        """Merge-frame heading at merge ``(x, y)`` -> heading in the unscaled (mirrored) frame."""
        if not self.warp_y_m or x is None:
            return theta
        theta, x, y = np.broadcast_arrays(np.asarray(theta, float), np.asarray(x, float), np.asarray(y, float))
        dx, dy = np.cos(theta), np.sin(theta)
        side = x > 0.0
        dxu = np.where(side, self._k(y) * dx + x * self._dk(y) * dy, dx)
        return np.arctan2(dy, dxu)

    # -- lanes ------------------------------------------------------------------------------------

    def takes_over(self, road_id: str, lane_index: int) -> bool:
        """Whether a vehicle on SUMO lane ``road_id``/``lane_index`` may be taken over in this area
        (the merge lane's or the through lane's path; not the outer ending lanes, not lanes
        further away)."""
        lane = f"{road_id}_{lane_index}"
        return lane in self.merge_lane_ids or lane in self.through_lane_ids

    def lane_role(self, road_id: str, lane_index: int) -> str:
        """``"merge"``, ``"through"``, ``"outer"`` (an ending lane beyond the merge lane) or ``""``."""
        lane = f"{road_id}_{lane_index}"
        if lane in self.merge_lane_ids:
            return "merge"
        if lane in self.through_lane_ids:
            return "through"
        return "outer" if lane in self.outer_lane_ids else ""

    def arms_on(self, road_id: str, lane_index: int) -> bool:
        """Whether a selected vehicle on this lane is armed (lane-change mode 0 before take-over,
        the plugin's docstring): on an edge leading onto the merge lane, and on an edge that
        carries part of the merge lane's path only in that lane."""
        if road_id not in self.ramp_edges:
            return False
        on_path = {lane.rsplit("_", 1)[0] for lane in self.merge_lane_ids}
        return road_id not in on_path or f"{road_id}_{lane_index}" in self.merge_lane_ids

    # -- points --------------------------------------------------------------------------------

    def to_merge(self, xy_net: Any) -> np.ndarray:
        """Network ``(..., 2)`` points ``(x_net, y_net)`` -> merge-frame ``(..., 2)`` ``(x, y)``, m."""
        p = _as_points(xy_net, "xy_net")
        flat = p.reshape(-1, 2)
        if self._curve.straight:
            rot = np.array([self.lateral_net, self.along_net], dtype=float)
            if not self.warp_y_m:  # lateral_net points toward the merge lane on either side
                return (p - np.asarray(self.origin_net)) @ rot.T
            out = (flat - np.asarray(self.origin_net)) @ rot.T
            x_u, y = out[:, 0], out[:, 1]
        else:
            s, x_r = self._curve.project(flat)
            x_u, y = self._sign * x_r, s - self.origin_s_m
        return np.stack([self._scale_out(x_u, y), y], axis=-1).reshape(p.shape)

    def to_net(self, xy_merge: Any) -> np.ndarray:
        """Merge-frame ``(..., 2)`` points ``(x, y)`` -> network ``(..., 2)`` ``(x_net, y_net)``, m."""
        p = _as_points(xy_merge, "xy_merge")
        if self._curve.straight and not self.warp_y_m:
            rot = np.array([self.lateral_net, self.along_net], dtype=float)
            return p @ rot + np.asarray(self.origin_net)
        flat = p.reshape(-1, 2)
        x_u = self._scale_in(flat[:, 0], flat[:, 1])
        if self._curve.straight:
            rot = np.array([self.lateral_net, self.along_net], dtype=float)
            return (np.stack([x_u, flat[:, 1]], axis=-1) @ rot + np.asarray(self.origin_net)).reshape(p.shape)
        s = flat[:, 1] + self.origin_s_m
        phi = self._curve.phi(s)
        normal = np.stack([np.sin(phi), -np.cos(phi)], axis=-1)
        return (self._curve.point(s) + (self._sign * x_u)[:, None] * normal).reshape(p.shape)

    # -- headings --------------------------------------------------------------------------------

    def tangent_angle_net_rad(self, y_m: Any = 0.0) -> Any:
        """Network heading (CCW from ``+x_net``) of the road direction at merge-frame ``y``, rad."""
        if self._curve.straight:
            return np.full(np.shape(y_m), math.atan2(self.along_net[1], self.along_net[0]))[()]
        return self._curve.phi(np.asarray(y_m, dtype=float) + self.origin_s_m)[()]

    @property
    def lateral_angle_net_rad(self) -> float:
        """Network heading (CCW from ``+x_net``) of merge-frame ``+x`` at ``y = 0``, rad."""
        return math.atan2(self.lateral_net[1], self.lateral_net[0])

    def heading_to_net(self, theta: Any, y_m: Any = 0.0, x_m: Any = None) -> Any:
        """Merge-frame heading (CCW from merge ``+x``) at ``(x, y)`` -> network heading (CCW from ``+x_net``).

        Vectorised; the result is wrapped to ``[-pi, pi]``, rad. ``y_m`` matters on curves and in
        ``"node"`` areas, ``x_m`` in ``"node"`` areas only (the lateral scale, module docstring).
        A left-side area mirrors: ``theta = pi/2 - (theta_net - road direction)``.
        """
        theta = self._theta_in(theta, x_m, y_m)
        if self.side == "right":  # the right-side expressions exactly as before mirroring existed
            if self._curve.straight:
                t = np.asarray(theta, dtype=float) + self.lateral_angle_net_rad
            else:
                t = np.asarray(theta, dtype=float) + self.tangent_angle_net_rad(y_m) - math.pi / 2
            return np.arctan2(np.sin(t), np.cos(t))
        road = self._road_angle(y_m)
        t = road - (np.asarray(theta, dtype=float) - math.pi / 2)
        return np.arctan2(np.sin(t), np.cos(t))

    def _road_angle(self, y_m: Any) -> Any:
        if self._curve.straight:
            return math.atan2(self.along_net[1], self.along_net[0])
        return self.tangent_angle_net_rad(y_m)

    def heading_to_merge(self, theta_net: Any, y_m: Any = 0.0, x_m: Any = None) -> Any:
        """Network heading (CCW from ``+x_net``) at merge-frame ``(x, y)`` -> merge-frame heading.

        Vectorised; the result is wrapped to ``[-pi, pi]``, rad; the inverse of :meth:`heading_to_net`.
        """
        if self.side == "right":
            if self._curve.straight:
                t = np.asarray(theta_net, dtype=float) - self.lateral_angle_net_rad
            else:
                t = np.asarray(theta_net, dtype=float) - self.tangent_angle_net_rad(y_m) + math.pi / 2
        else:
            t = math.pi / 2 - (np.asarray(theta_net, dtype=float) - self._road_angle(y_m))
        t = np.arctan2(np.sin(t), np.cos(t))
        if self.warp_y_m and x_m is not None:
            t = self._theta_out(t, x_m, y_m)
        return t

    # -- the road --------------------------------------------------------------------------------

    @property
    def straight(self) -> bool:
        """Whether the frame is affine (a straight road, no lateral scale)."""
        return bool(self._curve.straight) and not self.warp_y_m

    def track(self) -> TrackParams:
        """The road as ``TrackParams`` (lane width, merge-lane length, road length), m."""
        return TrackParams(
            lane_width_m=self.lane_width_m,
            merge_lane_length_m=self.merge_lane_length_m,
            road_length_m=self.road_length_m,
        )

    def lane_index_at(self, x_merge: float) -> int:
        """SUMO lane index of the merge edge whose centre is nearest to merge-frame ``x``, m.

        ``merge_lane_index`` (centre ``x = lw``) for ``x > lw / 2``, else ``through_lane_index``
        (``x = 0``); the lane marking ``x = lw / 2`` itself counts as the through lane.
        """
        return self.merge_lane_index if float(x_merge) > self.lane_width_m / 2.0 else self.through_lane_index


def _as_points(xy: Any, name: str) -> np.ndarray:
    p = np.asarray(xy, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise ValueError(f"{name}: expected an array of shape (..., 2), got shape {p.shape}")
    return p
