"""Oriented boxes and overlap tests, with hand-worked cases and shapely as the reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from mbappe.geometry import (
    box_corners,
    boxes_corners,
    boxes_overlap,
    overlap_candidates,
    packed_boxes_overlap,
    pairwise_overlap,
    segment_intersects_box,
)

SQRT2 = math.sqrt(2.0)


def test_corner_order_and_rotation():
    corners = box_corners(1.0, 2.0, 0.0, 4.0, 2.0)
    np.testing.assert_allclose(corners, [[3.0, 3.0], [3.0, 1.0], [-1.0, 1.0], [-1.0, 3.0]])
    # Heading north: the front is +y, the left is -x.
    corners = box_corners(0.0, 0.0, math.pi / 2, 4.0, 2.0)
    np.testing.assert_allclose(corners, [[-1.0, 2.0], [1.0, 2.0], [1.0, -2.0], [-1.0, -2.0]], atol=1e-12)
    # Broadcasting: 3 headings x 1 size -> (3, 4, 2).
    assert box_corners(np.zeros(3), 0.0, np.array([0.0, 1.0, 2.0]), 4.0, 2.0).shape == (3, 4, 2)


def _box(x, y, heading, length, width):
    return np.array([x, y, heading, length, width], dtype=float)


@pytest.mark.parametrize(("gap", "expected"), [(-0.01, True), (0.0, True), (0.01, False)])
def test_touching_boxes_overlap(gap, expected):
    a = _box(0.0, 0.0, 0.0, 4.0, 2.0)
    b = _box(4.0 + gap, 0.0, 0.0, 4.0, 2.0)  # rear of b at x = 2 + gap, front of a at x = 2
    assert bool(boxes_overlap(boxes_corners(a), boxes_corners(b))) is expected
    assert bool(packed_boxes_overlap(a, b)) is expected
    assert bool(pairwise_overlap(a[None], b[None])[0, 0]) is expected


@pytest.mark.parametrize(("offset", "expected"), [(-0.01, True), (0.01, False)])
def test_box_rotated_45_degrees(offset, expected):
    a = _box(0.0, 0.0, 0.0, 2.0, 2.0)  # spans x in [-1, 1]
    # b: a 2 x 2 square turned 45 deg: its left corner lies sqrt(2) left of its centre.
    b = _box(1.0 + SQRT2 + offset, 0.0, math.pi / 4, 2.0, 2.0)
    assert bool(boxes_overlap(boxes_corners(a), boxes_corners(b))) is expected
    assert bool(packed_boxes_overlap(a, b)) is expected
    assert bool(pairwise_overlap(a[None], b[None])[0, 0]) is expected


def test_separated_along_one_axis_only():
    # A 10 x 1 bar along the diagonal and a unit square at (2, -2): their axis-aligned bounding
    # boxes overlap and no world axis separates them, only the bar's lateral axis (-1, 1)/sqrt(2):
    # centre gap 4/sqrt(2) = 2.83 > 0.5 + 0.5 * sqrt(2) = 1.21.
    bar = _box(0.0, 0.0, math.pi / 4, 10.0, 1.0)
    square = _box(2.0, -2.0, 0.0, 1.0, 1.0)
    assert not boxes_overlap(boxes_corners(bar), boxes_corners(square))
    assert not packed_boxes_overlap(bar, square)
    assert not pairwise_overlap(bar[None], square[None])[0, 0]
    # Moved onto the bar's axis, the square overlaps.
    square_on_axis = _box(2.0, 2.0, 0.0, 1.0, 1.0)
    assert packed_boxes_overlap(bar, square_on_axis)


def test_overlap_candidates_circle_broad_phase():
    centres_a = np.array([[0.0, 0.0], [100.0, 0.0]])
    centres_b = np.array([[3.0, 4.0], [5.1, 0.0]])
    candidates = overlap_candidates(centres_a, np.array([2.0, 2.0]), centres_b, np.array([3.0, 3.0]))
    # Distance 5 = 2 + 3 touches; 5.1 does not; the far box touches nothing.
    np.testing.assert_array_equal(candidates, [[True, False], [False, False]])


def test_pairwise_overlap_matches_shapely():
    rng = np.random.default_rng(7)
    count_a, count_b = 40, 60
    boxes_a = np.column_stack([rng.uniform(0, 30, count_a), rng.uniform(0, 30, count_a),
                               rng.uniform(-math.pi, math.pi, count_a), rng.uniform(1, 6, count_a),
                               rng.uniform(0.5, 2.5, count_a)])
    boxes_b = np.column_stack([rng.uniform(0, 30, count_b), rng.uniform(0, 30, count_b),
                               rng.uniform(-math.pi, math.pi, count_b), rng.uniform(1, 6, count_b),
                               rng.uniform(0.5, 2.5, count_b)])
    polygons_a = shapely.polygons(boxes_corners(boxes_a))
    polygons_b = shapely.polygons(boxes_corners(boxes_b))
    expected = shapely.intersects(polygons_a[:, None], polygons_b[None, :])
    result = pairwise_overlap(boxes_a, boxes_b)
    assert result.shape == (count_a, count_b)
    assert 20 < expected.sum() < count_a * count_b / 2  # the case mixes hits and misses
    np.testing.assert_array_equal(result, expected)
    dense = boxes_overlap(boxes_corners(boxes_a)[:, None], boxes_corners(boxes_b)[None, :])
    np.testing.assert_array_equal(dense, expected)


def test_pairwise_overlap_broadcasts_time_steps():
    ego = np.array([[[0.0, 0.0, 0.0, 4.0, 2.0]], [[10.0, 0.0, 0.0, 4.0, 2.0]]])  # (T=2, A=1, 5)
    agents = np.array([[9.0, 0.0, 0.0, 4.0, 2.0], [0.0, 10.0, 0.0, 4.0, 2.0]])  # (B=2, 5), every step
    result = pairwise_overlap(ego, agents)
    np.testing.assert_array_equal(result, [[[False, False]], [[True, False]]])


def test_segment_intersects_box():
    corners = box_corners(0.0, 0.0, 0.0, 4.0, 2.0)  # x in [-2, 2], y in [-1, 1]
    p0 = np.array([[-5.0, 0.0], [-5.0, 1.5], [0.0, 0.0], [0.5, 2.0], [2.0, 1.0], [-3.0, 2.5]])
    p1 = np.array([[5.0, 0.0], [5.0, 1.5], [0.5, 0.2], [3.0, 0.0], [5.0, 1.0], [0.0, -0.5]])
    # Crossing; passing above; inside; y = 2 - 0.8 (x - 0.5) enters the top edge at x = 1.75;
    # touching the front-left corner; y = -0.5 - x enters the top edge at x = -1.5.
    np.testing.assert_array_equal(segment_intersects_box(p0, p1, corners),
                                  [True, False, True, True, True, True])
    # A segment whose bounding box overlaps the box but that passes the corner outside.
    assert not segment_intersects_box(np.array([1.5, 2.5]), np.array([3.5, 0.5]), corners)
