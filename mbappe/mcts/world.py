"""The MCTS world model of one tick: what every node evaluation looks up in constant time.

- ``MapIndex`` (built once per RoadMap and cached): the drivable area as raster tiles, a uniform
  grid of car-lane centreline segments (nearest centreline, its heading and speed limit).
- ``RouteIndex`` (once per scenario): the route lanes as raster tiles.
- ``WorldModel`` (each tick): a window raster around the ego (bit 1 drivable, bit 2 route) in
  which the lanes behind a red signal are cleared from both (they act as walls), and every
  agent's predicted box at the 81 times 0, 0.1, ..., 8 s (pedestrians, bicycles and static
  objects included).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import shapely
from PIL import Image, ImageDraw

from mbappe.errors import MbappeError
from mbappe.geometry import box_corners, boxes_overlap
from mbappe.mcts.kernel.layout import Agents, Lanes, MapArrays, agents_from_rows
from mbappe.types import DT, PLAN_STEPS, AgentKind, Observation, VehicleParameters, wrap_angle

TILE_SIZE = 64.0  # m, raster tiles are cached per map (drivable) and per route
GRID_CELL = 4.0  # m, centreline segment grid cell
CENTRE_MAX_DIST = 4.0  # m, farther than this the nearest centreline counts as this far
DEFAULT_SPEED_LIMIT = 13.89  # m/s when no lane is found near the ego

# Reference code collision margins (added to the box length / width), option collision_margins.
MARGIN_VEHICLE = (0.7, 0.3)
MARGIN_PEDESTRIAN = (0.5, 0.5)
MARGIN_STATIC = (0.2, 0.2)


def _polygons_of(geometry) -> list:
    if geometry is None or geometry.is_empty:
        return []
    if geometry.geom_type == "Polygon":
        return [geometry]
    if hasattr(geometry, "geoms"):
        out = []
        for part in geometry.geoms:
            out.extend(_polygons_of(part))
        return out
    return []


def rasterize(polygons, x0: float, y0: float, width_px: int, height_px: int, res: float) -> np.ndarray:
    """(height_px, width_px) uint8: 1 where a pixel centre lies in one of the polygons (holes kept).
    Pixel (row i, column j) covers x in [x0 + j res, x0 + (j+1) res), y likewise with rows."""
    image = Image.new("L", (width_px, height_px), 0)
    draw = ImageDraw.Draw(image)

    def to_px(coords):
        c = np.asarray(coords, dtype=float)[:, :2]
        return [
            (float(u), float(v))
            for u, v in zip((c[:, 0] - x0) / res - 0.5, (c[:, 1] - y0) / res - 0.5, strict=True)
        ]

    for polygon in polygons:
        if len(polygon.exterior.coords) >= 3:
            draw.polygon(to_px(polygon.exterior.coords), fill=1)
        for hole in polygon.interiors:
            if len(hole.coords) >= 3:
                draw.polygon(to_px(hole.coords), fill=0)
    return np.asarray(image, dtype=np.uint8)


class TileRaster:
    """A geometry rasterised lazily in square tiles aligned on a global grid, cached."""

    def __init__(self, geometry, res: float, tile_size: float = TILE_SIZE):
        self.res = float(res)
        self.tile_px = int(round(tile_size / res))
        self.tile_size = self.tile_px * self.res
        self.polygons = _polygons_of(geometry)
        self.tree = shapely.STRtree(self.polygons) if self.polygons else None
        self.tiles: dict[tuple[int, int], np.ndarray] = {}

    def tile(self, i: int, j: int) -> np.ndarray:
        key = (i, j)
        cached = self.tiles.get(key)
        if cached is not None:
            return cached
        x0, y0 = i * self.tile_size, j * self.tile_size
        box = shapely.box(x0, y0, x0 + self.tile_size, y0 + self.tile_size)
        parts = []
        if self.tree is not None:
            for index in self.tree.query(box):
                clipped = shapely.clip_by_rect(
                    self.polygons[index], x0 - 1, y0 - 1, x0 + self.tile_size + 1, y0 + self.tile_size + 1
                )
                parts.extend(_polygons_of(clipped))
        tile = rasterize(parts, x0, y0, self.tile_px, self.tile_px, self.res)
        self.tiles[key] = tile
        return tile

    def window(self, i0: int, j0: int, ni: int, nj: int) -> np.ndarray:
        """Tiles i0..i0+ni-1 (x) by j0..j0+nj-1 (y) as one array, rows = y."""
        rows = [
            np.concatenate([self.tile(i, j) for i in range(i0, i0 + ni)], axis=1) for j in range(j0, j0 + nj)
        ]
        return np.concatenate(rows, axis=0)


def _segment_grid(road_map, cell: float, margin: float, lane_speed: str = "legal"):
    """Centreline segments of every car lane and a uniform grid: each cell lists the segments
    within ``margin`` of it. Returns (seg (S, 8), cell_start, cell_items, x0, y0, nx, ny)."""
    rows, owners = [], []
    for lane in road_map.lanes.values():
        if not lane.allows_car:
            continue
        shape = np.asarray(lane.shape, dtype=float)
        if shape.shape[0] < 2:
            continue
        # 'legal': RoadMap.speed_limit (on a junction lane the max of the lanes in and out);
        # 'lane': SUMO's own lane speed (the turn speed there), where progress then saturates
        speed = float(lane.speed_limit) if lane_speed == "lane" else float(road_map.speed_limit(lane.id))
        d = np.diff(shape, axis=0)
        length2 = np.einsum("ij,ij->i", d, d)
        keep = length2 > 1e-8
        if not np.any(keep):
            continue
        p0, d, length2 = shape[:-1][keep], d[keep], length2[keep]
        rows.append(np.column_stack([p0, d, length2, np.arctan2(d[:, 1], d[:, 0]), np.full(len(p0), speed),
                                     np.full(len(p0), 1.0 if lane.is_internal else 0.0)]))
        owners.extend([lane.id] * len(p0))
    if not rows:
        raise MbappeError(f"{road_map.net_file}: the network has no car lanes")
    seg = np.ascontiguousarray(np.concatenate(rows, axis=0))
    xmin = min(seg[:, 0].min(), (seg[:, 0] + seg[:, 2]).min()) - margin - cell
    ymin = min(seg[:, 1].min(), (seg[:, 1] + seg[:, 3]).min()) - margin - cell
    xmax = max(seg[:, 0].max(), (seg[:, 0] + seg[:, 2]).max()) + margin + cell
    ymax = max(seg[:, 1].max(), (seg[:, 1] + seg[:, 3]).max()) + margin + cell
    nx = int(math.ceil((xmax - xmin) / cell))
    ny = int(math.ceil((ymax - ymin) / cell))
    lo_x = np.minimum(seg[:, 0], seg[:, 0] + seg[:, 2]) - margin
    hi_x = np.maximum(seg[:, 0], seg[:, 0] + seg[:, 2]) + margin
    lo_y = np.minimum(seg[:, 1], seg[:, 1] + seg[:, 3]) - margin
    hi_y = np.maximum(seg[:, 1], seg[:, 1] + seg[:, 3]) + margin
    ix0 = np.floor((lo_x - xmin) / cell).astype(np.int64)
    ix1 = np.floor((hi_x - xmin) / cell).astype(np.int64)
    iy0 = np.floor((lo_y - ymin) / cell).astype(np.int64)
    iy1 = np.floor((hi_y - ymin) / cell).astype(np.int64)
    # Expand each segment's cell rectangle into (cell, segment) pairs without a Python loop.
    wx, wy = ix1 - ix0 + 1, iy1 - iy0 + 1
    counts = wx * wy
    seg_of = np.repeat(np.arange(len(seg)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    cx = ix0[seg_of] + local % wx[seg_of]
    cy = iy0[seg_of] + local // wx[seg_of]
    cells = cy * nx + cx
    order = np.lexsort((seg_of, cells))
    cells, seg_of = cells[order], seg_of[order]
    cell_start = np.searchsorted(cells, np.arange(nx * ny + 1)).astype(np.int64)
    return (
        seg,
        np.array(owners, dtype=object),
        cell_start,
        seg_of.astype(np.int64),
        float(xmin),
        float(ymin),
        nx,
        ny,
    )


class MapIndex:
    """Everything about one RoadMap that the tree needs, built once."""

    def __init__(self, road_map, res: float, lane_speed: str = "legal"):
        self.road_map = road_map
        self.res = float(res)
        self.drivable = TileRaster(road_map.drivable_area, res)
        (
            self.seg,
            self.seg_lane,
            self.cell_start,
            self.cell_items,
            self.grid_x0,
            self.grid_y0,
            self.grid_nx,
            self.grid_ny,
        ) = _segment_grid(road_map, GRID_CELL, CENTRE_MAX_DIST, lane_speed)
        self.route_cache: dict[tuple, object] = {}
        # junction of every internal / outgoing lane of a connection (lanes behind a signal)
        self.lane_junction: dict[str, str] = {}
        for conn in road_map.connections:
            for lane in (conn.via_lane, conn.to_lane):
                if lane and conn.junction_id:
                    self.lane_junction.setdefault(lane, conn.junction_id)
        self.window_key: tuple | None = None  # the last tick's window (base raster, read-only)
        self.window_base: np.ndarray | None = None

    def route_raster(self, route_edges: tuple[str, ...]) -> TileRaster:
        """The car lanes of ``RoadMap.route_lanes`` (route edges + the internal lanes joining them)."""
        key = ("lanes", tuple(route_edges))
        raster = self.route_cache.get(key)
        if raster is None:
            lanes = self.road_map.route_lanes(tuple(route_edges))
            polygons = [
                self.road_map.lane_polygon(lane_id)
                for lane_id in sorted(lanes)
                if self.road_map.lanes[lane_id].allows_car
            ]
            area = None
            if polygons:
                # lane polygons drawn one by one leave slivers between neighbours and at joints
                # (up to a few decimetres on imported nets): a branch crossing one would be off
                # its route, so the union is closed (dilated, then eroded) by ROUTE_CLOSING_M
                area = shapely.union_all(polygons).buffer(ROUTE_CLOSING_M, join_style="mitre")
                area = area.buffer(-ROUTE_CLOSING_M, join_style="mitre")
            raster = self._cache(key, area)
        return raster

    def route_junctions(self, route_edges: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
        """Junctions the route crosses (a connection from one route edge to the next) -> the
        incoming route lanes of those connections."""
        key = ("junction_ids", tuple(route_edges))
        cached = self.route_cache.get(key)
        if cached is None:
            edges = list(route_edges)
            nxt = {a: b for a, b in zip(edges[:-1], edges[1:], strict=True)}
            found: dict[str, set[str]] = {}
            for c in self.road_map.connections:
                from_edge = self.road_map.lanes[c.from_lane].edge_id
                if nxt.get(from_edge) == self.road_map.lanes[c.to_lane].edge_id and c.junction_id:
                    found.setdefault(c.junction_id, set()).add(c.from_lane)
            cached = {j: tuple(sorted(v)) for j, v in found.items() if j in self.road_map.junction_shapes}
            self.route_cache[key] = cached
        return cached

    def junction_raster(self, junction_ids: tuple[str, ...]) -> TileRaster:
        key = ("junctions", tuple(sorted(junction_ids)))
        raster = self.route_cache.get(key)
        if raster is None:
            shapes = [self.road_map.junction_shapes[j] for j in sorted(junction_ids)]
            raster = self._cache(key, shapely.union_all(shapes) if shapes else None)
        return raster

    def _cache(self, key, geometry) -> TileRaster:
        if len(self.route_cache) > 64:
            self.route_cache.clear()
        raster = TileRaster(geometry, self.res)
        self.route_cache[key] = raster
        return raster

    def segments_on_route(self, route_edges: tuple[str, ...]) -> np.ndarray:
        """(S,) uint8: 1 for the centreline segments of the route's lanes."""
        key = ("segments", tuple(route_edges))
        flags = self.route_cache.get(key)
        if flags is None:
            lanes = self.road_map.route_lanes(tuple(route_edges)) if route_edges else frozenset()
            flags = np.isin(self.seg_lane, np.array(sorted(lanes), dtype=object)).astype(np.uint8)
            self.route_cache[key] = flags
        return flags

    def nearest_lane_speed(self, x: float, y: float, heading: float) -> float:
        from mbappe.mcts.search import centreline

        no_route = np.zeros(len(self.seg), dtype=np.uint8)
        grid = (float(self.grid_x0), float(self.grid_y0), GRID_CELL, int(self.grid_nx), int(self.grid_ny))
        lanes = Lanes(self.seg, no_route, self.cell_start, self.cell_items, *grid, CENTRE_MAX_DIST)
        _, _, speed, _ = centreline(lanes, x, y, heading)
        return speed if speed > 0 else DEFAULT_SPEED_LIMIT


