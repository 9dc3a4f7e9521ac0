"""``mbappe bench tracker``: the tracking error the LQR controller cannot avoid on a split's logs.

nuPlan's longitudinal LQR tracks speed only (no position term): accel = k (v_ref(t + 1 s) - v)
with k = 10 / 11, so under a steady acceleration a the ego runs 0.1 |a| behind or ahead of the
reference speed and every speed change dv leaves about 0.1 dv of position offset, whatever the
acceleration (tests/test_control.py pins the arithmetic). This command replays each expert's
logged speed profile, and only that, through ``LQRController`` on a straight road (no curvature,
no lateral error, the ego started as ``runner.loop.closed_loop`` starts it), so what it prints is a
floor under the log-replay tracking error of ``mbappe run --planner log_replay --controller lqr``:
no map geometry or kinematic fix can bring the measured error below it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd

from mbappe.control import LQRController
from mbappe.types import DT, EgoState, Trajectory

PLAN_STEPS = 81  # 8 s of poses, as log replay hands the controller


def speed_only_tracking_error(expert: pd.DataFrame, vehicle, start: str = "logged") -> np.ndarray:
    """|along-track error| per tick 1..T of the expert's speed profile tracked on a straight line.

    ``expert`` is ``ScenarioLog.expert_table()`` (ticks 0..T); ``start`` the ego's tick-0 speed.
    The reference position is the distance the expert covered along its own path; past the log's
    end the plan goes on at the last speed, as ``log_replay`` extends it."""
    step = np.hypot(np.diff(expert["x"].to_numpy(float)), np.diff(expert["y"].to_numpy(float)))
    along = np.concatenate([[0.0], np.cumsum(step)])
    speed = expert["speed"].to_numpy(float)
    last = speed[-1]
    # "logged": the runner's start (SUMO's speed at tick 0 is the one that moved the car from
    # tick -1); "displacement": the speed that moves it from tick 0 to 1, what the bicycle's
    # Euler step needs
    start_speed = float(expert.iloc[0]["speed"]) if start == "logged" else float(step[0] / DT)
    tail = np.arange(1, PLAN_STEPS + 1)
    along_ext = np.concatenate([along, along[-1] + last * DT * tail])
    speed_ext = np.concatenate([speed, np.full(PLAN_STEPS, last)])
    first = expert.iloc[0]
    ego = EgoState(time=0.0, x=0.0, y=0.0, heading=0.0, speed=start_speed,
                   acceleration=float(first["acceleration"]), steering=0.0, yaw_rate=0.0)
    controller = LQRController(vehicle)
    zeros = np.zeros(PLAN_STEPS)
    errors = np.empty(len(along) - 1)
    for tick in range(len(along) - 1):
        plan = Trajectory(DT * np.arange(PLAN_STEPS), along_ext[tick:tick + PLAN_STEPS], zeros, zeros,
                          speed_ext[tick:tick + PLAN_STEPS])
        ego = controller.step(ego, plan)
        errors[tick] = abs(ego.x - along[tick + 1])
    return errors


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "tracker", help="the LQR tracking error the expert's speed profiles alone cause (a floor)")
    parser.add_argument("--split", default="val14")
    parser.add_argument("--cache-dir", default=None, metavar="DIR")
    parser.add_argument("--per-type", type=int, default=None, metavar="N")
    parser.add_argument("--seed", type=int, default=0, help="draw of --per-type")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--format", choices=["text", "json"], default="text")
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from runner.batch.selection import select_scenarios
    from runner.loop.logdata import load_scenario_log
    from sumo_scenarios.catalogue import load_split

    scenarios = select_scenarios(load_split(args.split, args.cache_dir), limit=args.limit,
                                 per_type=args.per_type, seed=args.seed)
    rows = []
    for scenario in tqdm(scenarios, desc="tracker", unit="scenario", disable=args.no_progress):
        log = load_scenario_log(scenario)
        expert = log.expert_table()
        errors = speed_only_tracking_error(expert, log.vehicle)
        errors_displacement = speed_only_tracking_error(expert, log.vehicle, start="displacement")
        speed = expert["speed"].to_numpy(float)
        rows.append({"scenario_id": scenario.scenario_id, "scenario_type": scenario.scenario_type,
                     "mean_m": float(errors.mean()), "max_m": float(errors.max()),
                     "displacement_start_mean_m": float(errors_displacement.mean()),
                     "displacement_start_max_m": float(errors_displacement.max()),
                     "law_mean_m": float(np.mean(0.1 * np.abs(speed[1:] - speed[0]))),
                     "speed_change_max": float(np.max(np.abs(speed - speed[0])))})
    table = pd.DataFrame(rows)
    summary = {"split": args.split, "scenarios": len(table),
               "mean_m": round(float(table["mean_m"].mean()), 3),
               "max_m": round(float(table["max_m"].max()), 3),
               "scenarios_max_over_1_5m": int((table["max_m"] > 1.5).sum()),
               "displacement_start_mean_m": round(float(table["displacement_start_mean_m"].mean()), 3),
               "displacement_start_max_m": round(float(table["displacement_start_max_m"].max()), 3),
               "law_mean_m": round(float(table["law_mean_m"].mean()), 3)}
    if args.format == "json":
        print(json.dumps({"summary": summary, "rows": rows}))
        return 0
    per_type = table.groupby("scenario_type").agg(
        n=("mean_m", "size"), mean_m=("mean_m", "mean"), max_m=("max_m", "max"),
        start_disp_mean_m=("displacement_start_mean_m", "mean"),
        start_disp_max_m=("displacement_start_max_m", "max"),
        law_mean_m=("law_mean_m", "mean"), speed_change_max=("speed_change_max", "mean"))
    print(f"expert speed profiles of {args.split} through LQRController on a straight road "
          f"({len(table)} scenarios)")
    print(per_type.round(2).to_string())
    print(f"  all: mean {summary['mean_m']:.3f} m over ticks, max {summary['max_m']:.2f} m, "
          f"{summary['scenarios_max_over_1_5m']} scenarios over 1.5 m; "
          f"started with the displacement speed: mean {summary['displacement_start_mean_m']:.3f} m, "
          f"max {summary['displacement_start_max_m']:.2f} m; "
          f"0.1 x |v(t) - v(0)| alone: mean {summary['law_mean_m']:.3f} m")
    return 0
