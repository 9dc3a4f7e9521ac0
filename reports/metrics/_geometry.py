"""Projection of points on a polyline (the expert route's centreline); box tests come from
``mbappe.geometry``."""

from __future__ import annotations

import numpy as np

_NEAR_MARGIN = 30.0  # m


def _nearest_on_segments(points, start, seg, seg_len, cumulative):
    safe_len2 = np.maximum(seg_len**2, 1e-12)
    rel = points[:, None, :] - start[None, :, :]  # (M, S, 2)
    t = np.clip((rel * seg[None]).sum(-1) / safe_len2, 0.0, 1.0)
    nearest = start[None] + t[..., None] * seg[None]
    dist2 = ((points[:, None, :] - nearest) ** 2).sum(-1)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(points.shape[0])
    return cumulative[best] + t[rows, best] * seg_len[best], np.sqrt(dist2[rows, best])


def project_on_polyline(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``s`` (M,) of the nearest point of the polyline (P, 2) and the distance (M,)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    start, end = polyline[:-1], polyline[1:]
    seg = end - start
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cumulative = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1]
    # Segments farther than the margin from the points' bounding box are farther than the margin
    # from every point: when every point finds a segment within the margin among the near ones,
    # the answer is exact; otherwise search all segments.
    low, high = points.min(axis=0) - _NEAR_MARGIN, points.max(axis=0) + _NEAR_MARGIN
    near = ((np.minimum(start, end) <= high) & (np.maximum(start, end) >= low)).all(axis=1)
    if near.any() and not near.all():
        keep = np.flatnonzero(near)
        s, dist = _nearest_on_segments(points, start[keep], seg[keep], seg_len[keep], cumulative[keep])
        if dist.max() <= _NEAR_MARGIN:
            return s, dist
    return _nearest_on_segments(points, start, seg, seg_len, cumulative)