_MAP_INDEX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def map_index(road_map, res: float, lane_speed: str = "legal") -> MapIndex:
    """The cached MapIndex of a RoadMap (one per map object and resolution)."""
    per_map = _MAP_INDEX_CACHE.get(road_map)
    if per_map is None:
        per_map = {}
        _MAP_INDEX_CACHE[road_map] = per_map
    index = per_map.get((res, lane_speed))
    if index is None:
        index = MapIndex(road_map, res, lane_speed)
        per_map[(res, lane_speed)] = index
    return index


@dataclass
class WorldModel:
    """One tick's world, as the arrays the compiled search reads."""

    raster: np.ndarray  # (H, W) uint8, bit 1 drivable, bit 2 route
    raster_x0: float
    raster_y0: float
    res: float
    agent_ids: np.ndarray  # (A,) ids of the agents kept (within reach of the ego)
    agent_kind: np.ndarray  # (A,) int8
    agent_x: np.ndarray  # (A, 81) box centre at t = 0, 0.1, ..., 8 s
    agent_y: np.ndarray
    agent_cos: np.ndarray
    agent_sin: np.ndarray
    agent_half_length: np.ndarray  # (A,) with the collision margins when enabled
    agent_half_length_t: np.ndarray  # (A, 81) the same at each forecast time (forecast_growth stretches it)
    agent_half_width: np.ndarray
    agent_radius: np.ndarray  # (A, 81) half diagonal at each forecast time (broad phase)
    agent_static: np.ndarray  # (A,) int8, 1 = static object (penalty -2)
    blocked_lanes: tuple[str, ...]  # lanes behind a stop signal, removed from route and drivable area
    default_speed_limit: float  # m/s, of the ego's lane (when a pose finds no lane)
    seg_route: np.ndarray  # (S,) uint8, 1 for centreline segments of the route (preferred)
    map_index: MapIndex
    # the agents before this index are forecasts, the rest hedge copies of some of them (-1: all
    # forecasts); the hedge_close option keeps the copies out of the headway / TTC tests
    num_forecast_agents: int = -1

    def kernel_agents(self) -> Agents:
        """The agents' arrays grouped as the compiled search takes them."""
        return agents_from_rows(self.agent_x, self.agent_y, self.agent_cos, self.agent_sin,
                                self.agent_half_length_t, self.agent_half_width, self.agent_radius,
                                self.agent_static)

    def kernel_map(self) -> MapArrays:
        """The raster and the centreline grid's arrays (their origins and sizes go in the search's
        parameter vectors, ``tree.pack_parameters``)."""
        index = self.map_index
        return MapArrays(self.raster, index.seg, self.seg_route, index.cell_start, index.cell_items)


