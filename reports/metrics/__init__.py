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

Tracking error (``expert_distance``): the distance (m) between the ego's and the expert's box
centres at the same tick, mean and max over the scenario, and the first tick where it exceeds
1 m (NaN when never); ``expert_path_distance``: the distance from the ego's centre to the
expert's whole path (the cross-track part, what decides drivable-area failures). For log replay
it is the controller's tracking error (0 under perfect tracking).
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
    *("expert_distance_mean_m", "expert_distance_max_m", "expert_distance_first_tick_over_1m",
      "expert_path_distance_mean_m", "expert_path_distance_max_m"),
    "expert_ticks_compared",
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
    (empty: EP = 1). expert may be None (EP = 1).

    The expert is compared over the ego's ticks only (a run stopped by ``--max-ticks`` is
    compared with the expert's first ticks, not its whole window); ``expert_ticks_compared``
    says how many expert ticks that was."""
    ego_t = ego_track(ego, ego_length, ego_width, dt)
    expert = expert_over_ego_ticks(ego, expert)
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
        **tracking_error(ego, expert),
        "expert_ticks_compared": float(len(expert)) if expert is not None else 0.0,
    })
    return row


def expert_over_ego_ticks(ego: pd.DataFrame, expert: pd.DataFrame | None) -> pd.DataFrame | None:
    """The expert's rows at the ego's ticks (by ``tick`` when both have it, else the first
    ``len(ego)`` rows): progress and tracking compare like with like."""
    if expert is None or len(ego) == 0:
        return expert
    if "tick" in ego and "tick" in expert:
        ticks = ego["tick"].to_numpy()
        keep = (expert["tick"] >= ticks.min()) & (expert["tick"] <= ticks.max())
        return expert[keep.to_numpy()].reset_index(drop=True)
    return expert.iloc[:len(ego)].reset_index(drop=True)


def _point_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 2) to the polyline ``path`` (M, 2)."""
    if len(path) == 1:
        return np.hypot(*(points - path[0]).T)
    a, b = path[:-1], path[1:]
    ab = b - a
    length2 = np.maximum((ab ** 2).sum(axis=1), 1e-12)
    t = np.clip(((points[:, None, :] - a[None]) * ab[None]).sum(axis=2) / length2[None], 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - nearest) ** 2).sum(axis=2)).min(axis=1)


def tracking_error(ego: pd.DataFrame, expert: pd.DataFrame | None) -> dict[str, float]:
    """Distance of the ego to the expert: same tick (mean, max, first tick over 1 m) and to the
    expert's path (mean, max). NaN without an expert."""
    nan = float("nan")
    keys = ("expert_distance_mean_m", "expert_distance_max_m", "expert_distance_first_tick_over_1m",
            "expert_path_distance_mean_m", "expert_path_distance_max_m")
    if expert is None or len(expert) == 0 or len(ego) == 0:
        return dict.fromkeys(keys, nan)
    if "tick" in ego and "tick" in expert:
        merged = ego[["tick", "x", "y"]].merge(expert[["tick", "x", "y"]], on="tick", suffixes=("", "_e"))
        ticks = merged["tick"].to_numpy(float)
    else:
        n = min(len(ego), len(expert))
        merged = pd.DataFrame({"x": ego["x"].to_numpy()[:n], "y": ego["y"].to_numpy()[:n],
                               "x_e": expert["x"].to_numpy()[:n], "y_e": expert["y"].to_numpy()[:n]})
        ticks = np.arange(n, dtype=float)
    if merged.empty:
        return dict.fromkeys(keys, nan)
    dist = np.hypot(merged["x"].to_numpy(float) - merged["x_e"].to_numpy(float),
                    merged["y"].to_numpy(float) - merged["y_e"].to_numpy(float))
    over = np.nonzero(dist > 1.0)[0]
    path = _point_to_path(ego[["x", "y"]].to_numpy(float), expert[["x", "y"]].to_numpy(float))
    return {"expert_distance_mean_m": float(dist.mean()), "expert_distance_max_m": float(dist.max()),
            "expert_distance_first_tick_over_1m": float(ticks[over[0]]) if len(over) else nan,
            "expert_path_distance_mean_m": float(path.mean()),
            "expert_path_distance_max_m": float(path.max())}


