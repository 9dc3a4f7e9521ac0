"""MapRaster: constant-time local lookups of the drivable area and of the car lane under a point.

The plane is cut into square tiles (``tile_size`` metres, aligned on multiples of it) of
``resolution``-metre cells. A tile is built the first time a query touches it, then kept for the
life of the raster (one raster per RoadMap: ``MapRaster.of(road_map)``). A cell holds:

- ``drivable``: its centre lies in (or on the edge of) a car lane polygon, normal or internal,
  or a junction shape: the RoadMap's ``drivable_area`` up to the cell size;
- ``lane_index``: the car lane containing the centre (an index into ``road_map.lane_ids``; -1
  none). Where lanes overlap (inside junctions, on shared edges) the lane whose centreline is
  nearest to the cell centre wins.

A lookup maps points to cells with integer arithmetic: its error is at most half a cell
diagonal (0.18 m at 0.25 m), which callers that need exact answers refine with the RoadMap.
"""

from __future__ import annotations

import threading
import weakref

import numpy as np
import shapely

NO_LANE = -1


def _point_polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(P, 2) points, (n, 2) polyline -> (P,) distance to the polyline."""
    start = polyline[:-1]
    vector = polyline[1:] - start
    length_sq = np.maximum(np.einsum("ij,ij->i", vector, vector), 1e-12)
    offset = points[:, None, :] - start[None, :, :]
    t = np.clip(np.einsum("psd,sd->ps", offset, vector) / length_sq, 0.0, 1.0)
    delta = offset - t[..., None] * vector[None]
    return np.sqrt(np.einsum("psd,psd->ps", delta, delta).min(axis=1))


class MapRaster:
    """Lazily built tiles of ``drivable`` (bool) and ``lane_index`` (int32) cells."""

    _instances: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
    _instances_lock = threading.Lock()

    def __init__(self, road_map, resolution: float = 0.25, tile_size: float = 50.0):
        cells = tile_size / resolution
        if resolution <= 0 or tile_size <= 0 or abs(cells - round(cells)) > 1e-9:
            raise ValueError(f"tile_size {tile_size} must be a positive multiple of resolution {resolution}")
        self.road_map = road_map
        self.resolution = float(resolution)
        self.tile_size = float(tile_size)
        self.cells_per_tile = int(round(cells))
        self.lane_ids = road_map.lane_ids
        car = np.flatnonzero([road_map.lanes[i].allows_car for i in road_map.lane_ids])
        polygons = np.array([road_map.lane_polygon(road_map.lane_ids[i]) for i in car], dtype=object)
        keep = ~shapely.is_empty(polygons) if len(polygons) else np.zeros(0, dtype=bool)
        self._car_lanes = car[keep]
        self._lane_polygons = polygons[keep]
        self._junction_polygons = np.array(list(road_map.junction_shapes.values()), dtype=object)
        shapely.prepare(self._lane_polygons)
        shapely.prepare(self._junction_polygons)
        self._lane_tree = shapely.STRtree(self._lane_polygons)
        self._junction_tree = shapely.STRtree(self._junction_polygons)
        n = self.cells_per_tile
        # Built tiles are stacked so that one fancy index reads any mix of tiles; slot 0 is the
        # shared empty tile (no road in it).
        self._drivable_stack = np.zeros((8, n, n), dtype=bool)
        self._lane_stack = np.full((8, n, n), NO_LANE, dtype=np.int32)
        self._slots: dict[tuple[int, int], int] = {}
        self._used_slots = 1
        self._lock = threading.Lock()
        self.tile_build_seconds: list[float] = []  # one entry per non-empty tile built

    @classmethod
    def of(cls, road_map, resolution: float = 0.25, tile_size: float = 50.0) -> MapRaster:
        """The shared raster of a RoadMap (built once per map and settings)."""
        with cls._instances_lock:
            per_map = cls._instances.setdefault(road_map, {})
            key = (float(resolution), float(tile_size))
            if key not in per_map:
                per_map[key] = cls(road_map, resolution, tile_size)
            return per_map[key]

    # --- tiles ----------------------------------------------------------------------------
    def _cell_centres(self, origin: float, low: float, high: float) -> tuple[int, int]:
        """Range [first, last] of the cell columns (or rows) whose centres lie in [low, high]."""
        n = self.cells_per_tile
        first = int(np.ceil((low - origin) / self.resolution - 0.5))
        last = int(np.floor((high - origin) / self.resolution - 0.5))
        return max(first, 0), min(last, n - 1)

    def _build_tile(self, tile_x: int, tile_y: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(drivable, lane_index) arrays of one tile, None when no road meets it."""
        import time

        started = time.perf_counter()
        x0, y0 = tile_x * self.tile_size, tile_y * self.tile_size
        box = shapely.box(x0, y0, x0 + self.tile_size, y0 + self.tile_size)
        lane_hits = self._lane_tree.query(box, predicate="intersects")
        junction_hits = self._junction_tree.query(box, predicate="intersects")
        if len(lane_hits) == 0 and len(junction_hits) == 0:
            return None
        n = self.cells_per_tile
        drivable = np.zeros((n, n), dtype=bool)
        lane_index = np.full((n, n), NO_LANE, dtype=np.int32)
        nearest = np.full((n, n), np.inf)
        parts = [(self._lane_polygons[i], int(self._car_lanes[i])) for i in sorted(lane_hits)]
        parts += [(self._junction_polygons[i], NO_LANE) for i in sorted(junction_hits)]
        for polygon, lane in parts:
            xmin, ymin, xmax, ymax = polygon.bounds
            c0, c1 = self._cell_centres(x0, xmin, xmax)
            r0, r1 = self._cell_centres(y0, ymin, ymax)
            if c0 > c1 or r0 > r1:
                continue
            xs = x0 + (np.arange(c0, c1 + 1) + 0.5) * self.resolution
            ys = y0 + (np.arange(r0, r1 + 1) + 0.5) * self.resolution
            grid_x, grid_y = np.meshgrid(xs, ys)
            inside = shapely.intersects_xy(polygon, grid_x, grid_y)
            if not inside.any():
                continue
            drivable[r0:r1 + 1, c0:c1 + 1] |= inside
            if lane == NO_LANE:
                continue
            rows, cols = np.nonzero(inside)
            centres = np.column_stack([grid_x[rows, cols], grid_y[rows, cols]])
            distance = _point_polyline_distance(centres, self.road_map.lanes[self.lane_ids[lane]].shape)
            rows, cols = rows + r0, cols + c0
            closer = distance < nearest[rows, cols]
            nearest[rows[closer], cols[closer]] = distance[closer]
            lane_index[rows[closer], cols[closer]] = lane
        self.tile_build_seconds.append(time.perf_counter() - started)
        return drivable, lane_index

    def _slot(self, tile_x: int, tile_y: int) -> int:
        slot = self._slots.get((tile_x, tile_y))
        if slot is not None:
            return slot
        built = self._build_tile(tile_x, tile_y)
        with self._lock:
            slot = self._slots.get((tile_x, tile_y))
            if slot is not None:
                return slot
            if built is None:
                slot = 0
            else:
                if self._used_slots == len(self._drivable_stack):
                    self._drivable_stack = np.concatenate([self._drivable_stack,
                                                           np.zeros_like(self._drivable_stack)])
                    self._lane_stack = np.concatenate([self._lane_stack,
                                                       np.full_like(self._lane_stack, NO_LANE)])
                slot = self._used_slots
                self._drivable_stack[slot], self._lane_stack[slot] = built
                self._used_slots += 1
            self._slots[(tile_x, tile_y)] = slot
        return slot

    @property
    def tiles_built(self) -> int:
        """Tiles looked at so far (empty ones included)."""
        return len(self._slots)

    # --- lookups --------------------------------------------------------------------------
    def _cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat (slot, row, column) of the cell of each point, building missing tiles."""
        flat = np.asarray(points, dtype=float).reshape(-1, 2)
        n = self.cells_per_tile
        # x and y are handled as contiguous 1-D arrays: reductions over a strided (M, 2) column
        # are several times slower.
        cell_x = np.floor(flat[:, 0] / self.resolution).astype(np.int64)
        cell_y = np.floor(flat[:, 1] / self.resolution).astype(np.int64)
        tile_x, tile_y = cell_x // n, cell_y // n
        column, row = cell_x - tile_x * n, cell_y - tile_y * n
        if len(flat) == 0:
            return np.zeros(0, dtype=np.int64), row, column
        low_x, high_x = int(tile_x.min()), int(tile_x.max())
        low_y, high_y = int(tile_y.min()), int(tile_y.max())
        if low_x == high_x and low_y == high_y:  # the usual case: all points in one tile
            return np.full(len(flat), self._slot(low_x, low_y), dtype=np.int64), row, column
        # A small window of slots over the tiles the points span (a loop over tiles, not points).
        span_y = high_y - low_y + 1
        window = np.array([self._slot(tx, ty) for tx in range(low_x, high_x + 1)
                           for ty in range(low_y, high_y + 1)], dtype=np.int64)
        slot = window[(tile_x - low_x) * span_y + (tile_y - low_y)]
        return slot, row, column

    def lookup(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) -> (drivable bool (...), lane_index int32 (...)) in one pass."""
        shape = np.shape(points)[:-1]
        slot, row, col = self._cells(points)
        return (self._drivable_stack[slot, row, col].reshape(shape),
                self._lane_stack[slot, row, col].reshape(shape))

    def drivable(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) -> bool (...): the cell of each point is drivable."""
        slot, row, col = self._cells(points)
        return self._drivable_stack[slot, row, col].reshape(np.shape(points)[:-1])

    def lane_index(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) -> int32 (...): index into ``road_map.lane_ids`` of the car lane under each
        point, -1 where none."""
        slot, row, col = self._cells(points)
        return self._lane_stack[slot, row, col].reshape(np.shape(points)[:-1])

    def lanes_mask(self, lane_ids) -> np.ndarray:
        """(L + 1,) bool over lane indices, True for the given lanes; index it with
        ``lane_index(points)`` directly (the extra last entry, for -1, is False)."""
        mask = np.zeros(len(self.lane_ids) + 1, dtype=bool)
        mask[[self.road_map.lane_index[i] for i in lane_ids]] = True
        return mask

    def in_lanes(self, points: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(..., 2) -> bool (...): the lane under each point is in ``mask`` (from ``lanes_mask``)."""
        return mask[self.lane_index(points)]

    def warm(self, xmin: float, ymin: float, xmax: float, ymax: float) -> int:
        """Build every tile meeting the rectangle now (e.g. around the ego before a tick);
        returns the number of tiles it covers."""
        n = self.cells_per_tile
        tx0, ty0 = (int(np.floor(v / self.resolution)) // n for v in (xmin, ymin))
        tx1, ty1 = (int(np.floor(v / self.resolution)) // n for v in (xmax, ymax))
        for tx in range(tx0, tx1 + 1):
            for ty in range(ty0, ty1 + 1):
                self._slot(tx, ty)
        return (tx1 - tx0 + 1) * (ty1 - ty0 + 1)
