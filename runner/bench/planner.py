"""``mbappe bench planner``: time the MBAPPE planner per tick (median, p95, where the time goes).

Observations come from a split's scenarios (``--split val14``: the expert's own drive replayed
by ``runner.loop.closed_loop.collect_observations``) or, without a split, from hand-built scenes on
the Bologna (Andrea Costa) network: the ego on a car lane with ``--agents`` vehicles and
pedestrians around it. The process is pinned to one core; the numba warm-up (first call: loading
or compiling the cached search) is reported apart and left out of the per-tick figures.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from mbappe.errors import MbappeError
from sumo_scenarios.data import BOLOGNA_NET

# the planner is timed as a run under the default controller uses it: MBAPPE compensates its plan
# for nuPlan's LQR tracker there (design item 11), which a perfect tracker does not need
TIMED_CONTROLLER = "lqr"


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "planner",
        help="MBAPPE time per tick: median, p95 and a profile",
        description="Time the MBAPPE planner on recorded observations (--split) or hand-built scenes.",
    )
    add = parser.add_argument
    add("--split", default=None, help="take observations from this split (e.g. val14); default: hand-built")
    add("--ticks", type=int, default=100, metavar="N", help="observations to time (default 100)")
    add("--planner", default="mbappe",
        help="planner to time (built-in name or package.module:Class; default mbappe)")
    add("--simulations", type=int, default=None,
        help="MBAPPE simulations (mbappe only; default: the preset's, as --planner-opt simulations=N)")
    add("--agents", type=int, default=30, help="agents per hand-built scene (default 30)")
    add("--net", default=str(BOLOGNA_NET), help="network of the hand-built scenes")
    add(
        "--planner-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="MBAPPE option (repeatable); otherwise the planner's defaults (preset=default, learned)",
    )
    add("--cache-dir", default=None, metavar="DIR", help="scenario cache (with --split)")
    add("--cpu", type=int, default=0, help="pin the process to this core (-1: do not pin)")
    add("--seed", type=int, default=0)
    add("--format", choices=["text", "json"], default="text")
    parser.set_defaults(func=handle)


# --- observations -----------------------------------------------------------------------------
def _route_from(road_map, lane_id: str, edges: int = 4) -> tuple[str, ...]:
    """The lane's edge and the next edges, going straight where possible."""
    route = [road_map.lanes[lane_id].edge_id]
    lane = lane_id
    for _ in range(edges - 1):
        conns = [c for c in road_map.connections_from(lane) if road_map.lanes[c.to_lane].allows_car]
        if not conns:
            break
        conn = next((c for c in conns if c.direction == "s"), conns[0])
        if road_map.lanes[conn.to_lane].edge_id in route:
            break
        route.append(road_map.lanes[conn.to_lane].edge_id)
        lane = conn.to_lane
    return tuple(route)


