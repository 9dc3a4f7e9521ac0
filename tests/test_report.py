"""``mbappe report`` on hand-made run folders: finished (results.parquet) and still going
(rows/*.json), failed scenarios counted as 0, the paper's table values worked out by hand."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from reports import aggregate
from reports.metrics import METRIC_NAMES
from runner.cli.main import main


def row(scenario_id, scenario_type, planner, score=1.0, status="ok", **metrics):
    values = {name: 1.0 for name in METRIC_NAMES}
    values.update(metrics)
    out = {"scenario_id": scenario_id, "scenario_type": scenario_type, "map": "mapA", "planner": planner,
           "planner_options": "{}", "agents": "non-reactive", "controller": "lqr", "seed": 0,
           "status": status, "error": "" if status == "ok" else "planner raised ValueError", **values,
           "score": score, "ep_ratio": values["ego_progress_along_expert_route"], "score_name": "CLS-NR"}
    if status != "ok":
        for name in (*METRIC_NAMES, "score", "ep_ratio"):
            out[name] = None
    return out


@pytest.fixture
def finished_run(tmp_path):
    path = tmp_path / "run_idm"
    path.mkdir()
    rows = [
        row("s1", "changing_lane", "idm", score=1.0),
        row("s2", "changing_lane", "idm", score=0.0, no_ego_at_fault_collisions=0.0),
        row("s3", "stopping_with_lead", "idm", score=0.5, ego_progress_along_expert_route=0.5),
        row("s4", "stopping_with_lead", "idm", status="failed"),
    ]
    pd.DataFrame.from_records(rows).to_parquet(path / "results.parquet")
    (path / "run.json").write_text(json.dumps({"planner": "idm", "scenario_ids": ["s1", "s2", "s3", "s4"]}))
    return path


@pytest.fixture
def running_run(tmp_path):
    path = tmp_path / "run_cv"
    (path / "rows").mkdir(parents=True)
    (path / "rows" / "s1.json").write_text(json.dumps(row("s1", "changing_lane", "constant_velocity",
                                                          score=0.8, drivable_area_compliance=0.0)))
    # being written: the runner writes a temporary name, then renames (a truncated s2.json would be
    # a damaged row, which the report names as an error)
    (path / "rows" / ".s2.json.tmp123").write_text('{"scenario_id": "s2", "trunc')
    # runner/batch/run.py keeps the configuration under "config".
    (path / "run.json").write_text(json.dumps({"config": {"planner": "constant_velocity",
                                                          "scenario_ids": ["s1", "s2", "s3"]}, "seed": 0}))
    return path


def test_paper_table_by_hand(finished_run):
    table = aggregate.combine_runs([aggregate.load_run(finished_run)])
    overall = aggregate.paper_table(table).set_index("config")
    idm = overall.loc["idm [non-reactive, lqr]"]
    # Scores 1, 0, 0.5 and the failed one 0: mean 1.5 / 4.
    assert idm["Score"] == pytest.approx(37.5)
    assert (idm["n"], idm["ok"], idm["failed"]) == (4, 3, 1)
    # CR: s2 (NC 0) and the failed s4: 2 / 4. DA: only the failed one: 1 / 4. EP: (1 + 1 + 0.5 + 0) / 4.
    assert idm["CR"] == pytest.approx(50.0) and idm["DA"] == pytest.approx(25.0)
    assert idm["EP"] == pytest.approx(62.5)
    per_type = aggregate.paper_table(table, by="scenario_type").set_index("scenario_type")
    assert per_type.loc["changing_lane", "Score"] == pytest.approx(50.0)
    assert per_type.loc["stopping_with_lead", "Score"] == pytest.approx(25.0)
    assert list(aggregate.failed_rows(table)["scenario_id"]) == ["s4"]


def test_running_run_counts_pending(running_run):
    run = aggregate.load_run(running_run)
    assert run.source == "rows/*.json" and len(run.rows) == 1
    assert run.pending == ["s2", "s3"]
    counts = aggregate.run_counts([run]).iloc[0]
    assert (counts["done"], counts["ok"], counts["failed"], counts["pending"]) == (1, 1, 0, 2)


def test_report_command_writes_tables_and_plots(finished_run, running_run, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(finished_run), str(running_run), "--out", str(out)]) == 0
    for name in ("report.md", "report.html", "summary.csv", "by_type.csv", "scenarios.csv", "failed.csv",
                 "score_by_type.png", "metric_distributions.png"):
        assert (out / name).stat().st_size > 0, name
    summary = pd.read_csv(out / "summary.csv").set_index("config")
    assert summary.loc["constant_velocity [non-reactive, lqr]", "DA"] == pytest.approx(100.0)
    assert summary.loc["constant_velocity [non-reactive, lqr]", "Score"] == pytest.approx(80.0)
    text = (out / "report.md").read_text()
    assert "| idm [non-reactive, lqr] | 4 | 3 | 1 | 50.0 | 25.0 | 62.5 | 37.5 |" in text
    assert "planner raised ValueError" in text
    assert "Score" in capsys.readouterr().out


def test_a_saved_table_reports_its_runs_again_beside_a_new_run(finished_run, running_run, tmp_path, capsys):
    """The rows of a report's scenarios.csv are the runs it was made from: reported again (all of
    them, or FILE:RUN for some) they give the same table, beside a run folder given with them."""
    first = tmp_path / "first"
    assert main(["report", str(finished_run), str(running_run), "--out", str(first)]) == 0
    again = tmp_path / "again"
    assert main(["report", str(first / "scenarios.csv"), "--out", str(again)]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(first / "summary.csv"), pd.read_csv(again / "summary.csv"))
    pd.testing.assert_frame_equal(pd.read_csv(first / "scenarios.csv"), pd.read_csv(again / "scenarios.csv"),
                                  check_like=True)  # the rows' own columns first, the report's after
    mixed = tmp_path / "mixed"
    assert main(["report", f"{first / 'scenarios.csv'}:run_idm", str(running_run), "--out", str(mixed)]) == 0
    summary = pd.read_csv(mixed / "summary.csv").set_index("config")
    assert summary.loc["idm [non-reactive, lqr]", "Score"] == pytest.approx(37.5)
    assert summary.loc["constant_velocity [non-reactive, lqr]", "Score"] == pytest.approx(80.0)
    capsys.readouterr()
    assert main(["report", f"{first / 'scenarios.csv'}:run_pdm", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "scenarios.csv" in err and "no run 'run_pdm' (runs: run_idm, run_cv)" in err
    assert not (tmp_path / "bad").exists()


def test_report_by_map(finished_run, tmp_path):
    assert main(["report", str(finished_run), "--out", str(tmp_path / "r"), "--by", "map"]) == 0
    by_map = pd.read_csv(tmp_path / "r" / "by_map.csv")
    assert list(by_map["map"]) == ["mapA"] and by_map["Score"].iloc[0] == pytest.approx(37.5)


def test_report_per_perturbation(tmp_path):
    # A run on the perturbed split: its rows name the perturbation; the report groups by it.
    path = tmp_path / "run_perturbed"
    path.mkdir()
    rows = [
        {**row("p1", "changing_lane", "idm", score=1.0), "perturbation": "stalled"},
        {**row("p2", "changing_lane", "idm", score=0.0, no_ego_at_fault_collisions=0.0),
         "perturbation": "stalled"},
        {**row("p3", "stopping_with_lead", "idm", score=0.5), "perturbation": "hard_brake"},
    ]
    pd.DataFrame.from_records(rows).to_parquet(path / "results.parquet")
    (path / "run.json").write_text(json.dumps({"planner": "idm", "scenario_ids": ["p1", "p2", "p3"]}))
    assert main(["report", str(path), "--out", str(tmp_path / "r"), "--by", "perturbation"]) == 0
    by = pd.read_csv(tmp_path / "r" / "by_perturbation.csv").set_index("perturbation")
    assert by.loc["stalled", "Score"] == pytest.approx(50.0)
    assert by.loc["stalled", "CR"] == pytest.approx(50.0)
    assert by.loc["hard_brake", "Score"] == pytest.approx(50.0) and by.loc["hard_brake", "n"] == 1
    # by type (the default): a per-perturbation section as well
    assert main(["report", str(path), "--out", str(tmp_path / "t")]) == 0
    text = (tmp_path / "t" / "report.md").read_text()
    assert "## Per perturbation" in text and "| stalled |" in text


def test_report_errors_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "is not a run folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty)]) == 2


def test_ok_row_without_metrics_counts_as_failed(tmp_path):
    path = tmp_path / "run_x"
    (path / "rows").mkdir(parents=True)
    broken = {k: v for k, v in row("s1", "changing_lane", "idm").items() if k not in (*METRIC_NAMES, "score")}
    broken["metrics_error"] = "KeyError: 'lane'"
    (path / "rows" / "s1.json").write_text(json.dumps(broken))
    (path / "rows" / "s2.json").write_text(json.dumps(row("s2", "changing_lane", "idm", score=0.6)))
    table = aggregate.combine_runs([aggregate.load_run(path)])
    overall = aggregate.paper_table(table).iloc[0]
    assert (overall["ok"], overall["failed"]) == (1, 1)
    assert overall["Score"] == pytest.approx(30.0)
    assert aggregate.failed_rows(table)["error"].tolist() == ["metrics: KeyError: 'lane'"]


def test_paired_differences_to_a_reference_run_by_hand(finished_run, tmp_path, capsys):
    # A second planner on the same four scenarios: +0.0, +1.0, -0.5 and +0.8 (s4 failed for idm: 0).
    other = tmp_path / "run_pdm"
    other.mkdir()
    rows = [row("s1", "changing_lane", "pdm_closed", score=1.0),
            row("s2", "changing_lane", "pdm_closed", score=1.0),
            row("s3", "stopping_with_lead", "pdm_closed", score=0.0, no_ego_at_fault_collisions=0.0),
            row("s4", "stopping_with_lead", "pdm_closed", score=0.8)]
    pd.DataFrame.from_records(rows).to_parquet(other / "results.parquet")
    ids = ["s1", "s2", "s3", "s4"]
    (other / "run.json").write_text(json.dumps({"planner": "pdm_closed", "scenario_ids": ids}))
    out = tmp_path / "r"
    assert main(["report", str(finished_run), str(other), "--out", str(out), "--paired-to", "run_idm"]) == 0
    paired = pd.read_csv(out / "paired.csv")
    overall = paired[paired["group"] == "all"].iloc[0]
    assert overall["n"] == 4
    assert overall["dScore"] == pytest.approx(100 * (0.0 + 1.0 - 0.5 + 0.8) / 4)  # 32.5
    # CR: idm collides in s2 and fails s4 (both count), pdm collides in s3: (0 - 1 + 1 - 1) / 4
    assert overall["dCR"] == pytest.approx(-25.0)
    assert overall["dScore_low"] <= overall["dScore"] <= overall["dScore_high"]
    assert (overall["better"], overall["worse"]) == (2, 1)
    per_type = paired[paired["group"] == "changing_lane"].iloc[0]
    assert per_type["n"] == 2 and per_type["dScore"] == pytest.approx(50.0)
    text = (out / "report.md").read_text()
    assert "## Paired differences to idm [non-reactive, lqr]" in text and "+32.5 [" in text


def _run(tmp_path, name, planner, agents, scores):
    path = tmp_path / name
    path.mkdir()
    rows = [row(f"s{i}", "changing_lane", planner, score=v) | {"agents": agents}
            for i, v in enumerate(scores)]
    pd.DataFrame.from_records(rows).to_parquet(path / "results.parquet")
    ids = [r["scenario_id"] for r in rows]
    (path / "run.json").write_text(json.dumps({"planner": planner, "scenario_ids": ids}))
    return path


def test_each_agent_mode_is_paired_to_its_own_reference(tmp_path):
    # Two references, one per agent mode: the reactive MBAPPE minus the reactive PDM-Closed (+0.2
    # on each scene), the non-reactive one minus the non-reactive PDM-Closed (-0.1), never across.
    runs = [_run(tmp_path, "pdm-nr", "pdm_closed", "non-reactive", [0.5, 0.6]),
            _run(tmp_path, "pdm-r", "pdm_closed", "reactive", [0.1, 0.2]),
            _run(tmp_path, "mb-nr", "mbappe", "non-reactive", [0.4, 0.5]),
            _run(tmp_path, "mb-r", "mbappe", "reactive", [0.3, 0.4])]
    out = tmp_path / "r"
    assert main(["report", *map(str, runs), "--out", str(out),
                 "--paired-to", "pdm-nr", "--paired-to", "pdm-r"]) == 0
    paired = pd.read_csv(out / "paired.csv")
    overall = paired[paired["group"] == "all"].set_index("config")
    assert set(overall.index) == {"mbappe [non-reactive, lqr]", "mbappe [reactive, lqr]"}
    assert overall.loc["mbappe [reactive, lqr]", "reference"] == "pdm_closed [reactive, lqr]"
    assert overall.loc["mbappe [reactive, lqr]", "dScore"] == pytest.approx(20.0)
    assert overall.loc["mbappe [non-reactive, lqr]", "dScore"] == pytest.approx(-10.0)
    assert "minus" in (out / "report.md").read_text()


def test_paired_to_an_unknown_run_fails_before_writing(finished_run, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["report", str(finished_run), "--out", str(out), "--paired-to", "nosuch"]) == 2
    assert "--paired-to nosuch: no run or configuration of that name" in capsys.readouterr().err
    assert not out.exists()


def test_an_option_given_as_the_word_none_is_labelled_so():
    """`--planner-opt prior=none` is stored as null (parse_options turns the word into None); the
    report labelled that run `mbappe(prior=None)`, which no command line spells."""
    row = pd.Series({"planner": "mbappe", "planner_options": json.dumps({"prior": None, "simulations": 64}),
                     "agents": "non-reactive", "controller": "lqr"})
    assert aggregate.config_label(row) == "mbappe(prior=none,simulations=64) [non-reactive, lqr]"
