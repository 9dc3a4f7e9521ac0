"""IDM planner (as nuPlan's IDMPlanner): follow the route's centreline, longitudinal speed by the
Intelligent Driver Model against the nearest leading object on the path.

Each tick:
1. the path is the route centreline (``RoadMap.route_centerline``), computed once from the
   ego's start and again when the ego is more than ``replan_distance`` from it; extended
   straight past the route's end;
2. the ego and the current agents are projected on the path (vectorised); an agent leads when
   it is ahead and its box reaches into the ego's corridor (half widths + ``lateral_margin``);
   static objects lead at speed 0; the stop line of a red (or red-yellow) signal on the path
   is a stopped leader; a yellow one too when the ego can still stop before it at
   ``decel_max``;
3. the IDM is rolled out over the horizon with the leader at constant speed, and the speeds
   are turned into poses along the path.

nuPlan's parameters: target speed = lane speed limit, minimum gap 1.0 m, headway 1.5 s, maximum
acceleration 1.0 m/s^2, maximum deceleration 3.0 m/s^2, exponent 4.
"""

from __future__ import annotations

import math

import numpy as np

from mbappe.types import DT, PLAN_STEPS, AgentKind, Observation, PlannerContext, Trajectory, wrap_angle

DEFAULT_SPEED = 13.89  # m/s when the ego is on no lane


def _cumulative(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])


