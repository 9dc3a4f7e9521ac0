"""Lane following: vehicles keep their speed along their most likely lane path.

The path starts on the car lane nearest to the agent whose direction matches its heading and
continues through the successors, preferring the straightest one. The lateral offset to the
centreline fades out (time constant LATERAL_DECAY_S). Pedestrians, bicycles and vehicles that
match no lane move at constant velocity; static objects stay."""

from __future__ import annotations

import numpy as np

from mbappe.predictors.base import Prediction
from mbappe.predictors.constant_velocity import ConstantVelocityPredictor
from mbappe.predictors.lanes import lane_geometry
from mbappe.types import DT, PLAN_STEPS, AgentKind, Observation, PlannerContext

LATERAL_DECAY_S = 2.0


class LaneFollowingPredictor:
    name = "lane_following"

    def __init__(self, max_distance: float = 3.5, max_heading_deg: float = 60.0) -> None:
        self.max_distance = float(max_distance)
        self.max_heading = np.radians(float(max_heading_deg))
        self._constant_velocity = ConstantVelocityPredictor()

    def initialize(self, context: PlannerContext) -> None:
        if context.road_map is not None:
            lane_geometry(context.road_map)  # build the lane cache before the first tick

    def predict(self, observation: Observation, num_steps: int = PLAN_STEPS) -> Prediction:
        base = self._constant_velocity.predict(observation, num_steps)
        agents = observation.agents
        if agents.num_agents == 0 or observation.road_map is None:
            return base
        geometry = lane_geometry(observation.road_map)
        candidates = np.nonzero(agents.kind == AgentKind.VEHICLE)[0]
        xy = np.stack([agents.x[candidates, -1], agents.y[candidates, -1]], axis=1)
        lane, s0, lateral = geometry.match(xy, agents.heading[candidates, -1], self.max_distance,
                                           self.max_heading)
        on_lane = lane >= 0
        rows, lane, s0, lateral = candidates[on_lane], lane[on_lane], s0[on_lane], lateral[on_lane]
        if len(rows) == 0:
            return base
        t = DT * np.arange(1, num_steps + 1)
        speed = agents.speed[rows, -1]
        cx, cy, heading = geometry.follow(lane, s0, speed[:, None] * t[None, :])
        offset = lateral[:, None] * np.exp(-t / LATERAL_DECAY_S)[None, :]
        x, y, h = base.x.copy(), base.y.copy(), base.heading.copy()
        x[rows] = cx - offset * np.sin(heading)
        y[rows] = cy + offset * np.cos(heading)
        h[rows] = heading
        return Prediction(x=x, y=y, heading=h, speed=base.speed)
