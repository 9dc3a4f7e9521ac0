"""`mbappe scenarios build|list|show|import` on the smoke split (built once per session, ~15 s),
the loading API on it, import of a tiny .sumocfg (also one beginning later than 0 s), and bad input
(exit 2, one line, no cache left)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import netfixtures
import pytest

from runner.cli.main import main
from sumo_scenarios.build import build_split
from sumo_scenarios.catalogue import get_scenario, load_agents, load_log_window, load_split
from sumo_scenarios.schema import HISTORY_STEPS, SCENARIO_STEPS, SCENARIO_TYPES, SPLITS


def test_smoke_has_one_scenario_of_each_type(smoke_cache):
    scenarios = load_split("smoke", smoke_cache)
    assert len(scenarios) == 14
    assert sorted(s.scenario_type for s in scenarios) == sorted(SCENARIO_TYPES)
    assert len({s.map_family for s in scenarios}) >= 3


def test_rebuild_skips_valid_logs_and_keeps_ids(smoke_cache):
    meta = (smoke_cache / "logs" / "grid_tls_a.s0" / "meta.json")
    before_ids = [s.scenario_id for s in load_split("smoke", smoke_cache)]
    before_meta = meta.read_text()
    again = build_split("smoke", smoke_cache)
    assert [s.scenario_id for s in again] == before_ids
    assert meta.read_text() == before_meta  # not re-recorded


def test_log_window_covers_history_and_scenario(smoke_cache):
    s = load_split("smoke", smoke_cache)[0]
    objects, lights = load_log_window(s)
    assert objects["step"].min() == s.start_step - HISTORY_STEPS
    assert objects["step"].max() == s.start_step + SCENARIO_STEPS
    ego = objects[objects["id"] == s.ego_id]
    assert len(ego) == HISTORY_STEPS + SCENARIO_STEPS + 1
    agents = load_agents(s)
    assert s.ego_id in set(agents["id"])
    assert get_scenario(s.scenario_id, smoke_cache) == s


def test_list_formats_and_counts(smoke_cache, capsys):
    assert main(["scenarios", "list", "--split", "smoke", "--cache-dir", str(smoke_cache)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split() == ["scenario_id", "scenario_type", "map", "ego_id", "start_time",
                                           "duration"]
    assert "per-type counts:" in out
    assert "changing_lane" in out and out.rstrip().splitlines()[-1].split() == ["total", "14"]
    assert main(["scenarios", "list", "--split", "smoke", "--type", "changing_lane", "--format", "json",
                 "--cache-dir", str(smoke_cache)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 1 and rows[0]["scenario_type"] == "changing_lane" and rows[0]["duration"] == 15.0
    assert main(["scenarios", "list", "--split", "smoke", "--format", "csv",
                 "--cache-dir", str(smoke_cache)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "scenario_id,scenario_type,map,ego_id,start_time,duration" and len(lines) == 15


def test_show_prints_details_and_plots(smoke_cache, tmp_path, capsys):
    s = load_split("smoke", smoke_cache)[0]
    png = tmp_path / "s.png"
    assert main(["scenarios", "show", s.scenario_id, "--plot", str(png),
                 "--cache-dir", str(smoke_cache)]) == 0
    out = capsys.readouterr().out
    assert f"scenario_type {s.scenario_type}" in out and f"ego           {s.ego_id}" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _one_line_error(capsys, *needles):
    # stderr may also hold progress bars (carriage returns); the error itself is one line.
    err_text = capsys.readouterr().err
    lines = [line for line in err_text.replace("\r", "\n").splitlines() if "mbappe: error: " in line]
    assert len(lines) == 1, err_text
    err = lines[0][lines[0].index("mbappe: error: "):]
    assert err_text.rstrip().endswith(err), err_text  # nothing after it: the message is one line
    for needle in needles:
        assert needle in err, err
    return err


def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys):
    cache = tmp_path / "cache"
    args = ["--cache-dir", str(cache)]
    assert main(["scenarios", "build", "--split", "nope", *args]) == 2
    _one_line_error(capsys, "nope")
    assert main(["scenarios", "list", "--type", "flying", *args]) == 2
    _one_line_error(capsys, "flying")
    missing = tmp_path / "missing.net.xml"
    assert main(["scenarios", "import", str(missing), *args]) == 2
    _one_line_error(capsys, str(missing))
    corrupt = tmp_path / "corrupt.net.xml"
    corrupt.write_text("<net><edge id='a'>")
    assert main(["scenarios", "import", str(corrupt), *args]) == 2
    _one_line_error(capsys, str(corrupt))
    cfg = tmp_path / "bad.sumocfg"
    net = netfixtures.straight_road(tmp_path)
    cfg.write_text(f'<configuration><input><net-file value="{os.path.basename(net)}"/>'
                   '<route-files value="nowhere.rou.xml"/></input></configuration>')
    assert main(["scenarios", "import", str(cfg), *args]) == 2
    _one_line_error(capsys, "nowhere.rou.xml")
    (tmp_path / "broken.rou.xml").write_text('<routes><vehicle id="x" depart="0"><route edges="nope"/>')
    cfg.write_text(f'<configuration><input><net-file value="{os.path.basename(net)}"/>'
                   '<route-files value="broken.rou.xml"/></input></configuration>')
    assert main(["scenarios", "import", str(cfg), "--end", "60", *args]) == 2
    _one_line_error(capsys, str(cfg), "SUMO could not load")
    # No partial cache entry: no map or log folder, no temporary leftovers.
    for sub in ("maps", "logs"):
        folder = cache / sub
        assert not folder.exists() or list(folder.iterdir()) == []


def test_import_tiny_sumocfg_copies_records_and_mines(tmp_path, capsys):
    src = tmp_path / "src"
    netfixtures.straight_road(src, length=1500.0, lanes=2, speed=22.0, name="road")
    (src / "cars.rou.xml").write_text(
        '<routes><vType id="car" vClass="passenger" length="4.5" minGap="1.5"/>'
        '<flow id="f" type="car" begin="0" end="60" period="3" departSpeed="max" departLane="random">'
        '<route edges="E0"/></flow></routes>')
    (src / "det.add.xml").write_text(
        '<additional><inductionLoop id="d" lane="E0_0" pos="10" period="60" file="out.xml"/></additional>')
    (src / "run.sumocfg").write_text(
        '<configuration><input><net-file value="road.net.xml"/><route-files value="cars.rou.xml"/>'
        '<additional-files value="det.add.xml"/></input><gui_only>'
        '<gui-settings-file value="settings.gui.xml"/></gui_only></configuration>')
    before = sorted(p.name for p in src.iterdir())
    cache = tmp_path / "cache"
    assert main(["scenarios", "import", str(src / "run.sumocfg"), "--name", "tiny", "--end", "90",
                 "--cache-dir", str(cache)]) == 0
    assert sorted(p.name for p in src.iterdir()) == before  # nothing written next to the input
    meta = json.loads((cache / "maps" / "tiny" / "meta.json").read_text())
    assert meta["family"] == "real" and meta["skipped_files"] == [str(src / "det.add.xml")]
    scenarios = load_split("tiny", cache)
    assert scenarios and {s.map_id for s in scenarios} == {"tiny"}
    assert all(s.ego_id.startswith("f.") and s.scenario_type in SCENARIO_TYPES for s in scenarios)
    assert (cache / "logs" / "tiny.s0" / "objects.parquet").is_file()


def test_smoke_logs_hold_crossing_pedestrians_static_objects_and_lights(smoke_cache):
    import pandas as pd

    from mbappe.types import AgentKind

    grid = smoke_cache / "logs" / "grid_tls_a.s0"
    objects = pd.read_parquet(grid / "objects.parquet", columns=["kind", "lane", "edge"])
    ped_lanes = objects.loc[objects["kind"] == int(AgentKind.PEDESTRIAN), "lane"]
    assert ped_lanes.str.match(r"^:.*_c\d+_0$").any()  # on a crossing
    lights = pd.read_parquet(grid / "lights.parquet")
    assert lights["tls_id"].nunique() == 9 and lights["state"].str.fullmatch(r"[rRyYgGsuoO]+").all()
    bus = pd.read_parquet(smoke_cache / "logs" / "bus_stop_a.s0" / "objects.parquet")
    static = bus[bus["kind"] == int(AgentKind.STATIC)]
    assert {i.rstrip("0123456789") for i in static["id"]} == {"parked", "cone"}
    assert static["speed"].max() == 0.0
    agents = pd.read_parquet(smoke_cache / "logs" / "bus_stop_a.s0" / "agents.parquet")
    lengths = agents.loc[agents["vclass"].isin(["bus", "truck"]), "length"]
    assert lengths.between(8.0, 15.0).all() and (lengths >= 12.0).any()


def test_map_files_name_the_net_and_the_bus_stops(smoke_cache):
    from sumo_scenarios.catalogue import map_files
    from sumo_scenarios.schema import Scenario

    s = Scenario("x", "changing_lane", ("changing_lane",), "bus_stop_a", "bus_stop_a.s0", "veh0", 300,
                 cache_dir=str(smoke_cache))
    files = map_files(s)
    assert files["net"] == s.net_file and files["net"].is_file()
    assert [p.name for p in files["additional"]] == ["stops.add.xml"] and files["routes"] == []


def _road_with_flow(src, cfg_begin: float, cfg_end: float | None, flow_begin: float) -> str:
    """A 1.5 km two-lane road whose cars depart from ``flow_begin`` for 60 s, and a .sumocfg
    beginning at ``cfg_begin`` (SUMO time, as Wildau's 53990 s)."""
    netfixtures.straight_road(src, length=1500.0, lanes=2, speed=22.0, name="road")
    (src / "cars.rou.xml").write_text(
        '<routes><vType id="car" vClass="passenger" length="4.5" minGap="1.5"/>'
        f'<flow id="f" type="car" begin="{flow_begin:g}" end="{flow_begin + 60:g}" period="3" '
        'departSpeed="max" departLane="random"><route edges="E0"/></flow></routes>')
    end = f'<end value="{cfg_end:g}"/>' if cfg_end is not None else ""
    (src / "run.sumocfg").write_text(
        '<configuration><input><net-file value="road.net.xml"/><route-files value="cars.rou.xml"/>'
        f'</input><time><begin value="{cfg_begin:g}"/>{end}</time></configuration>')
    return str(src / "run.sumocfg")


def test_import_records_from_the_configurations_begin(tmp_path, capsys):
    # --end counts from the configuration's begin: 90 s of SUMO time 1000-1090 s, steps stay
    # SUMO time / 0.1 s (a recording from t = 0 would find no car and fail).
    import pandas as pd

    cfg = _road_with_flow(tmp_path / "src", cfg_begin=1000.0, cfg_end=5000.0, flow_begin=1000.0)
    cache = tmp_path / "cache"
    assert main(["scenarios", "import", cfg, "--name", "late", "--end", "90", "--cache-dir", str(cache)]) == 0
    meta = json.loads((cache / "logs" / "late.s0" / "meta.json").read_text())
    assert (meta["begin_s"], meta["end_s"]) == (1000.0, 1090.0)
    steps = pd.read_parquet(cache / "logs" / "late.s0" / "objects.parquet", columns=["step"])["step"]
    assert steps.min() >= 10_200 and steps.max() <= 10_900  # 20 s warm-up after the begin
    scenarios = load_split("late", cache)
    assert scenarios and all(10_200 <= s.start_step <= 10_900 for s in scenarios)
    assert f"{len(scenarios)} scenarios" in capsys.readouterr().out


def test_import_without_scenarios_is_an_error_and_leaves_nothing(tmp_path, capsys):
    # The cars depart at 2000 s, the configuration records 1000-1090 s: no vehicle at all.
    cfg = _road_with_flow(tmp_path / "src", cfg_begin=1000.0, cfg_end=None, flow_begin=2000.0)
    cache = tmp_path / "cache"
    args = ["scenarios", "import", cfg, "--name", "empty", "--end", "90", "--cache-dir", str(cache)]
    assert main(args) == 2
    _one_line_error(capsys, cfg, "no scenario", "1000-1090 s", "no vehicle")
    for sub in ("maps", "logs", "splits"):
        folder = cache / sub
        assert not folder.exists() or list(folder.iterdir()) == []
    assert not (cache / "catalogue.parquet").exists()


def test_sumocfg_times_in_seconds_or_h_m_s(tmp_path):
    from sumo_scenarios.sumo_inputs import parse_sumocfg

    cfg = _road_with_flow(tmp_path, cfg_begin=53990.0, cfg_end=61000.0, flow_begin=54000.0)
    inputs = parse_sumocfg(Path(cfg))
    assert (inputs.begin_s, inputs.end_s) == (53990.0, 61000.0)
    Path(cfg).write_text(Path(cfg).read_text().replace('"53990"', '"15:00:00"'))
    assert parse_sumocfg(Path(cfg)).begin_s == 54000.0


@pytest.fixture(scope="module")
def shipped_city_cache(tmp_path_factory):
    """Both shipped cities imported from the project's own copies, 100 s each (their own names
    are the real split's map ids, so the imports take others)."""
    from sumo_scenarios import data

    cache = tmp_path_factory.mktemp("cities") / "cache"
    outputs = {}
    for city in ("bologna_acosta", "wildau"):
        cfg = str(data.SHIPPED[city] / "run.sumocfg")
        outputs[city] = main(["scenarios", "import", cfg, "--name", f"{city}_short", "--end", "100",
                              "--cache-dir", str(cache)])
    return cache, outputs


@pytest.mark.parametrize("city", ["bologna_acosta", "wildau"])
def test_the_shipped_cities_import_from_the_projects_own_copies(shipped_city_cache, city):
    cache, outputs = shipped_city_cache
    assert outputs[city] == 0
    meta = json.loads((cache / "logs" / f"{city}_short.s0" / "meta.json").read_text())
    begin = {"bologna_acosta": 0.0, "wildau": 53990.0}[city]  # from the configuration's begin
    assert (meta["begin_s"], meta["end_s"]) == (begin, begin + 100.0)
    assert meta["stats"]["objects"] > 20
    scenarios = load_split(f"{city}_short", cache)
    assert scenarios and all(s.map_id == f"{city}_short" for s in scenarios)


def test_a_wildau_scene_with_a_train_runs_closed_loop(shipped_city_cache, tmp_path):
    # Wildau's regional trains are in the log from its first seconds; moving one in SUMO
    # (moveToXY) crashed SUMO 1.28 in the next step (every Wildau scenario failed with SIGSEGV):
    # trains are log-only, the scenario runs and its train is still observed.
    import pandas as pd

    cache, _ = shipped_city_cache
    scenario = load_split("wildau_short", cache)[0]
    objects = pd.read_parquet(cache / "logs" / "wildau_short.s0" / "objects.parquet", columns=["step", "id"])
    window = objects[(objects["step"] >= scenario.start_step) & (objects["step"] <= scenario.start_step + 30)]
    assert window["id"].str.startswith("pt_train").any()
    out = tmp_path / "run"
    assert main(["run", "--planner", "constant_velocity", "--split", "wildau_short", "--scenarios",
                 scenario.scenario_id, "--max-ticks", "30", "--cache-dir", str(cache), "--out", str(out),
                 "--no-progress"]) == 0
    rows = pd.read_parquet(out / "results.parquet")
    assert rows["status"].tolist() == ["ok"], rows["error"].tolist()


def test_the_pool_is_test14s_logs_and_a_new_seed_and_nothing_developed_on():
    """The pool that hard splits are drawn from: every test14 log, one more seed of every synthetic
    map, no log of val14 or real, and at least 3,000 scenarios' worth of per-type quota."""
    from sumo_scenarios import build

    pool = [s.log_id for s in build.split_specs("pool")]
    assert len(pool) == len(set(pool))
    assert {s.log_id for s in build.split_specs("test14")} <= set(pool)
    developed = {s.log_id for s in build.split_specs("val14") + build.split_specs("real")}
    assert not set(pool) & developed
    assert {s.map_id for s in build.split_specs("pool") if s.seed == 6} == set(build.MAP_SPECS)
    assert build.PER_TYPE["pool"] * 14 >= 3000
    assert "pool" in SPLITS


def test_real_and_test14_logs_are_disjoint_windows_of_both_cities():
    from sumo_scenarios import build

    real = build.split_specs("real")
    assert {s.map_id for s in real} == {"bologna_acosta", "wildau"}
    test14 = build.split_specs("test14")
    val14 = build.split_specs("val14")
    ids = [{s.log_id for s in specs} for specs in (val14, real, test14)]
    assert not (ids[0] & ids[2]) and not (ids[1] & ids[2]) and not (ids[0] & ids[1])
    assert {s.map_id for s in test14} >= {"bologna_acosta", "wildau"} | {s.map_id for s in val14}
    # a city's windows do not overlap in recorded SUMO time (each later one starts with a fill)
    for city in ("bologna_acosta", "wildau"):
        spans = sorted((s.begin_s + s.warmup_s, s.begin_s + s.duration_s)
                       for s in real + test14 if s.map_id == city)
        assert len(spans) == 3 and all(a[1] <= b[0] + 20.0 for a, b in zip(spans, spans[1:], strict=False))


def test_hard14_ships_as_ids_of_pool_logs_and_is_known_before_it_is_built(tmp_path):
    """hard14 runs on a fresh clone: its ids ship with the project, each from a pool log, and an
    unbuilt cache says how to build it rather than that the split is unknown."""
    from mbappe.errors import MbappeError
    from sumo_scenarios import build

    ids = build.shipped_split_ids("hard14")
    assert len(ids) == 280 == len(set(ids))
    specs = build._shipped_log_specs("hard14", ids)
    pool = {s.log_id for s in build.split_specs("pool")}
    assert {s.log_id for s in specs} <= pool and len(specs) < len(pool)
    with pytest.raises(MbappeError, match=r"mbappe scenarios build --split hard14"):
        load_split("hard14", tmp_path / "empty")
    with pytest.raises(MbappeError, match="does not record"):
        build._shipped_log_specs("hard14", ["val14_only.s1-veh1-10"])


def test_a_shipped_split_is_built_in_its_own_order_and_a_foreign_id_writes_nothing(smoke_cache, tmp_path,
                                                                                    monkeypatch):
    """A shipped split's build writes exactly its ids, in the shipped order; one id that this
    catalogue does not have is an error naming the shipped file and the catalogue it was drawn
    on, and the cache's split file stays as it was."""
    from mbappe.errors import MbappeError
    from sumo_scenarios import build, schema

    smoke = [s.scenario_id for s in load_split("smoke", smoke_cache)]
    chosen = [smoke[5], smoke[0], smoke[9]]
    monkeypatch.setitem(schema.SHIPPED_SPLITS, "mini", "smoke")
    monkeypatch.setattr(build, "SHIPPED_SPLITS_DIR", tmp_path)
    (tmp_path / "mini.txt").write_text("".join(i + "\n" for i in chosen))
    (tmp_path / "mini.json").write_text(json.dumps({"catalogue_version": "v0-test"}))
    assert [s.scenario_id for s in build_split("mini", smoke_cache)] == chosen
    assert [s.scenario_id for s in load_split("mini", smoke_cache)] == chosen
    log_id = chosen[0].split("-", 1)[0]
    (tmp_path / "mini.txt").write_text(f"{chosen[1]}\n{log_id}-nobody-1\n")
    with pytest.raises(MbappeError, match=r"mini\.txt: 1 of 2 ids .*drawn on catalogue v0-test"):
        build_split("mini", smoke_cache)
    assert [s.scenario_id for s in load_split("mini", smoke_cache)] == chosen
