"""Issue 25: results that were silently wrong, mixed or lost now come out right, or the command
refuses with one line (``mbappe: error: <file or option>: <problem>``, exit 2, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from test_metrics_support import EGO_LENGTH, EGO_WIDTH, ego_table

from mbappe.map import RoadMap
from runner.cli.main import main


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("mbappe: error: ")
    return err[0]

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


# -- 2. an import does not replace a built-in split or map ---------------------------------------


def _tiny_sumocfg(folder):
    import netfixtures

    netfixtures.straight_road(folder, length=400.0, name="road")
    (folder / "cars.rou.xml").write_text('<routes><flow id="f" begin="0" end="60" period="5">'
                                         '<route edges="E0"/></flow></routes>')
    cfg = folder / "run.sumocfg"
    cfg.write_text('<configuration><input><net-file value="road.net.xml"/>'
                   '<route-files value="cars.rou.xml"/></input></configuration>')
    return cfg


@pytest.mark.parametrize("extra, expected", [
    (["--name", "smoke"], "--name smoke: 'smoke' is a built-in split"),
    (["--name", "val14"], "--name val14: 'val14' is a built-in split"),
    (["--name", "grid_tls_a"], "--name grid_tls_a: 'grid_tls_a' is a built-in map id"),
    (["--name", "bologna_acosta"], "'bologna_acosta' is a built-in map id"),
    (["--name", "tiny", "--end", "nan"], "--end nan: not a number of seconds"),
    (["--name", "tiny", "--end", "inf"], "--end inf: not a number of seconds"),
])
def test_import_refuses_builtin_names_and_non_finite_ends(tmp_path, capsys, extra, expected):
    cfg = _tiny_sumocfg(tmp_path)
    cache = tmp_path / "cache"
    (cache / "splits").mkdir(parents=True)
    (cache / "splits" / "smoke.txt").write_text("built-0\n")
    assert main(["scenarios", "import", str(cfg), "--end", "60", *extra, "--cache-dir", str(cache)]) == 2
    assert expected in one_error_line(capsys)
    assert sorted(p.name for p in cache.rglob("*")) == ["smoke.txt", "splits"]  # nothing written
    assert (cache / "splits" / "smoke.txt").read_text() == "built-0\n"


# -- 3. two run folders of the same name stay two runs ------------------------------------------


def _finished_run(path, score, scenario_ids=("s1", "s2")):
    from test_report import row

    path.mkdir(parents=True)
    rows = [row(i, "changing_lane", "idm", score=score) for i in scenario_ids]
    pd.DataFrame.from_records(rows).to_parquet(path / "results.parquet")
    config = {"planner": "idm", "scenario_ids": list(scenario_ids)}
    (path / "run.json").write_text(json.dumps({"config": config}))
    return path


def test_report_keeps_two_runs_of_the_same_folder_name_apart(tmp_path, capsys):
    a = _finished_run(tmp_path / "runs" / "a" / "idm", 1.0)
    b = _finished_run(tmp_path / "runs" / "b" / "idm", 0.5)
    out = tmp_path / "report"
    assert main(["report", str(a), str(b), "--out", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv").set_index("config")
    assert summary["Score"].to_dict() == {"idm [non-reactive, lqr] @a/idm": 100.0,
                                          "idm [non-reactive, lqr] @b/idm": 50.0}  # was one config, 75
    assert sorted(pd.read_csv(out / "scenarios.csv")["run"].unique()) == ["a/idm", "b/idm"]
    capsys.readouterr()
    assert main(["report", str(a), str(a), "--out", str(tmp_path / "twice")]) == 2
    assert f"{a}: is given twice" in one_error_line(capsys)
    assert not (tmp_path / "twice").exists()