def hand_built_observations(net: str, count: int, agents: int, seed: int):
    """``count`` scenes: the ego 15 m into a random car lane at 70 % of its speed limit, ``agents``
    agents (one in six a pedestrian) on car lanes and sidewalks within 60 m, moving along them."""
    from mbappe.map.roadmap import RoadMap
    from mbappe.mcts import scenes
    from mbappe.types import AgentKind

    road_map = RoadMap.load(net)
    rng = np.random.default_rng(seed)
    car_lanes = [
        lane
        for lane in road_map.lanes.values()
        if lane.allows_car and not lane.is_internal and lane.length > 40
    ]
    if not car_lanes:
        raise MbappeError(f"{net}: no car lane longer than 40 m for the hand-built scenes")
    # every lane's centreline points, to drop agents near the ego
    points, headings, kinds = [], [], []
    for lane in road_map.lanes.values():
        shape = np.asarray(lane.shape, dtype=float)
        if shape.shape[0] < 2 or lane.is_crossing:
            continue
        seg = np.diff(shape, axis=0)
        n = np.maximum(1, (np.hypot(seg[:, 0], seg[:, 1]) / 5.0).astype(int))
        for k in range(len(seg)):
            t = np.arange(n[k]) / n[k]
            points.append(shape[k] + t[:, None] * seg[k])
            headings.append(np.full(n[k], np.arctan2(seg[k, 1], seg[k, 0])))
            kinds.append(np.full(n[k], AgentKind.VEHICLE if lane.allows_car else AgentKind.PEDESTRIAN))
    points, headings, kinds = np.concatenate(points), np.concatenate(headings), np.concatenate(kinds)
    out = []
    for _ in range(count):
        lane = car_lanes[int(rng.integers(len(car_lanes)))]
        shape = np.asarray(lane.shape, dtype=float)
        d = shape[1] - shape[0]
        direction = d / max(np.hypot(*d), 1e-9)
        ego_xy = shape[0] + direction * min(15.0, lane.length / 3)
        heading = float(np.arctan2(direction[1], direction[0]))
        near = np.flatnonzero(
            (np.hypot(points[:, 0] - ego_xy[0], points[:, 1] - ego_xy[1]) < 60.0)
            & (np.hypot(points[:, 0] - ego_xy[0], points[:, 1] - ego_xy[1]) > 8.0)
        )
        pick = rng.choice(near, size=min(agents, near.size), replace=False) if near.size else []
        specs = []
        for i, p in enumerate(pick):
            kind = int(kinds[p]) if i % 6 else AgentKind.PEDESTRIAN
            speed = float(rng.uniform(0, 10)) if kind == AgentKind.VEHICLE else float(rng.uniform(0, 1.5))
            specs.append(
                scenes.AgentSpec(
                    f"a{i}", float(points[p, 0]), float(points[p, 1]), float(headings[p]), speed, kind
                )
            )
        route = _route_from(road_map, lane.id)
        out.append(
            scenes.observation(
                road_map, (float(ego_xy[0]), float(ego_xy[1]), heading, 0.7 * lane.speed_limit), route, specs
            )
        )
    return out


