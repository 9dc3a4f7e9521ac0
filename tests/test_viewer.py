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
FAULT, FAULT_TICK = "runner.faults.planners:FaultPlanner", 40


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
    # a third planner that raises at tick 40, run as a batch worker runs it (the partial history)
    from runner.batch.spec import BatchSpec
    from runner.batch.worker import run_one

    out = root / "fault"
    spec = BatchSpec(FAULT, {"fault": "raise", "at_tick": FAULT_TICK}, RunConfig(controller="perfect"))
    rows = [run_one(scenario, spec, str(out)) for scenario in (junction, follow)]
    for row in rows:  # the other two runs above record no catalogue version: the same here
        row.pop("catalogue_version", None)
    pd.DataFrame(rows).to_parquet(out / "results.parquet")
    (out / "run.json").write_text(json.dumps({"config": {"planner": FAULT}}))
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
    assert len(index["configs"]) == 3
    for row in index["rows"]:
        page = out / row["href"]
        assert page.stat().st_size < 1_000_000  # a 15 s scenario, 3 planners: well under 1 MB
        data = _page_data(page)
        assert data["frames"] == 151
        ok = [r for r in data["runs"] if r["status"] == "ok"]
        assert [len(r["ego"]["x"]) for r in ok] == [151, 151]
        assert all(r["plans"] and len(r["plans"]) == 150 for r in ok)  # a plan per planned tick
        assert data["geo"]["lanes"]
        # the same non-reactive agents and lights are stored once (the failed run's 41 ticks of
        # agents are a table of their own)
        assert len(data["shared"]) <= 3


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
        # frame count = ticks of each run's history; the failed run: the ticks before its failure
        assert sorted(check["ticks"]) == [FAULT_TICK + 1, 151, 151]
        assert check["panels"] == 3  # the three planners side by side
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


# --- issue 26: the viewer a planning researcher reaches for first -----------------------------

def _scenario_page(out: Path, scenario_id: str) -> Path:
    return out / "scenarios" / f"{scenario_id}.html"


@needs_chromium
def test_arrow_keys_on_the_focused_slider_step_one_tick(site):
    """A focused range input moves itself on an arrow key (its default action, firing 'input')
    and the page's handler stepped again: two ticks per press."""
    from reports.viewer.browser import Browser

    out, _, ids = site
    with Browser(size=(1280, 900)) as b:
        b.open(_scenario_page(out, ids[0]), "t=20")
        b.eval("document.getElementById('scrub').focus()")
        b.key("ArrowRight")
        assert b.eval("VIEWER.tick") == 21
        b.key("ArrowRight")
        b.key("ArrowLeft")
        b.key("ArrowLeft")
        b.key("ArrowLeft")
        assert b.eval("VIEWER.tick") == 19
        b.eval("document.body.focus(); document.activeElement.blur()")  # and with nothing focused
        b.key("ArrowRight")
        assert b.eval("VIEWER.tick") == 20


@needs_chromium
def test_the_address_names_the_moment(site):
    """Seeking rewrites #t= (replaceState), editing #t= seeks (ticks, or seconds: 5.5s, 7.5), and
    #...&play=K plays from t to K then pauses (what a headless screenshot uses)."""
    import time

    from reports.viewer.browser import Browser

    out, _, ids = site
    with Browser(size=(1280, 900)) as b:
        page = _scenario_page(out, ids[0])
        b.open(page, "t=30&z=6")
        assert b.eval("VIEWER.tick") == 30
        entries = b.eval("history.length")
        b.eval("VIEWER.seek(42)")
        assert "t=42" in b.eval("location.hash") and "z=6" in b.eval("location.hash")
        b.eval("VIEWER.seek(43)")
        assert b.eval("history.length") == entries  # replaceState: no entry per seek
        for text, tick in (("t=5.5s", 55), ("t=7", 7), ("t=7.5", 75), ("t=12s", 120)):
            b.eval(f"location.hash = '#{text}'")
            time.sleep(0.2)
            assert b.eval("VIEWER.tick") == tick, text
        b.open(page, "t=10&play=25&rate=4")
        deadline = time.monotonic() + 20
        while b.eval("VIEWER.playing") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert b.eval("VIEWER.tick") == 25 and not b.eval("VIEWER.playing")
        assert "t=25" in b.eval("location.hash")