def ego_box_polygon(x: float, y: float, heading: float, vehicle: VehicleParameters):
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = vehicle.length / 2, vehicle.width / 2
    corners = [
        (x + lon * c - lat * s, y + lon * s + lat * c)
        for lon, lat in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))
    ]
    return shapely.Polygon(corners)


def reach_radius(speed: float, speed_limit: float, horizon: float) -> float:
    """How far from the ego the tree can plausibly go: progress is capped at the speed limit."""
    return float(np.clip(max(speed, speed_limit) * horizon * 1.15 + 20.0, 40.0, 260.0))


def held_junctions(observation: Observation, route_lanes: frozenset, ego_polygon, index) -> list:
    """Shapes of the junctions whose link on the route (from a route lane to a route lane) shows a
    stop signal while no such link is green, and that the ego does not overlap yet."""
    lights = observation.lights
    road_map = observation.road_map
    stopped: set[str] = set()
    going: set[str] = set()
    for from_lane, via, to_lane, state in zip(lights.from_lane, lights.via_lane, lights.to_lane, lights.state,
                                              strict=True):
        if from_lane not in route_lanes or to_lane not in route_lanes:
            continue
        junction = index.lane_junction.get(via if via else to_lane, "")
        if not junction:
            continue
        (going if state in ("g", "G", "s", "o", "O") else stopped).add(junction)
    shapes = []
    for junction in sorted(stopped - going):
        shape = road_map.junction_shapes.get(junction)
        if shape is not None and not shape.intersects(ego_polygon):
            shapes.append(shape)
    return shapes


