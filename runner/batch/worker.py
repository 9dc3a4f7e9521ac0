"""One scenario in its own child process, shared by every back end.

libsumo holds one simulation per process, so each scenario runs in a child started by a
``forkserver`` that has the heavy modules imported once (``PRELOAD``; ``spawn`` where forkserver
is not available). The child runs the closed loop, scores the history and writes the row and
the history into the run folder; a child that dies (SIGKILL, OOM, a SUMO segfault) leaves no
row, and the back end writes a ``WorkerDied`` row in its place (``death_message``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np

from runner.batch.runfolder import die_with_parent, hold_worker_lock
from runner.batch.spec import BatchSpec, base_row, row_path, write_failed_row, write_json_atomic
from runner.loop.closed_loop import RunConfig
from sumo_scenarios.schema import Scenario

# Imported once by the forkserver, so each scenario's worker starts warm (reports.metrics pulls in
# scipy.signal: 1.4 s per worker otherwise). Missing modules are skipped by multiprocessing.
PRELOAD = ["numpy", "pandas", "pyarrow", "pyarrow.parquet", "shapely", "libsumo", "runner.loop.closed_loop",
           "sumo_scenarios.catalogue", "mbappe.planners.log_replay", "mbappe.planners.constant_velocity",
           "mbappe.planners.idm", "reports.metrics", "runner.batch.warmup"]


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
    from mbappe.planning import make_planner, planner_record
    from runner.loop.closed_loop import run_scenario

    out = Path(out_dir)
    row = base_row(scenario, spec)
    started = time.perf_counter()
    planner = None
    try:
        run = RunConfig(**{**spec.run.as_dict(), "planner_options": dict(spec.planner_options)})
        planner = make_planner(spec.planner, run.planner_options)
        history = run_scenario(scenario, planner, run)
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
        partial = getattr(exc, "partial_history", None)  # the ticks before a planner failure
        if partial is not None:
            try:
                partial.save(out / "histories" / scenario.scenario_id)
            except Exception:  # noqa: BLE001 - the row reports the failure either way
                pass
    if planner is not None:  # what this worker's planner used (a fallback predictor included)
        try:
            row.update(planner_record(planner))
        except Exception as exc:  # noqa: BLE001 - the row still lands, saying why
            row["planner_record_error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - started
    write_json_atomic(row_path(out, scenario.scenario_id), row)
    return row


def child_main(scenario: Scenario, spec: BatchSpec, out_dir: str) -> None:
    """The entry point of a scenario's child process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops workers
    die_with_parent()
    hold_worker_lock(out_dir)
    run_one(scenario, spec, out_dir)


def process_context():
    """The multiprocessing context the children start from (forkserver with PRELOAD, else spawn)."""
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


def start_child(ctx, scenario: Scenario, spec: BatchSpec, out_dir: Path):
    """Start the child of ``scenario``; None (and a failed row written) when it cannot start."""
    process = ctx.Process(target=child_main, args=(scenario, spec, str(out_dir)),
                          name=f"mbappe-{scenario.scenario_id}")
    try:
        process.start()
    except Exception as exc:  # no worker (fork failed, forkserver gone): a failed row
        write_failed_row(out_dir, scenario, spec, f"WorkerDied: could not start the worker process: "
                                                  f"{type(exc).__name__}: {exc}")
        return None
    return process


def finish_child(process, scenario: Scenario, spec: BatchSpec, out_dir: Path) -> None:
    """Join a finished child; write the ``WorkerDied`` row when it left none."""
    process.join()
    if not row_path(out_dir, scenario.scenario_id).exists():
        write_failed_row(out_dir, scenario, spec, death_message(process.exitcode))


def death_message(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"WorkerDied: the worker process was killed by {name} mid-scenario"
    return f"WorkerDied: the worker process exited with code {exitcode} before writing its result"


def rss_kb(pid: int | str = "self") -> int:
    """Resident set size of a process from /proc (0 where /proc is not there)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0
