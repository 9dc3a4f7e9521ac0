"""What the planner said at each tick, for the run viewer (``mbappe view``): small tables added
to the ``SimulationHistory`` (``plans``, ``predictions``, ``tree``; see ``mbappe/history.py``).

- plans: the planned trajectory of every tick, sampled every 0.5 s (17 poses over 8 s);
- predictions: when the planner exposes ``last_prediction`` (``mbappe.predictors.Prediction``,
  rows following ``observation.agents``), the forecast of the agents within 60 m of the ego at
  1, 2 and 3 s;
- tree: only with ``mbappe run --record-tree`` (``RunConfig.record_tree``) or ``MBAPPE_RECORD_TREE=1``
  in the environment (trees are large), the visited nodes of ``last_tree`` (MBAPPE): node, parent,
  visits, the node's end pose (box centre x, y), its value Q (``q``) and its segment's middle pose
  (``mx``, ``my``: the viewer draws each branch through it).

Everything is float32 and sampled so that a 15 s scenario adds tens of kB, not MB. The recorder
never raises: a planner without these attributes simply records the plan only.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from mbappe.history import PLAN_COLUMNS, PREDICTION_COLUMNS, TREE_COLUMNS

PLAN_EVERY_S = 0.5
PREDICTION_TIMES_S = (1.0, 2.0, 3.0)
PREDICTION_RADIUS_M = 60.0
TREE_ENV = "MBAPPE_RECORD_TREE"


class PlanRecorder:
    def __init__(self, record_tree: bool | None = None):
        # the environment variable still turns it on (runs made before --record-tree existed)
        self.record_tree = bool(record_tree) or os.environ.get(TREE_ENV, "") not in ("", "0")
        # per table, a list of column tuples (numpy arrays); DataFrames are built once, in attach
        self._plans: list[tuple] = []
        self._predictions: list[tuple] = []
        self._tree: list[tuple] = []

    def record(self, tick: int, trajectory, planner, observation) -> None:
        try:
            self._plan(tick, trajectory)
            self._prediction(tick, planner, observation)
            if self.record_tree:
                self._tree_rows(tick, planner)
        except Exception:  # noqa: BLE001 - viewer data must never fail a run
            pass

    def _plan(self, tick: int, trajectory) -> None:
        time = np.asarray(trajectory.time, dtype=float)
        wanted = np.arange(0.0, float(time[-1]) + 1e-6, PLAN_EVERY_S)
        index = np.unique(np.clip(np.searchsorted(time, wanted - 1e-6), 0, len(time) - 1))
        self._plans.append((np.full(len(index), tick, dtype=np.int32), time[index].astype(np.float32),
                            np.asarray(trajectory.x)[index].astype(np.float32),
                            np.asarray(trajectory.y)[index].astype(np.float32)))

    def _prediction(self, tick: int, planner, observation) -> None:
        prediction = getattr(planner, "last_prediction", None)
        agents = observation.agents
        if prediction is None or agents.num_agents == 0 or prediction.x.shape[0] != agents.num_agents:
            return
        ego = observation.ego
        near = np.hypot(agents.x[:, -1] - ego.x, agents.y[:, -1] - ego.y) <= PREDICTION_RADIUS_M
        steps = [round(t / 0.1) - 1 for t in PREDICTION_TIMES_S if round(t / 0.1) <= prediction.num_steps]
        rows = np.flatnonzero(near)
        if not len(rows) or not steps:
            return
        r, s = np.repeat(rows, len(steps)), np.tile(steps, len(rows))
        self._predictions.append((np.full(len(r), tick, dtype=np.int32), agents.ids[r].astype(str),
                                  ((np.asarray(s) + 1) * 0.1).astype(np.float32),
                                  prediction.x[r, s].astype(np.float32),
                                  prediction.y[r, s].astype(np.float32)))

    def _tree_rows(self, tick: int, planner) -> None:
        tree = getattr(planner, "last_tree", None)
        if tree is None or tree.num_nodes < 2:
            return
        nodes = np.flatnonzero(tree.visits > 0)
        nodes = nodes[nodes > 0]
        end = tree.poses[nodes, -1, :2]
        middle = tree.poses[nodes, tree.poses.shape[1] // 2, :2]
        root = tree.root_center
        self._tree.append((np.full(len(nodes) + 1, tick, dtype=np.int32),
                           np.concatenate([[0], nodes]).astype(np.int32),
                           np.concatenate([[-1], tree.parent[nodes]]).astype(np.int32),
                           np.concatenate([[tree.visits[0]], tree.visits[nodes]]).astype(np.int32),
                           np.concatenate([[root[0]], end[:, 0]]).astype(np.float32),
                           np.concatenate([[root[1]], end[:, 1]]).astype(np.float32),
                           np.concatenate([[tree.q[0]], tree.q[nodes]]).astype(np.float32),
                           np.concatenate([[root[0]], middle[:, 0]]).astype(np.float32),
                           np.concatenate([[root[1]], middle[:, 1]]).astype(np.float32)))

    def attach(self, history):
        """Put the recorded tables on ``history`` (returned for chaining)."""
        for name, parts, columns in (("plans", self._plans, PLAN_COLUMNS),
                                     ("predictions", self._predictions, PREDICTION_COLUMNS),
                                     ("tree", self._tree, TREE_COLUMNS)):
            if parts:
                setattr(history, name, pd.DataFrame({column: np.concatenate([p[k] for p in parts])
                                                     for k, column in enumerate(columns)}))
        return history
