"""What every back end and the run folder agree on: the batch's specification (``BatchSpec``),
the columns of a result row, and how a row is written (atomically, JSON-safe)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runner.batch.runfolder import PROVENANCE_COLUMNS
from runner.loop.closed_loop import RunConfig
from sumo_scenarios.schema import Scenario

ROW_COLUMNS = ["scenario_id", "scenario_type", "map", "planner", "planner_options", "agents", "controller",
               "seed", "status", "error", "ticks", "wall_s", "plan_time_mean_ms", "plan_time_p50_ms",
               "plan_time_p95_ms", "plan_time_max_ms", *PROVENANCE_COLUMNS]
TIMING_COLUMNS = ["wall_s", "plan_time_mean_ms", "plan_time_p50_ms", "plan_time_p95_ms", "plan_time_max_ms"]


@dataclass(frozen=True)
class BatchSpec:
    planner: str
    planner_options: dict[str, Any] = field(default_factory=dict)
    run: RunConfig = field(default_factory=RunConfig)
    metrics: bool = True  # score each history with reports.metrics (when that module exists)
    provenance: dict[str, str] = field(default_factory=dict)  # PROVENANCE_COLUMNS, set by run_batch
    # mbappe.planning.planner_record (the predictor actually used, its checkpoint's sha256), set by
    # run_batch; the worker records its own planner's in the row
    planner_record: dict[str, str] = field(default_factory=dict)


def json_safe(value):
    """``value`` with numpy scalars made Python ones and non-finite floats made None (JSON null)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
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
    tmp.write_text(json.dumps(json_safe(payload), indent=1, sort_keys=False))
    os.replace(tmp, path)


def row_path(out_dir: Path, scenario_id: str) -> Path:
    return Path(out_dir) / "rows" / f"{scenario_id}.json"


def base_row(scenario: Scenario, spec: BatchSpec) -> dict[str, Any]:
    """The row of a scenario that has not (yet) run: status ``failed``, no metrics."""
    return {"scenario_id": scenario.scenario_id, "scenario_type": scenario.scenario_type,
            "map": scenario.map_id, "planner": spec.planner,
            "planner_options": json.dumps(spec.planner_options, sort_keys=True),
            "agents": spec.run.agents, "controller": spec.run.controller, "seed": spec.run.seed,
            "status": "failed", "error": "", "ticks": 0, "wall_s": float("nan"),
            "plan_time_mean_ms": float("nan"), "plan_time_p50_ms": float("nan"),
            "plan_time_p95_ms": float("nan"), "plan_time_max_ms": float("nan"),
            **{k: spec.provenance.get(k, "") for k in PROVENANCE_COLUMNS}, **spec.planner_record,
            **({"perturbation": scenario.perturbation} if scenario.perturbation else {})}


def write_failed_row(out_dir: Path, scenario: Scenario, spec: BatchSpec, error: str) -> None:
    """The row of a scenario whose worker never wrote one (it died, or could not start)."""
    row = base_row(scenario, spec)
    row["error"] = error
    write_json_atomic(row_path(out_dir, scenario.scenario_id), row)