def project_on_path(path: np.ndarray, s_path: np.ndarray,
                    points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length and signed lateral offset (left positive) of points (M, 2) on a polyline (P, 2)."""
    start, end = path[:-1], path[1:]
    seg = end - start  # (S, 2)
    seg_len2 = np.maximum(np.einsum("sd,sd->s", seg, seg), 1e-12)
    rel = points[:, None, :] - start[None, :, :]  # (M, S, 2)
    t = np.clip(np.einsum("msd,sd->ms", rel, seg) / seg_len2, 0.0, 1.0)
    foot = start[None] + t[..., None] * seg[None]
    dist2 = np.einsum("msd,msd->ms", points[:, None] - foot, points[:, None] - foot)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(points.shape[0])
    s = s_path[best] + t[rows, best] * np.sqrt(seg_len2[best])
    cross = seg[best, 0] * rel[rows, best, 1] - seg[best, 1] * rel[rows, best, 0]
    lateral = np.sign(cross) * np.sqrt(dist2[rows, best])
    return s, lateral


def idm_rollout(speed: float, gap: float, lead_speed: float, target_speed: float, steps: int, dt: float,
                min_gap: float, headway: float, accel_max: float, decel_max: float,
                exponent: float) -> tuple[np.ndarray, np.ndarray]:
    """Travelled distance and speed (steps + 1,) of the IDM with a leader at constant speed
    (``gap`` = inf: free road). Plain floats: 80 scalar steps are faster without numpy."""
    distance = [0.0] * (steps + 1)
    speeds = [0.0] * (steps + 1)
    v, travelled, lead_gap = max(float(speed), 0.0), 0.0, float(gap)
    target = max(float(target_speed), 0.1)
    braking_scale = 2.0 * math.sqrt(accel_max * decel_max)
    has_leader = math.isfinite(lead_gap)
    speeds[0] = v
    for k in range(1, steps + 1):
        free = 1.0 - (v / target) ** exponent
        interaction = 0.0
        if has_leader:
            desired = min_gap + v * headway + v * (v - lead_speed) / braking_scale
            interaction = (max(desired, 0.0) / max(lead_gap, 0.01)) ** 2
        accel = min(max(accel_max * (free - interaction), -decel_max), accel_max)
        v_next = max(v + accel * dt, 0.0)
        step = 0.5 * (v + v_next) * dt
        travelled += step
        lead_gap += lead_speed * dt - step
        v = v_next
        distance[k], speeds[k] = travelled, v
    return np.array(distance), np.array(speeds)


class IDMPlanner:
    name = "idm"

    def __init__(self, target_speed: float | None = None, min_gap: float = 1.0, headway: float = 1.5,
                 accel_max: float = 1.0, decel_max: float = 3.0, exponent: float = 4.0,
                 horizon: int = PLAN_STEPS, lateral_margin: float = 0.3, lookahead: float = 120.0,
                 replan_distance: float = 4.0):
        self.target_speed = None if target_speed is None else float(target_speed)
        self.min_gap, self.headway = float(min_gap), float(headway)
        self.accel_max, self.decel_max, self.exponent = float(accel_max), float(decel_max), float(exponent)
        self.horizon, self.lateral_margin = int(horizon), float(lateral_margin)
        self.lookahead, self.replan_distance = float(lookahead), float(replan_distance)
        self._route: tuple[str, ...] = ()
        self._road_map = None
        self._path: np.ndarray | None = None
        self._s: np.ndarray | None = None
        self._route_lanes: frozenset[str] = frozenset()
        self._last_s: float | None = None

    def initialize(self, context: PlannerContext) -> None:
        self._road_map = context.road_map
        self._route = tuple(context.route_edges)
        self._route_lanes = context.road_map.route_lanes(self._route) if self._route else frozenset()
        self._path = None

    # --- path ---------------------------------------------------------------------------------
    def _build_path(self, observation: Observation) -> None:
        ego = observation.ego
        xy = np.array([ego.x, ego.y])
        path = np.zeros((0, 2))
        if self._route and self._road_map is not None:
            path = np.asarray(self._road_map.route_centerline(self._route, xy[None]), dtype=float)
        if len(path) < 2:
            heading = np.array([np.cos(ego.heading), np.sin(ego.heading)])
            path = xy[None] + np.array([[0.0], [1.0]]) * heading[None]
        # Extend straight past the route's end so the horizon never runs out of path.
        direction = path[-1] - path[-2]
        direction /= max(np.hypot(*direction), 1e-9)
        extension = path[-1][None] + np.arange(1, 101)[:, None] * 2.0 * direction[None]
        self._path = np.vstack([path, extension])
        self._s = _cumulative(self._path)
        self._last_s = None

    def _project_ego(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projection on the path near the last one (the ego moves < 5 m a tick)."""
        if self._last_s is None:
            return project_on_path(self._path, self._s, xy)
        lo = max(int(np.searchsorted(self._s, self._last_s - 20.0)) - 1, 0)
        hi = min(int(np.searchsorted(self._s, self._last_s + 40.0)) + 1, len(self._s))
        return project_on_path(self._path[lo:hi], self._s[lo:hi], xy)

    def _target_speed(self, observation: Observation) -> float:
        if self.target_speed is not None:
            return float(self.target_speed)
        ego = observation.ego
        projection = observation.road_map.project(np.array([[ego.x, ego.y]]), heading=np.array([ego.heading]))
        lane = str(projection.lane_id[0])
        return float(observation.road_map.speed_limit(lane)) if lane else DEFAULT_SPEED

    # --- leaders ------------------------------------------------------------------------------
    def _leader(self, observation: Observation, s_ego: float) -> tuple[float, float]:
        """(gap from the ego's front to the leader's rear, leader speed along the path)."""
        ego_half_length = 0.5 * observation.vehicle.length
        best_gap, best_speed = np.inf, 0.0
        window = (self._s >= s_ego - 10.0) & (self._s <= s_ego + self.lookahead)
        path, s_path = self._path[window], self._s[window]
        if len(path) < 2:
            return best_gap, best_speed
        agents = observation.agents
        if agents.num_agents:
            points = np.stack([agents.x[:, -1], agents.y[:, -1]], axis=1)
            s, lateral = project_on_path(path, s_path, points)
            corridor = 0.5 * observation.vehicle.width + 0.5 * agents.width + self.lateral_margin
            ahead = (s - 0.5 * agents.length > s_ego + ego_half_length - 0.5) & (np.abs(lateral) < corridor)
            ahead &= s < s_path[-1] - 1e-6  # projected on the window's end: beyond the lookahead
            if np.any(ahead):
                gaps = s - 0.5 * agents.length - (s_ego + ego_half_length)
                idx = np.nonzero(ahead)[0][np.argmin(gaps[ahead])]
                segment = np.clip(np.searchsorted(s_path, s[idx]) - 1, 0, len(path) - 2)
                path_heading = np.arctan2(*(path[segment + 1] - path[segment])[::-1])
                speed = agents.speed[idx, -1] * np.cos(wrap_angle(agents.heading[idx, -1] - path_heading))
                if agents.kind[idx] == AgentKind.STATIC:
                    speed = 0.0
                best_gap, best_speed = float(gaps[idx]), max(float(speed), 0.0)
        stop_gap = self._stop_line_gap(observation, path, s_path, s_ego + ego_half_length)
        if stop_gap < best_gap:
            best_gap, best_speed = stop_gap, 0.0
        return best_gap, best_speed

    def _stop_line_gap(self, observation: Observation, path, s_path, s_front: float) -> float:
        lights = observation.lights
        if lights.state.shape[0] == 0 or self._road_map is None:
            return np.inf
        red = np.isin(lights.state, ["r", "u"])
        yellow = lights.state == "y"
        on_route = np.array([f in self._route_lanes and t in self._route_lanes
                             for f, t in zip(lights.from_lane, lights.to_lane, strict=True)], dtype=bool)
        candidates = np.nonzero((red | yellow) & on_route)[0]
        if candidates.shape[0] == 0:
            return np.inf
        lanes = self._road_map.lanes
        ends = np.array([lanes[lights.from_lane[i]].shape[-1] for i in candidates], dtype=float)
        s, lateral = project_on_path(path, s_path, ends)
        gaps = s - s_front
        speed = observation.ego.speed
        stoppable = gaps > speed ** 2 / (2.0 * self.decel_max)
        relevant = (np.abs(lateral) < 1.0) & (gaps > -0.5) & (red[candidates] | stoppable)
        return float(np.min(gaps[relevant])) if np.any(relevant) else np.inf

    # --- plan ---------------------------------------------------------------------------------
    def plan(self, observation: Observation) -> Trajectory:
        ego = observation.ego
        xy = np.array([[ego.x, ego.y]])
        if self._path is None:
            self._build_path(observation)
        s_ego, lateral = self._project_ego(xy)
        if abs(lateral[0]) > self.replan_distance:
            self._build_path(observation)
            s_ego, lateral = self._project_ego(xy)
        s0 = float(s_ego[0])
        self._last_s = s0
        gap, lead_speed = self._leader(observation, s0)
        distance, speeds = idm_rollout(ego.speed, gap, lead_speed, self._target_speed(observation),
                                       self.horizon, DT, self.min_gap, self.headway, self.accel_max,
                                       self.decel_max, self.exponent)
        s = s0 + distance
        x = np.interp(s, self._s, self._path[:, 0])
        y = np.interp(s, self._s, self._path[:, 1])
        segment = np.clip(np.searchsorted(self._s, s, side="right") - 1, 0, len(self._path) - 2)
        delta = self._path[segment + 1] - self._path[segment]
        heading = np.arctan2(delta[:, 1], delta[:, 0])
        accel = np.append(np.diff(speeds) / DT, 0.0)
        return Trajectory(time=DT * np.arange(self.horizon + 1), x=x, y=y, heading=heading, speed=speeds,
                          acceleration=accel)
