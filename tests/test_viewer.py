"""mbappe view: the pages' data (size, one row per scenario) and, in headless Chromium, that the
index lists every scenario and the replay draws every frame (skipped without a chromium)."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from reports.viewer import build_site
from reports.viewer.browser import chromium_binary, screenshot, selftest
from runner.loop.closed_loop import RunConfig, run_scenario
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171
PLANNERS = ("log_replay", "constant_velocity")


@pytest.fixture(scope="module")
def runs(junction_net, straight_net, tmp_path_factory):
    """Two run folders (log replay, constant velocity) of two hand-made 15 s scenarios: a pass
    through the lit junction C beside a crossing car, and a follow on the straight road."""
    from mbappe.map.roadmap import RoadMap
    from reports.metrics import evaluate

    root = tmp_path_factory.mktemp("viewer")
    road_map = RoadMap.load(junction_net)
    lane_y = float(road_map.lanes["west_in_1"].shape[-1][1])
    links = road_map.tls_links("C")
    states = ["r" * 10 + ("G" if step < 60 else "r") + "r" * (len(links) - 11) for step in range(STEPS)]
    speeds = np.concatenate([np.full(60, 8.0), np.linspace(8.0, 2.0, STEPS - 60)])
    junction = write_scenario(root / "cache_j", junction_net,
                              [track_from_speeds("ego", (-90.0, lane_y), 0.0, speeds),
                               track_from_speeds("lead", (-60.0, lane_y), 0.0, speeds)],
                              "ego", ["west_in", "east_out"], lights={"C": states},
                              scenario_type="junction_pass", map_id="junction", log_id="j")
    follow = write_scenario(root / "cache_s", straight_net,
                            [track_from_speeds("ego", (20.0, -1.6), 0.0, np.linspace(8.0, 12.0, STEPS)),
                             track_from_speeds("lead", (60.0, -1.6), 0.0, np.full(STEPS, 10.0))],
                            "ego", ["E0"], scenario_type="following", map_id="straight", log_id="s")
    dirs = []
    for planner in PLANNERS:
        out = root / planner
        rows = []
        for scenario in (junction, follow):
            history = run_scenario(scenario, planner, RunConfig(controller="perfect"))
            history.save(out / "histories" / scenario.scenario_id)
            rows.append({"scenario_id": scenario.scenario_id, "scenario_type": scenario.scenario_type,
                         "map": scenario.map_id, "planner": planner, "planner_options": "{}",
                         "agents": "non-reactive", "controller": "perfect", "status": "ok", "error": "",
                         "ticks": len(history.ego) - 1, **evaluate(history)})
        pd.DataFrame(rows).to_parquet(out / "results.parquet")
        (out / "run.json").write_text(json.dumps({"config": {"planner": planner}}))
        dirs.append(str(out))
    return dirs, [junction.scenario_id, follow.scenario_id]


@pytest.fixture(scope="module")
def site(runs, tmp_path_factory):
    dirs, ids = runs
    out = tmp_path_factory.mktemp("site")
    result = build_site(dirs, out, jobs=1)
    return out, result, ids


def _page_data(path: Path) -> dict:
    text = path.read_text()
    match = re.search(r"window\.SCENARIO = (.*);</script>", text)
    return json.loads(match.group(1).replace("<\\/", "</"))


def test_site_pages_are_small_and_complete(site):
    out, result, ids = site
    assert result["pages"] == len(ids)
    text = (out / "index.html").read_text()
    index = json.loads(re.search(r"window\.INDEX = (.*);</script>", text).group(1))
    assert sorted(r["id"] for r in index["rows"]) == sorted(ids)  # one row per scenario
    assert len(index["configs"]) == 2
    for row in index["rows"]:
        page = out / row["href"]
        assert page.stat().st_size < 1_000_000  # a 15 s scenario, 2 planners: well under 1 MB
        data = _page_data(page)
        assert data["frames"] == 151
        assert [len(r["ego"]["x"]) for r in data["runs"]] == [151, 151]
        assert all(r["plans"] and len(r["plans"]) == 150 for r in data["runs"])  # a plan per planned tick
        assert data["geo"]["lanes"]
        assert len(data["shared"]) <= 2  # the same non-reactive agents and lights are stored once


needs_chromium = pytest.mark.skipif(
    chromium_binary() is None,
    reason="no chromium on PATH (apt-get install -y chromium; .ci/run installs it): browser check skipped")


@needs_chromium
def test_viewer_draws_in_chromium(site, tmp_path):
    out, _, ids = site
    index = selftest(out / "index.html")
    assert index["ok"], index
    assert index["rows"] == len(ids) == index["scenarios"]
    assert index["sorted"]  # a click on a score header sorts the rows by it
    assert index["filtered_da"] == 0  # no run of the fixtures fails DA
    for scenario_id in ids:
        page = out / "scenarios" / f"{scenario_id}.html"
        check = selftest(page)
        assert check["ok"], check
        assert check["errors"] == []
        assert check["frames"] == check["drawn"] == 151
        assert check["ticks"] == [151, 151]  # frame count = ticks of each run's history
        assert check["panels"] == 2  # the two planners side by side
        assert min(check["nonblank"]) > 0.02, check  # the canvases are not blank
    shots = Path(os.environ.get("MBAPPE_VIEWER_SCREENSHOTS", tmp_path))
    shots.mkdir(parents=True, exist_ok=True)
    scenario_page = out / "scenarios" / f"{ids[0]}.html"
    for png, page, hash_ in ((shots / "viewer_test_index.png", out / "index.html", ""),
                             (shots / "viewer_test_scenario.png", scenario_page, "t=75")):
        screenshot(page, png, hash_=hash_)
        assert png.stat().st_size > 10_000


@needs_chromium
@pytest.mark.parametrize("breakage", ["syntax", "runtime", "blank"])
def test_the_browser_check_catches_a_broken_replay(site, tmp_path, breakage):
    out, _, ids = site
    broken = tmp_path / "site"
    shutil.copytree(out, broken)
    script = broken / "assets" / "viewer.js"
    text = script.read_text()
    if breakage == "syntax":
        text = text.replace("function undelta(a) {", "function undelta(a) {{", 1)
    elif breakage == "runtime":
        text = text.replace("var ctx = panel.ctx, run = panel.run, v = view(panel);",
                            "var ctx = panel.ctx, run = panel.run, v = view(panel);"
                            " if (t > 40) throw new Error('injected');", 1)
    else:  # draws nothing but the background
        text = text.replace("junctions.forEach(function (j) {", "return; junctions.forEach(function (j) {", 1)
    assert text != script.read_text()
    script.write_text(text)
    check = selftest(broken / "scenarios" / f"{ids[0]}.html")
    if breakage == "blank":
        assert check["ok"] and min(check["nonblank"]) < 0.02  # what the nonblank assertion catches
    else:
        assert not check["ok"] and check["errors"], check
