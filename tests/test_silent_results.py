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


# -- 4, 5, 7: run folders: --resume mixes nothing, --out holds nothing else ---------------------


def make_cache(root, net, version: str | None = None, n: int = 3):
    """Scenarios on the straight road as the splits 'smoke' (all) and 'real' (all but the first),
    logs with checksums, the catalogue stamped with ``version`` when given."""
    import hashlib

    import pyarrow.parquet as pq

    from sumo_scenarios.catalogue import scenarios_table, write_split
    from sumo_scenarios.synthetic import track_from_speeds, write_scenario

    scenarios = []
    for i in range(n):
        ego = track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(171, 10.0))
        lead = track_from_speeds("lead", (50.0 + 5.0 * i, -1.6), 0.0, np.full(171, 9.0))
        scenario = write_scenario(root, net, [ego, lead], "ego", ["E0"], log_id=f"log{i}")
        meta_path = root / "logs" / f"log{i}" / "meta.json"
        meta = json.loads(meta_path.read_text())
        meta["checksums"] = {name: hashlib.sha256((meta_path.parent / name).read_bytes()).hexdigest()
                             for name in ("objects.parquet", "agents.parquet", "lights.parquet")}
        meta_path.write_text(json.dumps(meta))
        scenarios.append(scenario)
    table = scenarios_table(scenarios)
    if version:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               b"catalogue_version": version.encode()})
    pq.write_table(table, root / "catalogue.parquet")
    write_split(root, "smoke", scenarios)
    write_split(root, "real", scenarios[1:])
    return root


@pytest.fixture
def caches(straight_net, tmp_path):
    return (make_cache(tmp_path / "cacheA", straight_net, "vA"),
            make_cache(tmp_path / "cacheB", straight_net, "vB"))


def run(cache, out, *extra, planner="constant_velocity"):
    return ["run", "--planner", planner, "--cache-dir", str(cache), "--out", str(out), "--max-ticks", "4",
            "--no-progress", *extra]


def snapshot(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()} if folder.exists() else None


def test_resume_refuses_another_selection_or_catalogue(caches, tmp_path, capsys):
    a, b = caches
    out = tmp_path / "run"
    assert main(run(a, out, "--split", "smoke", "--limit", "1")) == 0
    (out / "rows" / "log0-ego-20.json").unlink()  # as if killed: something to resume
    before = snapshot(out)
    capsys.readouterr()
    assert main(run(a, out, "--split", "real", "--limit", "2", "--resume")) == 2  # was: 'pending -2'
    line = one_error_line(capsys)
    assert f"{out / 'run.json'}: --resume with another scenario selection" in line
    assert "1 scenario (split smoke, limit 1" in line and "2 scenarios (split real, limit 2" in line
    assert main(run(b, out, "--split", "smoke", "--limit", "1", "--retry-failed")) == 2  # another build
    line = one_error_line(capsys)
    assert "catalogue version vA" in line and "this cache has vB" in line and "--cache-dir" in line
    assert snapshot(out) == before
    assert main(run(a, out, "--split", "smoke", "--limit", "1", "--resume")) == 0  # the run's own: fine


def test_run_out_must_be_a_run_folder_new_or_empty(caches, tmp_path, capsys):
    a, _ = caches
    study, mine = tmp_path / "study", tmp_path / "mine"
    study.mkdir()
    (study / "study.json").write_text(json.dumps({"study": "paper-comparison"}))
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    cases = [
        (run(a, study, "--split", "smoke"), f"{study}: a study folder (study.json), not a run folder"),
        (run(a, mine, "--split", "smoke"), f"{mine}: not empty and not a run folder (holds notes.txt)"),
        (run(a, mine, "--split", "smoke", "--resume"), f"{mine}: is not a run folder (no run.json)"),
        (run(a, tmp_path / "none", "--split", "smoke", "--resume"), "none: does not exist: there is no run"),
        (run(a, tmp_path / "none", "--split", "smoke", "--retry-failed"), "none: does not exist"),
    ]
    before = snapshot(tmp_path)
    for argv, expected in cases:
        assert main(argv) == 2, argv
        assert expected in one_error_line(capsys)
    assert snapshot(tmp_path) == before  # no lock file, no run.json, no folder


def test_study_out_cannot_be_a_run_folder(caches, tmp_path, capsys):
    a, _ = caches
    out = tmp_path / "run"
    assert main(run(a, out, "--split", "smoke", "--limit", "1")) == 0
    before = snapshot(out)
    capsys.readouterr()
    assert main(["study", "paper-comparison", "--only", "idm", "--split", "smoke", "--cache-dir", str(a),
                 "--out", str(out), "--max-ticks", "4", "--no-progress"]) == 2
    assert f"{out}: a run folder (run.json or rows/), not a study folder" in one_error_line(capsys)
    assert snapshot(out) == before


def test_study_resume_on_another_catalogue_runs_nothing(caches, tmp_path, capsys, monkeypatch):
    from test_study import TINY

    from runner.studies import definitions

    monkeypatch.setitem(definitions.STUDIES, "tiny", TINY)
    a, b = caches
    out = tmp_path / "study"

    def study(cache, *extra):
        return ["study", "tiny", "--split", "smoke", "--cache-dir", str(cache), "--out", str(out),
                "--max-ticks", "4", "--controller", "perfect", "--no-progress", *extra]

    assert main(study(a, "--only", "replay")) == 0
    before = snapshot(out)
    capsys.readouterr()
    assert main(study(b, "--resume")) == 2  # was: cv run on the other catalogue beside replay's rows
    line = one_error_line(capsys)
    assert "catalogue version vA" in line and "this cache has vB" in line
    assert snapshot(out) == before and not (out / "cv").exists()


