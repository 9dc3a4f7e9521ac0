"""``mbappe bench metrics``: wall time of ``reports.metrics.evaluate_arrays`` on a 15 s history.

The history is synthetic but busy: the ego drives the 4-way junction fixture net (west -> north
left turn, 151 ticks) among ``--agents`` moving vehicles and pedestrians, so every metric runs
(lane assignment, collisions, TTC projections, DAC, DDC, SLC, EP, comfort). Target: < 0.5 s."""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

TARGET_S = 0.5


def build_case(num_agents: int, seed: int, net_dir: Path):
    """A junction net, the ego/expert along the west->north route and random agents on the roads."""
    from mbappe.map import RoadMap
    from sumo_scenarios.testnets import four_way_junction

    road_map = RoadMap.load(four_way_junction(net_dir))
    route = ("west_in", "north_out")
    line = road_map.route_centerline(route, np.array([-80.0, -1.6]))
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    ticks = np.arange(151)
    speed = np.minimum(10.0, 4.0 + 0.5 * ticks * 0.1)  # accelerating, then cruising
    travelled = np.concatenate([[0.0], np.cumsum(speed[1:] * 0.1)])
    px, py = np.interp(travelled, s, line[:, 0]), np.interp(travelled, s, line[:, 1])
    heading = np.unwrap(np.arctan2(np.gradient(py), np.gradient(px)))
    ego = pd.DataFrame({"tick": ticks, "x": px, "y": py, "heading": heading, "speed": speed,
                        "acceleration": np.gradient(speed, 0.1)})
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(num_agents):
        # Straight movers along one of the two roads, in either direction, random offsets.
        horizontal = k % 2 == 0
        sign = 1.0 if rng.random() < 0.5 else -1.0
        start = rng.uniform(-90.0, 90.0)
        v = rng.uniform(0.0, 12.0)
        along = start + sign * v * ticks * 0.1
        offset = -1.6 * sign
        kind = 2 if k % 7 == 0 else 0
        x, y = (along, np.full(ticks.shape, offset)) if horizontal else (np.full(ticks.shape, -offset), along)
        h = (0.0 if sign > 0 else np.pi) if horizontal else (np.pi / 2 if sign > 0 else -np.pi / 2)
        rows.append(pd.DataFrame({"tick": ticks, "id": f"a{k}", "kind": kind, "x": x, "y": y, "heading": h,
                                  "speed": v, "length": 0.5 if kind == 2 else 4.5,
                                  "width": 0.5 if kind == 2 else 1.8}))
    agents = pd.concat(rows, ignore_index=True) if rows else None
    return road_map, route, ego, agents


def measure(num_agents: int = 200, repeats: int = 5, seed: int = 0) -> dict:
    from .metrics import evaluate_arrays

    with tempfile.TemporaryDirectory() as tmp:
        road_map, route, ego, agents = build_case(num_agents, seed, Path(tmp))
        evaluate_arrays(ego, ego, agents, road_map, route, 4.5, 1.8)  # warm-up (map caches)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            row = evaluate_arrays(ego, ego, agents, road_map, route, 4.5, 1.8)
            times.append(time.perf_counter() - start)
    return {"benchmark": "metrics", "ticks": int(len(ego)), "agents": num_agents, "repeats": repeats,
            "median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
            "target_s": TARGET_S, "within_target": statistics.median(times) < TARGET_S,
            "score": row["score"], "n_collisions": row["n_collisions"]}


def _handle(args: argparse.Namespace) -> int:
    from mbappe.errors import MbappeError

    if args.agents < 0:
        raise MbappeError(f"--agents must be >= 0, got {args.agents}")
    if args.repeats < 1:
        raise MbappeError(f"--repeats must be >= 1, got {args.repeats}")
    result = measure(args.agents, args.repeats, args.seed)
    if args.format == "json":
        print(json.dumps(result))
    else:
        print(f"metrics on a {result['ticks']}-tick history with {result['agents']} agents, "
              f"{result['repeats']} runs: median {result['median_s'] * 1000:.1f} ms "
              f"(min {result['min_s'] * 1000:.1f}, max {result['max_s'] * 1000:.1f}); "
              f"target < {TARGET_S * 1000:.0f} ms: {'met' if result['within_target'] else 'NOT met'}")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("metrics", help="time of the nuPlan metrics on one 15 s history")
    parser.add_argument("--agents", type=int, default=200,
                        help="other objects in the scene (default 200, a busy city window)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--format", choices=("text", "json"), default="text")
    parser.set_defaults(func=_handle)
