"""Lane geometry for the predictors, built once per RoadMap from ``road_map.lanes`` only.

- nearest-lane matching of many poses at once (a KD-tree on centrelines resampled every 0.5 m,
  heading-aware);
- for each lane, the "most likely" path ahead: the lane, then successors preferring the
  straightest one, as one polyline (cached);
- lane chunks (<= CHUNK_LENGTH m, CHUNK_POINTS points each) for the learned model's map input.
"""

from __future__ import annotations

import weakref

import numpy as np
from scipy.spatial import cKDTree

from mbappe.types import wrap_angle

SAMPLE_SPACING = 0.5  # m, centreline resampling for matching
CHUNK_LENGTH = 20.0  # m
CHUNK_POINTS = 10
PATH_LENGTH = 300.0  # m of lanes ahead in a cached path (8 s at 37 m/s)
EXTENSION = 1000.0  # m: a path continues straight past its last lane (dead ends, map border)


def _resample(shape: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every <= spacing along a polyline (ends included) and their arc length."""
    seg = np.linalg.norm(np.diff(shape, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    shape, s = shape[keep], s[keep]
    if len(s) < 2:
        return np.repeat(shape[:1], 2, axis=0), np.array([0.0, 0.0])
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, shape[:, 0]), np.interp(q, s, shape[:, 1])], axis=1), q


def _headings(points: np.ndarray) -> np.ndarray:
    """Vertex headings of a polyline: forward differences (the last repeats)."""
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]]) if len(h) else np.zeros(len(points))


class LaneGeometry:
    def __init__(self, road_map) -> None:
        lanes = road_map.lanes
        self.lane_ids = sorted(lid for lid, lane in lanes.items()
                               if lane.allows_car and not lane.is_crossing and not lane.is_sidewalk)
        self.lane_index = {lid: i for i, lid in enumerate(self.lane_ids)}
        self._lanes = {lid: lanes[lid] for lid in self.lane_ids}
        self.crossing_ids = sorted(lid for lid, lane in lanes.items() if lane.is_crossing)
        self._crossings = {lid: lanes[lid] for lid in self.crossing_ids}
        points, owner, s_along, heading = [], [], [], []
        self.lane_length = np.zeros(len(self.lane_ids))
        self._resampled: list[tuple[np.ndarray, np.ndarray]] = []
        for i, lid in enumerate(self.lane_ids):
            p, s = _resample(np.asarray(lanes[lid].shape, dtype=float), SAMPLE_SPACING)
            self._resampled.append((p, s))
            self.lane_length[i] = s[-1]
            points.append(p)
            owner.append(np.full(len(p), i))
            s_along.append(s)
            heading.append(_headings(p))
        if points:
            self.points = np.concatenate(points)
            self.point_lane = np.concatenate(owner)
            self.point_s = np.concatenate(s_along)
            self.point_heading = np.concatenate(heading)
        else:
            self.points = np.zeros((0, 2))
            self.point_lane = np.zeros(0, dtype=int)
            self.point_s = np.zeros(0)
            self.point_heading = np.zeros(0)
        self._tree = cKDTree(self.points) if len(self.points) else None
        self._paths: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, float]] = {}
        self._chunks = None

    # --- matching ---------------------------------------------------------------------------
    def match(self, xy: np.ndarray, heading: np.ndarray, max_distance: float = 3.5,
              max_heading_difference: float = np.radians(60.0), candidates: int = 24):
        """Best lane of each pose: (lane index or -1, s along it, signed lateral offset).

        Score = distance + 4 m per radian of heading difference, among centreline samples within
        ``max_distance`` whose direction is within ``max_heading_difference``."""
        m = len(xy)
        lane = np.full(m, -1)
        s = np.zeros(m)
        lateral = np.zeros(m)
        if m == 0 or self._tree is None:
            return lane, s, lateral
        k = min(candidates, len(self.points))
        dist, idx = self._tree.query(xy, k=k, distance_upper_bound=max_distance)
        dist, idx = dist.reshape(m, k), idx.reshape(m, k)
        found = idx < len(self.points)
        safe = np.where(found, idx, 0)
        dh = np.abs(wrap_angle(self.point_heading[safe] - heading[:, None]))
        score = np.where(found & (dh <= max_heading_difference), dist + 4.0 * dh, np.inf)
        best = np.argmin(score, axis=1)
        ok = np.isfinite(score[np.arange(m), best])
        p = safe[np.arange(m), best]
        h = self.point_heading[p]
        offset = xy - self.points[p]
        along = offset[:, 0] * np.cos(h) + offset[:, 1] * np.sin(h)
        lane = np.where(ok, self.point_lane[p], -1)
        length = self.lane_length[np.maximum(lane, 0)]
        s = np.where(ok, np.clip(self.point_s[p] + along, 0.0, length), 0.0)
        lateral = np.where(ok, -offset[:, 0] * np.sin(h) + offset[:, 1] * np.cos(h), 0.0)
        return lane, s, lateral

    # --- paths ahead --------------------------------------------------------------------------
    def _straightest_successor(self, lane_id: str) -> str | None:
        lane = self._lanes[lane_id]
        end_heading = _headings(np.asarray(lane.shape, dtype=float))[-1]
        best, best_turn = None, np.inf
        for succ in sorted(lane.successors):
            if succ not in self._lanes:
                continue
            shape = np.asarray(self._lanes[succ].shape, dtype=float)
            turn = abs(float(wrap_angle(_headings(shape)[-1] - end_heading)))
            if turn < best_turn - 1e-6:
                best, best_turn = succ, turn
        return best

    def path(self, lane: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(points (P, 2), arc length (P,), unwrapped heading (P,), lanes length) of the path
        starting at the beginning of lane ``lane``, extended straight by EXTENSION."""
        cached = self._paths.get(lane)
        if cached is not None:
            return cached
        lane_id = self.lane_ids[lane]
        pieces, total, seen = [], 0.0, set()
        current: str | None = lane_id
        while current is not None and total < PATH_LENGTH and current not in seen:
            seen.add(current)
            p, s = self._resampled[self.lane_index[current]]
            pieces.append(p if not pieces else p[1:])
            total += s[-1]
            current = self._straightest_successor(current)
        points = np.concatenate(pieces)
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        points = points[keep]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        lanes_length = float(s[-1])
        heading = np.unwrap(_headings(points)) if len(points) > 1 else np.zeros(1)
        end = points[-1] + EXTENSION * np.array([np.cos(heading[-1]), np.sin(heading[-1])])
        points = np.vstack([points, end])
        s = np.append(s, s[-1] + EXTENSION)
        heading = np.append(heading, heading[-1])
        result = (points, s, heading, lanes_length)
        self._paths[lane] = result
        return result

    def follow(self, lane: np.ndarray, s0: np.ndarray, distance: np.ndarray):
        """Positions and headings at ``s0 + distance`` (N, T) along each agent's path, one
        interpolation over the concatenated paths (each shifted far apart in arc length)."""
        n, t = distance.shape
        if n == 0:
            return np.zeros((0, t)), np.zeros((0, t)), np.zeros((0, t))
        paths = [self.path(int(i)) for i in lane]
        spans = np.array([p[1][-1] for p in paths])
        shifts = np.concatenate([[0.0], np.cumsum(spans + 1.0)[:-1]])  # (N,)
        all_s = np.concatenate([p[1] + shift for p, shift in zip(paths, shifts, strict=True)])
        all_xy = np.concatenate([p[0] for p in paths])
        all_h = np.concatenate([p[2] for p in paths])
        query = np.clip(s0[:, None] + distance, 0.0, spans[:, None]) + shifts[:, None]
        x = np.interp(query, all_s, all_xy[:, 0])
        y = np.interp(query, all_s, all_xy[:, 1])
        h = np.interp(query, all_s, all_h)
        return x, y, wrap_angle(h)

    # --- chunks for the learned model ---------------------------------------------------------
    def chunks(self):
        """Every car lane and crossing cut into pieces of <= CHUNK_LENGTH m, each resampled to
        CHUNK_POINTS points: (points (C, P, 2), lane id per chunk (C,), centre (C, 2), KD-tree)."""
        if self._chunks is not None:
            return self._chunks
        all_points, owners = [], []
        for lid, lane in [*self._lanes.items(), *self._crossings.items()]:
            shape = np.asarray(lane.shape, dtype=float)
            p, s = _resample(shape, 0.25)
            length = s[-1]
            pieces = max(1, int(np.ceil(length / CHUNK_LENGTH)))
            edges = np.linspace(0.0, length, pieces + 1)
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                q = np.linspace(a, b, CHUNK_POINTS)
                all_points.append(np.stack([np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])], axis=1))
                owners.append(lid)
        if all_points:
            points = np.stack(all_points)
        else:
            points = np.zeros((0, CHUNK_POINTS, 2))
        owners_arr = np.array(owners, dtype=object)
        centres = points.mean(axis=1) if len(points) else np.zeros((0, 2))
        tree = cKDTree(centres) if len(centres) else None
        self._chunks = (points, owners_arr, centres, tree)
        return self._chunks


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def lane_geometry(road_map) -> LaneGeometry:
    """The LaneGeometry of a road map, built once per RoadMap object."""
    try:
        geometry = _CACHE.get(road_map)
    except TypeError:  # not weak-referenceable
        return LaneGeometry(road_map)
    if geometry is None:
        geometry = LaneGeometry(road_map)
        _CACHE[road_map] = geometry
    return geometry
