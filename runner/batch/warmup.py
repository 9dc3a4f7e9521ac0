"""Imported once by the batch's forkserver (``runner.batch.worker.PRELOAD``), so that every scenario's
worker is forked warm: torch imported (3.4 s per process otherwise, for the learned predictor)
and the compiled MCTS search and PDM-Closed's loops loaded (1 to 2 s per process otherwise).
Measured in docs/runner.md.

Only imports and a numba call happen here, no torch op: a torch thread pool started before the
fork could hang the children.
"""

from __future__ import annotations

import torch  # noqa: F401  (imported for its side effect: the workers inherit it)

from mbappe.mcts.warmup import warm_up
from mbappe.planners import mbappe_planner  # noqa: F401
from mbappe.planners.pdm import proposals
from mbappe.predictors import learned  # noqa: F401

warm_up()  # the search and the tracked check's LQR rollout (PDM-Closed's simulation too)
proposals.warm_up()  # PDM-Closed's IDM proposals
