"""The history of one closed-loop simulation: what the runner stores and the metrics read.

Stored as ``<run_dir>/histories/<scenario_id>/`` with one Parquet file per table and a
``meta.json``. Every table has an integer ``tick`` column (0 = scenario start, 0.1 s apart).

- ``ego``: tick, x, y, heading, speed, acceleration, steering, yaw_rate (box centre)
- ``expert``: the same columns for the logged ego over the same ticks
- ``agents``: tick, id, kind, x, y, heading, speed, length, width (every other object, as
  simulated: logged in non-reactive mode, SUMO-driven in reactive mode)
- ``lights``: tick, from_lane, via_lane, to_lane, state (one row per signalised link and tick)
- ``planner``: tick, plan_time_s (wall time of each ``plan`` call)
- optional (written when not empty, read when present; ``runner/loop/plan_record.py`` fills them):
  ``plans``: tick, t, x, y (the planned trajectory of each tick, every 0.5 s);
  ``predictions``: tick, id, t, x, y (the planner's forecast of the agents, planners that expose
  ``last_prediction``); ``tree``: tick, node, parent, visits, x, y (MBAPPE's visited branches,
  only with ``MBAPPE_RECORD_TREE=1``)
- ``meta.json``: scenario id/type, map id, net file, route edges, ego length/width, agents mode
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

EGO_COLUMNS = ["tick", "x", "y", "heading", "speed", "acceleration", "steering", "yaw_rate"]
AGENT_COLUMNS = ["tick", "id", "kind", "x", "y", "heading", "speed", "length", "width"]
LIGHT_COLUMNS = ["tick", "from_lane", "via_lane", "to_lane", "state"]
PLANNER_COLUMNS = ["tick", "plan_time_s"]
PLAN_COLUMNS = ["tick", "t", "x", "y"]
PREDICTION_COLUMNS = ["tick", "id", "t", "x", "y"]
TREE_COLUMNS = ["tick", "node", "parent", "visits", "x", "y", "q", "mx", "my"]  # q, mx, my: since issue 26

TABLES = ("ego", "expert", "agents", "lights", "planner")
OPTIONAL_TABLES = {"plans": PLAN_COLUMNS, "predictions": PREDICTION_COLUMNS, "tree": TREE_COLUMNS}


@dataclass
class SimulationHistory:
    scenario_id: str
    scenario_type: str
    map_id: str
    net_file: str
    route_edges: tuple[str, ...]
    ego_length: float
    ego_width: float
    ego: pd.DataFrame
    expert: pd.DataFrame
    agents: pd.DataFrame
    lights: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=LIGHT_COLUMNS))
    planner: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=PLANNER_COLUMNS))
    plans: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=PLAN_COLUMNS))
    predictions: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=PREDICTION_COLUMNS))
    tree: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=TREE_COLUMNS))
    agents_mode: str = "non-reactive"
    dt: float = 0.1
    extra: dict[str, Any] = field(default_factory=dict)

    def save(self, directory: str | Path) -> Path:
        """Write atomically: to a temporary folder, then rename (a kill leaves no half entry)."""
        directory = Path(directory)
        tmp = directory.with_name(directory.name + f".tmp{os.getpid()}")
        tmp.mkdir(parents=True, exist_ok=True)
        for name in TABLES:
            getattr(self, name).to_parquet(tmp / f"{name}.parquet", index=False)
        for name in OPTIONAL_TABLES:
            if len(getattr(self, name)):
                getattr(self, name).to_parquet(tmp / f"{name}.parquet", index=False)
        meta = {
            "scenario_id": self.scenario_id, "scenario_type": self.scenario_type,
            "map_id": self.map_id, "net_file": self.net_file, "route_edges": list(self.route_edges),
            "ego_length": self.ego_length, "ego_width": self.ego_width,
            "agents_mode": self.agents_mode, "dt": self.dt, "extra": self.extra,
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        if directory.exists():
            import shutil

            shutil.rmtree(directory)
        os.replace(tmp, directory)
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> SimulationHistory:
        """InputFileError naming the file when a table or meta.json is missing or damaged."""
        from mbappe.errors import InputFileError

        directory = Path(directory)
        meta_file = directory / "meta.json"
        try:
            meta = json.loads(meta_file.read_text())
            if not isinstance(meta, dict) or not {"scenario_id", "net_file", "route_edges"} <= set(meta):
                raise ValueError("not the meta.json of a history")
        except FileNotFoundError:
            raise InputFileError(meta_file, "missing (not a stored history)") from None
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputFileError(meta_file, f"damaged history record ({_first_line(exc)})") from None
        tables = {}
        for name in (*TABLES, *OPTIONAL_TABLES):
            path = directory / f"{name}.parquet"
            if name in OPTIONAL_TABLES and not path.exists():
                continue
            if not path.exists():
                raise InputFileError(path, "missing from the stored history")
            try:
                tables[name] = pd.read_parquet(path)
            except Exception as exc:  # noqa: BLE001 - any pyarrow failure is a damaged file
                raise InputFileError(path, f"damaged history table ({_first_line(exc)})") from None
        return cls(
            scenario_id=meta["scenario_id"], scenario_type=meta["scenario_type"],
            map_id=meta["map_id"], net_file=meta["net_file"],
            route_edges=tuple(meta["route_edges"]), ego_length=meta["ego_length"],
            ego_width=meta["ego_width"], agents_mode=meta.get("agents_mode", "non-reactive"),
            dt=meta.get("dt", 0.1), extra=meta.get("extra", {}), **tables,
        )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
