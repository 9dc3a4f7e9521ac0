"""Oriented boxes and vectorised overlap tests (pure numpy), shared by the metrics and the planner.

A box is its centre (x, y), heading (rad, ccw from +x), length (along the heading) and width.
Packed boxes are arrays (..., 5) with columns BOX_X, BOX_Y, BOX_HEADING, BOX_LENGTH, BOX_WIDTH.
Corners are (..., 4, 2) in the order front-left, front-right, rear-right, rear-left.

Overlap is the separating axis theorem; touching boxes count as overlapping (like shapely's
``intersects``, which nuPlan's collision check uses), up to ``EPSILON`` metres.
"""

from __future__ import annotations

import numpy as np

BOX_X, BOX_Y, BOX_HEADING, BOX_LENGTH, BOX_WIDTH = range(5)
EPSILON = 1e-9

# Corner signs along (length, width) for front-left, front-right, rear-right, rear-left.
_ALONG = np.array([0.5, 0.5, -0.5, -0.5])
_ACROSS = np.array([0.5, -0.5, -0.5, 0.5])


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """(..., 4, 2) corners (front-left, front-right, rear-right, rear-left); inputs broadcast."""
    x, y, heading, length, width = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (x, y, heading, length, width)))
    cos, sin = np.cos(heading)[..., None], np.sin(heading)[..., None]
    along = length[..., None] * _ALONG
    across = width[..., None] * _ACROSS
    corner_x = x[..., None] + along * cos - across * sin
    corner_y = y[..., None] + along * sin + across * cos
    return np.stack([corner_x, corner_y], axis=-1)


def boxes_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of packed boxes: (..., 5) -> (..., 4, 2)."""
    boxes = np.asarray(boxes, dtype=float)
    return box_corners(boxes[..., BOX_X], boxes[..., BOX_Y], boxes[..., BOX_HEADING],
                       boxes[..., BOX_LENGTH], boxes[..., BOX_WIDTH])


def _edge_normals(corners: np.ndarray) -> np.ndarray:
    """The 2 edge normals of a rectangle (..., 4, 2) -> (..., 2, 2) (not normalised)."""
    edges = corners[..., [1, 2], :] - corners[..., [0, 1], :]
    return np.stack([-edges[..., 1], edges[..., 0]], axis=-1)


def _separated_on(axes: np.ndarray, a_corners: np.ndarray, b_corners: np.ndarray) -> np.ndarray:
    """axes (..., K, 2): True (...) where some axis separates the two point sets (..., n, 2)."""
    norms = np.linalg.norm(axes, axis=-1, keepdims=True)
    unit = axes / np.where(norms > 0.0, norms, 1.0)
    a_proj = np.einsum("...kd,...nd->...kn", unit, a_corners)
    b_proj = np.einsum("...kd,...nd->...kn", unit, b_corners)
    gap = np.maximum(b_proj.min(-1) - a_proj.max(-1), a_proj.min(-1) - b_proj.max(-1))
    return (gap > EPSILON).any(-1)


def boxes_overlap(a_corners: np.ndarray, b_corners: np.ndarray) -> np.ndarray:
    """Rectangles given by corners (..., 4, 2) overlap (broadcast leading shapes) -> bool (...)."""
    a_corners = np.asarray(a_corners, dtype=float)
    b_corners = np.asarray(b_corners, dtype=float)
    a_corners, b_corners = np.broadcast_arrays(a_corners, b_corners)
    axes = np.concatenate([_edge_normals(a_corners), _edge_normals(b_corners)], axis=-2)
    return ~_separated_on(axes, a_corners, b_corners)


def packed_boxes_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Packed boxes (..., 5) overlap (broadcast) -> bool (...).

    The closed form of the separating axis test for two rectangles: on each of the 4 axes the
    centre distance is compared with the sum of the projected half extents (no corners built)."""
    a = np.asarray(boxes_a, dtype=float)
    b = np.asarray(boxes_b, dtype=float)
    dx = b[..., BOX_X] - a[..., BOX_X]
    dy = b[..., BOX_Y] - a[..., BOX_Y]
    cos_a, sin_a = np.cos(a[..., BOX_HEADING]), np.sin(a[..., BOX_HEADING])
    cos_b, sin_b = np.cos(b[..., BOX_HEADING]), np.sin(b[..., BOX_HEADING])
    cos_ab = np.abs(cos_a * cos_b + sin_a * sin_b)
    sin_ab = np.abs(cos_a * sin_b - sin_a * cos_b)
    half_la, half_wa = 0.5 * a[..., BOX_LENGTH], 0.5 * a[..., BOX_WIDTH]
    half_lb, half_wb = 0.5 * b[..., BOX_LENGTH], 0.5 * b[..., BOX_WIDTH]
    separated = np.abs(dx * cos_a + dy * sin_a) > half_la + half_lb * cos_ab + half_wb * sin_ab + EPSILON
    separated |= np.abs(dy * cos_a - dx * sin_a) > half_wa + half_lb * sin_ab + half_wb * cos_ab + EPSILON
    separated |= np.abs(dx * cos_b + dy * sin_b) > half_lb + half_la * cos_ab + half_wa * sin_ab + EPSILON
    separated |= np.abs(dy * cos_b - dx * sin_b) > half_wb + half_la * sin_ab + half_wa * cos_ab + EPSILON
    return ~separated


