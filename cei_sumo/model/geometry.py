"""Vehicle footprints: oriented rectangles and their overlap (SPEC section 7).

SUMO does not see the overlap of a vehicle straddling two lanes with one in the
neighbouring lane (SPEC section 9), so a run checks collisions itself with these.
Merge frame, vehicle centre, heading rad CCW from ``+x``.
"""

from __future__ import annotations

import numpy as np


def rectangle_corners(x_m: float, y_m: float, heading_rad: float, length_m: float, width_m: float) -> np.ndarray:
    """The four corners ``(4, 2)`` of a vehicle's footprint, counter-clockwise."""
    along = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    side = np.array([-along[1], along[0]])
    hl, hw = length_m / 2.0, width_m / 2.0
    c = np.array([x_m, y_m])
    return np.array([c + hl * along + hw * side, c - hl * along + hw * side,
                     c - hl * along - hw * side, c + hl * along - hw * side])


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex quadrilaterals (corners ``(4, 2)``) overlap (separating axes)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa = a @ normals.T
        pb = b @ normals.T
        if np.any((pa.max(axis=0) < pb.min(axis=0)) | (pb.max(axis=0) < pa.min(axis=0))):
            return False
    return True


def vehicles_collide(state_a, state_b, length_m: float, width_m: float, length_b_m: float | None = None) -> bool:
    """Whether two vehicles ``(x, y, heading, ...)`` overlap: both ``length_m`` x ``width_m``,
    or ``b`` of length ``length_b_m`` when given (traffic: other vehicles have their own size)."""
    ra = rectangle_corners(state_a[0], state_a[1], state_a[2], length_m, width_m)
    lb = length_m if length_b_m is None else length_b_m
    rb = rectangle_corners(state_b[0], state_b[1], state_b[2], lb, width_m)
    return rectangles_overlap(ra, rb)
