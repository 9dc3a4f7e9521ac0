"""Oracle: the logged future of every agent (exact in non-reactive mode), the upper bound.

Agents without a logged future (spawned by SUMO in reactive mode, or past the end of the logged
window) continue at constant velocity from their last known state."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mbappe.predictors.base import Prediction
from mbappe.types import DT, PLAN_STEPS, AgentKind, Observation, PlannerContext


class OraclePredictor:
    name = "oracle"

    def __init__(self) -> None:
        self._index: pd.Index = pd.Index([], dtype=object)
        self._first_tick = 0
        self._tracks = np.zeros((0, 0, 4))  # (K, S, 4) x, y, heading, speed per logged id and tick
        self._valid = np.zeros((0, 0), dtype=bool)  # (K, S)
        self._expert: np.ndarray | None = None  # (S_e, 4) logged ego, row = tick

    def initialize(self, context: PlannerContext) -> None:
        logged = context.logged_agents
        if logged is None or len(logged) == 0:
            self._index = pd.Index([], dtype=object)
            self._tracks = np.zeros((0, 0, 4))
            self._valid = np.zeros((0, 0), dtype=bool)
        else:
            ids = logged["id"].astype(str).to_numpy()
            ticks = logged["tick"].to_numpy(dtype=np.int64)
            self._index = pd.Index(pd.unique(ids))
            self._first_tick = int(ticks.min())
            rows = self._index.get_indexer(ids)
            cols = ticks - self._first_tick
            num_ticks = int(ticks.max()) - self._first_tick + 1
            self._tracks = np.zeros((len(self._index), num_ticks, 4))
            self._valid = np.zeros((len(self._index), num_ticks), dtype=bool)
            for j, column in enumerate(("x", "y", "heading", "speed")):
                self._tracks[rows, cols, j] = logged[column].to_numpy(dtype=float)
            self._valid[rows, cols] = True
        expert = context.expert
        self._expert = None
        if expert is not None and len(expert) > 0:
            self._expert = np.stack([expert.x, expert.y, expert.heading, expert.speed], axis=1).astype(float)

    def predict(self, observation: Observation, num_steps: int = PLAN_STEPS) -> Prediction:
        agents = observation.agents
        n = agents.num_agents
        # Constant velocity from the current state is the fallback for every step not logged.
        state = np.stack([agents.x[:, -1], agents.y[:, -1], agents.heading[:, -1],
                          np.where(agents.kind == AgentKind.STATIC, 0.0, agents.speed[:, -1])], axis=1)
        future = np.zeros((n, num_steps, 4))
        valid = np.zeros((n, num_steps), dtype=bool)
        if n and len(self._index):
            rows = self._index.get_indexer(agents.ids.astype(str))
            cols = observation.tick + np.arange(1, num_steps + 1) - self._first_tick  # (T,)
            inside = (cols >= 0) & (cols < self._valid.shape[1])
            known = rows >= 0
            r, c = np.nonzero(known[:, None] & inside[None, :])
            future[r, c] = self._tracks[rows[r], cols[c]]
            valid[r, c] = self._valid[rows[r], cols[c]]
        future = _fill_constant_velocity(future, valid, state)
        ego = None
        if self._expert is not None:
            ego_valid = np.zeros((1, num_steps), dtype=bool)
            ego_future = np.zeros((1, num_steps, 4))
            ticks = observation.tick + np.arange(1, num_steps + 1)
            inside = ticks < len(self._expert)
            ego_future[0, inside] = self._expert[ticks[inside]]
            ego_valid[0, inside] = True
            e = observation.ego
            ego = _fill_constant_velocity(ego_future, ego_valid,
                                          np.array([[e.x, e.y, e.heading, e.speed]]))[0]
        return Prediction(x=future[..., 0], y=future[..., 1], heading=future[..., 2],
                          speed=future[..., 3], ego=ego)


def _fill_constant_velocity(future: np.ndarray, valid: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Replace every invalid step by constant velocity from the last valid step before it (or
    from ``current``, the (N, 4) state at step 0). Vectorised over agents and steps."""
    n, t, _ = future.shape
    if n == 0 or valid.all():
        return future
    steps = np.arange(1, t + 1)
    # Index (1-based, 0 = the current state) of the last valid step at or before each step.
    last = np.maximum.accumulate(np.where(valid, steps[None, :], 0), axis=1)  # (N, T)
    anchors = np.concatenate([current[:, None, :], future], axis=1)  # (N, T+1, 4)
    anchor = np.take_along_axis(anchors, last[..., None], axis=1)  # (N, T, 4)
    elapsed = (steps[None, :] - last) * DT  # (N, T)
    filled = anchor.copy()
    filled[..., 0] += anchor[..., 3] * np.cos(anchor[..., 2]) * elapsed
    filled[..., 1] += anchor[..., 3] * np.sin(anchor[..., 2]) * elapsed
    return np.where(valid[..., None], future, filled)
