"""PDM's observation (tuplan_garage ``observation/pdm_observation.py``, ``pdm_object_manager.py``):
the agents within 50 m, nearest first up to the caps, forecast at constant velocity along their
box heading every 0.2 s over 8 s (41 maps; time index i of 0.1 s reads map i // 2), boxes
translated rigidly; red lights on the route as static obstacles for the whole horizon; the
memory of tracks the ego already overlaps (ignored from then on)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from mbappe.planners.pdm.geometry import box_corners, rectangles_overlap
from mbappe.planners.pdm.path import resample
from mbappe.types import AgentKind, Observation

MAP_RADIUS = 50.0  # m
MAP_INTERVAL = 0.2  # s between forecast maps (observation_sample_res = 2 ticks)
MAP_COUNT = 41  # t = 0, 0.2 ... 8.0 s
CAPS = {AgentKind.VEHICLE: 50, AgentKind.PEDESTRIAN: 25, AgentKind.BICYCLE: 10, AgentKind.STATIC: 50}
STOPPED_SPEED = 5e-2  # m/s, nuPlan's is_track_stopped
# SUMO signal chars PDM reads as RED (it ignores yellow): red and red-yellow (still red).
RED_STATES = ("r", "u")
RED_LIGHT_PREFIX = "red_light_"


@dataclass(frozen=True)
class Forecast:
    ids: np.ndarray  # (N,) str tokens
    kind: np.ndarray  # (N,) AgentKind
    x: np.ndarray  # (N, M) box centres at the M map times
    y: np.ndarray  # (N, M)
    heading: np.ndarray  # (N,)
    speed: np.ndarray  # (N,) m/s (0 for static objects)
    half_length: np.ndarray  # (N,)
    half_width: np.ndarray  # (N,)
    corners: np.ndarray  # (N, M, 4, 2)

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])

    @property
    def radius(self) -> np.ndarray:
        return np.hypot(self.half_length, self.half_width)

    @property
    def stopped(self) -> np.ndarray:
        return (self.kind == AgentKind.STATIC) | (self.speed <= STOPPED_SPEED)

    @property
    def is_agent(self) -> np.ndarray:
        """Vehicles, pedestrians, bicycles (an at-fault collision scores 0; static objects 0.5)."""
        return self.kind != AgentKind.STATIC


@dataclass(frozen=True)
class RedLight:
    token: str  # red_light_<lane>
    lane: str  # the internal lane (nuPlan's lane connector) the light guards
    polygon: object  # shapely polygon of that lane
    points: np.ndarray  # (P, 2) its centreline every 0.5 m (the first point is on the stop line)
    half_width: float


def select_agents(observation: Observation, ignored: set[str]) -> np.ndarray:
    """Indices of the agents PDM keeps: observed now, within 50 m, not ignored, per-kind caps."""
    agents = observation.agents
    if agents.num_agents == 0:
        return np.zeros(0, dtype=int)
    ego = observation.ego
    distance = np.hypot(agents.x[:, -1] - ego.x, agents.y[:, -1] - ego.y)
    keep = agents.valid[:, -1] & (distance <= MAP_RADIUS)
    if ignored:
        keep &= ~np.isin(agents.ids.astype(str), list(ignored))
    chosen = []
    for kind, cap in CAPS.items():
        rows = np.flatnonzero(keep & (agents.kind == kind))
        chosen.append(rows[np.argsort(distance[rows], kind="stable")][:cap])
    return np.sort(np.concatenate(chosen)).astype(int)


def forecast(observation: Observation, ignored: set[str]) -> Forecast:
    agents = observation.agents
    rows = select_agents(observation, ignored)
    t = MAP_INTERVAL * np.arange(MAP_COUNT)
    kind = agents.kind[rows].astype(int)
    heading = agents.heading[rows, -1].astype(float)
    speed = np.where(kind == AgentKind.STATIC, 0.0, np.abs(agents.speed[rows, -1].astype(float)))
    x = agents.x[rows, -1, None] + (speed * np.cos(heading))[:, None] * t[None]
    y = agents.y[rows, -1, None] + (speed * np.sin(heading))[:, None] * t[None]
    half_length = 0.5 * agents.length[rows].astype(float)
    half_width = 0.5 * agents.width[rows].astype(float)
    corners = box_corners(x, y, heading[:, None], half_length[:, None], half_width[:, None])
    return Forecast(ids=agents.ids[rows].astype(str), kind=kind, x=x, y=y, heading=heading, speed=speed,
                    half_length=half_length, half_width=half_width, corners=corners)


def red_lights(observation: Observation, route_lanes: frozenset[str], ignored: set[str]) -> list[RedLight]:
    """Every RED link whose lane connector is on the route: the link's first internal lane (or,
    in a net without internal lanes, a 2 m stub past the stop line)."""
    lights = observation.lights
    out: dict[str, RedLight] = {}
    road_map = observation.road_map
    for from_lane, via, to_lane, state in zip(lights.from_lane, lights.via_lane, lights.to_lane, lights.state,
                                              strict=True):
        if state not in RED_STATES:
            continue
        via = str(via)
        if via:
            if via not in route_lanes or via not in road_map.lanes:
                continue
            lane, polygon = via, road_map.lane_polygon(via)
            line, half_width = road_map.lanes[via].shape, road_map.lanes[via].width / 2
        else:
            if str(from_lane) not in route_lanes or str(to_lane) not in route_lanes:
                continue
            shape = np.asarray(road_map.lanes[str(from_lane)].shape, dtype=float)
            d = shape[-1] - shape[-2]
            d = d / max(np.hypot(*d), 1e-9)
            stub = np.stack([shape[-1], shape[-1] + 2.0 * d])
            lane = str(from_lane) + ">" + str(to_lane)
            half_width = road_map.lanes[str(from_lane)].width / 2
            polygon = shapely.LineString(stub).buffer(half_width, cap_style="flat")
            line = stub
        token = RED_LIGHT_PREFIX + lane
        if token not in ignored and token not in out:
            out[token] = RedLight(token, lane, polygon, resample(line), float(half_width))
    return list(out.values())


def update_collided(observation: Observation, ego_corners: np.ndarray, ignored: set[str],
                    lights: list[RedLight]) -> None:
    """Tracks whose box intersects the ego's now join ``ignored`` (for good); a red light joins
    it once the ego box lies wholly within its connector."""
    agents = observation.agents
    if agents.num_agents:
        rows = np.flatnonzero(agents.valid[:, -1])
        if rows.size:
            corners = box_corners(agents.x[rows, -1], agents.y[rows, -1], agents.heading[rows, -1],
                                  0.5 * agents.length[rows], 0.5 * agents.width[rows])
            ego = observation.ego
            near = np.hypot(agents.x[rows, -1] - ego.x, agents.y[rows, -1] - ego.y) < 15.0
            if np.any(near):
                rows, corners = rows[near], corners[near]
                hit = rectangles_overlap(np.broadcast_to(ego_corners, corners.shape), corners)
                ignored.update(agents.ids[rows[hit]].astype(str).tolist())
    if lights:
        ego_polygon = shapely.Polygon(ego_corners)
        for light in lights:
            if light.polygon.contains(ego_polygon):
                ignored.add(light.token)
