"""Constant velocity: keep the current speed and heading (the floor every planner must beat)."""

from __future__ import annotations

import numpy as np

from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory


class ConstantVelocityPlanner:
    name = "constant_velocity"

    def __init__(self, horizon: int = PLAN_STEPS):
        self.horizon = int(horizon)

    def initialize(self, context: PlannerContext) -> None:
        pass

    def plan(self, observation: Observation) -> Trajectory:
        ego = observation.ego
        t = DT * np.arange(self.horizon + 1)
        n = t.shape[0]
        return Trajectory(time=t, x=ego.x + ego.speed * np.cos(ego.heading) * t,
                          y=ego.y + ego.speed * np.sin(ego.heading) * t, heading=np.full(n, ego.heading),
                          speed=np.full(n, ego.speed), acceleration=np.zeros(n), steering=np.zeros(n))
