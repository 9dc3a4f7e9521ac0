"""Constant velocity: every agent keeps its current speed and heading."""

from __future__ import annotations

import numpy as np

from mbappe.predictors.base import Prediction
from mbappe.types import DT, PLAN_STEPS, AgentKind, Observation, PlannerContext


class ConstantVelocityPredictor:
    name = "constant_velocity"

    def initialize(self, context: PlannerContext) -> None:
        pass

    def predict(self, observation: Observation, num_steps: int = PLAN_STEPS) -> Prediction:
        agents = observation.agents
        t = DT * np.arange(1, num_steps + 1)  # (T,)
        heading = agents.heading[:, -1]  # (N,)
        speed = np.where(agents.kind == AgentKind.STATIC, 0.0, agents.speed[:, -1])
        x = agents.x[:, -1, None] + (speed * np.cos(heading))[:, None] * t[None, :]
        y = agents.y[:, -1, None] + (speed * np.sin(heading))[:, None] * t[None, :]
        n = agents.num_agents
        return Prediction(x=x, y=y, heading=np.repeat(heading[:, None], num_steps, axis=1),
                          speed=np.repeat(speed[:, None], num_steps, axis=1).reshape(n, num_steps))
