"""Projection of points on a polyline (the expert route's centreline); box tests come from
``mbappe.geometry``."""

from __future__ import annotations

import numpy as np


def project_on_polyline(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``s`` (M,) of the nearest point of the polyline (P, 2) and the distance (M,)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    start, end = polyline[:-1], polyline[1:]
    seg = end - start
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cumulative = np.concatenate([[0.0], np.cumsum(seg_len)])
    safe_len2 = np.maximum(seg_len**2, 1e-12)
    rel = points[:, None, :] - start[None, :, :]  # (M, S, 2)
    t = np.clip((rel * seg[None]).sum(-1) / safe_len2, 0.0, 1.0)
    nearest = start[None] + t[..., None] * seg[None]
    dist2 = ((points[:, None, :] - nearest) ** 2).sum(-1)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(points.shape[0])
    s = cumulative[best] + t[rows, best] * seg_len[best]
    return s, np.sqrt(dist2[rows, best])