def split_observations(split: str, count: int, cache_dir=None, per_scenario: int = 10):
    """``count`` observations: ``per_scenario`` ticks spread over 0..149 of scenarios taken at an
    even stride through the split (so every scenario type is sampled)."""
    from runner.loop.closed_loop import collect_observations
    from sumo_scenarios.catalogue import load_split

    scenarios = load_split(split, cache_dir=cache_dir)
    if not scenarios:
        raise MbappeError(f"split '{split}' has no scenario")
    per = max(1, min(per_scenario, count))
    wanted = int(np.ceil(count / per))
    stride = max(1, len(scenarios) // wanted)
    ticks = sorted(set(np.linspace(0, 149, per).astype(int).tolist()))
    out = []
    for scenario in scenarios[::stride]:
        out.extend(collect_observations(scenario, ticks=ticks))
        if len(out) >= count:
            break
    return out[:count]


# --- timing -------------------------------------------------------------------------------------
def _replay(tree, world, obs, config, which: int) -> float:
    """Seconds to redo one kind of check on every pose of the tree (see search.replay_checks)."""
    from mbappe.mcts import search as S
    from mbappe.mcts.tree import pack_parameters

    fp, ip = pack_parameters(world, obs.vehicle, config, None)
    args = (tree.poses, tree.depth, tree.num_nodes, fp, ip, world.kernel_agents(), world.kernel_map(), which)
    S.replay_checks(*args)  # compiled and warm
    started = time.perf_counter()
    S.replay_checks(*args)
    return time.perf_counter() - started


def time_planner(observations, options: dict) -> dict:
    from mbappe.mcts import scenes
    from mbappe.planners.mbappe_planner import MbappePlanner

    options = dict(options)  # the planner's own defaults (the learned predictor) unless given
    planner = MbappePlanner(**options)
    started = time.perf_counter()
    first = observations[0]
    planner.initialize(scenes.context(first.road_map, first.route_edges, controller=TIMED_CONTROLLER))
    planner.plan(observations[0])  # numba warm-up (load / compile the cached search), map index
    warmup_s = time.perf_counter() - started
    totals, rows = [], []
    for obs in observations:
        planner.initialize(scenes.context(obs.road_map, obs.route_edges, controller=TIMED_CONTROLLER))
        planner.plan(obs)  # per-map/route caches warm (they are built once per scenario in a run)
        t0 = time.perf_counter()
        planner.plan(obs)
        totals.append(1e3 * (time.perf_counter() - t0))
        rows.append(dict(planner.last_timing))
    totals = np.array(totals)
    names = ("predict_ms", "world_ms", "search_ms", "extract_ms")
    phases = {k: float(np.mean([r[k] for r in rows])) for k in names}
    # the slow ticks apart: what a p95 target has to cut
    slow = [r for r, t in zip(rows, totals, strict=True) if t >= np.percentile(totals, 95)]
    slow_phases = {k: float(np.mean([r[k] for r in slow])) for k in names}
    slow_phases["nodes"] = float(np.mean([r["nodes"] for r in slow]))
    slow_phases["widened_share"] = float(np.mean([bool(r["widened"]) for r in slow]))
    # Inside the compiled search: redo each kind of check on the stored poses of the last trees
    # (same trees, same poses), timed apart; the rest is integration, prior, selection, backup.
    checks = {"collision_ms": [], "raster_ms": [], "centreline_ms": [], "search_ms": []}
    for obs in observations[: min(20, len(observations))]:
        planner.initialize(scenes.context(obs.road_map, obs.route_edges, controller=TIMED_CONTROLLER))
        planner.plan(obs)
        checks["search_ms"].append(planner.last_timing["search_ms"])
        tree, world = planner.last_tree, planner.last_world
        for which, name in enumerate(("collision_ms", "raster_ms", "centreline_ms")):
            checks[name].append(1e3 * _replay(tree, world, obs, planner.config, which))
    inner = {k: float(np.mean(v)) for k, v in checks.items()}
    return {
        "p50_ms": float(np.median(totals)),
        "p95_ms": float(np.percentile(totals, 95)),
        "max_ms": float(totals.max()),
        "mean_ms": float(totals.mean()),
        "simulations": int(planner.config.simulations),
        "agents": int(np.median([r["agents"] for r in rows])),
        "agents_max": int(max(r["agents"] for r in rows)),
        "ticks": len(totals),
        "nodes_median": int(np.median([r["nodes"] for r in rows])),
        # search depth in 1 s decisions: of the chosen path and of the deepest node, and the share
        # of ticks whose chosen path reaches the 8 s horizon
        "chosen_depth_median": float(np.median([r["chosen_depth"] for r in rows])),
        "max_depth_median": float(np.median([r["max_depth"] for r in rows])),
        "chosen_reaches_horizon": float(np.mean([r["chosen_depth"] >= planner.config.max_depth
                                                 for r in rows])),
        "simulations_run_mean": float(np.mean([r["simulations"] for r in rows])),
        "phases_ms": phases,
        "slowest_5pc": slow_phases,
        "search_inner_ms": inner,
        "predictor": planner.predictor_name,
        "warmup_s": warmup_s,
    }


def time_other_planner(observations, name: str, options: dict) -> dict:
    """Per-tick time of any planner: per observation, ``initialize`` and one ``plan`` (per-scenario
    work such as a centreline), then the timed ``plan``."""
    from mbappe.mcts import scenes
    from mbappe.planning import make_planner

    planner = make_planner(name, options)
    started = time.perf_counter()
    first = observations[0]
    planner.initialize(scenes.context(first.road_map, first.route_edges, controller=TIMED_CONTROLLER))
    planner.plan(observations[0])
    warmup_s = time.perf_counter() - started
    totals = []
    for obs in observations:
        planner.initialize(scenes.context(obs.road_map, obs.route_edges, controller=TIMED_CONTROLLER))
        planner.plan(obs)
        t0 = time.perf_counter()
        planner.plan(obs)
        totals.append(1e3 * (time.perf_counter() - t0))
    totals = np.array(totals)
    return {"planner": name, "p50_ms": float(np.median(totals)), "p95_ms": float(np.percentile(totals, 95)),
            "max_ms": float(totals.max()), "mean_ms": float(totals.mean()), "ticks": len(totals),
            "agents": int(np.median([o.agents.num_agents for o in observations])), "warmup_s": warmup_s}


def handle(args: argparse.Namespace) -> int:
    from mbappe.planning import parse_options

    if args.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {args.cpu})
        except OSError as exc:
            raise MbappeError(f"--cpu {args.cpu}: cannot pin the process ({exc})") from exc
    if args.ticks < 1:
        raise MbappeError(f"--ticks must be at least 1, got {args.ticks}")
    if args.simulations is not None and args.simulations < 1:
        raise MbappeError(f"--simulations must be at least 1, got {args.simulations}")
    options = parse_options(args.planner_opt)
    if args.planner == "mbappe":
        # one number of simulations, never one silently replacing the other
        if args.simulations is not None:
            given = options.get("simulations")
            if given is not None and int(given) != args.simulations:
                raise MbappeError(f"--simulations {args.simulations} and --planner-opt simulations={given} "
                                  "disagree: give one")
            options["simulations"] = args.simulations
        options.setdefault("seed", args.seed)
    else:
        from mbappe.planning import make_planner

        make_planner(args.planner, options)  # a bad name or option fails before the observations
    if args.split:
        observations = split_observations(args.split, args.ticks, args.cache_dir)
        source = f"split {args.split}"
    else:
        observations = hand_built_observations(args.net, args.ticks, args.agents, args.seed)
        source = f"hand-built scenes on {Path(args.net).name}"
    if args.planner != "mbappe":
        result = time_other_planner(observations, args.planner, options)
        result["source"] = source
        result["options"] = dict(options)
        if args.format == "json":
            print(json.dumps(result))
            return 0
        print(f"{args.planner} planner, {result['ticks']} ticks ({source}), agents observed median "
              f"{result['agents']}")
        print(f"  per tick: median {result['p50_ms']:.1f} ms, p95 {result['p95_ms']:.1f} ms, "
              f"max {result['max_ms']:.1f} ms, mean {result['mean_ms']:.1f} ms")
        print(f"  first call (left out): {result['warmup_s']:.2f} s")
        return 0
    result = time_planner(observations, options)
    result["source"] = source
    result["options"] = {k: v for k, v in options.items()}
    if args.format == "json":
        print(json.dumps(result))
        return 0
    phases = result["phases_ms"]
    total = sum(phases.values())
    print(
        f"MBAPPE planner, {result['ticks']} ticks ({source}), {result['simulations']} simulations, "
        f"agents in the world model median {result['agents']} (max {result['agents_max']}), "
        f"predictor {result['predictor']}"
    )
    print(
        f"  per tick: median {result['p50_ms']:.1f} ms, p95 {result['p95_ms']:.1f} ms, "
        f"max {result['max_ms']:.1f} ms "
        f"(nodes median {result['nodes_median']})"
    )
    print(f"  search depth (1 s decisions): chosen path median {result['chosen_depth_median']:g}, "
          f"deepest node median {result['max_depth_median']:g}, chosen path reaches 8 s in "
          f"{100 * result['chosen_reaches_horizon']:.0f} % of ticks; simulations run "
          f"{result['simulations_run_mean']:.0f} mean")
    print(f"  numba warm-up (first call, left out): {result['warmup_s']:.2f} s")
    print("  where the time goes (mean per tick; medians of parts do not add up):")
    for name, value in phases.items():
        print(f"    {name[:-3]:<8} {value:7.2f} ms  {100 * value / max(total, 1e-9):5.1f} %")
    slow = result["slowest_5pc"]
    print("  the slowest 5 % of ticks (mean): " + ", ".join(f"{k[:-3]} {slow[k]:.1f} ms" for k in phases)
          + f"; nodes {slow['nodes']:.0f}, widened (searched twice) in {100 * slow['widened_share']:.0f} %")
    inner = result["search_inner_ms"]
    print(f"  inside the search (mean of 20 trees, {inner['search_ms']:.2f} ms):")
    for name in ("collision_ms", "raster_ms", "centreline_ms"):
        share = 100 * inner[name] / max(inner["search_ms"], 1e-9)
        print(f"    {name[:-3]:<10} {inner[name]:6.2f} ms  {share:5.1f} %")
    rest = inner["search_ms"] - sum(inner[n] for n in ("collision_ms", "raster_ms", "centreline_ms"))
    print(f"    {'rest':<10} {rest:6.2f} ms  (integration, prior, selection, backup, allocation)")
    return 0