def evaluate(history, road_map=None) -> dict[str, float | str]:
    """Score one stored ``SimulationHistory`` (road_map: loaded from ``history.net_file`` when None)."""
    if road_map is None:
        from mbappe.map.roadmap import RoadMap

        road_map = RoadMap.load(history.net_file)
    return evaluate_arrays(history.ego, history.expert, history.agents, road_map, history.route_edges,
                           history.ego_length, history.ego_width, agents_mode=history.agents_mode,
                           dt=history.dt)


def failure_details(history, road_map=None, series: bool = False) -> dict:
    """Where and with whom the metrics fail, for the run viewer (``mbappe view``), computed as
    ``evaluate`` computes them: ``collisions`` (every collision: other party's id, frame, class,
    at fault), ``ttc`` (the first frame under the bound and the object it is measured to) and
    ``comfort`` (every stretch of frames a signal is out of bounds,
    ``reports.metrics.comfort.failure_episodes``).

    ``series=True`` adds ``series``: per frame of the ego, the quantities the metrics threshold,
    from the same helpers: ``ttc_s`` (inf where nothing is hit within the horizon),
    ``lead_gap_m`` (``collisions.lead_gap``, NaN without a lead), ``progress_m`` and
    ``expert_progress_m`` (along the expert route, ``map_metrics.route_progress``; absent without
    a route), ``lane_offset_m`` (signed offset from the centre lane's centreline, NaN off lane)
    and ``da_outside_m`` (``map_metrics.distance_outside_drivable_area``)."""
    from .collisions import lead_gap, time_to_collision_with_agents
    from .comfort import failure_episodes
    from .map_metrics import centre_on_lanes, distance_outside_drivable_area, route_progress

    if road_map is None:
        from mbappe.map.roadmap import RoadMap

        road_map = RoadMap.load(history.net_file)
    ego_t = ego_track(history.ego, history.ego_length, history.ego_width, history.dt)
    out: dict = {"collisions": [], "ttc": None, "comfort": failure_episodes(ego_t)}
    if ego_t.num_frames < 2:
        return out
    tracks = agent_tracks(history.agents, ego_t.tick)
    lanes = assign_lanes(road_map, ego_t)
    nc = no_ego_at_fault_collisions(ego_t, tracks, lanes)
    ttc, party = time_to_collision_with_agents(ego_t, tracks, lanes, nc)
    out["collisions"] = [{"id": e["id"], "frame": e["frame"], "class": e["class"], "at_fault": e["at_fault"]}
                         for e in nc.events]
    failing = np.flatnonzero(ttc <= TTC_BOUND)
    if failing.size:
        frame = int(failing[0])
        out["ttc"] = {"frame": frame, "ttc_s": float(ttc[frame]),
                      "id": str(tracks.ids[party[frame]]) if party[frame] >= 0 else None}
    if series:
        gap, _ = lead_gap(ego_t, tracks)
        _, offset = centre_on_lanes(road_map, ego_t, lanes)
        out["series"] = {"ttc_s": ttc, "lead_gap_m": gap, "lane_offset_m": offset,
                         "da_outside_m": distance_outside_drivable_area(road_map, lanes)}
        expert = expert_over_ego_ticks(history.ego, history.expert)
        expert_t = ego_track(expert, history.ego_length, history.ego_width, history.dt, what="expert") if (
            expert is not None and len(expert) >= 2) else None
        progress = route_progress(road_map, ego_t, expert_t, history.route_edges)
        if progress is not None:
            out["series"]["progress_m"], out["series"]["expert_progress_m"] = progress
    return out