def stop_lanes(observation: Observation, route_lanes: frozenset, ego_polygon) -> tuple[str, ...]:
    """Lanes just behind a stop signal (red, red-yellow, yellow) on the ego's route: the junction
    lane of each such link (its outgoing lane when the net has no internal lanes), unless the ego
    already overlaps it (it is past the stop line and must clear the junction)."""
    lights = observation.lights
    if len(lights.state) == 0:
        return ()
    road_map = observation.road_map
    stop = lights.is_stop
    lanes = []
    for from_lane, via, to_lane, is_stop in zip(
        lights.from_lane, lights.via_lane, lights.to_lane, stop, strict=True
    ):
        if not is_stop or from_lane not in route_lanes:
            continue
        lane_id = via if via else to_lane
        if lane_id not in road_map.lanes or lane_id in lanes:
            continue
        if road_map.lane_polygon(lane_id).intersects(ego_polygon):
            continue
        lanes.append(lane_id)
    # A link may be green for the same junction lane (another signal index): never block those.
    green = {
        via if via else to
        for f, via, to, s in zip(lights.from_lane, lights.via_lane, lights.to_lane, lights.state, strict=True)
        if s in ("g", "G", "s", "o", "O") and f in route_lanes
    }
    return tuple(lane for lane in lanes if lane not in green)


PASSING_SPEED_MARGIN = 0.5  # m/s: an overlapping vehicle this much faster than the ego is passing through
ROUTE_CLOSING_M = 0.5  # m: fills gaps up to 1 m between a route's lane polygons
BRAKING_ACCEL = -1.5  # m/s^2: below this an agent counts as braking (brake_growth), not just easing off
BRAKING_STRETCH_MAX = 10.0  # m: the stretch is a near-term hedge, not a second forecast


def braking_shortfall(agents, ax, ay, ah, kind, brake_decel: float = -BRAKING_ACCEL) -> np.ndarray:
    """(A, T) metres by which each forecast pose lies beyond where the agent would be if it held
    its current deceleration to a stop (0 for agents that are not braking, i.e. decelerating by
    less than ``brake_decel``, static objects and pedestrians). Deceleration: the speed change
    over the last 0.2 s of history."""
    out = np.zeros(ax.shape)
    if agents.speed.shape[1] < 3:
        return out
    v = agents.speed[:, -1].astype(float)
    accel = (agents.speed[:, -1] - agents.speed[:, -3]) / (2.0 * DT)
    ok = agents.valid[:, -1] & agents.valid[:, -3]
    vehicle_like = (kind != AgentKind.STATIC) & (kind != AgentKind.PEDESTRIAN)
    braking = ok & (accel < -brake_decel) & (v > 0.1) & vehicle_like
    if not braking.any():
        return out
    t = DT * np.arange(ax.shape[1])[None, :]
    b = -accel[braking][:, None]
    vb = v[braking][:, None]
    hold = np.where(t < vb / b, vb * t - 0.5 * b * t * t, 0.5 * vb * vb / b)
    c0, s0 = np.cos(ah[braking, :1]), np.sin(ah[braking, :1])
    forecast = (ax[braking] - ax[braking, :1]) * c0 + (ay[braking] - ay[braking, :1]) * s0
    out[braking] = np.clip(forecast - hold, 0.0, BRAKING_STRETCH_MAX)
    return out


HEDGE_MIN_SPEED = 1.0  # m/s: slower vehicles keep their forecast only (unless hedge_stopped, below)
HEDGE_MIN_OFFSET = 0.5  # m: a constant-velocity future closer than this to the forecast adds nothing
# hedge_stopped: below HEDGE_MIN_SPEED a vehicle's motion is read from where it went over the last
# HEDGE_DISPLACEMENT_S, not from its speed and heading: SUMO shifts a queued car sideways through
# a lane change while its speed reads 0 (and the learned forecasts drift parked cars 0.3-1.8 m in
# 2 s); a forecast that leaves that future by more than HEDGE_STOPPED_OFFSET is hedged
HEDGE_DISPLACEMENT_S = 0.5
HEDGE_STOPPED_OFFSET = 0.2  # m
# hedge_turn: the turn rate is read over the same HEDGE_DISPLACEMENT_S of headings, and capped (a
# car on a 10 m radius at 5 m/s turns 0.5 rad/s; a heading glitch must not curl the hedge round)
HEDGE_MAX_TURN_RATE = 0.6  # rad/s


