"""Synthetic logs in the ``sumo_scenarios.schema`` layout, for tests and development without
SUMO: vehicles drive along random lane paths of a network (random turns at junctions, speeds
relaxing to a per-vehicle target), pedestrians walk straight, traffic lights cycle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.map import RoadMap
from mbappe.predictors.lanes import lane_geometry
from mbappe.types import AgentKind


def _random_path(geometry, lanes, start: str, rng, length: float) -> tuple[np.ndarray, np.ndarray]:
    pieces, total, current = [], 0.0, start
    while current is not None and total < length:
        shape = np.asarray(lanes[current].shape, dtype=float)
        pieces.append(shape if not pieces else shape[1:])
        total += float(np.sum(np.linalg.norm(np.diff(shape, axis=0), axis=1)))
        successors = [s for s in sorted(lanes[current].successors) if s in geometry.lane_index]
        current = successors[rng.integers(len(successors))] if successors else None
    points = np.concatenate(pieces)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
    points = points[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    return points, s


def write_synthetic_log(net_file: str, log_dir: str | Path, seed: int = 0, steps: int = 600,
                        vehicles: int = 12, pedestrians: int = 3) -> Path:
    """Write objects/agents/lights.parquet and meta.json into ``log_dir``; returns it."""
    rng = np.random.default_rng(seed)
    road_map = RoadMap.load(net_file)
    geometry = lane_geometry(road_map)
    lanes = road_map.lanes
    normal = [lid for lid in geometry.lane_ids if not lanes[lid].is_internal]
    rows = []
    t = np.arange(steps + 1)
    for v in range(vehicles):
        start = normal[rng.integers(len(normal))]
        target = rng.uniform(4.0, 13.0)
        speed = np.empty(steps + 1)
        speed[0] = rng.uniform(0.0, target)
        accel = rng.uniform(0.5, 2.0)
        brake_at = rng.integers(0, steps)  # a stop of 3 s somewhere, so speeds change
        for k in range(1, steps + 1):
            goal = 0.0 if brake_at <= k < brake_at + 30 else target
            speed[k] = speed[k - 1] + np.clip(goal - speed[k - 1], -accel * 0.1, accel * 0.1)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * 0.1)])
        s += rng.uniform(0.0, 20.0)
        points, path_s = _random_path(geometry, lanes, start, rng, float(s[-1]) + 1.0)
        alive = s <= path_s[-1]
        x = np.interp(s, path_s, points[:, 0])
        y = np.interp(s, path_s, points[:, 1])
        d = np.diff(points, axis=0)
        seg_heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        heading = np.interp(s, path_s[:-1] + 0.5 * np.diff(path_s), seg_heading)
        heading = np.pi - np.mod(np.pi - heading, 2 * np.pi)
        for k in np.nonzero(alive)[0]:
            rows.append((int(t[k]), f"veh{v}", int(AgentKind.VEHICLE), x[k], y[k], heading[k], speed[k],
                         4.5, 1.8))
    xmin, ymin, xmax, ymax = road_map.bounds
    for p in range(pedestrians):
        x0, y0 = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
        heading = rng.uniform(-np.pi, np.pi)
        for k in range(steps + 1):
            rows.append((k, f"ped{p}", int(AgentKind.PEDESTRIAN), x0 + 1.2 * np.cos(heading) * k * 0.1,
                         y0 + 1.2 * np.sin(heading) * k * 0.1, heading, 1.2, 0.5, 0.5))
    objects = pd.DataFrame(rows, columns=["step", "id", "kind", "x", "y", "heading", "speed", "length",
                                          "width"])
    objects["accel"] = 0.0
    objects["lane"] = ""
    objects["edge"] = ""
    objects["lane_pos"] = 0.0
    objects = objects.sort_values(["step", "id"], kind="stable").reset_index(drop=True)
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    objects.to_parquet(log_dir / "objects.parquet", index=False)
    ids = objects.groupby("id", sort=True).agg(kind=("kind", "first"), first_step=("step", "min"),
                                                 last_step=("step", "max")).reset_index()
    ids["route"] = [[] for _ in range(len(ids))]
    ids.to_parquet(log_dir / "agents.parquet", index=False)
    light_rows = []
    for tls_id in sorted({c.tls_id for c in road_map.connections if c.tls_id}):
        links = road_map.tls_links(tls_id)
        size = 1 + max(c.link_index for c in links)
        for k in range(steps + 1):
            phase = (k // 150) % 2  # 15 s green for even links, then for odd ones
            light_rows.append((k, tls_id, "".join("G" if (i % 2) == phase else "r" for i in range(size))))
    pd.DataFrame(light_rows, columns=["step", "tls_id", "state"]).to_parquet(log_dir / "lights.parquet",
                                                                              index=False)
    (log_dir / "meta.json").write_text(json.dumps({"net_file": str(net_file), "seed": seed, "steps": steps,
                                                   "synthetic": True}))
    return log_dir