def test_one_colour_rule_for_viewer_and_report(site, monkeypatch, tmp_path):
    """The viewer coloured by command-line order, the report alphabetically: one colour named two
    planners. Now both use reports.colours: a colour per label, whatever the order; the log
    replay brown, never the expert's green."""
    from reports import plots
    from reports.colours import EXPERT, LOG_REPLAY, config_colours

    out, _, ids = site
    labels = ["mbappe [non-reactive, lqr]", "idm [non-reactive, lqr]", "log_replay [non-reactive, lqr]",
              "x.y:Z [non-reactive, lqr]"]
    assert config_colours(labels) == config_colours(labels[::-1])
    colours = config_colours(labels)
    assert len(set(colours.values())) == len(labels) and EXPERT not in colours.values()
    assert colours["log_replay [non-reactive, lqr]"] == LOG_REPLAY != EXPERT
    data = _page_data(_scenario_page(out, ids[0]))
    page_colours = {r["label"]: r["colour"] for r in data["runs"]}
    assert page_colours == config_colours(page_colours)
    assert data["expert_colour"] == EXPERT
    # the report's bars: the same colour per configuration
    from reports import aggregate

    table = aggregate.combine_runs([aggregate.load_run(d) for d in site_dirs(site)])
    drawn = {}
    real_bar = None

    def bar(self, x, height, width, label=None, color=None, **kw):
        drawn[label] = color
        return real_bar(self, x, height, width, label=label, color=color, **kw)

    import matplotlib.axes

    real_bar = matplotlib.axes.Axes.bar
    monkeypatch.setattr(matplotlib.axes.Axes, "bar", bar)
    plots.score_bars(table, tmp_path / "bars.png")
    assert drawn == page_colours


def site_dirs(site):
    out, _, _ = site
    text = (out / "index.html").read_text()
    return json.loads(re.search(r"window\.INDEX = (.*);</script>", text).group(1))["runs"]


@needs_chromium
def test_three_panels_side_by_side_in_a_1280_window_and_a_narrow_index(site):
    """Panels were 620 px each: in 1280 px two stacked and there were never more than two. The
    index was 1672 px wide with three planners and its abbreviations had no explanation."""
    from reports.viewer.browser import Browser

    out, _, ids = site
    with Browser(size=(1280, 900)) as b:
        b.open(_scenario_page(out, ids[0]), "t=60")
        panels = b.eval("VIEWER.panels()")
        assert len(panels) == 3
        assert len({round(p["top"]) for p in panels}) == 1  # one row
        assert max(p["left"] + p["width"] for p in panels) <= 1280
        assert b.eval("document.documentElement.scrollWidth") <= 1280
        b.open(out / "index.html")
        assert b.eval("document.documentElement.scrollWidth") <= 1280
        titles = b.eval("Array.prototype.map.call(document.querySelectorAll('th'), function (t) {"
                        " return [t.textContent, t.title]; })")
        for text, title in titles:
            if text in ("NC", "DAC", "DDC", "EMP", "EP", "TTC", "SLC", "C", "CR", "DA", "Score"):
                assert title.startswith(text + ":"), (text, title)


def test_failed_run_shows_its_partial_history(site):
    """A planner failing at tick 40 left no history ('no history stored'): the worker now saves
    the ticks before the failure and the page draws them."""
    from mbappe.history import SimulationHistory

    out, _, ids = site
    fault_dir = Path(site_dirs(site)[2])
    history = SimulationHistory.load(fault_dir / "histories" / ids[0])
    assert len(history.ego) == FAULT_TICK + 1 and history.extra["partial"]
    run = [r for r in _page_data(_scenario_page(out, ids[0]))["runs"] if r["status"] != "ok"][0]
    assert len(run["ego"]["x"]) == FAULT_TICK + 1 and run["partial"]
    assert run["ticks"] == FAULT_TICK


