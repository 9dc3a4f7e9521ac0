"""Learned-only planner (the paper's "Urban Driver" row): the ego future of the learned predictor
(``mbappe.predictors.learned``) is the plan, with no search and no rule on top. MBAPPE is claimed
to be an improvement operator over exactly this.

The trajectory is the current ego pose followed by the model's 80 ego poses (0.1 .. 8 s); speeds
are the model's (displacement / 0.1 s), accelerations their differences. Options: ``checkpoint``
(default: the shipped one, ``mbappe/predictors/checkpoints/learned.pt``), ``threads`` (torch
threads, default 1)."""

from __future__ import annotations

import numpy as np

from mbappe.errors import MbappeError
from mbappe.predictors.base import make_predictor
from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory, wrap_angle


class LearnedOnlyPlanner:
    name = "learned"

    def __init__(self, checkpoint: str | None = None, threads: int = 1):
        if checkpoint is not None and not isinstance(checkpoint, str):
            raise ValueError(f"checkpoint must be a path, got {checkpoint!r}")
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        self.checkpoint, self.threads = checkpoint, threads
        self.predictor = None

    def _make_predictor(self):
        options = {"threads": self.threads}
        if self.checkpoint:
            options["checkpoint"] = self.checkpoint
        return make_predictor("learned", **options)

    def preflight(self) -> None:
        """Load the checkpoint now (the runner calls this in the parent before any worker)."""
        if self.predictor is None:
            self.predictor = self._make_predictor()

    def record(self) -> dict[str, str]:
        """The checkpoint the planner uses (``mbappe.planning.planner_record``)."""
        return {"predictor": "learned",
                "predictor_checkpoint_sha256": getattr(self.predictor, "checkpoint_sha256", "")}

    def initialize(self, context: PlannerContext) -> None:
        if self.predictor is None:
            self.predictor = self._make_predictor()
        self.predictor.initialize(context)

    def plan(self, observation: Observation) -> Trajectory:
        if self.predictor is None:
            raise MbappeError("learned planner: plan() before initialize()")
        prediction = self.predictor.predict(observation, PLAN_STEPS)
        future = np.asarray(prediction.ego, dtype=float)[:PLAN_STEPS]  # (T, 4) x, y, heading, speed
        ego = observation.ego
        x = np.concatenate([[ego.x], future[:, 0]])
        y = np.concatenate([[ego.y], future[:, 1]])
        heading = wrap_angle(np.concatenate([[ego.heading], future[:, 2]]))
        speed = np.concatenate([[ego.speed], np.maximum(future[:, 3], 0.0)])
        accel = np.append(np.diff(speed) / DT, 0.0)
        return Trajectory(time=DT * np.arange(len(x)), x=x, y=y, heading=np.asarray(heading, dtype=float),
                          speed=speed, acceleration=accel)
