"""A batch: many scenarios into one run folder, on a back end (``runner.batch.backends``).

Layout of a run folder ``DIR``:
- ``run.json``: the full configuration, seed, scenario ids, package versions, git commit;
- ``rows/<scenario_id>.json``: one result row per finished scenario, written atomically
  (temporary file + rename) by the worker, or by the back end when the worker died;
- ``histories/<scenario_id>/``: ``SimulationHistory.save`` of each scenario that ran;
- ``results.parquet``: every row, gathered when the batch ends (sorted by scenario id).

``run_batch`` owns the folder (lock, run.json, resume and retry, results.parquet); the back end
only runs the scenarios still to do (``runner.batch.worker``: one child process per scenario).
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from contextlib import closing
from dataclasses import replace
from pathlib import Path
from typing import Any

import pandas as pd

from mbappe.errors import MbappeError
from mbappe.paths import writable_dir
from runner.batch.backends import make_backend
from runner.batch.backends.base import Backend
from runner.batch.runfolder import (
    PROVENANCE_COLUMNS,
    RunLock,
    code_version,
    options_hash,
    read_row,
    read_run_json,
    scan_rows,
)
from runner.batch.spec import ROW_COLUMNS, BatchSpec, json_safe, write_json_atomic
from sumo_scenarios.schema import Scenario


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
    root = Path(__file__).resolve().parents[2]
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
    runner_backend = make_backend(backend, workers, address)
    if spec.run.max_ticks is not None and spec.run.max_ticks < 1:
        raise MbappeError(f"--max-ticks must be at least 1, got {spec.run.max_ticks}")
    ids = [s.scenario_id for s in scenarios]
    if len(set(ids)) != len(ids):
        raise MbappeError("the scenario list holds duplicate scenario ids")
    writable_dir(out, "run")
    with RunLock(out):
        return _run_locked(scenarios, spec, out, workers, resume or retry_failed, progress, run_info,
                           retry_failed, allow_code_change, runner_backend)


def _catalogue_version(scenarios: list[Scenario]) -> str:
    from sumo_scenarios.catalogue import catalogue_version

    cache = scenarios[0].cache_dir if scenarios else None
    return catalogue_version(cache) if cache else "unversioned"


def _planner_record(spec: BatchSpec) -> dict[str, str]:
    """``mbappe.planning.planner_record`` of the batch's planner, built (and preflighted) here."""
    return _planner_facts(spec)[0]


def _planner_facts(spec: BatchSpec) -> tuple[dict[str, str], str | None]:
    """The batch's planner, built (and preflighted) once: its record and why it is not
    reproducible (None when it is)."""
    from mbappe.planning import make_planner, planner_nondeterminism, planner_record, preflight_planner

    planner = make_planner(spec.planner, dict(spec.planner_options))
    preflight_planner(planner)
    return planner_record(planner), planner_nondeterminism(planner)


def _selection(config: dict) -> str:
    """How a run chose its scenarios, in words (for a refused --resume)."""
    keys = ("split", "types", "limit", "per_type", "cache_dir")
    parts = [f"{k} {config[k]}" for k in keys if config.get(k) not in (None, [], "")]
    count = len(config.get("scenario_ids") or [])
    return f"{count} scenario{'s' * (count != 1)}" + (f" ({', '.join(parts)})" if parts else "")


def _describe_record(record: dict[str, str]) -> str:
    if not record:
        return "no predictor"
    text = f"predictor {record.get('predictor') or '?'}"
    if record.get("predictor_checkpoint_sha256"):
        text += f" with checkpoint sha256 {record['predictor_checkpoint_sha256']}"
    if record.get("predictor_fallback"):
        text += f" (fallback: {record['predictor_fallback']})"
    return text


def check_resume(previous: dict, config: dict, provenance: dict, run_json: Path,
                 allow_code_change: bool) -> None:
    """What --resume refuses: another configuration, scenario selection, catalogue, predictor or
    checkpoint, or (without ``allow_code_change``) another code version. MbappeError naming run.json."""
    keys = ("planner", "planner_options", "agents", "controller", "seed", "planner_timeout", "max_ticks")
    changed = [k for k in keys if previous["config"].get(k) != json_safe(config.get(k))]
    if changed:
        raise MbappeError(f"{run_json}: --resume with a different configuration ({', '.join(changed)})")
    before = previous["config"].get("scenario_ids")
    if before is not None and list(before) != list(config["scenario_ids"]):
        raise MbappeError(f"{run_json}: --resume with another scenario selection: the run has "
                          f"{_selection(previous['config'])}, this call selects {_selection(config)}; "
                          f"resume with the run's selection or choose another --out")
    recorded = previous.get("provenance", {})
    was = recorded.get("catalogue_version")
    if was is not None and was != provenance["catalogue_version"]:
        raise MbappeError(f"{run_json}: the run was made on catalogue version {was} "
                          f"({previous['config'].get('cache_dir', 'its cache')}), this cache has "
                          f"{provenance['catalogue_version']} ({config.get('cache_dir', '?')}); resuming "
                          f"would mix scenarios of two catalogues: resume with the run's --cache-dir")
    if "planner_record" in recorded and recorded["planner_record"] != provenance["planner_record"]:
        raise MbappeError(f"{run_json}: the run used {_describe_record(recorded['planner_record'])}, this "
                          f"call would use {_describe_record(provenance['planner_record'])}; resuming "
                          f"would mix rows of two predictors: resume with the run's checkpoint or choose "
                          f"another --out")
    was = recorded.get("code_version", "unrecorded")
    if was != provenance["code_version"] and not allow_code_change:
        raise MbappeError(f"{run_json}: the run was started with code version {was}, this code is "
                          f"{provenance['code_version']}; resuming would mix rows of two code versions "
                          f"(pass --allow-code-change to accept that: each row records its code_version)")


def _run_locked(scenarios, spec, out: Path, workers, resume, progress, run_info, retry_failed,
                allow_code_change, backend: Backend) -> pd.DataFrame:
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
    record, nondeterminism = _planner_facts(spec)
    if nondeterminism:
        print(f"mbappe: warning: not reproducible for the same seed: {nondeterminism}", file=sys.stderr)
    provenance = {"code_version": code_version(), "catalogue_version": _catalogue_version(scenarios),
                  "options_hash": options_hash(json_safe(config)), "planner_record": record}
    spec = replace(spec, provenance={k: provenance[k] for k in PROVENANCE_COLUMNS}, planner_record=record)
    started = {"git": _git_commit(), "argv": sys.argv,
               "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if resume and run_json.exists():
        previous = read_run_json(run_json)
        check_resume(previous, config, provenance, run_json, allow_code_change)
        # run.json keeps the start's record; each resume is appended (never rewritten)
        previous.setdefault("resumes", []).append(
            {**started, "code_version": provenance["code_version"], "retry_failed": retry_failed})
        write_json_atomic(run_json, previous)
    else:
        write_json_atomic(run_json, {"config": config, "seed": spec.run.seed, "versions": package_versions(),
                                     "provenance": provenance, **started,
                                     **({"not_reproducible": nondeterminism} if nondeterminism else {})})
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
    try:
        with closing(backend.run(todo, spec, out)) as finished:
            for _ in finished:
                bar.update(1)
    finally:
        bar.close()
    return _write_results(out)


def _write_results(out: Path) -> pd.DataFrame:
    results = gather(out)
    tmp = out / f".results.parquet.tmp{os.getpid()}"
    results.to_parquet(tmp, index=False)
    os.replace(tmp, out / "results.parquet")
    return results