def displacement_velocity(agents) -> tuple[np.ndarray, np.ndarray]:
    """(vx, vy), m/s: each agent's mean velocity over the last HEDGE_DISPLACEMENT_S of its history
    (0 where it was not observed then)."""
    k = int(round(HEDGE_DISPLACEMENT_S / DT))
    if agents.x.shape[1] <= k:
        zero = np.zeros(agents.num_agents)
        return zero, zero.copy()
    seen = agents.valid[:, -1] & agents.valid[:, -1 - k]
    vx = np.where(seen, (agents.x[:, -1] - agents.x[:, -1 - k]) / (k * DT), 0.0)
    vy = np.where(seen, (agents.y[:, -1] - agents.y[:, -1 - k]) / (k * DT), 0.0)
    return vx, vy


def turn_rates(agents) -> np.ndarray:
    """(A,) rad/s: each agent's mean turn rate over the last HEDGE_DISPLACEMENT_S of its headings,
    capped at HEDGE_MAX_TURN_RATE (0 where it was not observed then)."""
    k = int(round(HEDGE_DISPLACEMENT_S / DT))
    if agents.heading.shape[1] <= k:
        return np.zeros(agents.num_agents)
    seen = agents.valid[:, -1] & agents.valid[:, -1 - k]
    change = wrap_angle(np.nan_to_num(agents.heading[:, -1] - agents.heading[:, -1 - k]))
    return np.where(seen, np.clip(change / (k * DT), -HEDGE_MAX_TURN_RATE, HEDGE_MAX_TURN_RATE), 0.0)


def _sideways(px, py, ax, ay, ah) -> np.ndarray:
    """(A, U) metres across the forecast's heading from each forecast pose to (px, py)."""
    return np.abs(-(px - ax) * np.sin(ah) + (py - ay) * np.cos(ah))


