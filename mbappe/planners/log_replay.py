"""Log replay: the ego follows its logged (expert) trajectory (the upper reference)."""

from __future__ import annotations

import numpy as np

from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory, wrap_angle


class LogReplayPlanner:
    """Returns the expert's poses from the current tick on, ``horizon`` steps of 0.1 s: the logged
    pose every ``sample_s`` and the straight line between (nuPlan's protocol). Past the end of the
    log the last pose is extended at its speed along its heading."""

    name = "log_replay"

    def __init__(self, horizon: int = PLAN_STEPS, sample_s: float = 0.5):
        self.horizon = int(horizon)
        # nuPlan's expert (LogFuturePlanner, num_poses 16 over 8 s) returns poses 0.5 s apart,
        # which its tracker interpolates; so does this one by default (0.1: every logged pose,
        # which the LQR tracks worse: SUMO's 0.1 s steps in lane changes and bends)
        self.every = int(round(float(sample_s) / DT))
        if self.every < 1 or abs(self.every * DT - float(sample_s)) > 1e-9 or self.horizon % self.every:
            raise ValueError(f"sample_s must be a multiple of {DT} s dividing the {self.horizon * DT:g} s "
                             f"horizon, got {sample_s!r}")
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
        if self.every > 1:  # the samples every sample_s, linearly interpolated back to 0.1 s
            kept = steps[:: self.every]
            heading = np.unwrap(heading)
            x, y, heading, speed = (np.interp(steps, kept, v[kept]) for v in (x, y, heading, speed))
            accel = None if accel is None else np.interp(steps, kept, accel[kept])
            steering = None if steering is None else np.interp(steps, kept, steering[kept])
        return Trajectory(time=DT * steps, x=x, y=y, heading=wrap_angle(heading), speed=speed,
                          acceleration=accel, steering=steering)
