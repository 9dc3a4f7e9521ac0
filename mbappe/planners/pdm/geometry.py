"""Oriented boxes as corner arrays and their overlap test (separating axes), vectorised."""

from __future__ import annotations

import numpy as np

# Corner order of nuPlan's OrientedBox: front left, rear left, rear right, front right.
_CORNER_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def box_corners(x, y, heading, half_length, half_width) -> np.ndarray:
    """(..., 4, 2) corners of boxes (broadcast inputs)."""
    x, y, heading, half_length, half_width = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (x, y, heading, half_length, half_width)))
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    lon = _CORNER_SIGNS[:, 0] * half_length[..., None]
    lat = _CORNER_SIGNS[:, 1] * half_width[..., None]
    return np.stack([x[..., None] + lon * c - lat * s, y[..., None] + lon * s + lat * c], axis=-1)


def _axes(polygon: np.ndarray) -> np.ndarray:
    """(..., 2, 2) the two edge normals of a rectangle given by 4 corners."""
    edges = np.stack([polygon[..., 1, :] - polygon[..., 0, :], polygon[..., 2, :] - polygon[..., 1, :]],
                     axis=-2)
    return np.stack([-edges[..., 1], edges[..., 0]], axis=-1)


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) bool: rectangles a (K, 4, 2) and b (K, 4, 2) intersect (touching counts)."""
    axes = np.concatenate([_axes(a), _axes(b)], axis=-2)  # (K, 4, 2)
    pa = np.einsum("kcd,kad->kac", a, axes)  # (K, axes, corners)
    pb = np.einsum("kcd,kad->kac", b, axes)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~np.any(separated, axis=-1)


def front_edge(corners: np.ndarray, heading: np.ndarray, thickness: float = 1e-3) -> np.ndarray:
    """(..., 4, 2) a thin rectangle on the front edge (corners 0 and 3) of boxes."""
    back = thickness * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    fl, fr = corners[..., 0, :], corners[..., 3, :]
    return np.stack([fl, fl - back, fr - back, fr], axis=-2)


def relative_angle(x, y, heading, tx, ty) -> np.ndarray:
    """Angle (rad, [0, pi]) between a heading and the direction to a target (nuPlan's
    ``_get_agent_relative_angle``)."""
    dx, dy = np.asarray(tx) - x, np.asarray(ty) - y
    norm = np.maximum(np.hypot(dx, dy), 1e-9)
    dot = (np.cos(heading) * dx + np.sin(heading) * dy) / norm
    return np.arccos(np.clip(dot, -1.0, 1.0))
