"""What the closed loop stores for the viewer: plans every tick, the planner's forecasts, and
MBAPPE's visited tree with MBAPPE_RECORD_TREE=1 (runner/loop/plan_record.py)."""

from __future__ import annotations

import numpy as np

from mbappe.history import SimulationHistory
from runner.loop.closed_loop import RunConfig, run_scenario
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171


def test_plans_forecasts_and_tree_are_stored(straight_net, tmp_path, monkeypatch):
    from mbappe.planners.mbappe_planner import MbappePlanner

    scenario = write_scenario(tmp_path / "cache", straight_net,
                              [track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 8.0)),
                               track_from_speeds("lead", (50.0, -1.6), 0.0, np.full(STEPS, 8.0))],
                              "ego", ["E0"])
    monkeypatch.setenv("MBAPPE_RECORD_TREE", "1")
    history = run_scenario(scenario, MbappePlanner(predictor="constant_velocity"),
                           RunConfig(max_ticks=4, controller="perfect"))
    history.save(tmp_path / "h")
    loaded = SimulationHistory.load(tmp_path / "h")
    assert sorted(loaded.plans["tick"].unique()) == [0, 1, 2, 3]
    assert loaded.plans.groupby("tick").size().min() == 17  # 0, 0.5, ..., 8 s
    first = loaded.plans[loaded.plans["tick"] == 0]
    assert abs(first["x"].iloc[0] - loaded.ego["x"].iloc[0]) < 1e-3  # the plan starts at the ego
    assert set(loaded.predictions["id"]) == {"lead"}
    lead_1s = loaded.predictions[(loaded.predictions["tick"] == 0) & np.isclose(loaded.predictions["t"], 1.0)]
    lead_now = loaded.agents[(loaded.agents["tick"] == 0) & (loaded.agents["id"] == "lead")]
    assert abs(float(lead_1s["x"].iloc[0]) - (float(lead_now["x"].iloc[0]) + 8.0)) < 0.5  # CV, 1 s ahead
    tree = loaded.tree
    assert sorted(tree["tick"].unique()) == [0, 1, 2, 3]
    roots = tree[tree["parent"] < 0]
    assert len(roots) == 4 and (roots["node"] == 0).all()
    # visited nodes hang on visited nodes
    assert set(tree["parent"][tree["parent"] >= 0]) <= set(tree["node"])


def test_no_tree_without_the_variable(straight_net, tmp_path, monkeypatch):
    monkeypatch.delenv("MBAPPE_RECORD_TREE", raising=False)
    scenario = write_scenario(tmp_path / "cache", straight_net,
                              [track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 8.0))],
                              "ego", ["E0"])
    history = run_scenario(scenario, "idm", RunConfig(max_ticks=3))
    assert len(history.tree) == 0 and len(history.predictions) == 0
    assert sorted(history.plans["tick"].unique()) == [0, 1, 2]


def test_the_viewer_draws_a_stored_tree(straight_net, tmp_path, monkeypatch):
    import json
    import re

    import pandas as pd

    from mbappe.planners.mbappe_planner import MbappePlanner
    from reports.viewer import build_site
    from reports.viewer.browser import chromium_binary, selftest

    scenario = write_scenario(tmp_path / "cache", straight_net,
                              [track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 8.0))],
                              "ego", ["E0"])
    monkeypatch.setenv("MBAPPE_RECORD_TREE", "1")
    history = run_scenario(scenario, MbappePlanner(predictor="constant_velocity"),
                           RunConfig(max_ticks=3, controller="perfect"))
    run = tmp_path / "run"
    history.save(run / "histories" / scenario.scenario_id)
    pd.DataFrame([{"scenario_id": scenario.scenario_id, "scenario_type": "t", "map": "m", "planner": "mbappe",
                   "status": "ok", "error": "", "score": 1.0}]).to_parquet(run / "results.parquet")
    build_site([str(run)], tmp_path / "site")
    page = tmp_path / "site" / "scenarios" / f"{scenario.scenario_id}.html"
    data = json.loads(re.search(r"window\.SCENARIO = (.*);</script>", page.read_text()).group(1))
    tree = data["runs"][0]["tree"]
    assert sorted(tree) == ["0", "1", "2"] and len(tree["0"][0]) > 1  # root + visited branches
    if chromium_binary() is not None:
        check = selftest(page, hash_="selftest&t=1")
        assert check["ok"], check
