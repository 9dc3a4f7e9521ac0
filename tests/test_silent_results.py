"""Issue 25: results that were silently wrong, mixed or lost now come out right, or the command
refuses with one line (``mbappe: error: <file or option>: <problem>``, exit 2, nothing written)."""

from __future__ import annotations

import numpy as np
from test_metrics_support import EGO_LENGTH, EGO_WIDTH, ego_table

from mbappe.map import RoadMap

# -- 1. a run cut by --max-ticks is compared with the expert's first ticks ------------------------


def test_progress_compares_the_ego_with_the_expert_over_the_same_ticks(straight_net):
    from reports.metrics import evaluate_arrays

    expert = ego_table(10.0 + 1.0 * np.arange(151), -1.6, speed=10.0)  # the whole 15 s window
    ego = expert.iloc[:51].copy()  # the expert's own drive, stopped by --max-ticks 50
    row = evaluate_arrays(ego, expert, None, RoadMap.load(straight_net), ("E0",), EGO_LENGTH, EGO_WIDTH)
    assert row["ego_progress_along_expert_route"] == 1.0  # was 0.33: 50 ticks against 150
    assert row["ego_progress_m"] == row["expert_progress_m"]
    assert row["expert_ticks_compared"] == 51.0 and row["score"] == 1.0
    assert row["expert_path_distance_max_m"] == 0.0
