"""Hand-made scenarios: a log written in the schema of ``sumo_scenarios.schema`` from given
tracks, on a given network, in a cache folder. For tests and for checking the harness without a
built catalogue (``Scenario`` objects are returned directly, no catalogue.parquet needed)."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.map.roadmap import RoadMap
from mbappe.types import DT, HISTORY_STEPS, SCENARIO_STEPS, AgentKind
from sumo_scenarios.schema import AGENT_COLUMNS, LIGHT_COLUMNS, OBJECT_COLUMNS, Scenario


@dataclass
class Track:
    """One logged object: per-step states (box centre) from ``first_step`` on."""

    id: str
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    first_step: int = 0
    kind: int = int(AgentKind.VEHICLE)
    length: float = 5.0
    width: float = 1.8
    type_id: str = "car"
    vclass: str = "passenger"
    route: tuple[str, ...] = field(default_factory=tuple)

    @property
    def steps(self) -> np.ndarray:
        return self.first_step + np.arange(len(self.x))


def track_from_speeds(agent_id: str, start_xy, heading: float, speeds, first_step: int = 0,
                      **kwargs) -> Track:
    """A straight track: position integrated from the per-step speeds (exact Euler, like SUMO)."""
    speeds = np.asarray(speeds, dtype=float)
    travelled = np.concatenate([[0.0], np.cumsum(speeds[1:] * DT)])
    x = start_xy[0] + travelled * np.cos(heading)
    y = start_xy[1] + travelled * np.sin(heading)
    return Track(agent_id, x, y, np.full(len(x), heading), speeds, first_step=first_step, **kwargs)


def write_scenario(cache_dir, net_file: str, tracks: list[Track], ego_id: str, route_edges, *,
                   start_step: int = HISTORY_STEPS, duration_steps: int = SCENARIO_STEPS,
                   lights: dict[str, list[str]] | None = None, scenario_type: str = "hand_made",
                   map_id: str = "hand_map", log_id: str = "hand_log") -> Scenario:
    """Write maps/<map_id>/net.net.xml, logs/<log_id>/{objects,agents,lights}.parquet + meta.json.

    ``lights``: tls id -> state string per log step (steps 0..). Returns the ``Scenario``."""
    cache = Path(cache_dir)
    map_dir = cache / "maps" / map_id
    map_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(net_file, map_dir / "net.net.xml")
    road_map = RoadMap.load(str(map_dir / "net.net.xml"))
    rows = []
    for track in tracks:
        n = len(track.x)
        front = np.stack([track.x + 0.5 * track.length * np.cos(track.heading),
                          track.y + 0.5 * track.length * np.sin(track.heading)], axis=1)
        projection = road_map.project(front, heading=np.asarray(track.heading, float), max_distance=5.0)
        lanes = projection.lane_id.astype(object)
        edges = np.array([road_map.lanes[lane].edge_id if lane else "" for lane in lanes], dtype=object)
        accel = np.gradient(track.speed, DT) if n > 1 else np.zeros(n)
        rows.append(pd.DataFrame({
            "step": track.steps, "id": track.id, "kind": track.kind, "x": track.x, "y": track.y,
            "heading": track.heading, "speed": track.speed, "accel": accel, "length": track.length,
            "width": track.width, "lane": lanes, "edge": edges, "lane_pos": projection.s}))
    objects = pd.concat(rows).sort_values(["step", "id"]).reset_index(drop=True)
    objects = objects.astype({k: ("string" if v == "string" else v) for k, v in OBJECT_COLUMNS.items()})
    agents = pd.DataFrame([{
        "id": t.id, "kind": t.kind, "vclass": t.vclass, "type_id": t.type_id, "length": t.length,
        "width": t.width,
        "route": list(t.route) or list(dict.fromkeys(e for e in objects.loc[objects["id"] == t.id, "edge"]
                                                     if e and not str(e).startswith(":"))),
        "first_step": int(t.first_step), "last_step": int(t.first_step + len(t.x) - 1)} for t in tracks])
    agents = agents.astype({k: v for k, v in AGENT_COLUMNS.items() if not v.startswith("list")})
    light_rows = [{"step": step, "tls_id": tls, "state": state}
                  for tls, states in (lights or {}).items() for step, state in enumerate(states)]
    lights_df = pd.DataFrame(light_rows, columns=list(LIGHT_COLUMNS)).astype(LIGHT_COLUMNS)
    log_dir = cache / "logs" / log_id
    log_dir.mkdir(parents=True, exist_ok=True)
    objects.to_parquet(log_dir / "objects.parquet", index=False)
    agents.to_parquet(log_dir / "agents.parquet", index=False)
    lights_df.to_parquet(log_dir / "lights.parquet", index=False)
    steps = int(objects["step"].max()) + 1
    (log_dir / "meta.json").write_text(json.dumps({"map_id": map_id, "seed": 0, "steps": steps,
                                                   "net_file": str(map_dir / "net.net.xml")}))
    return Scenario(scenario_id=f"{log_id}-{ego_id}-{start_step}", scenario_type=scenario_type,
                    types=(scenario_type,), map_id=map_id, log_id=log_id, ego_id=ego_id,
                    start_step=start_step, duration_steps=duration_steps, route_edges=tuple(route_edges),
                    cache_dir=str(cache))
