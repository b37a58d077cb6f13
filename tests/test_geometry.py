"""Oriented-rectangle footprints and their overlap (SPEC section 7): cei_sumo.model.geometry.

Vehicles are 4.4 x 1.8 m; merge frame, centre reference, heading CCW from +x (pi/2 = along
the road). Touching rectangles count as colliding (closed sets, conservative).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cei_sumo.model.geometry import rectangle_corners, rectangles_overlap, vehicles_collide

L, W = 4.4, 1.8
ALONG = math.pi / 2
EPS = 1e-6


def collide(a, b) -> bool:
    """Symmetric check: the overlap must not depend on the order of the two vehicles."""
    ab, ba = vehicles_collide(a, b, L, W), vehicles_collide(b, a, L, W)
    assert ab == ba
    return ab


def test_corners_are_the_footprint_counter_clockwise():
    c = rectangle_corners(3.5, 100.0, ALONG, L, W)
    # Heading +y: front at y + 2.2, the vehicle's left side at x - 0.9.
    np.testing.assert_allclose(c, [[2.6, 102.2], [2.6, 97.8], [4.4, 97.8], [4.4, 102.2]], atol=1e-12)
    x, y = c[:, 0], c[:, 1]
    signed_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert signed_area == pytest.approx(L * W)  # positive: counter-clockwise
    rotated = rectangle_corners(0.0, 0.0, ALONG + 0.3, L, W)
    np.testing.assert_allclose(np.hypot(*rotated.T), math.hypot(L / 2, W / 2))
    np.testing.assert_allclose(rotated.mean(axis=0), [0.0, 0.0], atol=1e-12)


# -- side by side (adjacent lanes) ---------------------------------------------------------------


def test_side_by_side_at_one_vehicle_width_just_touch():
    through = (0.0, 100.0, ALONG)
    assert collide(through, (1.8, 100.0, ALONG))  # edges coincide: touching
    assert collide(through, (1.8 - EPS, 100.0, ALONG))
    assert not collide(through, (1.8 + EPS, 100.0, ALONG))
    # Touching only at a corner, diagonally offset by exactly one length and one width.
    assert collide(through, (1.8, 104.4, ALONG))
    assert not collide(through, (1.8, 104.4 + EPS, ALONG))


def test_side_by_side_in_the_two_lane_centres_do_not_overlap():
    # Lane centres 3.5 m apart: 1.7 m of clearance, whatever the longitudinal offset.
    for dy in np.linspace(-5.0, 5.0, 21):
        assert not collide((0.0, 100.0, ALONG), (3.5, 100.0 + dy, ALONG))


def test_straddling_the_lane_marking_overlaps_the_through_lane_vehicle():
    # Centre on the marking x = lw/2 = 1.75: 5 cm of lateral overlap with a vehicle on x = 0.
    assert collide((0.0, 100.0, ALONG), (1.75, 102.0, ALONG))
    assert collide((0.0, 100.0, ALONG), (1.75, 102.0, ALONG + math.radians(4)))


def test_same_lane_bumper_to_bumper():
    assert collide((0.0, 100.0, ALONG), (0.0, 104.4, ALONG))  # bumpers touch
    assert collide((0.0, 100.0, ALONG), (0.0, 104.4 - EPS, ALONG))
    assert not collide((0.0, 100.0, ALONG), (0.0, 104.4 + EPS, ALONG))


# -- rotated -------------------------------------------------------------------------------------


def test_crossed_rectangles_overlap_although_no_corner_lies_inside_the_other():
    # A "+" shape: no corner of either rectangle is inside the other, the middles overlap.
    a, b = (0.0, 0.0, 0.0), (0.0, 0.0, ALONG)
    ca, cb = rectangle_corners(*a, L, W), rectangle_corners(*b, L, W)
    assert not np.any((np.abs(ca[:, 0]) <= W / 2) & (np.abs(ca[:, 1]) <= L / 2))
    assert not np.any((np.abs(cb[:, 0]) <= L / 2) & (np.abs(cb[:, 1]) <= W / 2))
    assert collide(a, b)


@pytest.mark.parametrize("delta", [0.01, -0.01])
def test_rotated_vehicle_separated_only_along_its_own_side_axis(delta):
    # a heads +x (corner at (2.2, 0.9)); b heads -45 deg, its right side parallel to a's
    # corner diagonal and delta from that corner. The axis-aligned boxes of the two overlap
    # (so a box test, or a's axes alone, cannot separate them); only b's side normal can.
    a = (0.0, 0.0, 0.0)
    side = np.array([1.0, 1.0]) / math.sqrt(2.0)  # b's left-pointing side vector at -45 deg
    centre = np.array([L / 2, W / 2]) + (W / 2 + delta) * side
    b = (centre[0], centre[1], -math.pi / 4)
    ca, cb = rectangle_corners(*a, L, W), rectangle_corners(*b, L, W)
    boxes_overlap = (cb[:, 0].min() < ca[:, 0].max()) and (cb[:, 1].min() < ca[:, 1].max())
    assert boxes_overlap
    assert collide(a, b) == (delta < 0)


def test_lane_changing_vehicle_runs_into_the_rear_corner_of_one_ahead():
    # Merging vehicle on the marking, heading 10 deg into the through lane; the through
    # vehicle ahead is placed so that its rear-right corner P = (0.9, y_p) lies 5 cm inside
    # (or 5 cm beyond) the merging vehicle's front edge, measured along the merging
    # vehicle's own axis: only that rotated axis decides.
    theta = ALONG + math.radians(10.0)
    cx, cy = 1.75, 95.0
    ax, ay = math.cos(theta), math.sin(theta)
    for margin, expected in [(0.05, True), (-0.05, False)]:
        y_p = cy + (L / 2 - margin - (0.9 - cx) * ax) / ay
        lateral = -(0.9 - cx) * ay + (y_p - cy) * ax
        assert abs(lateral) < W / 2  # P is beside the front edge, not past its corner
        assert collide((cx, cy, theta), (0.0, y_p + L / 2, ALONG)) == expected


# -- fully separate ------------------------------------------------------------------------------


@pytest.mark.parametrize("b", [(0.0, 200.0, ALONG), (3.5, 50.0, ALONG + 0.2), (-50.0, 100.0, 1.0),
                               (0.0, 110.0, -ALONG)])
def test_far_apart_vehicles_do_not_collide(b):
    assert not collide((0.0, 100.0, ALONG), b)


def test_overlap_is_orientation_independent_for_identical_rectangles():
    # The same pair of poses, rotated together about the origin, overlaps the same way.
    rng = np.random.default_rng(4)
    for _ in range(200):
        a = np.array([rng.uniform(-4, 4), rng.uniform(-6, 6), rng.uniform(-math.pi, math.pi)])
        b = np.array([rng.uniform(-4, 4), rng.uniform(-6, 6), rng.uniform(-math.pi, math.pi)])
        phi = rng.uniform(-math.pi, math.pi)
        rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
        ra = (*(rot @ a[:2]), a[2] + phi)
        rb = (*(rot @ b[:2]), b[2] + phi)
        assert collide(a, b) == collide(ra, rb) or _near_touching(a, b)


def _near_touching(a, b) -> bool:
    """Whether moving b by 1e-9 m changes the verdict (a rotation may then flip it)."""
    return any(collide(a, (b[0] + dx, b[1] + dy, b[2])) != collide(a, b)
               for dx, dy in [(1e-9, 0), (-1e-9, 0), (0, 1e-9), (0, -1e-9)])


def test_rectangles_overlap_on_general_quadrilaterals():
    unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert rectangles_overlap(unit, unit + [0.5, 0.5])
    assert not rectangles_overlap(unit, unit + [1.5, 0.0])
    diamond = np.array([[2.0, -0.2], [2.7, 0.5], [2.0, 1.2], [1.3, 0.5]])  # tip at (1.3, 0.5)
    assert not rectangles_overlap(unit, diamond)
    assert rectangles_overlap(unit, diamond - [0.4, 0.0])
