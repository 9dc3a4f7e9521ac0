"""Log replay: the ego follows its logged (expert) trajectory (the upper reference)."""

from __future__ import annotations

import numpy as np

from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory, wrap_angle


class LogReplayPlanner:
    """Returns the expert's poses from the current tick on, ``horizon`` steps of 0.1 s. Past the
    end of the log the last pose is extended at its speed along its heading."""

    name = "log_replay"

    def __init__(self, horizon: int = PLAN_STEPS):
        self.horizon = int(horizon)
        self._expert: Trajectory | None = None

    def initialize(self, context: PlannerContext) -> None:
        self._expert = context.expert

    def plan(self, observation: Observation) -> Trajectory:
        expert = self._expert
        if expert is None:
            raise RuntimeError("LogReplayPlanner.plan called before initialize")
        steps = np.arange(self.horizon + 1)
        index = observation.tick + steps
        last = len(expert) - 1
        inside = np.minimum(index, last)
        beyond = np.maximum(index - last, 0) * DT  # s past the end of the log
        heading = np.asarray(expert.heading)[inside]
        speed = np.asarray(expert.speed)[inside]
        x = np.asarray(expert.x)[inside] + beyond * speed * np.cos(heading)
        y = np.asarray(expert.y)[inside] + beyond * speed * np.sin(heading)
        accel = None if expert.acceleration is None else np.where(beyond > 0, 0.0,
                                                                  np.asarray(expert.acceleration)[inside])
        steering = None if expert.steering is None else np.asarray(expert.steering)[inside]
        return Trajectory(time=DT * steps, x=x, y=y, heading=wrap_angle(heading), speed=speed,
                          acceleration=accel, steering=steering)
