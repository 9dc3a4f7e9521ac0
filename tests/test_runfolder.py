"""Run-folder guards (runner/batch/runfolder.py), mbappe compare, and the soak's fault plan."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from mbappe.errors import MbappeError
from runner.batch.runfolder import RunLock, code_version, options_hash, scan_rows


def test_a_new_driver_waits_for_workers_of_a_killed_one(tmp_path):
    # a worker of a killed driver still finishing its scenario holds the shared lock for 1.5 s
    worker = subprocess.Popen([sys.executable, "-c",
                               "import time; from runner.batch.runfolder import hold_worker_lock; "
                               f"hold_worker_lock({str(tmp_path)!r}); print('held', flush=True); "
                               "time.sleep(1.5)"],
                              stdout=subprocess.PIPE, text=True)
    assert worker.stdout.readline().strip() == "held"
    started = time.perf_counter()
    with RunLock(tmp_path):
        waited = time.perf_counter() - started
    worker.wait()
    assert waited > 0.8


def test_the_run_lock_is_exclusive_and_dropped_on_exit(tmp_path):
    with RunLock(tmp_path):
        with pytest.raises(MbappeError, match="another mbappe run"):
            RunLock(tmp_path).__enter__()
    with RunLock(tmp_path):  # free again
        pass


def test_provenance_hashes_are_stable():
    assert code_version() == code_version() and len(code_version()) == 16
    a = options_hash({"planner": "idm", "planner_options": {}, "seed": 0, "workers": 1})
    # workers is not an option of the result
    assert a == options_hash({"planner": "idm", "planner_options": {}, "seed": 0, "workers": 8})
    assert a != options_hash({"planner": "idm", "planner_options": {}, "seed": 1})


def test_scan_rows_separates_corrupt_rows(tmp_path):
    (tmp_path / "rows").mkdir()
    (tmp_path / "rows" / "a.json").write_text(json.dumps({"scenario_id": "a", "status": "ok"}))
    (tmp_path / "rows" / "b.json").write_text('{"scenario_id": "b", "sta')
    (tmp_path / "rows" / "c.json").write_text("[1, 2]")
    rows, corrupt = scan_rows(tmp_path)
    assert list(rows) == ["a"] and sorted(corrupt) == ["b", "c"]
    assert "b.json: corrupt result row" in corrupt["b"] and "not a result row" in corrupt["c"]


def test_compare_finds_a_changed_row(tmp_path, capsys):
    from runner.cli.main import main

    for name, score in (("a", 0.5), ("b", 0.5), ("c", 0.25)):
        (tmp_path / name / "rows").mkdir(parents=True)
        row = {"scenario_id": "s1", "status": "ok", "error": "", "score": score,
               "wall_s": {"a": 1.0}.get(name, 9.0)}
        (tmp_path / name / "rows" / "s1.json").write_text(json.dumps(row))
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 0  # wall_s is timing
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "c")]) == 1
    assert "s1 score: 0.5 != 0.25" in capsys.readouterr().out


def test_the_soak_plans_a_tenth_of_faults_and_reads_each_cause(tmp_path, monkeypatch):
    import runner.faults.soak as soak
    from sumo_scenarios.schema import Scenario

    base = [Scenario(scenario_id=f"s{i}", scenario_type="hand_made", types=("hand_made",), map_id="m",
                     log_id="l", ego_id="e", start_step=20, duration_steps=150, route_edges=("E0",))
            for i in range(7)]
    monkeypatch.setattr("sumo_scenarios.catalogue.load_split", lambda split, cache_dir=None: base)
    scenarios = soak.soak_scenarios("smoke", 140, 0.1)
    ids = [s.scenario_id for s in scenarios]
    assert len(set(ids)) == 140
    faults = [i.rsplit("~", 1)[1] for i in ids]
    assert sum(f != "none" for f in faults) == 14
    assert sorted(set(faults) - {"none"}) == sorted(soak.SOAK_FAULTS)
    assert soak._cause("WorkerDied: the worker process was killed by SIGSEGV mid-scenario") == "segv"
    assert soak._cause("PlannerTimeout: planner exceeded the 0.5 s time limit at tick 3") == "timeout"
