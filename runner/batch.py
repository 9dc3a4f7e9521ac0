"""Batch runs: one worker process per running scenario, rows saved as scenarios end.

Layout of a run folder ``DIR``:
- ``run.json``: the full configuration, seed, scenario ids, package versions, git commit;
- ``rows/<scenario_id>.json``: one result row per finished scenario, written atomically
  (temporary file + rename) by the worker, or by the parent when the worker died;
- ``histories/<scenario_id>/``: ``SimulationHistory.save`` of each scenario that ran;
- ``results.parquet``: every row, gathered when the batch ends (sorted by scenario id).

libsumo holds one simulation per process, so each scenario runs in its own process (started by
a ``forkserver`` that has the heavy modules imported once; ``spawn`` where forkserver is not
available). The parent only waits on process sentinels: a worker that is killed (SIGKILL, OOM,
a SUMO segfault) becomes a ``failed`` row and the batch goes on.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import platform
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mbappe.errors import MbappeError
from mbappe.paths import writable_dir
from runner.closed_loop import RunConfig
from runner.runfolder import (
    PROVENANCE_COLUMNS,
    RunLock,
    code_version,
    die_with_parent,
    hold_worker_lock,
    options_hash,
    read_row,
    read_run_json,
    scan_rows,
)
from sumo_scenarios.schema import Scenario

ROW_COLUMNS = ["scenario_id", "scenario_type", "map", "planner", "planner_options", "agents", "controller",
               "seed", "status", "error", "ticks", "wall_s", "plan_time_mean_ms", "plan_time_p50_ms",
               "plan_time_p95_ms", "plan_time_max_ms", *PROVENANCE_COLUMNS]
TIMING_COLUMNS = ["wall_s", "plan_time_mean_ms", "plan_time_p50_ms", "plan_time_p95_ms", "plan_time_max_ms"]
# Imported once by the forkserver, so each scenario's worker starts warm (reports.metrics pulls in
# scipy.signal: 1.4 s per worker otherwise). Missing modules are skipped by multiprocessing.
PRELOAD = ["numpy", "pandas", "pyarrow", "pyarrow.parquet", "shapely", "libsumo", "runner.closed_loop",
           "sumo_scenarios.catalogue", "mbappe.planners.log_replay", "mbappe.planners.constant_velocity",
           "mbappe.planners.idm", "reports.metrics", "runner.worker_warmup"]


@dataclass(frozen=True)
class BatchSpec:
    planner: str
    planner_options: dict[str, Any] = field(default_factory=dict)
    run: RunConfig = field(default_factory=RunConfig)
    metrics: bool = True  # score each history with reports.metrics (when that module exists)
    provenance: dict[str, str] = field(default_factory=dict)  # PROVENANCE_COLUMNS, set by run_batch


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_json_atomic(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(_json_safe(payload), indent=1, sort_keys=False))
    os.replace(tmp, path)


def _base_row(scenario: Scenario, spec: BatchSpec) -> dict[str, Any]:
    return {"scenario_id": scenario.scenario_id, "scenario_type": scenario.scenario_type,
            "map": scenario.map_id, "planner": spec.planner,
            "planner_options": json.dumps(spec.planner_options, sort_keys=True),
            "agents": spec.run.agents, "controller": spec.run.controller, "seed": spec.run.seed,
            "status": "failed", "error": "", "ticks": 0, "wall_s": float("nan"),
            "plan_time_mean_ms": float("nan"), "plan_time_p50_ms": float("nan"),
            "plan_time_p95_ms": float("nan"), "plan_time_max_ms": float("nan"),
            **{k: spec.provenance.get(k, "") for k in PROVENANCE_COLUMNS}}


def _metrics(history) -> dict[str, Any]:
    """reports.metrics.evaluate, when the metrics module exists (imported lazily)."""
    try:
        from reports.metrics import evaluate
    except ImportError:
        return {}
    from mbappe.map.roadmap import RoadMap

    return dict(evaluate(history, RoadMap.load(history.net_file)))


def run_one(scenario: Scenario, spec: BatchSpec, out_dir: str) -> dict[str, Any]:
    """Run one scenario and write its row (and history). Never raises for a scenario failure."""
    from runner.closed_loop import run_scenario

    out = Path(out_dir)
    row = _base_row(scenario, spec)
    started = time.perf_counter()
    try:
        run = RunConfig(**{**spec.run.as_dict(), "planner_options": dict(spec.planner_options)})
        history = run_scenario(scenario, spec.planner, run)
        history.save(out / "histories" / scenario.scenario_id)
        plan_ms = history.planner["plan_time_s"].to_numpy(float) * 1e3
        row.update(status="ok", ticks=int(len(plan_ms)))
        if len(plan_ms):
            row.update(plan_time_mean_ms=float(plan_ms.mean()),
                       plan_time_p50_ms=float(np.percentile(plan_ms, 50)),
                       plan_time_p95_ms=float(np.percentile(plan_ms, 95)),
                       plan_time_max_ms=float(plan_ms.max()))
        try:
            if spec.metrics:
                row.update(_metrics(history))
        except Exception as exc:  # the run itself is fine: keep it, say why the metrics are missing
            row["metrics_error"] = f"{type(exc).__name__}: {exc}"
    except Exception as exc:
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}".splitlines()[0][:2000],
                   ticks=int(getattr(exc, "ticks_done", 0)))
    row["wall_s"] = time.perf_counter() - started
    write_json_atomic(out / "rows" / f"{scenario.scenario_id}.json", row)
    return row


def _worker(scenario: Scenario, spec: BatchSpec, out_dir: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops workers
    die_with_parent()
    hold_worker_lock(out_dir)
    run_one(scenario, spec, out_dir)


def _context():
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per worker process
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_importable(PRELOAD))
        return ctx
    return mp.get_context("spawn")


def _importable(modules: list[str]) -> list[str]:
    """The modules that import here: the forkserver skips a missing module but dies on any other
    import error (a module being edited), which would stop every worker."""
    import importlib

    fine = []
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception:  # any failure: leave it to the worker, which reports it per scenario
            continue
        fine.append(name)
    return fine


def _death_message(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"WorkerDied: the worker process was killed by {name} mid-scenario"
    return f"WorkerDied: the worker process exited with code {exitcode} before writing its result"


def finished_ids(out_dir: Path) -> set[str]:
    rows = out_dir / "rows"
    return {p.stem for p in rows.glob("*.json")} if rows.exists() else set()


def gather(out_dir: Path) -> pd.DataFrame:
    """Every row of the run folder as a DataFrame (ROW_COLUMNS first, then the metrics)."""
    rows = [read_row(p) for p in sorted((out_dir / "rows").glob("*.json"))]
    if not rows:
        return pd.DataFrame(columns=ROW_COLUMNS)
    frame = pd.DataFrame(rows)
    extra = [c for c in frame.columns if c not in ROW_COLUMNS]
    # reindex: rows written before the provenance columns existed lack them
    frame = frame.reindex(columns=ROW_COLUMNS + extra).sort_values("scenario_id").reset_index(drop=True)
    for column in PROVENANCE_COLUMNS:
        frame[column] = frame[column].astype(object).where(frame[column].notna(), "").astype(str)
    for column in ("wall_s", "plan_time_mean_ms", "plan_time_p50_ms", "plan_time_p95_ms", "plan_time_max_ms"):
        frame[column] = frame[column].astype(float)
    frame["error"] = frame["error"].fillna("").astype(str)
    return frame


def _git_commit() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": "", "dirty": None}
    return {"commit": commit, "dirty": dirty}


def package_versions() -> dict[str, str]:
    from importlib import metadata

    versions = {"python": platform.python_version()}
    for name in ("mbappe-sumo", "numpy", "pandas", "pyarrow", "shapely", "sumolib", "libsumo", "eclipse-sumo",
                 "torch", "scipy"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return versions


BACKENDS = ("local", "ray")


def run_batch(scenarios: list[Scenario], spec: BatchSpec, out_dir, workers: int = 1, resume: bool = False,
              progress: bool = True, run_info: dict[str, Any] | None = None, retry_failed: bool = False,
              allow_code_change: bool = False, backend: str = "local",
              address: str | None = None) -> pd.DataFrame:
    """Run every scenario (``workers`` at a time: local processes, or Ray tasks with
    ``backend="ray"``) and return the gathered rows. ``retry_failed`` implies ``resume`` and runs
    the failed rows again (the old ones are kept under ``retried/``). The folder is locked for the
    whole run."""
    out = Path(out_dir)
    if workers < 1:
        raise MbappeError(f"--workers must be at least 1, got {workers}")
    if backend not in BACKENDS:
        raise MbappeError(f"unknown back end '{backend}' (choose from {', '.join(BACKENDS)})")
    if spec.run.max_ticks is not None and spec.run.max_ticks < 1:
        raise MbappeError(f"--max-ticks must be at least 1, got {spec.run.max_ticks}")
    ids = [s.scenario_id for s in scenarios]
    if len(set(ids)) != len(ids):
        raise MbappeError("the scenario list holds duplicate scenario ids")
    writable_dir(out, "run")
    with RunLock(out):
        return _run_locked(scenarios, spec, out, workers, resume or retry_failed, progress, run_info,
                           retry_failed, allow_code_change, backend, address)


def _catalogue_version(scenarios: list[Scenario]) -> str:
    from sumo_scenarios.catalogue import catalogue_version

    cache = scenarios[0].cache_dir if scenarios else None
    return catalogue_version(cache) if cache else "unversioned"


def _run_locked(scenarios, spec, out: Path, workers, resume, progress, run_info, retry_failed,
                allow_code_change, backend, address) -> pd.DataFrame:
    ids = [s.scenario_id for s in scenarios]
    rows, corrupt = scan_rows(out)
    run_json = out / "run.json"
    if not resume and (rows or corrupt or run_json.exists()):
        count = len(rows) + len(corrupt)
        held = f"{count} result row{'s' * (count != 1)}" if count else "the run.json of another run"
        raise MbappeError(f"{out} already holds {held}: pass --resume to finish that run, "
                          f"or choose another --out")
    config = {**spec.run.as_dict(), "planner": spec.planner, "planner_options": spec.planner_options,
              "workers": workers, "scenario_ids": ids, **(run_info or {})}
    provenance = {"code_version": code_version(), "catalogue_version": _catalogue_version(scenarios),
                  "options_hash": options_hash(_json_safe(config))}
    spec = replace(spec, provenance=provenance)
    started = {"git": _git_commit(), "argv": sys.argv,
               "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if resume and run_json.exists():
        previous = read_run_json(run_json)
        keys = ("planner", "planner_options", "agents", "controller", "seed", "planner_timeout", "max_ticks")
        changed = [k for k in keys if previous["config"].get(k) != _json_safe(config.get(k))]
        if changed:
            raise MbappeError(f"{run_json}: --resume with a different configuration ({', '.join(changed)})")
        was = previous.get("provenance", {}).get("code_version", "unrecorded")
        if was != provenance["code_version"] and not allow_code_change:
            raise MbappeError(f"{run_json}: the run was started with code version {was}, this code is "
                              f"{provenance['code_version']}; resuming would mix rows of two code versions "
                              f"(pass --allow-code-change to accept that: each row records its code_version)")
        # run.json keeps the start's record; each resume is appended (never rewritten)
        previous.setdefault("resumes", []).append(
            {**started, "code_version": provenance["code_version"], "retry_failed": retry_failed})
        write_json_atomic(run_json, previous)
    else:
        write_json_atomic(run_json, {"config": config, "seed": spec.run.seed, "versions": package_versions(),
                                     "provenance": provenance, **started})
    for scenario_id, problem in corrupt.items():  # no valid result: run it again (the row is replaced)
        print(f"mbappe: {problem.split(';')[0]}: running {scenario_id} again", file=sys.stderr)
    done = set(rows)
    if retry_failed:
        for scenario_id in sorted(i for i, row in rows.items() if row.get("status") != "ok"):
            (out / "retried").mkdir(exist_ok=True)
            tries = len(list((out / "retried").glob(f"{scenario_id}.*.json")))
            kept = out / "retried" / f"{scenario_id}.{tries}.json"
            os.replace(out / "rows" / f"{scenario_id}.json", kept)
            done.discard(scenario_id)
    todo = [s for s in scenarios if s.scenario_id not in done]
    from tqdm import tqdm

    bar = tqdm(total=len(scenarios), initial=len(scenarios) - len(todo), disable=not progress,
               unit="scenario", desc=f"{spec.planner}", file=sys.stderr)
    if backend == "ray":
        from runner.ray_backend import run_on_ray

        try:
            run_on_ray(todo, spec, out, workers=workers, bar=bar, address=address)
        finally:
            bar.close()
        return _write_results(out)
    ctx = _context()
    running: dict[int, tuple[Any, Scenario]] = {}
    queue = list(todo)
    try:
        while queue or running:
            while queue and len(running) < workers:
                scenario = queue.pop(0)
                process = ctx.Process(target=_worker, args=(scenario, spec, str(out)),
                                      name=f"mbappe-{scenario.scenario_id}")
                try:
                    process.start()
                except Exception as exc:  # no worker (fork failed, forkserver gone): a failed row
                    row = _base_row(scenario, spec)
                    row["error"] = (f"WorkerDied: could not start the worker process: "
                                    f"{type(exc).__name__}: {exc}")
                    write_json_atomic(out / "rows" / f"{scenario.scenario_id}.json", row)
                    bar.update(1)
                    continue
                running[process.sentinel] = (process, scenario)
            for sentinel in wait(list(running), timeout=1.0):
                process, scenario = running.pop(sentinel)
                process.join()
                row_path = out / "rows" / f"{scenario.scenario_id}.json"
                if not row_path.exists():
                    row = _base_row(scenario, spec)
                    row["error"] = _death_message(process.exitcode)
                    write_json_atomic(row_path, row)
                bar.update(1)
    except KeyboardInterrupt:
        for process, _ in running.values():
            process.terminate()
        for process, _ in running.values():
            process.join(5)
        raise
    finally:
        bar.close()
    return _write_results(out)


def _write_results(out: Path) -> pd.DataFrame:
    results = gather(out)
    tmp = out / f".results.parquet.tmp{os.getpid()}"
    results.to_parquet(tmp, index=False)
    os.replace(tmp, out / "results.parquet")
    return results
