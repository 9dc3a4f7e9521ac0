"""The route centreline that lane-relative actions (``steering_grid=lane``) are measured from.

Built from ``RoadMap.route_centerline`` (the route's lanes, junction connectors and any lane change
the route needs), resampled every ``SPACING`` m and extended straight past the route's end, with
its heading and curvature smoothed so the tracking law sees no kinks where lanes join. Built once
per scenario and again when the ego is more than ``replan_distance`` from it (as the IDM planner
does); each tick the tree gets the window around the ego (``window``). Rows are x, y, heading,
curvature and a junction flag (1 on a junction's internal lane), where the tracking law keeps a
lower lateral-acceleration cap than on the road's own lanes (``road_lat_accel``).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter1d

SPACING = 0.5  # m between the points of the path
EXTENSION = 200.0  # m of straight line past the route's end
SMOOTHING = 3.0  # m, moving-average window of the heading and of the curvature


def resample(polyline: np.ndarray, spacing: float = SPACING) -> np.ndarray:
    """(P, 2) points every ``spacing`` m along a polyline (repeated points dropped)."""
    polyline = np.asarray(polyline, dtype=float)
    step = np.hypot(*np.diff(polyline, axis=0).T)
    keep = np.concatenate([[True], step > 1e-6])
    polyline = polyline[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(polyline, axis=0).T))])
    if s[-1] <= 0:
        return polyline[:1]
    samples = np.arange(0.0, s[-1] + 1e-9, spacing)
    return np.column_stack([np.interp(samples, s, polyline[:, 0]), np.interp(samples, s, polyline[:, 1])])


def path_table(points: np.ndarray, spacing: float = SPACING) -> np.ndarray:
    """(P, 4) x, y, heading, curvature of points sampled every ``spacing`` m."""
    d = np.diff(points, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.append(heading, heading[-1])
    window = max(1, int(round(SMOOTHING / spacing)))
    heading = uniform_filter1d(heading, window, mode="nearest")
    curvature = uniform_filter1d(np.gradient(heading, spacing), window, mode="nearest")
    return np.column_stack([points, heading, curvature])


def junction_rows(road_map, points: np.ndarray) -> np.ndarray:
    """(P,) 1.0 where a point lies on a junction's internal lane, else 0.0 (off the map: 0)."""
    if road_map is None or not len(points):
        return np.zeros(len(points))
    lanes = road_map.lanes_at(points)
    return np.array([float(any(lane.startswith(":") for lane in found)) for found in lanes])


def route_from_ego(road_map, route: tuple[str, ...], x: float, y: float,
                   heading: float) -> tuple[str, ...]:
    """The route, with the ego's own edge put first when the route starts after it (a scenario
    whose route begins on the edge past the junction the ego is about to cross): otherwise the
    centreline would start there, metres away, the ego's lane would be off the route, and the ego
    would cut across to it. (x, y) is the rear axle."""
    if not route or road_map is None:
        return route
    found = road_map.project(np.array([[x, y]]), heading=np.array([heading]), max_distance=5.0)
    lane = str(found.lane_id[0]) if len(found.lane_id) else ""
    if not lane or lane.startswith(":") or lane not in road_map.lanes:
        return route
    edge = road_map.lanes[lane].edge_id
    if edge in route:
        return route
    first = set(route[:1])
    for sibling in road_map.lanes.values():  # any lane of the ego's edge linking to the route
        if sibling.edge_id != edge:
            continue
        if any(road_map.lanes[c.to_lane].edge_id in first for c in road_map.connections_from(sibling.id)):
            return (edge, *route)
    return route


class ReferencePath:
    def __init__(self, road_map, route_edges: tuple[str, ...], replan_distance: float = 4.0):
        self.road_map = road_map
        self.route_edges = tuple(route_edges)
        self.replan_distance = float(replan_distance)
        self.table: np.ndarray | None = None
        self.last_index = 0

    def _build(self, x: float, y: float, heading: float) -> None:
        path = np.zeros((0, 2))
        if self.route_edges and self.road_map is not None:
            path = np.asarray(self.road_map.route_centerline(self.route_edges, np.array([[x, y]])),
                              dtype=float)
        if len(path) < 2:  # no route: straight ahead
            path = np.array([[x, y], [x + np.cos(heading), y + np.sin(heading)]])
        direction = path[-1] - path[-2]
        direction /= max(float(np.hypot(*direction)), 1e-9)
        tail = path[-1] + np.arange(1, int(EXTENSION / SPACING) + 1)[:, None] * SPACING * direction
        table = path_table(resample(np.vstack([path, tail])))
        self.table = np.column_stack([table, junction_rows(self.road_map, table[:, :2])])

    def _nearest(self, x: float, y: float) -> tuple[int, float]:
        """The path row nearest (x, y) and its distance, searched near last tick's row (a route that
        passes close to itself must not jump ahead)."""
        lo = max(0, self.last_index - int(20.0 / SPACING))
        hi = min(len(self.table), self.last_index + int(100.0 / SPACING))
        distance = np.hypot(self.table[lo:hi, 0] - x, self.table[lo:hi, 1] - y)
        nearest = int(np.argmin(distance))
        return lo + nearest, float(distance[nearest])

    def behind(self, x: float, y: float, heading: float, distance: float = 30.0) -> np.ndarray | None:
        """(P, 3) x, y, heading of the path from ``distance`` m behind the point nearest (x, y) up to
        it (the last row), or None when (x, y) is more than ``replan_distance`` off the path (the
        next ``window`` rebuilds it). Builds the path when there is none; moves nothing else."""
        if self.table is None:
            self._build(x, y, heading)
            self.last_index = 0
        nearest, distance_to = self._nearest(x, y)
        if distance_to > self.replan_distance:
            return None
        return self.table[max(0, nearest - int(distance / SPACING)):nearest + 1, :3]

    def window(self, x: float, y: float, heading: float, ahead: float, behind: float = 10.0) -> np.ndarray:
        """(P, 5) rows of the path from ``behind`` m before the point nearest (x, y) to ``ahead`` m
        after it; the path is rebuilt first when (x, y) is more than ``replan_distance`` off it."""
        for attempt in range(2):
            if self.table is None:
                self._build(x, y, heading)
                self.last_index = 0
            nearest, distance = self._nearest(x, y)
            if distance <= self.replan_distance or attempt == 1:
                break
            self.table = None
        self.last_index = nearest
        lo = max(0, nearest - int(behind / SPACING))
        hi = min(len(self.table), nearest + int(ahead / SPACING) + 1)
        return np.ascontiguousarray(self.table[lo:hi])
