"""``mbappe bench harness``: what the closed loop itself costs per tick.

1. Per-tick overhead with the log-replay planner on the busiest scenario of a split (most
   logged objects over its window), split by stage: observation, planner, controller, SUMO
   (placing agents + ego, ``simulationStep``), reading back and recording.
2. Optionally (``--split-run``) a whole-split batch run of IDM on ``--workers`` processes: wall
   time, scenarios per minute.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from mbappe.control import CONTROLLERS
from runner.loop.agent_modes import AGENT_MODES


def register(subparsers) -> None:
    parser = subparsers.add_parser("harness",
                                   help="closed-loop harness overhead per tick, split run wall time")
    parser.add_argument("--split", default="val14")
    parser.add_argument("--cache-dir", default=None, metavar="DIR")
    parser.add_argument("--scenario", default=None, metavar="ID", help="this scenario instead of the busiest")
    parser.add_argument("--agents", choices=AGENT_MODES, default="non-reactive")
    parser.add_argument("--controller", choices=list(CONTROLLERS), default="lqr")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run the scenario N times (figures of the last)")
    parser.add_argument("--split-run", action="store_true", help="also time a whole-split IDM batch run")
    parser.add_argument("--workers", type=int, default=2, help="processes for --split-run")
    parser.add_argument("--limit", type=int, default=None, help="--split-run on the first N scenarios only")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="run folder of --split-run (default: temporary)")
    parser.add_argument("--format", choices=["text", "json"], default="text")
    parser.set_defaults(func=handle)


def busiest_scenario(scenarios):
    """The scenario whose window holds the most logged object rows (one Parquet read per log)."""
    import pyarrow.parquet as pq

    from mbappe.types import HISTORY_STEPS

    best, best_rows = None, -1
    by_log: dict[str, list] = {}
    for scenario in scenarios:
        by_log.setdefault(scenario.log_id, []).append(scenario)
    for items in by_log.values():
        path = Path(items[0].log_dir) / "objects.parquet"
        steps = pq.read_table(path, columns=["step"]).column(0).to_numpy()
        counts = np.bincount(steps.astype(np.int64))
        cumulative = np.concatenate([[0], np.cumsum(counts)])
        for scenario in items:
            lo = max(scenario.start_step - HISTORY_STEPS, 0)
            hi = min(scenario.start_step + scenario.duration_steps + 1, len(counts))
            rows = int(cumulative[hi] - cumulative[lo])
            if rows > best_rows:
                best, best_rows = scenario, rows
    return best, best_rows


def time_ticks(scenario, agents: str = "non-reactive", controller: str = "lqr") -> dict:
    """Run log replay on ``scenario`` with a timer around every stage of every tick."""
    from mbappe.control import make_controller
    from mbappe.planners.log_replay import LogReplayPlanner
    from runner.loop.closed_loop import ClosedLoop, RunConfig

    started = time.perf_counter()
    loop = ClosedLoop(scenario, RunConfig(agents=agents, controller=controller))
    planner = LogReplayPlanner()
    ctl = make_controller(controller, loop.vehicle)
    stages = {name: [] for name in ("observation", "planner", "controller", "sumo", "record")}
    agents_per_tick = []
    try:
        planner.initialize(loop.planner_context())
        loop.start()
        setup_s = time.perf_counter() - started
        session = loop.session
        for _ in range(loop.num_ticks):
            t0 = time.perf_counter()
            observation = loop.observation()
            t1 = time.perf_counter()
            trajectory = planner.plan(observation)
            t2 = time.perf_counter()
            ego = ctl.step(loop.ego, trajectory)
            t3 = time.perf_counter()
            # loop.advance, split into its SUMO part and its recording part
            loop.ego = ego
            loop.tick += 1
            session.place_ego(ego, loop.vehicle.length, loop.route_edges)
            session.prepare_tick(loop.tick, loop.road_map)
            session.step()
            t4 = time.perf_counter()
            loop._record_tick(loop.tick)
            t5 = time.perf_counter()
            for name, value in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                stages[name].append(value * 1e3)
            agents_per_tick.append(observation.agents.num_agents)
    finally:
        loop.close()
    total = np.sum([stages[n] for n in stages], axis=0)
    figures = {name: {"mean_ms": float(np.mean(v)), "p50_ms": float(np.median(v)),
                      "p95_ms": float(np.percentile(v, 95))} for name, v in stages.items()}
    overhead = total - np.asarray(stages["planner"])
    return {"scenario_id": scenario.scenario_id, "map": scenario.map_id, "ticks": int(len(total)),
            "agents_mode": agents, "controller": controller, "setup_s": float(setup_s),
            "logged_objects_per_tick": float(np.mean([f.ids.shape[0] for f in
                                                      loop.session._frames_by_tick.values()])),
            "observed_agents_per_tick": float(np.mean(agents_per_tick)),
            "stages": figures, "tick_total_mean_ms": float(total.mean()),
            "harness_overhead_mean_ms": float(overhead.mean()),
            "harness_overhead_p95_ms": float(np.percentile(overhead, 95))}


def time_split_run(scenarios, workers: int, out: str | None) -> dict:
    from runner.batch.run import run_batch
    from runner.batch.spec import BatchSpec
    from runner.loop.closed_loop import RunConfig

    with tempfile.TemporaryDirectory(prefix="mbappe-bench-") as tmp:
        folder = Path(out) if out else Path(tmp) / "run"
        started = time.perf_counter()
        results = run_batch(scenarios, BatchSpec("idm", {}, RunConfig()), folder, workers=workers,
                            resume=bool(out), progress=True)
        wall = time.perf_counter() - started
    ok = int((results["status"] == "ok").sum())
    figures = {"planner": "idm", "scenarios": len(results), "ok": ok, "failed": len(results) - ok,
               "workers": workers, "wall_s": wall, "scenarios_per_min": 60.0 * len(results) / wall,
               "scenario_wall_mean_s": float(results["wall_s"].mean()),
               "plan_time_mean_ms": float(results["plan_time_mean_ms"].mean())}
    if "score" in results.columns:
        scores = results["score"].where(results["status"] == "ok", 0.0).fillna(0.0)
        figures["mean_score"] = float(scores.astype(float).mean())
    return figures


def handle(args: argparse.Namespace) -> int:
    from mbappe.errors import MbappeError
    from sumo_scenarios.catalogue import get_scenario, load_split

    if args.repeat < 1:
        raise MbappeError(f"--repeat must be at least 1, got {args.repeat}")
    scenarios = load_split(args.split, cache_dir=args.cache_dir)
    if args.scenario:
        scenario, rows = get_scenario(args.scenario, cache_dir=args.cache_dir), None
    else:
        scenario, rows = busiest_scenario(scenarios)
    report: dict = {"split": args.split}
    for _ in range(args.repeat):
        report["tick"] = time_ticks(scenario, args.agents, args.controller)
    report["tick"]["window_object_rows"] = rows
    if args.split_run:
        chosen = scenarios[: args.limit] if args.limit else scenarios
        report["split_run"] = time_split_run(chosen, args.workers, args.out)
    if args.format == "json":
        print(json.dumps(report, indent=1))
        return 0
    tick = report["tick"]
    print(f"harness, log replay on the busiest {args.split} scenario {tick['scenario_id']} ({tick['map']}), "
          f"{tick['agents_mode']}, {tick['controller']}")
    print(f"  logged objects per tick {tick['logged_objects_per_tick']:.1f}, observed (100 m) "
          f"{tick['observed_agents_per_tick']:.1f}; setup {tick['setup_s']:.2f} s; {tick['ticks']} ticks")
    for name, f in tick["stages"].items():
        print(f"  {name:12s} mean {f['mean_ms']:7.2f} ms  p50 {f['p50_ms']:7.2f}  p95 {f['p95_ms']:7.2f}")
    print(f"  tick total   mean {tick['tick_total_mean_ms']:7.2f} ms; harness overhead (all but the planner) "
          f"mean {tick['harness_overhead_mean_ms']:.2f} ms, p95 {tick['harness_overhead_p95_ms']:.2f} ms")
    if "split_run" in report:
        s = report["split_run"]
        print(f"split run: idm on {s['scenarios']} {args.split} scenarios, {s['workers']} workers: "
              f"wall {s['wall_s']:.1f} s ({s['scenarios_per_min']:.1f} scenarios/min), ok {s['ok']}, "
              f"failed {s['failed']}, mean scenario wall {s['scenario_wall_mean_s']:.2f} s, "
              f"plan {s['plan_time_mean_ms']:.2f} ms/tick" +
              (f", mean score {s['mean_score']:.4f}" if "mean_score" in s else ""))
    return 0
