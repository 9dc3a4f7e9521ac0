"""The PDM scorer (tuplan_garage ``scoring/pdm_scorer.py``, ``pdm_comfort_metrics.py``) on the
simulated proposals, 41 states (0 .. 4 s).

score = NoAtFaultCollision * DrivableArea * DrivingDirection * (5 progress + 5 TTC + 2 comfort) / 12
with the progress normalised by the best proposal's (when it exceeds 0.1 m)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely
from scipy.signal import savgol_filter

from mbappe.control import StateIndex
from mbappe.planners.pdm.geometry import box_corners, front_edge, rectangles_overlap, relative_angle
from mbappe.planners.pdm.observation import Forecast
from mbappe.planners.pdm.path import PDMPath
from mbappe.types import VehicleParameters

WEIGHT_PROGRESS, WEIGHT_TTC, WEIGHT_COMFORT = 5.0, 5.0, 2.0
PROGRESS_DISTANCE_THRESHOLD = 0.1  # m
DRIVING_DIRECTION_COMPLIANCE = 2.0  # m
DRIVING_DIRECTION_VIOLATION = 6.0  # m
STOPPED_SPEED_THRESHOLD = 5e-3  # m/s (TTC)
STOPPED_EGO_SPEED = 5e-2  # m/s (collision type)
TTC_OFFSETS = (0, 3, 6, 9)  # steps of 0.1 s
BEHIND_ANGLE = np.radians(150.0)
AHEAD_ANGLE = np.radians(30.0)
# nuPlan's comfort bounds
LON_ACCEL = (-4.05, 2.40)
LAT_ACCEL = 4.89
JERK = 8.37
LON_JERK = 4.13
YAW_ACCEL = 1.93
YAW_RATE = 0.95


@dataclass
class ScoreResult:
    scores: np.ndarray  # (B,)
    no_collision: np.ndarray
    drivable_area: np.ndarray
    driving_direction: np.ndarray
    progress: np.ndarray  # normalised
    progress_raw: np.ndarray  # m
    ttc: np.ndarray
    comfort: np.ndarray
    collision_time: np.ndarray  # (B,) first at-fault collision index (inf: none)
    ttc_time: np.ndarray

    def time_to_at_fault_collision(self, index: int, dt: float = 0.1) -> float:
        return float(self.collision_time[index] * dt)


class LaneAreas:
    """The drivable-area map of one network: car-lane polygons (normal and internal lanes) in an
    STRtree, the on-route mask, the junction polygons (nuPlan's INTERSECTION layer) and the
    project's drivable area (road lanes and junctions) for the off-road test."""

    def __init__(self, road_map, route_lanes: frozenset[str]):
        self.road_map = road_map
        self.lane_ids = [lane.id for lane in road_map.lanes.values() if lane.allows_car]
        self.polygons = np.array([road_map.lane_polygon(i) for i in self.lane_ids], dtype=object)
        self.tree = shapely.STRtree(self.polygons)
        self._prepared: set[int] = set()
        self.on_route = np.array([i in route_lanes for i in self.lane_ids], dtype=bool)
        junctions = list(road_map.junction_shapes.values())
        self.junctions = shapely.union_all(junctions) if junctions else shapely.Polygon()
        shapely.prepare(self.junctions)

    def ego_areas(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """points (B, T, 5, 2): 4 corners then the centre. MULTIPLE_LANES, NON_DRIVABLE_AREA,
        ONCOMING_TRAFFIC flags (B, T), from the lane polygons near the points (PDM: those within
        50 m), as ``pdm_scorer._calculate_ego_area``."""
        b, t = points.shape[:2]
        flat = points.reshape(-1, 2)
        (xmin, ymin), (xmax, ymax) = flat.min(axis=0), flat.max(axis=0)
        local = self.tree.query(shapely.box(xmin, ymin, xmax, ymax))
        inside = np.zeros((len(local), b, t, 5), dtype=bool)
        for k, index in enumerate(local):
            if index not in self._prepared:
                shapely.prepare(self.polygons[index])
                self._prepared.add(int(index))
            inside[k] = shapely.contains_xy(self.polygons[index], flat[:, 0], flat[:, 1]).reshape(b, t, 5)
        corners = inside[..., :4].transpose(1, 2, 0, 3)  # (B, T, K, 4)
        touched = corners.any(axis=-1).sum(axis=-1)  # polygons holding at least one corner
        single = np.any(corners.sum(axis=-1) == 4, axis=-1)
        multiple = (touched > 1) & ~single
        drivable = self.road_map.is_drivable(points[:, :, :4].reshape(-1, 2)).reshape(b, t, 4)
        non_drivable = ~np.all(drivable, axis=-1)
        route = self.on_route[local]
        oncoming = ~np.any(inside[route][..., 4], axis=0) if np.any(route) else np.ones((b, t), dtype=bool)
        return multiple, non_drivable, oncoming

    def in_intersection(self, xy: np.ndarray) -> np.ndarray:
        flat = xy.reshape(-1, 2)
        return shapely.contains_xy(self.junctions, flat[:, 0], flat[:, 1]).reshape(xy.shape[:-1])


def _pairs(ego_xy: np.ndarray, ego_radius: float, forecast: Forecast, map_index: np.ndarray):
    """Candidate (proposal, time, agent) triples whose bounding circles touch; map_index (T,)."""
    ax = forecast.x[:, map_index]  # (N, T)
    ay = forecast.y[:, map_index]
    d = np.hypot(ego_xy[:, :, None, 0] - ax.T[None], ego_xy[:, :, None, 1] - ay.T[None])  # (B, T, N)
    return np.nonzero(d <= ego_radius + forecast.radius[None, None])


@lru_cache(maxsize=32)
def _savgol_matrix(n: int, window: int, order: int, deriv: int, delta: float) -> np.ndarray:
    """The Savitzky-Golay filter (scipy, mode 'interp') on series of length n as a matrix: the
    filter is linear, so filtering B series is one product."""
    return savgol_filter(np.eye(n), window_length=min(window, n), polyorder=order, deriv=deriv, delta=delta,
                         axis=0).T


def _savgol(values: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    return values @ _savgol_matrix(values.shape[-1], window, order, deriv, delta)


def comfort(states: np.ndarray, dt: float = 0.1) -> np.ndarray:
    """(B,) bool: nuPlan's six comfort bounds on the simulated states, as pdm_comfort_metrics.py
    computes them (Savitzky-Golay; its yaw signals use the default window 5; the batch bicycle
    has no lateral acceleration, so that bound always holds)."""
    n = states.shape[1]
    accel = states[..., StateIndex.ACCELERATION]
    lon_accel = _savgol(accel, n, 2)
    lon_jerk = _savgol(_savgol(accel, 8, 2), n, 2, 1, dt)
    jerk = _savgol(_savgol(np.abs(accel), 8, 2), n, 2, 1, dt)
    heading = np.unwrap(states[..., StateIndex.HEADING], axis=-1)
    yaw_rate = _savgol(heading, 5, 2, 1, dt)
    yaw_accel = _savgol(heading, 5, 3, 2, dt)
    ok = np.all((lon_accel > LON_ACCEL[0]) & (lon_accel < LON_ACCEL[1]), axis=-1)
    ok &= np.abs(0.0) < LAT_ACCEL  # lateral acceleration: 0 in the batch bicycle
    ok &= np.all(np.abs(jerk) < JERK, axis=-1)
    ok &= np.all(np.abs(lon_jerk) < LON_JERK, axis=-1)
    ok &= np.all(np.abs(yaw_accel) < YAW_ACCEL, axis=-1)
    ok &= np.all(np.abs(yaw_rate) < YAW_RATE, axis=-1)
    return ok


def score(states: np.ndarray, vehicle: VehicleParameters, forecast: Forecast, areas: LaneAreas,
          centerline: PDMPath, ignored: set[str], dt: float = 0.1) -> ScoreResult:
    """Scores (B,) of simulated rear-axle states (B, T, 7)."""
    b, t = states.shape[:2]
    heading = states[..., StateIndex.HEADING]
    speed = states[..., StateIndex.SPEED]
    rear = states[..., :2]
    centre = rear + vehicle.rear_axle_to_center * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    half_length, half_width = vehicle.length / 2.0, vehicle.width / 2.0
    corners = box_corners(centre[..., 0], centre[..., 1], heading, half_length, half_width)  # (B, T, 4, 2)
    multiple, non_drivable, oncoming = areas.ego_areas(np.concatenate([corners, centre[:, :, None]], axis=2))
    ego_radius = float(np.hypot(half_length, half_width))
    valid = np.array([i not in ignored for i in forecast.ids], dtype=bool)

    # --- no at-fault collision ---
    no_collision = np.ones(b)
    collision_time = np.full(b, np.inf)
    collided = [set() for _ in range(b)]
    if forecast.count:
        time_index = np.arange(t)
        p_idx, t_idx, n_idx = _pairs(centre, ego_radius, forecast, time_index // 2)
        keep = valid[n_idx]
        p_idx, t_idx, n_idx = p_idx[keep], t_idx[keep], n_idx[keep]
        if p_idx.size:
            m_idx = t_idx // 2
            hit = rectangles_overlap(corners[p_idx, t_idx], forecast.corners[n_idx, m_idx])
            p_idx, t_idx, n_idx, m_idx = p_idx[hit], t_idx[hit], n_idx[hit], m_idx[hit]
        if p_idx.size:
            order = np.lexsort((n_idx, p_idx, t_idx))
            p_idx, t_idx, n_idx, m_idx = p_idx[order], t_idx[order], n_idx[order], m_idx[order]
            ax, ay = forecast.x[n_idx, m_idx], forecast.y[n_idx, m_idx]
            ego_stopped = speed[p_idx, t_idx] <= STOPPED_EGO_SPEED
            rx, ry = rear[p_idx, t_idx, 0], rear[p_idx, t_idx, 1]
            angle = relative_angle(rx, ry, heading[p_idx, t_idx], ax, ay)
            behind = angle > BEHIND_ANGLE
            front = rectangles_overlap(front_edge(corners[p_idx, t_idx], heading[p_idx, t_idx]),
                                       forecast.corners[n_idx, m_idx])
            stopped_track = forecast.stopped[n_idx]
            lateral_at_fault = multiple[p_idx, t_idx] | non_drivable[p_idx, t_idx]
            for k in range(p_idx.size):
                p, n = int(p_idx[k]), int(n_idx[k])
                if n in collided[p] or no_collision[p] == 0.0:
                    continue
                if ego_stopped[k]:
                    at_fault = False  # STOPPED_EGO
                elif stopped_track[k]:
                    at_fault = True  # STOPPED_TRACK
                elif behind[k]:
                    at_fault = False  # ACTIVE_REAR
                elif front[k]:
                    at_fault = True  # ACTIVE_FRONT
                else:
                    at_fault = bool(lateral_at_fault[k])  # ACTIVE_LATERAL
                if at_fault:
                    no_collision[p] = min(no_collision[p], 0.0 if forecast.is_agent[n] else 0.5)
                    collision_time[p] = min(collision_time[p], float(t_idx[k]))
                else:
                    collided[p].add(n)

    # --- drivable area, driving direction ---
    drivable_area = np.where(non_drivable.any(axis=1), 0.0, 1.0)
    step = np.zeros((b, t))
    step[:, 1:] = np.linalg.norm(np.diff(centre, axis=1), axis=-1)
    step[~oncoming] = 0.0
    driving_direction = np.ones(b)
    for p in range(b):
        splits = np.split(step[p], np.where(np.diff(oncoming[p]))[0] + 1)
        worst = max(float(piece.sum()) for piece in splits)
        driving_direction[p] = 1.0 if worst < DRIVING_DIRECTION_COMPLIANCE else (
            0.5 if worst < DRIVING_DIRECTION_VIOLATION else 0.0)

    # --- progress along the centreline ---
    ends = centerline.project(np.concatenate([centre[:, 0], centre[:, -1]]))
    progress_raw = np.clip(ends[b:] - ends[:b], 0.0, None)

    # --- TTC ---
    ttc = np.ones(b)
    ttc_time = np.full(b, np.inf)
    if forecast.count:
        in_junction = areas.in_intersection(rear)
        direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1) * speed[..., None]
        triples = []
        for offset in TTC_OFFSETS:
            future = np.minimum(np.arange(t) + offset, 2 * (forecast.x.shape[1] - 1))
            shifted = centre + direction * offset * dt
            p_idx, t_idx, n_idx = _pairs(shifted, ego_radius, forecast, future // 2)
            keep = valid[n_idx] & (speed[p_idx, t_idx] >= STOPPED_SPEED_THRESHOLD)
            p_idx, t_idx, n_idx = p_idx[keep], t_idx[keep], n_idx[keep]
            if not p_idx.size:
                continue
            m_idx = future[t_idx] // 2
            moved = corners[p_idx, t_idx] + (direction[p_idx, t_idx] * offset * dt)[:, None, :]
            hit = rectangles_overlap(moved, forecast.corners[n_idx, m_idx])
            triples.append(np.stack([t_idx[hit], np.full(hit.sum(), offset), p_idx[hit], n_idx[hit],
                                     m_idx[hit]], axis=1))
        if triples:
            rows = np.concatenate(triples)
            rows = rows[np.lexsort((rows[:, 3], rows[:, 2], rows[:, 1], rows[:, 0]))]
            ti, pi, ni, mi = rows[:, 0], rows[:, 2], rows[:, 3], rows[:, 4]
            ax, ay = forecast.x[ni, mi], forecast.y[ni, mi]
            angle = relative_angle(rear[pi, ti, 0], rear[pi, ti, 1], heading[pi, ti], ax, ay)
            risky = multiple[pi, ti] | non_drivable[pi, ti] | in_junction[pi, ti]
            infraction = (angle < AHEAD_ANGLE) | (risky & (angle <= BEHIND_ANGLE))
            ignored_ttc = [set() for _ in range(b)]
            for k in range(rows.shape[0]):
                p, n = int(pi[k]), int(ni[k])
                if ttc[p] == 0.0 or n in ignored_ttc[p]:
                    continue
                if infraction[k]:
                    ttc[p] = 0.0
                    ttc_time[p] = min(ttc_time[p], float(ti[k]))
                else:
                    ignored_ttc[p].add(n)

    comfortable = comfort(states, dt).astype(float)

    # --- aggregation ---
    multi = no_collision * drivable_area * driving_direction
    raw = progress_raw * multi
    if raw.max() > PROGRESS_DISTANCE_THRESHOLD:
        progress = raw / raw.max()
    else:
        progress = np.where(multi == 0.0, 0.0, 1.0)
    weighted = (WEIGHT_PROGRESS * progress + WEIGHT_TTC * ttc + WEIGHT_COMFORT * comfortable) / (
        WEIGHT_PROGRESS + WEIGHT_TTC + WEIGHT_COMFORT)
    return ScoreResult(scores=multi * weighted, no_collision=no_collision, drivable_area=drivable_area,
                       driving_direction=driving_direction, progress=progress, progress_raw=progress_raw,
                       ttc=ttc, comfort=comfortable, collision_time=collision_time, ttc_time=ttc_time)