def constant_velocity_hedges(agents, ax, ay, ah, kind, horizon: float, stopped: bool = False,
                             turn: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hedged (A,), x (A, U), y (A, U)): which vehicles get a second box, and where that box is
    at the first U = horizon / DT + 1 times (their hedge future). A moving vehicle (above
    ``HEDGE_MIN_SPEED``) is hedged on its current speed and heading when that future leaves its
    forecast's path by more than ``HEDGE_MIN_OFFSET`` sideways (measured across the forecast's
    heading). With ``turn``, not when its turn rate of the last ``HEDGE_DISPLACEMENT_S``
    explains the forecast (that constant-turn-rate future stays within ``HEDGE_MIN_OFFSET`` of
    it): a car following a bend is forecast along the bend, and its straight line, which leaves
    every bend, cuts across the next lane. With ``stopped``, a slower one on its displacement
    over the last ``HEDGE_DISPLACEMENT_S`` when its forecast leaves that future by more than
    ``HEDGE_STOPPED_OFFSET``."""
    upto = min(int(round(horizon / DT)) + 1, ax.shape[1])
    v = agents.speed[:, -1].astype(float)
    vehicle = (kind != AgentKind.STATIC) & (kind != AgentKind.PEDESTRIAN)
    moving = (v > HEDGE_MIN_SPEED) & vehicle
    slow = (v <= HEDGE_MIN_SPEED) & vehicle if stopped else np.zeros_like(moving)
    t = DT * np.arange(upto)[None, :]
    if not (moving | slow).any():
        return moving | slow, np.zeros((len(v), upto)), np.zeros((len(v), upto))
    cx = ax[:, :1] + v[:, None] * t * np.cos(ah[:, :1])
    cy = ay[:, :1] + v[:, None] * t * np.sin(ah[:, :1])
    if slow.any():  # on their displacement instead of their speed and heading
        vx, vy = displacement_velocity(agents)
        cx = np.where(slow[:, None], ax[:, :1] + vx[:, None] * t, cx)
        cy = np.where(slow[:, None], ay[:, :1] + vy[:, None] * t, cy)
    side = _sideways(cx, cy, ax[:, :upto], ay[:, :upto], ah[:, :upto])
    finite = np.all(np.isfinite(side), axis=1)
    departs = np.max(np.nan_to_num(side), axis=1) > HEDGE_MIN_OFFSET
    if turn and (moving & departs).any():
        # the constant-turn-rate future: heading h0 + w t, the exact arc (a line where w = 0)
        w = turn_rates(agents)[:, None]
        h = ah[:, :1] + w * t
        straight = np.abs(w) < 1e-6
        safe = np.where(straight, 1.0, w)
        tx = ax[:, :1] + np.where(straight, v[:, None] * t * np.cos(ah[:, :1]),
                                  v[:, None] / safe * (np.sin(h) - np.sin(ah[:, :1])))
        ty = ay[:, :1] + np.where(straight, v[:, None] * t * np.sin(ah[:, :1]),
                                  v[:, None] / safe * (np.cos(ah[:, :1]) - np.cos(h)))
        turning = _sideways(tx, ty, ax[:, :upto], ay[:, :upto], ah[:, :upto])
        explained = np.all(np.isfinite(turning), axis=1) & (np.max(np.nan_to_num(turning), axis=1)
                                                            <= HEDGE_MIN_OFFSET)
        departs &= ~(moving & explained)
    drift = np.hypot(cx - ax[:, :upto], cy - ay[:, :upto])
    drifts = np.max(np.nan_to_num(drift), axis=1) > HEDGE_STOPPED_OFFSET
    return (moving & finite & departs) | (slow & finite & drifts), cx, cy


def followers_on_path(path: np.ndarray, x: np.ndarray, y: np.ndarray, heading: np.ndarray,
                      length: np.ndarray, ego_length: float, rear_to_centre: float) -> np.ndarray:
    """(A,) bool: the agents whose centre lies within 2 m of ``path`` (the ego's route path up to its
    rear axle, last row at the ego), headed within 30 deg of the path there, and behind the ego's
    box along it (their arc length to the ego's centre over half the two lengths)."""
    d2 = (x[:, None] - path[None, :, 0]) ** 2 + (y[:, None] - path[None, :, 1]) ** 2  # (A, P)
    nearest = np.argmin(d2, axis=1)
    lateral = np.sqrt(d2[np.arange(len(x)), nearest])
    step = np.hypot(*np.diff(path[:, :2], axis=0).T)
    to_end = np.concatenate([np.cumsum(step[::-1])[::-1], [0.0]])  # arc length from each row to the ego
    aligned = np.cos(heading - path[nearest, 2]) > math.cos(math.radians(30.0))
    behind = to_end[nearest] + rear_to_centre > 0.5 * (ego_length + length)
    return (lateral < 2.0) & aligned & behind & (nearest < len(path) - 1)


def build_world(
    observation: Observation,
    prediction,
    route_edges: tuple[str, ...],
    res: float,
    horizon: float,
    collision_margins: bool,
    route_junctions: bool = True,
    centreline: str = "route",
    lane_speed: str = "legal",
    red_light_wall: str = "lane",
    pedestrian_margin: float = 0.0,
    ignore_followers: bool = False,
    forecast_growth: float = 0.0,
    brake_growth: bool = False,
    hedge_horizon: float = 0.0,
    brake_decel: float = -BRAKING_ACCEL,
    hedge_stopped: bool = False,
    hedge_turn: bool = False,
    path_behind: np.ndarray | None = None,
) -> WorldModel:
    """The world model of one tick (see the module docstring). ``red_light_wall``: behind a stop
    signal, the junction lanes of the stopped links are walls (``lane``, the paper's reading), or
    the whole junction when the route's own link through it is stopped (``junction``: a wall as
    wide as the stop line, which an ego with lateral freedom cannot drive around).
    ``pedestrian_margin``: metres added to a pedestrian's box length and width (a car yields to
    a pedestrian in its lane rather than squeezing past at a few decimetres).
    ``ignore_followers``: leave out the vehicles following the ego in its lane (behind it, same
    heading within 30 deg, within 2 m laterally): a constant-velocity forecast of a faster follower
    runs into the ego whatever it does, which tells the tree nothing (and the follower is at fault);
    nor a vehicle already overlapping the ego, going its way faster (a logged follower driving
    through a slower ego in a non-reactive replay: every branch met it, the tree was doomed, the
    ego stopped and the next follower came through).
    ``forecast_growth`` (m/s^2): each moving agent's box is stretched forward along its heading by
    0.5 g t^2 at forecast time t (8 m at most): the distance it would gain by accelerating g more
    than forecast. A car waiting in a junction that then pulls away is not where a forecast made
    from its crawl puts it; the stretch makes the ego yield to it, and never touches a car behind it.
    ``brake_growth``: each vehicle that is braking now (its last 0.2 s of speeds) has its box's
    rear stretched back to where holding that deceleration to a stop would leave it, when the
    forecast puts it further on: a lead that brakes is then not assumed to stop braking (the
    forecasts carry speed, not deceleration: on val14 an ego that eased off while its lead
    stopped hard ran into it).
    ``hedge_horizon`` (s): a vehicle whose constant-velocity future (current speed and heading)
    leaves its forecast's path by more than 0.5 m sideways within this horizon gets a second box
    that follows the constant-velocity future up to the horizon (and the forecast after it): the
    tree must then be safe under both, for the first seconds. A car already angling into the
    ego's lane is kept where its heading takes it even when the forecast puts it back in its lane
    (the cut-ins of val14's collisions), at the cost of yielding to some that do not come.
    ``hedge_stopped``: with ``hedge_horizon``, a vehicle below 1 m/s is hedged on where it went
    over the last 0.5 s (a queued car SUMO shifts sideways while its speed reads 0, a parked one
    that does not move at all) when its forecast leaves that future by more than 0.2 m: the ego
    does not pass close to a stopped car on the strength of a forecast that moves it away.
    ``hedge_turn``: with ``hedge_horizon``, a moving vehicle whose turn rate of the last 0.5 s
    explains its forecast (a car following a bend) is not hedged: on a bend its straight line
    crosses the next lane (an oncoming car's, the ego's), the bend it drives keeps it in its own.
    ``path_behind`` ((P, 3) x, y, heading of the ego's route path up to its rear axle, the last row
    at the ego; with ``ignore_followers``): a vehicle on that path (within 2 m of it, its heading
    within 30 deg of the path's there) and behind the ego along it is a follower too: in a turn the
    car behind is 2-3 m to the side of the ego's heading, and its forecast, following the ego's
    path, runs through the ego's box whatever the ego does."""
    road_map = observation.road_map
    index = map_index(road_map, res, lane_speed)
    ego = observation.ego
    vehicle = observation.vehicle
    speed_limit = index.nearest_lane_speed(ego.x, ego.y, ego.heading)
    radius = reach_radius(ego.speed, speed_limit, horizon)
    # --- window raster, aligned on the tile grid ----------------------------------------------
    tile = index.drivable.tile_size
    i0, i1 = int(math.floor((ego.x - radius) / tile)), int(math.floor((ego.x + radius) / tile))
    j0, j1 = int(math.floor((ego.y - radius) / tile)), int(math.floor((ego.y + radius) / tile))
    ni, nj = i1 - i0 + 1, j1 - j0 + 1
    x0, y0 = i0 * tile, j0 * tile
    route = tuple(route_edges)
    route_lanes = road_map.route_lanes(route) if route else frozenset()
    ego_poly = ego_box_polygon(ego.x, ego.y, ego.heading, vehicle)
    blocked = stop_lanes(observation, route_lanes, ego_poly)
    junctions: tuple[str, ...] = ()
    if route and route_junctions:
        # nuPlan's route is roadblocks, intersections included: the whole junction area the
        # route crosses is on the route, except where a stop signal holds the ego
        held = {index.lane_junction.get(lane, "") for lane in blocked}
        junctions = tuple(j for j in index.route_junctions(route) if j not in held)
    key = (i0, j0, ni, nj, route, junctions)
    if index.window_key == key:
        base = index.window_base  # consecutive ticks mostly share the tile range: reuse it
    else:
        drivable = index.drivable.window(i0, j0, ni, nj)
        base = drivable.copy()
        if route:
            base |= index.route_raster(route).window(i0, j0, ni, nj) << 1
            if junctions:
                base |= (index.junction_raster(junctions).window(i0, j0, ni, nj) & drivable) << 1
        base.setflags(write=False)
        index.window_key, index.window_base = key, base
    raster = base.copy() if blocked else base
    if blocked:
        # rasterise the walls on their own bounding box only (a few cells, not the whole window)
        polygons = [road_map.lane_polygon(lane) for lane in blocked]
        if red_light_wall == "junction":
            polygons += held_junctions(observation, route_lanes, ego_poly, index)
        bx0, by0, bx1, by1 = shapely.total_bounds(np.array(polygons, dtype=object))
        c0 = max(0, int(math.floor((bx0 - x0) / res)) - 1)
        r0 = max(0, int(math.floor((by0 - y0) / res)) - 1)
        c1 = min(raster.shape[1], int(math.ceil((bx1 - x0) / res)) + 2)
        r1 = min(raster.shape[0], int(math.ceil((by1 - y0) / res)) + 2)
        if c1 > c0 and r1 > r0:
            walls = rasterize(polygons, x0 + c0 * res, y0 + r0 * res, c1 - c0, r1 - r0, res)
            raster[r0:r1, c0:c1][walls > 0] = 0
    # --- agents at 81 times ------------------------------------------------------------------
    agents = observation.agents
    current_valid = agents.valid[:, -1] if agents.num_agents else np.zeros(0, dtype=bool)
    steps = PLAN_STEPS
    if prediction.x.shape[1] < steps:
        raise MbappeError(f"predictor returned {prediction.x.shape[1]} steps, the tree needs {steps}")
    ax = np.concatenate([agents.x[:, -1:], prediction.x[:, :steps]], axis=1)
    ay = np.concatenate([agents.y[:, -1:], prediction.y[:, :steps]], axis=1)
    ah = np.concatenate([agents.heading[:, -1:], prediction.heading[:, :steps]], axis=1)
    kind = agents.kind.astype(np.int8)
    static = kind == AgentKind.STATIC
    # Static objects never move: hold their current pose whatever the predictor says.
    ax[static] = ax[static, :1]
    ay[static] = ay[static, :1]
    ah[static] = ah[static, :1]
    length = agents.length.astype(float).copy()
    width = agents.width.astype(float).copy()
    if collision_margins:
        pedestrian = kind == AgentKind.PEDESTRIAN
        vehicle_like = ~(pedestrian | static)
        length += np.where(
            vehicle_like, MARGIN_VEHICLE[0], np.where(pedestrian, MARGIN_PEDESTRIAN[0], MARGIN_STATIC[0])
        )
        width += np.where(
            vehicle_like, MARGIN_VEHICLE[1], np.where(pedestrian, MARGIN_PEDESTRIAN[1], MARGIN_STATIC[1])
        )
    if pedestrian_margin > 0:
        pedestrian = kind == AgentKind.PEDESTRIAN
        length += np.where(pedestrian, pedestrian_margin, 0.0)
        width += np.where(pedestrian, pedestrian_margin, 0.0)
    ego_corners = box_corners(ego.x, ego.y, ego.heading, vehicle.length, vehicle.width)
    if len(ax) and (collision_margins or pedestrian_margin > 0):
        # A margin that already reaches the ego now (a pedestrian walking beside it on the
        # sidewalk, a car alongside in the next lane) would make every branch collide at once:
        # such agents keep their true box.
        touching = boxes_overlap(ego_corners, box_corners(ax[:, 0], ay[:, 0], ah[:, 0], length, width))
        length = np.where(touching, agents.length, length)
        width = np.where(touching, agents.width, width)
    # A vehicle whose true box overlaps the ego now, going its way faster than it, is a follower
    # driving through it (a non-reactive replay's logged traffic behind a slower ego): whatever the
    # ego does, every branch meets it, and nuPlan scores that collision once, against the follower
    passing = np.zeros(len(ax), dtype=bool)
    if ignore_followers and len(ax):
        vehicle_like = (kind != AgentKind.STATIC) & (kind != AgentKind.PEDESTRIAN)
        passing = vehicle_like & boxes_overlap(
            ego_corners, box_corners(ax[:, 0], ay[:, 0], ah[:, 0], agents.length, agents.width))
        passing &= np.cos(ah[:, 0] - ego.heading) > math.cos(math.radians(30.0))
        passing &= agents.speed[:, -1] > ego.speed + PASSING_SPEED_MARGIN
    half_length = np.repeat(0.5 * length[:, None], steps + 1, axis=1)  # (A, 81)
    if brake_growth and len(ax):
        back = braking_shortfall(agents, ax, ay, ah, kind, brake_decel)
        ax = ax - 0.5 * back * np.cos(ah)
        ay = ay - 0.5 * back * np.sin(ah)
        half_length = half_length + 0.5 * back
    if forecast_growth > 0 and len(ax):
        t = DT * np.arange(steps + 1)
        stretch = np.minimum(0.5 * forecast_growth * t * t, 8.0)[None, :] * (~static)[:, None]
        stretch = stretch * (kind != AgentKind.PEDESTRIAN)[:, None]
        ax = ax + 0.5 * stretch * np.cos(ah)
        ay = ay + 0.5 * stretch * np.sin(ah)
        half_length = half_length + 0.5 * stretch
    num_forecasts = len(ax)
    if hedge_horizon > 0 and len(ax):
        hedge, future_x, future_y = constant_velocity_hedges(agents, ax, ay, ah, kind, hedge_horizon,
                                                             hedge_stopped, hedge_turn)
        if hedge.any():
            hx, hy, hh = ax[hedge].copy(), ay[hedge].copy(), ah[hedge].copy()
            upto = future_x.shape[1]
            hx[:, :upto] = future_x[hedge]
            hy[:, :upto] = future_y[hedge]
            hh[:, :upto] = ah[hedge, :1]
            ax, ay, ah = np.vstack([ax, hx]), np.vstack([ay, hy]), np.vstack([ah, hh])
            half_length = np.vstack([half_length, half_length[hedge]])
            length, width = np.concatenate([length, length[hedge]]), np.concatenate([width, width[hedge]])
            kind, static = np.concatenate([kind, kind[hedge]]), np.concatenate([static, static[hedge]])
            current_valid = np.concatenate([current_valid, current_valid[hedge]])
            passing = np.concatenate([passing, passing[hedge]])
            ids = np.concatenate([np.asarray(agents.ids), np.asarray(agents.ids)[hedge]])
        else:
            ids = np.asarray(agents.ids)
    else:
        ids = np.asarray(agents.ids)
    half_diag = np.hypot(half_length, 0.5 * width[:, None])  # (A, 81)
    ego_reach = radius + 0.5 * math.hypot(vehicle.length, vehicle.width)
    # Keep the agents whose predicted path ever comes within the ego's reach.
    near = (
        np.min(np.hypot(ax - ego.x, ay - ego.y) - half_diag, axis=1) <= ego_reach
        if len(ax)
        else np.zeros(0, dtype=bool)
    )
    keep = current_valid & near & np.all(np.isfinite(ax) & np.isfinite(ay) & np.isfinite(ah), axis=1)
    if ignore_followers and len(ax):
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        lon = (ax[:, 0] - ego.x) * c + (ay[:, 0] - ego.y) * s
        lat = -(ax[:, 0] - ego.x) * s + (ay[:, 0] - ego.y) * c
        same_way = np.cos(ah[:, 0] - ego.heading) > math.cos(math.radians(30.0))
        follower = (lon < -0.5 * (vehicle.length + length)) & (np.abs(lat) < 2.0) & same_way & ~static
        if path_behind is not None and len(path_behind) >= 2:
            follower |= followers_on_path(path_behind, ax[:, 0], ay[:, 0], ah[:, 0], length,
                                          vehicle.length, vehicle.rear_axle_to_center) & ~static
        keep &= ~(follower & (kind != AgentKind.PEDESTRIAN)) & ~passing
    return WorldModel(
        raster=np.ascontiguousarray(raster),
        raster_x0=float(x0),
        raster_y0=float(y0),
        res=float(res),
        agent_ids=ids[keep],
        agent_kind=kind[keep],
        agent_x=np.ascontiguousarray(ax[keep]),
        agent_y=np.ascontiguousarray(ay[keep]),
        agent_cos=np.ascontiguousarray(np.cos(ah[keep])),
        agent_sin=np.ascontiguousarray(np.sin(ah[keep])),
        agent_half_length=0.5 * length[keep],
        agent_half_length_t=np.ascontiguousarray(half_length[keep]),
        agent_half_width=0.5 * width[keep],
        agent_radius=np.ascontiguousarray(half_diag[keep]),
        agent_static=static[keep].astype(np.int8),
        blocked_lanes=blocked,
        default_speed_limit=float(speed_limit),
        seg_route=index.segments_on_route(route)
        if centreline == "route"
        else np.zeros(len(index.seg), np.uint8),
        map_index=index,
        num_forecast_agents=int(keep[:num_forecasts].sum()),
    )
