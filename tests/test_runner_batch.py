"""Batch runs: one process per scenario, rows kept through faults, resume, same seed same files."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from mbappe.errors import MbappeError
from runner.batch.run import run_batch
from runner.batch.spec import TIMING_COLUMNS, BatchSpec
from runner.loop.closed_loop import RunConfig
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171


@pytest.fixture(scope="module")
def scenarios(straight_net, tmp_path_factory):
    """Eight scenarios on the straight road: ego at 10 m/s, a lead a little further each time."""
    cache = tmp_path_factory.mktemp("batch_cache")
    out = []
    for i in range(8):
        ego = track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 10.0))
        lead = track_from_speeds("lead", (50.0 + 5.0 * i, -1.6), 0.0, np.full(STEPS, 9.0))
        out.append(write_scenario(cache, straight_net, [ego, lead], "ego", ["E0"], log_id=f"log{i}"))
    return out


def test_faults_become_failed_rows_and_the_batch_goes_on(scenarios, tmp_path):
    faults = ["none", "raise", "nan", "shape", "slow", "kill", "segv", "sumo"]
    mapping = ";".join(f"{s.scenario_id}={f}" for s, f in zip(scenarios, faults, strict=True))
    spec = BatchSpec("runner.faults.planners:FaultPlanner", {"fault": mapping, "sleep_s": 1.0},
                     RunConfig(max_ticks=12, planner_timeout=0.4), metrics=False)
    results = run_batch(scenarios, spec, tmp_path, workers=2, progress=False)
    by_fault = dict(zip(faults, results.sort_values("scenario_id").itertuples(), strict=True))
    assert len(results) == 8
    assert by_fault["none"].status == "ok" and by_fault["none"].ticks == 12
    assert by_fault["none"].error == ""
    assert (tmp_path / "histories" / scenarios[0].scenario_id / "ego.parquet").exists()
    expected = {"raise": "planner raised at tick 3: RuntimeError: planner failure injected",
                "nan": "non-finite", "shape": "has shape (78,), expected (81,)",
                "slow": "PlannerTimeout: planner exceeded the 0.4 s time limit at tick 3",
                "kill": "killed by SIGKILL mid-scenario", "segv": "killed by SIGSEGV mid-scenario",
                "sumo": "SumoError: SUMO failed at tick 4: FatalTraCIError"}
    for fault, text in expected.items():
        assert by_fault[fault].status == "failed"
        # the tick it failed at (the SUMO call after the planner's tick 3 is tick 4's)
        assert by_fault[fault].ticks == {"kill": 0, "segv": 0, "sumo": 4}.get(fault, 3)
        assert text in by_fault[fault].error, (fault, by_fault[fault].error)
    stored = pd.read_parquet(tmp_path / "results.parquet")
    assert stored["status"].tolist() == results["status"].tolist()


def test_rows_are_kept_and_resume_finishes_the_run(scenarios, tmp_path):
    spec = BatchSpec("log_replay", {}, RunConfig(max_ticks=8, controller="perfect"), metrics=False)
    chosen = scenarios[:2]
    run_batch(chosen, spec, tmp_path, workers=2, progress=False)
    rows = tmp_path / "rows"
    kept = rows / f"{chosen[0].scenario_id}.json"
    kept_mtime = kept.stat().st_mtime_ns
    (rows / f"{chosen[1].scenario_id}.json").unlink()  # as if the run had been killed before it ended
    with pytest.raises(MbappeError, match="--resume"):
        run_batch(chosen, spec, tmp_path, progress=False)
    results = run_batch(chosen, spec, tmp_path, resume=True, progress=False)
    assert results["scenario_id"].tolist() == sorted(s.scenario_id for s in chosen)
    assert (results["status"] == "ok").all()
    assert kept.stat().st_mtime_ns == kept_mtime  # finished rows are not run again
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["config"]["planner"] == "log_replay" and run["seed"] == 0
    assert run["config"]["scenario_ids"] == [s.scenario_id for s in chosen]
    assert "numpy" in run["versions"] and "commit" in run["git"]
    changed = BatchSpec("log_replay", {}, RunConfig(max_ticks=8, controller="lqr"), metrics=False)
    with pytest.raises(MbappeError, match="different configuration"):
        run_batch(chosen, changed, tmp_path, resume=True, progress=False)


def test_same_seed_gives_identical_result_files(scenarios, tmp_path):
    spec = BatchSpec("idm", {}, RunConfig(max_ticks=20, agents="reactive", seed=7))
    first = run_batch(scenarios[:2], spec, tmp_path / "a", workers=2, progress=False)
    second = run_batch(scenarios[:2], spec, tmp_path / "b", workers=1, progress=False)
    pd.testing.assert_frame_equal(first.drop(columns=TIMING_COLUMNS), second.drop(columns=TIMING_COLUMNS))
    assert (first["status"] == "ok").all()
    for scenario in scenarios[:2]:
        for table in ("ego", "agents", "lights", "expert"):
            a = tmp_path / "a" / "histories" / scenario.scenario_id / f"{table}.parquet"
            b = tmp_path / "b" / "histories" / scenario.scenario_id / f"{table}.parquet"
            assert a.read_bytes() == b.read_bytes(), table


def test_cli_runs_a_split(scenarios, tmp_path):
    from runner.cli.main import main
    from sumo_scenarios.catalogue import scenarios_table, write_split

    cache = scenarios[0].cache_dir
    pa.parquet.write_table(scenarios_table(scenarios), f"{cache}/catalogue.parquet")
    write_split(cache, "smoke", scenarios[:2])
    out = tmp_path / "run"
    argv = ["run", "--planner", "constant_velocity", "--split", "smoke", "--cache-dir", cache,
            "--out", str(out), "--max-ticks", "5", "--no-progress", "--limit", "1"]
    assert main(argv) == 0
    results = pd.read_parquet(out / "results.parquet")
    assert results["scenario_id"].tolist() == [scenarios[0].scenario_id]
    assert results["status"].tolist() == ["ok"]
    assert main(["run", "--planner", "nope", "--split", "smoke", "--cache-dir", cache]) == 2
    bad_option = ["run", "--planner", "idm", "--split", "smoke", "--cache-dir", cache, "--planner-opt", "x=1"]
    assert main(bad_option) == 2


def test_a_time_budget_run_says_it_is_not_reproducible(scenarios, tmp_path, capsys):
    """MBAPPE with ``time_budget_ms`` stops its search on the wall clock: the run warns, run.json
    keeps why, and the report says so (a run without a budget carries no such note)."""
    from reports.cli import write_report

    spec = BatchSpec("mbappe", {"time_budget_ms": 5.0, "predictor": "constant_velocity"},
                     RunConfig(max_ticks=3, controller="perfect"), metrics=True)
    run_batch(scenarios[:1], spec, tmp_path / "budget", workers=1, progress=False)
    assert "not reproducible for the same seed: time_budget_ms=5" in capsys.readouterr().err
    run = json.loads((tmp_path / "budget" / "run.json").read_text())
    assert "wall clock" in run["not_reproducible"]
    plain = BatchSpec("log_replay", {}, RunConfig(max_ticks=3, controller="perfect"), metrics=True)
    run_batch(scenarios[:1], plain, tmp_path / "plain", workers=1, progress=False)
    assert "not_reproducible" not in json.loads((tmp_path / "plain" / "run.json").read_text())
    files = write_report([str(tmp_path / "budget"), str(tmp_path / "plain")], tmp_path / "report")
    text = files["markdown"].read_text()
    assert text.count("Not reproducible for the same seed") == 1 and "budget (time_budget_ms=5" in text