def test_comfort_failures_are_marked_where_the_metric_fails():
    """Comfort markers sat at t = 0 (the filter's edge) while a lateral -7 m/s^2 at 3 s had none:
    every stretch out of bounds is a marker now, those at the filter's edge flagged."""
    from reports.metrics.comfort import failure_episodes
    from reports.metrics.tracks import ego_track

    n, dt = 151, 0.1
    t = np.arange(n) * dt
    speed = np.full(n, 10.0)
    yaw_rate = np.where((t >= 3.0) & (t < 3.6), -0.7, 0.0)  # -7 m/s^2 lateral for 0.6 s at 3 s
    heading = np.cumsum(yaw_rate) * dt
    x = np.cumsum(speed * np.cos(heading)) * dt
    y = np.cumsum(speed * np.sin(heading)) * dt
    accel = np.zeros(n)
    accel[:3] = [3.0, 1.5, 0.5]  # a start transient: out of bounds at the first frames only
    ego = pd.DataFrame({"tick": np.arange(n), "x": x, "y": y, "heading": heading, "speed": speed,
                        "acceleration": accel})
    episodes = failure_episodes(ego_track(ego, 4.6, 1.9, dt))
    lateral = [e for e in episodes if e["signal"] == "lat_accel"]
    assert lateral and 2.7 <= lateral[0]["time_s"] <= 3.3 and not lateral[0]["edge"]
    assert lateral[0]["peak"] < -6.0
    at_start = [e for e in episodes if e["frame"] == 0]
    assert at_start and all(e["edge"] for e in at_start)


def test_tree_is_recorded_with_values_by_flag_and_variable(monkeypatch):
    """mbappe run --record-tree (RunConfig.record_tree) records MBAPPE's tree with its values Q and
    the middle pose of each branch; MBAPPE_RECORD_TREE=1 still works."""
    from types import SimpleNamespace

    from runner.cli.main import build_parser
    from runner.loop.plan_record import TREE_ENV, PlanRecorder

    args = build_parser().parse_args(["run", "--planner", "mbappe", "--split", "smoke", "--record-tree"])
    assert args.record_tree
    monkeypatch.delenv(TREE_ENV, raising=False)
    assert not PlanRecorder().record_tree and PlanRecorder(True).record_tree
    monkeypatch.setenv(TREE_ENV, "1")
    assert PlanRecorder().record_tree
    poses = np.zeros((3, 10, 3))
    poses[1, :, 0] = np.linspace(0.5, 5.0, 10)
    poses[2, :, 0] = np.linspace(5.5, 10.0, 10)
    poses[2, :, 1] = np.linspace(0.1, 2.0, 10)
    tree = SimpleNamespace(num_nodes=3, visits=np.array([9, 5, 3]), parent=np.array([-1, 0, 1]),
                           q=np.array([0.2, 0.5, 0.8]), poses=poses, root_center=np.array([0.0, 0.0, 0.0]))
    recorder = PlanRecorder(True)
    recorder._tree_rows(7, SimpleNamespace(last_tree=tree))
    history = recorder.attach(SimpleNamespace())
    frame = history.tree
    assert list(frame["q"]) == pytest.approx([0.2, 0.5, 0.8])
    assert frame["mx"].iloc[2] == pytest.approx(poses[2, 5, 0])


