"""Lane following: vehicles keep their speed along their most likely lane path.

The path starts on the car lane nearest to the agent whose direction matches its heading and
continues through the successors, preferring the straightest one. The lateral offset to the
centreline fades out (time constant LATERAL_DECAY_S). Pedestrians, bicycles and vehicles that
match no lane move at constant velocity; static objects stay."""

from __future__ import annotations

import numpy as np

from mbappe.predictors.base import Prediction
from mbappe.predictors.lanes import lane_geometry
from mbappe.types import DT, PLAN_STEPS, AgentKind, Observation, PlannerContext

LATERAL_DECAY_S = 2.0


def lane_following_futures(road_map, x: np.ndarray, y: np.ndarray, heading: np.ndarray,
                           speed: np.ndarray, kind: np.ndarray, num_steps: int = PLAN_STEPS,
                           max_distance: float = 3.5, max_heading: float = np.radians(60.0)):
    """(x, y, heading, speed), each (N, T), of N current states (vectorised over agents)."""
    t = DT * np.arange(1, num_steps + 1)
    speed = np.where(kind == AgentKind.STATIC, 0.0, speed)
    fx = x[:, None] + (speed * np.cos(heading))[:, None] * t[None, :]
    fy = y[:, None] + (speed * np.sin(heading))[:, None] * t[None, :]
    fh = np.repeat(heading[:, None], num_steps, axis=1)
    fv = np.repeat(speed[:, None], num_steps, axis=1)
    if road_map is None or len(x) == 0:
        return fx, fy, fh, fv
    geometry = lane_geometry(road_map)
    candidates = np.nonzero(kind == AgentKind.VEHICLE)[0]
    lane, s0, lateral = geometry.match(np.stack([x[candidates], y[candidates]], axis=1),
                                       heading[candidates], max_distance, max_heading)
    on_lane = lane >= 0
    rows, lane, s0, lateral = candidates[on_lane], lane[on_lane], s0[on_lane], lateral[on_lane]
    if len(rows):
        cx, cy, ch = geometry.follow(lane, s0, speed[rows, None] * t[None, :])
        offset = lateral[:, None] * np.exp(-t / LATERAL_DECAY_S)[None, :]
        fx[rows] = cx - offset * np.sin(ch)
        fy[rows] = cy + offset * np.cos(ch)
        fh[rows] = ch
    return fx, fy, fh, fv


class LaneFollowingPredictor:
    name = "lane_following"

    def __init__(self, max_distance: float = 3.5, max_heading_deg: float = 60.0) -> None:
        self.max_distance = float(max_distance)
        self.max_heading = np.radians(float(max_heading_deg))

    def initialize(self, context: PlannerContext) -> None:
        if context.road_map is not None:
            lane_geometry(context.road_map)  # build the lane cache before the first tick

    def predict(self, observation: Observation, num_steps: int = PLAN_STEPS) -> Prediction:
        a = observation.agents
        x, y, h, v = lane_following_futures(observation.road_map, a.x[:, -1], a.y[:, -1], a.heading[:, -1],
                                            a.speed[:, -1], a.kind, num_steps, self.max_distance,
                                            self.max_heading)
        return Prediction(x=x, y=y, heading=h, speed=v)
