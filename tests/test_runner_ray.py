"""The Ray back end (``mbappe run --backend ray``) gives the local back end's rows (timing columns
aside), the same fault isolation and the same resume. Skipped where Ray is not installed
(``pip install -e '.[cluster]'``; scripts/setup.sh installs it)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from runner.batch.run import run_batch
from runner.batch.spec import TIMING_COLUMNS, BatchSpec
from runner.loop.closed_loop import RunConfig
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

ray = pytest.importorskip("ray")

STEPS = 171
FAULTS = ["none", "raise", "nan", "shape", "slow", "kill", "segv", "sumo"]
HISTORY_TABLES = ("ego", "agents", "lights", "expert")  # planner.parquet holds timings


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray instance for the module (RayTasks.run reuses a running one)."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="warning",
             log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def scenarios(straight_net, tmp_path_factory):
    cache = tmp_path_factory.mktemp("ray_cache")
    out = []
    for i in range(len(FAULTS)):
        ego = track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 10.0))
        lead = track_from_speeds("lead", (50.0 + 5.0 * i, -1.6), 0.0, np.full(STEPS, 9.0))
        out.append(write_scenario(cache, straight_net, [ego, lead], "ego", ["E0"], log_id=f"log{i}"))
    return out


def assert_same_runs(a, b, ids):
    ra, rb = pd.read_parquet(a / "results.parquet"), pd.read_parquet(b / "results.parquet")
    pd.testing.assert_frame_equal(ra.drop(columns=TIMING_COLUMNS), rb.drop(columns=TIMING_COLUMNS))
    for scenario_id in ids:
        for table in HISTORY_TABLES:
            name = f"histories/{scenario_id}/{table}.parquet"
            fa, fb = a / name, b / name
            assert fa.exists() == fb.exists(), (scenario_id, table)
            if fa.exists():
                assert fa.read_bytes() == fb.read_bytes(), (scenario_id, table)
    return ra


def test_faults_on_ray_give_the_local_rows_and_resume_reruns_only_missing_rows(ray_session, scenarios,
                                                                               tmp_path):
    mapping = ";".join(f"{s.scenario_id}={f}" for s, f in zip(scenarios, FAULTS, strict=True))
    spec = BatchSpec("runner.faults.planners:FaultPlanner", {"fault": mapping, "sleep_s": 1.0},
                     RunConfig(max_ticks=12, planner_timeout=0.4), metrics=False)
    run_batch(scenarios, spec, tmp_path / "local", workers=2, progress=False)
    run_batch(scenarios, spec, tmp_path / "ray", workers=2, progress=False, backend="ray")
    ids = [s.scenario_id for s in scenarios]
    results = assert_same_runs(tmp_path / "local", tmp_path / "ray", ids)
    by_fault = dict(zip(FAULTS, results.sort_values("scenario_id").itertuples(), strict=True))
    assert by_fault["none"].status == "ok"
    assert "killed by SIGKILL" in by_fault["kill"].error and "killed by SIGSEGV" in by_fault["segv"].error
    assert (results["status"] == "failed").sum() == 7  # every fault a row, no task lost
    tasks = [json.loads(line) for line in (tmp_path / "ray" / "ray_tasks.jsonl").read_text().splitlines()]
    assert sorted(t["scenario_id"] for t in tasks) == sorted(ids)  # one task per scenario

    (tmp_path / "ray" / "rows" / f"{ids[0]}.json").unlink()  # as if the driver died before writing it
    run_batch(scenarios, spec, tmp_path / "ray", workers=2, progress=False, backend="ray", resume=True)
    tasks = [json.loads(line) for line in (tmp_path / "ray" / "ray_tasks.jsonl").read_text().splitlines()]
    assert [t["scenario_id"] for t in tasks[len(ids):]] == [ids[0]]
    assert_same_runs(tmp_path / "local", tmp_path / "ray", ids)


@pytest.mark.parametrize("limit", [3, pytest.param(None, marks=pytest.mark.slow)])
def test_smoke_on_ray_equals_smoke_local(ray_session, smoke_cache, tmp_path, limit):
    from sumo_scenarios.catalogue import load_split

    scenarios = load_split("smoke", smoke_cache)[:limit]
    spec = BatchSpec("idm", {}, RunConfig())
    local = run_batch(scenarios, spec, tmp_path / "local", workers=2, progress=False)
    run_batch(scenarios, spec, tmp_path / "ray", workers=2, progress=False, backend="ray")
    assert_same_runs(tmp_path / "local", tmp_path / "ray", [s.scenario_id for s in scenarios])
    assert (local["status"] == "ok").all() and local["score"].notna().all()


def test_an_unreachable_address_is_one_line_before_anything_is_written():
    from mbappe.errors import MbappeError
    from runner.batch.backends.ray_tasks import _check_reachable

    with pytest.raises(MbappeError, match="cannot reach Ray at 127.0.0.1:1"):
        _check_reachable("127.0.0.1:1")