def bounding_radius(length, width) -> np.ndarray:
    """Radius of the circle around a box centre that holds the whole box (half its diagonal)."""
    return 0.5 * np.hypot(np.asarray(length, dtype=float), np.asarray(width, dtype=float))


def overlap_candidates(centres_a: np.ndarray, radii_a: np.ndarray, centres_b: np.ndarray,
                       radii_b: np.ndarray) -> np.ndarray:
    """Circle broad phase: (..., A, 2), (..., A) against (..., B, 2), (..., B) -> bool (..., A, B),
    True where the bounding circles touch (the only pairs whose boxes can overlap)."""
    centres_a = np.asarray(centres_a, dtype=float)
    centres_b = np.asarray(centres_b, dtype=float)
    dx = centres_a[..., :, None, 0] - centres_b[..., None, :, 0]
    dy = centres_a[..., :, None, 1] - centres_b[..., None, :, 1]
    reach = np.asarray(radii_a, dtype=float)[..., :, None] + np.asarray(radii_b, dtype=float)[..., None, :]
    return dx * dx + dy * dy <= reach * reach + EPSILON


def pairwise_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Every box of ``boxes_a`` (..., A, 5) against every box of ``boxes_b`` (..., B, 5) -> bool
    (..., A, B); leading shapes broadcast (e.g. (T, A, 5) against (T, B, 5) per time step).

    Circle broad phase on all pairs, then the separating axis test on the candidates only."""
    a = np.asarray(boxes_a, dtype=float)
    b = np.asarray(boxes_b, dtype=float)
    lead = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, lead + a.shape[-2:])
    b = np.broadcast_to(b, lead + b.shape[-2:])
    candidates = overlap_candidates(a[..., :2], bounding_radius(a[..., BOX_LENGTH], a[..., BOX_WIDTH]),
                                    b[..., :2], bounding_radius(b[..., BOX_LENGTH], b[..., BOX_WIDTH]))
    result = np.zeros(candidates.shape, dtype=bool)
    index = np.nonzero(candidates)
    if index[0].size:
        a_index = index[:-1]
        b_index = index[:-2] + (index[-1],)
        result[index] = packed_boxes_overlap(a[a_index], b[b_index])
    return result


def segment_intersects_box(p0: np.ndarray, p1: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Segment p0-p1 (..., 2) touches the rectangle ``corners`` (..., 4, 2) (broadcast) -> bool (...).

    Separating axes: the rectangle's two edge normals and the segment's normal."""
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    corners = np.asarray(corners, dtype=float)
    segment = np.stack(np.broadcast_arrays(p0, p1), axis=-2)  # (..., 2, 2)
    lead = np.broadcast_shapes(segment.shape[:-2], corners.shape[:-2])
    segment = np.broadcast_to(segment, lead + (2, 2))
    corners = np.broadcast_to(corners, lead + (4, 2))
    direction = segment[..., 1, :] - segment[..., 0, :]
    segment_normal = np.stack([-direction[..., 1], direction[..., 0]], axis=-1)[..., None, :]
    axes = np.concatenate([_edge_normals(corners), segment_normal], axis=-2)
    return ~_separated_on(axes, segment, corners)