# -- 4, 8: the predictor actually used is recorded, and --resume checks its checkpoint ----------


def _checkpoint(path, tag: str):
    import torch

    from mbappe.predictors.learned import DEFAULT_CHECKPOINT

    payload = torch.load(DEFAULT_CHECKPOINT, map_location="cpu", weights_only=True)
    payload.setdefault("training", {})["tag"] = tag  # the same model, another file (as if retrained)
    torch.save(payload, path)
    return path


def test_rows_record_the_checkpoint_and_resume_refuses_another(caches, tmp_path, capsys):
    from mbappe.predictors.learned import checkpoint_sha256

    a, _ = caches
    weights = _checkpoint(tmp_path / "weights.pt", "first")
    first = checkpoint_sha256(weights)
    out = tmp_path / "run"
    argv = run(a, out, "--split", "smoke", "--limit", "2", "--planner-opt", f"checkpoint={weights}",
               planner="learned")
    assert main(argv) == 0
    record = json.loads((out / "run.json").read_text())["provenance"]["planner_record"]
    assert record == {"predictor": "learned", "predictor_checkpoint_sha256": first}
    row = json.loads((out / "rows" / "log1-ego-20.json").read_text())
    assert row["predictor"] == "learned" and row["predictor_checkpoint_sha256"] == first
    assert pd.read_parquet(out / "results.parquet")["predictor_checkpoint_sha256"].tolist() == [first] * 2
    (out / "rows" / "log1-ego-20.json").unlink()
    _checkpoint(weights, "retrained")  # the same path, other weights
    before = snapshot(out)
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 2
    line = one_error_line(capsys)
    assert f"the run used predictor learned with checkpoint sha256 {first}" in line
    assert f"would use predictor learned with checkpoint sha256 {checkpoint_sha256(weights)}" in line
    assert snapshot(out) == before


def test_a_fallback_predictor_is_recorded_and_an_explicit_one_is_an_error(tmp_path, monkeypatch):
    from mbappe.errors import MbappeError
    from mbappe.planning import make_planner, planner_record, preflight_planner
    from mbappe.predictors import learned
    from runner.batch.run import _planner_record
    from runner.batch.spec import BatchSpec, base_row

    bad = tmp_path / "learned.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    monkeypatch.setattr(learned, "DEFAULT_CHECKPOINT", bad)  # the shipped checkpoint is damaged
    planner = make_planner("mbappe", {})
    preflight_planner(planner)  # falls back, with a warning
    record = planner_record(planner)
    assert record["predictor"] == "constant_velocity"  # was: nowhere (run.json, rows said nothing)
    assert "default predictor 'learned' unavailable" in record["predictor_fallback"]
    assert str(bad) in record["predictor_fallback"]
    spec = BatchSpec("mbappe", {})
    assert _planner_record(spec) == record  # what run.json keeps and resume checks
    from dataclasses import replace

    from sumo_scenarios.schema import Scenario

    scenario = Scenario("s", "changing_lane", (), "m", "log", "ego", 0)
    row = base_row(scenario, replace(spec, planner_record=record))  # a WorkerDied row too
    assert row["predictor"] == "constant_velocity"
    with pytest.raises(MbappeError, match="not a readable predictor checkpoint"):
        preflight_planner(make_planner("mbappe", {"predictor": "learned"}))  # asked for: no fallback


# -- 6. report and view read rows/ when it is newer than results.parquet ------------------------


def test_report_and_view_read_the_rows_of_an_interrupted_resume(tmp_path, capsys):
    import os

    from test_report import row

    from reports import aggregate

    out = tmp_path / "run"
    (out / "rows").mkdir(parents=True)
    old = [row("s1", "changing_lane", "idm", score=0.0, status="failed")]
    pd.DataFrame.from_records(old).to_parquet(out / "results.parquet")
    (out / "run.json").write_text(json.dumps({"config": {"planner": "idm", "scenario_ids": ["s1", "s2"]}}))
    gathered = (out / "results.parquet").stat().st_mtime
    for scenario_id in ("s1", "s2"):  # --retry-failed reran s1 and ran s2, then was killed
        path = out / "rows" / f"{scenario_id}.json"
        path.write_text(json.dumps(row(scenario_id, "changing_lane", "idm", score=1.0)))
        os.utime(path, (gathered + 5, gathered + 5))
    run = aggregate.load_run(out)
    assert run.source == "rows/*.json" and sorted(run.rows["scenario_id"]) == ["s1", "s2"] and not run.pending
    report = tmp_path / "report"
    assert main(["report", str(out), "--out", str(report)]) == 0
    assert pd.read_csv(report / "summary.csv")["Score"].tolist() == [100.0]  # was 0: the old parquet
    # a finished run (results.parquet gathered after its last row) is still read from the parquet
    pd.DataFrame.from_records([row(i, "changing_lane", "idm", score=0.5) for i in ("s1", "s2")]).to_parquet(
        out / "results.parquet")
    os.utime(out / "results.parquet", (gathered + 10, gathered + 10))
    assert aggregate.load_run(out).source == "results.parquet"