@needs_chromium
def test_the_tree_layer_is_readable(site, tmp_path):
    """Turning the tree on changed 200-600 pixels, all one purple: branches are now coloured by
    value (viridis, like mbappe explain) and wider by visits. A two-level tree at each tick of a
    copy of one run: the layer changes thousands of pixels, in several colours."""
    from mbappe.history import SimulationHistory
    from reports.viewer.browser import Browser

    out, _, ids = site
    source = Path(site_dirs(site)[1])
    copy = tmp_path / "cv"
    shutil.copytree(source, copy)
    history = SimulationHistory.load(copy / "histories" / ids[1])
    rows = []
    for _, ego in history.ego.iterrows():
        tick = int(ego["tick"])
        x0, y0, h0 = ego["x"], ego["y"], ego["heading"]
        rows.append((tick, 0, -1, 200, x0, y0, 0.5, x0, y0))
        for k in range(1, 6):  # five first segments of 10 m, five children each (as MBAPPE's actions)
            a = h0 + (k - 3) * 0.12
            x1, y1 = x0 + 10 * np.cos(a), y0 + 10 * np.sin(a)
            rows.append((tick, k, 0, 40 // k, x1, y1, k / 5, x0 + 5 * np.cos(a), y0 + 5 * np.sin(a)))
            for j in range(5):
                b2 = a + (j - 2) * 0.1
                rows.append((tick, 10 * k + j, k, 2 + j, x1 + 10 * np.cos(b2), y1 + 10 * np.sin(b2),
                             (k + j / 5) / 6, x1 + 5 * np.cos(b2), y1 + 5 * np.sin(b2)))
    history.tree = pd.DataFrame(rows, columns=["tick", "node", "parent", "visits", "x", "y", "q", "mx", "my"])
    history.save(copy / "histories" / ids[1])
    site2 = tmp_path / "site"
    build_site([str(copy)], site2, scenarios=[ids[1]])
    with Browser(size=(1280, 900)) as b:
        b.open(_scenario_page(site2, ids[1]), "t=60")
        on = np.array(b.eval("VIEWER.pixels(0)"))
        b.eval("VIEWER.layer('tree', false)")
        off = np.array(b.eval("VIEWER.pixels(0)"))
    on, off = on.reshape(-1, 4), off.reshape(-1, 4)
    changed = (on != off).any(axis=1)
    assert changed.sum() >= 2500, changed.sum()  # (was 200-600 on MBAPPE's trees)
    bins = {tuple(p // 64) for p in on[changed][:, :3]}  # coarse colour bins of the drawn pixels
    assert len(bins) >= 5, bins


@needs_chromium
def test_the_other_party_of_a_collision_is_marked(site):
    """NC and TTC failures named nobody: the object hit (or measured to) is outlined and listed."""
    from reports.viewer.browser import Browser

    out, _, ids = site
    found = 0
    for scenario_id in ids:
        data = _page_data(_scenario_page(out, scenario_id))
        for run in data["runs"]:
            why = run.get("why") or {}
            hit = [c for c in why.get("collisions", []) if c["at_fault"]]
            hit = hit or ([why["ttc"]] if why.get("ttc") else [])
            if not hit:
                continue
            found += 1
            with Browser(size=(1280, 900)) as b:
                b.open(_scenario_page(out, scenario_id), f"t={hit[0]['frame']}")
                assert b.eval("VIEWER.parties()") >= 1
                assert hit[0]["id"] in b.eval("document.getElementById('panels').textContent")
    assert found, "the fixtures have a collision or TTC failure (constant velocity behind a braking lead)"


def test_report_html_is_styled_keeps_the_header_and_links_replays(site, runs, tmp_path):
    """report.html was unstyled, dropped report.md's header and caveats and linked no replay."""
    from reports.cli import write_report

    out, _, ids = site
    dirs, _ = runs
    files = write_report(dirs, tmp_path / "report", viewer=out)
    text = files["html"].read_text()
    assert "<style>" in text and "Catalogue version" in text and "Failed scenarios count 0" in text
    assert "each per-type number is a single scenario" in text and "class='caveat'" in text
    for scenario_id in ids:
        assert f"scenarios/{scenario_id}.html" in text
    assert "index.html" in text
    assert f"scenarios/{ids[0]}.html" in files["markdown"].read_text()
    # a row of the failed or imperfect tables opens its replay at its first failure
    table = pd.read_csv(files["scenarios_csv"])
    firsts = table[[c for c in table.columns if c.endswith("_first_failure_s")]].min(axis=1)
    failing = table.assign(first=firsts).dropna(subset=["first"])
    assert len(failing), "the fixture runs hold a failing scenario"
    markdown = files["markdown"].read_text()
    assert any(f"scenarios/{row.scenario_id}.html#t={row.first:.1f}s)" in markdown
               for row in failing.itertuples())


TIMELINE_KEYS = {"lead_gap_m", "ttc_s", "progress_m", "lane_offset_m", "da_outside_m", "speed", "lon_accel",
                 "lat_accel", "lon_jerk", "yaw_rate", "yaw_accel"}


def test_timeline_series_are_what_the_metrics_threshold(site):
    """The page carries, per run and tick, the series the metrics threshold (failure_details with
    series=True): the first TTC frame under 0.95 s is the row's TTC failure, the last progress
    value the row's ego_progress_m, the largest distance outside the drivable area its
    max_da_violation_m."""
    out, _, ids = site
    checked = 0
    for scenario_id in ids:
        data = _page_data(_scenario_page(out, scenario_id))
        assert data["expert_progress"] and data["expert_progress"][0] == 0.0
        for run in data["runs"]:
            if run["status"] != "ok":
                continue
            series, details = run["why"]["series"], run["details"]
            assert {len(v) for v in series.values()} == {len(run["ego"]["x"])}
            ttc = [v if v is not None else np.inf for v in series["ttc_s"]]
            first = next((k for k, v in enumerate(ttc) if v <= 0.95), None)
            expected = run["failures"]["TTC"]
            assert (first is None) == (expected is None)
            if first is not None:
                assert first * data["dt"] == pytest.approx(expected)
                checked += 1
            assert series["progress_m"][-1] == pytest.approx(details["ego_progress_m"], abs=0.05)
            assert max(series["da_outside_m"]) == pytest.approx(details["max_da_violation_m"], abs=0.005)
            assert any(v is not None for v in series["lead_gap_m"])  # both fixtures have a lead car
    assert checked, "a fixture run fails TTC (constant velocity behind the braking lead)"


@needs_chromium
def test_timelines_draw_the_ttc_bound_and_a_click_seeks(site):
    """Issue 26: timelines of the lead distance, TTC, progress against the expert's, lane offset,
    distance outside the drivable area and the comfort signals, with nuPlan's thresholds drawn
    and a cursor at the tick; a click on a timeline goes to that moment."""
    from reports.viewer.browser import Browser

    out, _, ids = site
    with Browser(size=(1280, 900)) as b:
        b.open(_scenario_page(out, ids[0]), "t=30")
        drawn = {t["key"]: t for t in b.eval("VIEWER.timelines()")}
        assert TIMELINE_KEYS <= set(drawn), set(drawn)
        ttc = drawn["ttc_s"]
        assert [bound["value"] for bound in ttc["bounds"]] == [0.95]
        assert drawn["da_outside_m"]["bounds"][0]["value"] == 0.3
        assert [bound["value"] for bound in drawn["lon_accel"]["bounds"]] == [-4.05, 2.40]
        row = ttc["bounds"][0]["y"]
        red = b.eval("(function () { var c = document.querySelector(\"canvas[data-timeline='ttc_s']\");"
                     f" var d = c.getContext('2d').getImageData(0, {row}, c.width, 1).data, n = 0;"
                     " for (var i = 0; i < d.length; i += 4)"
                     " if (d[i] > 180 && d[i + 1] < 90 && d[i + 2] < 90) n++; return n; })()")
        assert red > 0.4 * (ttc["width"] - ttc["left"] - ttc["right"]), red  # the dashed bound line
        span = ttc["width"] - ttc["left"] - ttc["right"]
        assert ttc["cursor"] == pytest.approx(ttc["left"] + 30 / 150 * span)  # the cursor at tick 30
        rect = b.eval("(function () { var c = document.querySelector(\"canvas[data-timeline='ttc_s']\");"
                      " c.scrollIntoView({block: 'center'}); var r = c.getBoundingClientRect();"
                      " return {left: r.left, top: r.top, width: r.width, height: r.height}; })()")
        scale = rect["width"] / ttc["width"]
        b.click(rect["left"] + (ttc["left"] + 100 / 150 * span) * scale, rect["top"] + rect["height"] / 2)
        assert b.eval("VIEWER.tick") == 100
        assert "t=100" in b.eval("location.hash")
        cursor = {t["key"]: t for t in b.eval("VIEWER.timelines()")}["lead_gap_m"]["cursor"]
        assert cursor == pytest.approx(ttc["left"] + 100 / 150 * span)  # every cursor follows


@needs_chromium
def test_the_index_has_a_sortable_delta_column(site):
    """Issue 26: with several configurations, the index shows per scenario each one's score minus
    the first configuration's (Δ); a click on its header sorts by it, a second click reverses."""
    from reports.viewer.browser import Browser

    out, _, ids = site
    text = (out / "index.html").read_text()
    index = json.loads(re.search(r"window\.INDEX = (.*);</script>", text).group(1))
    first, *others = index["configs"]
    expected = {}
    for row in index["rows"]:
        base = row["cells"][first]["score"]
        expected[row["id"]] = [None if base is None or row["cells"][c]["score"] is None
                               else round(100 * (row["cells"][c]["score"] - base), 1) for c in others]
    with Browser(size=(1280, 900)) as b:
        b.open(out / "index.html")
        heads = b.eval("Array.prototype.map.call(document.querySelectorAll('#scenarios thead th[data-col]'),"
                       " function (t) { return [t.textContent, +t.getAttribute('data-col'), t.title]; })")
        deltas = [(col, title) for label, col, title in heads if label == "Δ"]
        assert len(deltas) == len(others) == 2
        assert all(title.startswith("Δ:") for _, title in deltas)

        def table():
            return b.eval("Array.prototype.map.call(document.querySelectorAll('#scenarios tbody tr'),"
                          " function (tr) { return Array.prototype.map.call(tr.children,"
                          " function (td) { return td.textContent; }); })")

        for row in table():
            got = [None if row[col] == "" else float(row[col]) for col, _ in deltas]
            assert got == expected[row[0]], (row, expected)
        assert b.eval("document.documentElement.scrollWidth") <= 1280  # still fits with the Δ columns
        col = deltas[0][0]
        for direction in (1, -1):
            b.eval(f"document.querySelector(\"#scenarios thead th[data-col='{col}']\").click()")
            values = [float(r[col]) for r in table() if r[col] != ""]
            assert values == sorted(values, reverse=direction < 0), values


def test_video_writes_a_gif_of_the_runs(runs, tmp_path, capsys):
    """Issue 26: mbappe view RUN... --video ID writes OUT/<ID>.gif (matplotlib + pillow, no
    ffmpeg): one frame per --video-every ticks of the runs' own histories (here the failed run's
    41 ticks: a short history), at --fps, --video-size pixels."""
    from PIL import Image

    from runner.cli.main import main

    dirs, ids = runs
    out = tmp_path / "gif"
    code = main(["view", dirs[2], "--video", ids[0], "--out", str(out), "--video-every", "5", "--fps", "5",
                 "--video-size", "400x300"])
    assert code == 0
    gif = out / f"{ids[0]}.gif"
    assert f"video: {gif} (9 frames at 5 fps" in capsys.readouterr().out
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.size == (400, 300)
        assert image.n_frames == 9  # ticks 0, 5, ..., 40
        assert image.info["duration"] == 200
    assert not (out / "index.html").exists()  # --video writes the GIF, not the site
    assert main(["view", dirs[0], "--video", "no-such-id", "--out", str(out)]) == 2
    assert "no-such-id is in none of these runs" in capsys.readouterr().err
    assert main(["view", dirs[0], "--video", ids[0], "--out", str(out), "--video-size", "big"]) == 2


def test_gif_marks_the_other_party_the_off_road_ego_and_names_the_failure():
    # the GIF's failure marks come from the page's failure details, at the ticks they happen
    from reports.viewer.video import failure_marks

    why = {"collisions": [{"id": "car7", "frame": 30, "class": "stopped_track", "at_fault": True}],
           "ttc": {"id": "bus2", "frame": 20, "ttc_s": 0.6},
           "comfort": [{"signal": "lat_accel", "frame": 40, "last": 42, "peak": 5.1, "edge": False}],
           "series": {"da_outside_m": [0.0] * 50 + [0.45, 0.2] + [None] * 8}}
    marks = failure_marks(why, 60)
    assert len(marks) == 60 and marks[19] == {"parties": set(), "off_road": False, "text": ""}
    assert marks[20]["parties"] == {"bus2"} and marks[20]["text"] == "TTC 0.60 s: bus2"
    assert marks[30]["parties"] == {"car7"} and marks[29]["parties"] == {"bus2"}  # a mark lasts 1 s
    assert "collision (at fault): stopped_track car7" in marks[30]["text"]
    assert marks[40]["parties"] == set() and marks[40]["text"] == "comfort: lat_accel"
    assert marks[50]["off_road"] and "off the drivable area by 0.45 m" in marks[50]["text"]
    assert not marks[51]["off_road"]  # 0.2 m is within the 0.3 m tolerance
    assert failure_marks(None, 3) == [{"parties": set(), "off_road": False, "text": ""}] * 3
