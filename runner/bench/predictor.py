"""``mbappe bench predictor``: wall time of one ``predict`` call per tick, for 1 to 30 agents.

The scene: a generated 4x4 signalised grid (``netgenerate``; or ``--net``), the ego on a lane,
N agents on the lanes within 50 m moving along them (2 s of constant-velocity history)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mbappe.errors import MbappeError


def register(subparsers) -> None:
    parser = subparsers.add_parser("predictor", help="predictor inference time per tick (1..30 agents)")
    parser.add_argument("--agents", default="1,10,30", help="comma-separated agent counts")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--predictors", default="constant_velocity,lane_following,learned")
    parser.add_argument("--net", default=None, help="a .net.xml (default: a generated 4x4 grid)")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(func=_bench)


def _grid_net(directory: Path) -> str:
    binary = Path(sys.executable).parent / "netgenerate"
    binary = str(binary) if binary.exists() else shutil.which("netgenerate")
    if binary is None:
        raise MbappeError("netgenerate not found (install eclipse-sumo), or pass --net FILE")
    out = directory / "grid.net.xml"
    result = subprocess.run([binary, "--grid", "--grid.number", "4", "--grid.length", "100",
                             "--default.lanenumber", "2", "--tls.guess", "true", "--no-turnarounds",
                             "--output-file", str(out)], capture_output=True, text=True)
    if result.returncode != 0:
        raise MbappeError(f"netgenerate failed: {result.stderr.strip()}")
    return str(out)


def scene(road_map, num_agents: int, seed: int):
    """An observation with ``num_agents`` agents on the lanes near the map centre."""
    from mbappe.predictors.lanes import lane_geometry
    from mbappe.types import (
        AgentsHistory,
        EgoState,
        Observation,
        TrafficLights,
    )

    rng = np.random.default_rng(seed)
    geometry = lane_geometry(road_map)
    xmin, ymin, xmax, ymax = road_map.bounds
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    near = np.nonzero(np.linalg.norm(geometry.points - centre, axis=1) < 50.0)[0]
    if len(near) < num_agents + 1:
        raise MbappeError(f"{road_map.net_file}: fewer than {num_agents + 1} lane points near the centre")
    picks = rng.choice(near, size=num_agents + 1, replace=False)
    xy, heading = geometry.points[picks], geometry.point_heading[picks]
    speed = rng.uniform(0.0, 12.0, size=num_agents + 1)
    back = 0.1 * np.arange(-20, 1)
    hx = xy[:, 0:1] + (speed * np.cos(heading))[:, None] * back
    hy = xy[:, 1:2] + (speed * np.sin(heading))[:, None] * back
    n = num_agents
    agents = AgentsHistory(ids=np.array([f"a{i}" for i in range(n)], dtype=object),
                           kind=np.zeros(n, dtype=np.int8), length=np.full(n, 4.5), width=np.full(n, 1.8),
                           x=hx[1:], y=hy[1:], heading=np.repeat(heading[1:, None], 21, axis=1),
                           speed=np.repeat(speed[1:, None], 21, axis=1), valid=np.ones((n, 21), dtype=bool))
    ego_history = np.stack([hx[0], hy[0], np.full(21, heading[0]), np.full(21, speed[0])], axis=1)
    return Observation(tick=0, time=0.0, ego=EgoState(0.0, xy[0, 0], xy[0, 1], heading[0], speed[0]),
                       ego_history=ego_history, agents=agents, lights=TrafficLights.empty(), route_edges=(),
                       goal=np.zeros(3), road_map=road_map)


def _bench(args) -> int:
    from mbappe.map import RoadMap
    from mbappe.predictors.base import make_predictor
    from mbappe.types import PlannerContext, Trajectory, VehicleParameters

    try:
        counts = [int(c) for c in args.agents.split(",") if c.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 0:
        raise MbappeError(f"--agents {args.agents!r}: expected comma-separated agent counts >= 0, "
                          f"e.g. 1,10,30")
    if args.repeats < 1:
        raise MbappeError(f"--repeats must be at least 1, got {args.repeats}")
    names = [n.strip() for n in args.predictors.split(",") if n.strip()]
    if args.checkpoint and "learned" not in names:  # it would be ignored without a word
        raise MbappeError(f"--checkpoint {args.checkpoint}: only read by the learned predictor, "
                          f"which --predictors {args.predictors} leaves out")
    with tempfile.TemporaryDirectory() as tmp:
        net = args.net or _grid_net(Path(tmp))
        road_map = RoadMap.load(net)
        zero = Trajectory(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
        context = PlannerContext("bench", road_map, (), VehicleParameters(), zero)
        print(f"predict() wall time per tick, ms (median / p90 of {args.repeats}; 1 torch thread)")
        print(f"| predictor | {' | '.join(f'{n} agents' for n in counts)} |")
        print("|---|" + "---|" * len(counts))
        for name in names:
            options = {"checkpoint": args.checkpoint} if name == "learned" and args.checkpoint else {}
            predictor = make_predictor(name, **options)
            predictor.initialize(context)
            cells = []
            for n in counts:
                obs = scene(road_map, n, args.seed)
                predictor.predict(obs)  # warm-up: lane caches, torch kernels
                times = []
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    predictor.predict(obs)
                    times.append(1000.0 * (time.perf_counter() - start))
                cells.append(f"{np.median(times):.2f} / {np.percentile(times, 90):.2f}")
            print(f"| {name} | {' | '.join(cells)} |")
    return 0
