"""PDMPath (tuplan_garage ``utils/pdm_path.py``): a polyline with unwrapped headings, linear
interpolation of (x, y, heading) in arc length clipped to [1e-5, length], and projection of points
(arc length of the nearest point). SUMO lane shapes are sparse (vertices only), so the path is
resampled every ``SPACING`` m first (nuPlan's baseline paths are dense discrete poses)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

SPACING = 0.5  # m


def _clean(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) < 2:
        return points
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6
    return points[keep]


def resample(points: np.ndarray, spacing: float = SPACING) -> np.ndarray:
    points = _clean(points)
    if len(points) < 2:
        return points
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    count = max(int(np.ceil(s[-1] / spacing)), 1)
    samples = np.linspace(0.0, s[-1], count + 1)
    return np.stack([np.interp(samples, s, points[:, 0]), np.interp(samples, s, points[:, 1])], axis=1)


class PDMPath:
    """A dense path. ``xy`` (P, 2), ``heading`` (P,) unwrapped, ``s`` (P,) arc length."""

    def __init__(self, points: np.ndarray, dense: bool = False):
        xy = _clean(points) if dense else resample(points)
        if len(xy) < 2:
            raise ValueError("a path needs at least two distinct points")
        self.xy = xy
        delta = np.gradient(xy, axis=0)
        self.heading = np.unwrap(np.arctan2(delta[:, 1], delta[:, 0]))
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        self.length = float(self.s[-1])
        self._tree: cKDTree | None = None

    def offset(self, lateral: float) -> PDMPath:
        """The parallel path ``lateral`` m to the left (``parallel_discrete_path``): every pose
        shifted along heading + pi/2. Vertex i of the result belongs to vertex i of this path."""
        shift = lateral * np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)
        return PDMPath(self.xy + shift, dense=True)

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, heading at arc lengths s (clipped to [1e-5, length])."""
        s = np.clip(np.asarray(s, dtype=float), 1e-5, self.length)
        return np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1]),
                         np.interp(s, self.s, self.heading)], axis=-1)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.xy)
        return self._tree

    def frenet(self, points: np.ndarray, max_distance: float = np.inf
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left positive), path heading and nearest vertex of
        points (M, 2); points farther than ``max_distance`` get NaN (vertex -1)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        distance, index = self.tree.query(points, distance_upper_bound=max_distance + SPACING)
        found = np.isfinite(distance)
        s = np.full(len(points), np.nan)
        lateral = np.full(len(points), np.nan)
        heading = np.full(len(points), np.nan)
        vertex = np.where(found, index, -1)
        if np.any(found):
            i = index[found]
            d = points[found] - self.xy[i]
            c, n = np.cos(self.heading[i]), np.sin(self.heading[i])
            along = np.clip(d[:, 0] * c + d[:, 1] * n, -SPACING, SPACING)
            s[found] = np.clip(self.s[i] + along, 0.0, self.length)
            lateral[found] = -d[:, 0] * n + d[:, 1] * c
            heading[found] = self.heading[i]
        return s, lateral, heading, vertex

    def project(self, points: np.ndarray) -> np.ndarray:
        """Arc length of the nearest path point (shapely ``LineString.project``)."""
        return self.frenet(points)[0]
