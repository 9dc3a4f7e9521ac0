"""The nuPlan closed-loop metrics on SUMO maps (spec: shared/specs/nuplan-metrics.md, docs/metrics.md).

Two entry points, both returning one flat ``dict[str, float | str]`` (a results row):

- ``evaluate(history, road_map=None)``: a stored ``mbappe.history.SimulationHistory``.
- ``evaluate_arrays(ego, expert, agents, road_map, route_edges, ego_length, ego_width, ...)``:
  plain DataFrames, for trajectories that did not come from our runner.

Keys: the eight metric scores under nuPlan's names (``METRIC_NAMES``), ``score`` and
``score_name`` (CLS-NR / CLS-R), and raw statistics (``RAW_KEYS``): flags ``cr``/``da_fail``,
``ep_ratio``, collision counts/class/energy, ``min_ttc_s``, ``max_da_violation_m``,
``max_backward_m``, ``overspeed_integral``, the comfort extremes and ``*_first_failure_s``
(seconds since the scenario start, NaN when the metric never fails).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .collisions import TTC_BOUND, TTC_HORIZON, no_ego_at_fault_collisions, time_to_collision
from .comfort import ego_is_comfortable
from .lanes import assign_lanes
from .map_metrics import (
    EMP_MIN_RATIO,
    drivable_area_compliance,
    driving_direction_compliance,
    ego_progress_along_expert_route,
    speed_limit_compliance,
)
from .tracks import agent_tracks, ego_track

MULTIPLIER_METRICS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "ego_is_making_progress",
                      "driving_direction_compliance")
WEIGHTED_METRICS = {"ego_progress_along_expert_route": 5.0, "time_to_collision_within_bound": 5.0,
                    "speed_limit_compliance": 4.0, "ego_is_comfortable": 2.0}
METRIC_NAMES = (
    "no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
    "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
    "speed_limit_compliance", "ego_is_comfortable",
)
RAW_KEYS = (
    "score_name", "ep_ratio", "cr", "da_fail", "n_collisions", "n_at_fault_collisions", "collision_class",
    "collision_energy", "ego_progress_m", "expert_progress_m", "min_ttc_s", "max_da_violation_m",
    "max_backward_m", "overspeed_integral", "max_overspeed_mps", "min_lon_accel", "max_lon_accel",
    "max_abs_lat_accel", "max_abs_lon_jerk", "max_abs_jerk", "max_abs_yaw_rate", "max_abs_yaw_accel",
    "comfort_failing_signals", "nc_first_failure_s", "dac_first_failure_s", "ddc_first_failure_s",
    "ttc_first_failure_s", "slc_first_failure_s", "comfort_first_failure_s",
)
RESULT_KEYS = (*METRIC_NAMES, "score", *RAW_KEYS)

__all__ = ["evaluate", "evaluate_arrays", "closed_loop_score", "score_name", "METRIC_NAMES", "RESULT_KEYS",
           "RAW_KEYS", "MULTIPLIER_METRICS", "WEIGHTED_METRICS"]


def closed_loop_score(metrics: dict) -> float:
    """score = NC * DAC * EMP * DDC * (5*EP + 5*TTC + 4*SLC + 2*C) / 16."""
    multiplier = 1.0
    for name in MULTIPLIER_METRICS:
        multiplier *= float(metrics[name])
    weighted = sum(weight * float(metrics[name]) for name, weight in WEIGHTED_METRICS.items())
    return multiplier * weighted / sum(WEIGHTED_METRICS.values())


def score_name(agents_mode: str) -> str:
    return "CLS-R" if str(agents_mode).lower().startswith("reactive") else "CLS-NR"


def evaluate_arrays(ego: pd.DataFrame, expert: pd.DataFrame | None, agents: pd.DataFrame | None, road_map,
                    route_edges, ego_length: float, ego_width: float, agents_mode: str = "non-reactive",
                    dt: float = 0.1) -> dict[str, float | str]:
    """Score one scenario from plain tables.

    ego / expert: columns x, y, heading, speed (box centre, rad ccw from +x, m/s), optional tick
    and acceleration (longitudinal, else derived from speed). agents: tick, id, x, y, heading,
    speed, length, width and optional kind (``mbappe.types.AgentKind``), at the ego's ticks.
    road_map: a ``mbappe.map.roadmap.RoadMap``. route_edges: the expert's SUMO edges in order
    (empty: EP = 1). expert may be None (EP = 1)."""
    ego_t = ego_track(ego, ego_length, ego_width, dt)
    expert_t = ego_track(expert, ego_length, ego_width, dt, what="expert") if expert is not None and len(
        expert) >= 2 else None
    tracks = agent_tracks(agents, ego_t.tick)
    lanes = assign_lanes(road_map, ego_t)

    nc = no_ego_at_fault_collisions(ego_t, tracks, lanes)
    ttc = time_to_collision(ego_t, tracks, lanes, nc)
    dac = drivable_area_compliance(road_map, ego_t, lanes)
    ddc = driving_direction_compliance(road_map, ego_t, lanes)
    slc = speed_limit_compliance(road_map, ego_t, lanes)
    ep = ego_progress_along_expert_route(road_map, ego_t, expert_t, route_edges)
    comfort = ego_is_comfortable(ego_t)

    ttc_failing = ttc <= TTC_BOUND
    at_fault = nc.at_fault
    row: dict[str, float | str] = {
        "no_ego_at_fault_collisions": nc.score,
        "drivable_area_compliance": dac.score,
        "driving_direction_compliance": ddc.score,
        "ego_is_making_progress": 1.0 if ep.ratio >= EMP_MIN_RATIO else 0.0,
        "ego_progress_along_expert_route": ep.ratio,
        "time_to_collision_within_bound": 0.0 if ttc_failing.any() else 1.0,
        "speed_limit_compliance": slc.score,
        "ego_is_comfortable": comfort.score,
    }
    row["score"] = closed_loop_score(row)
    row.update({
        "score_name": score_name(agents_mode),
        "ep_ratio": ep.ratio,
        "cr": 1.0 if nc.score < 1.0 else 0.0,
        "da_fail": 1.0 - dac.score,
        "n_collisions": float(len(nc.events)),
        "n_at_fault_collisions": float(len(at_fault)),
        "collision_class": at_fault[0]["class"] if at_fault else "",
        "collision_energy": max((e["energy"] for e in at_fault), default=0.0),
        "ego_progress_m": ep.ego_progress_m,
        "expert_progress_m": ep.expert_progress_m,
        # No predicted collision within the horizon reads as the horizon itself (keeps tables finite).
        "min_ttc_s": float(min(ttc.min(), TTC_HORIZON)),
        "max_da_violation_m": dac.max_violation_m,
        "max_backward_m": ddc.max_backward_m,
        "overspeed_integral": slc.overspeed_integral,
        "max_overspeed_mps": slc.max_overspeed_mps,
        **comfort.extremes,
        "comfort_failing_signals": ",".join(comfort.failing_signals),
        "nc_first_failure_s": at_fault[0]["time_s"] if at_fault else float("nan"),
        "dac_first_failure_s": dac.first_failure_s,
        "ddc_first_failure_s": ddc.first_failure_s,
        "ttc_first_failure_s": float(ego_t.time[int(np.argmax(ttc_failing))]) if ttc_failing.any()
        else float("nan"),
        "slc_first_failure_s": slc.first_failure_s,
        "comfort_first_failure_s": comfort.first_failure_s,
    })
    return row


def evaluate(history, road_map=None) -> dict[str, float | str]:
    """Score one stored ``SimulationHistory`` (road_map: loaded from ``history.net_file`` when None)."""
    if road_map is None:
        from mbappe.map.roadmap import RoadMap

        road_map = RoadMap.load(history.net_file)
    return evaluate_arrays(history.ego, history.expert, history.agents, road_map, history.route_edges,
                           history.ego_length, history.ego_width, agents_mode=history.agents_mode,
                           dt=history.dt)
