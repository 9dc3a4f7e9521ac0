"""Mining the 14 scenario types of ``/work/shared/specs/scenarios.md`` from recorded logs.

Contract (used by the catalogue builder):

- ``LogData``: one recorded log in memory (frames with the ``schema`` columns).
- ``MinedWindow``: one mined 15 s window, the ego, its primary type and every type it fits.
- ``THRESHOLDS``: every number of the rules, in one documented place (``MiningThresholds``).
- ``mine_log(log, thresholds=THRESHOLDS) -> list[MinedWindow]``, sorted by
  (scenario_type, start_step, ego_id).

See docs/mining.md for the rules, their thresholds and how a window is placed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.types import AgentKind
from sumo_scenarios import schema

STOPPING_PLACE_COLUMNS = {
    "id": "string",
    "kind": "string",  # 'bus_stop' | 'parking'
    "lane": "string",
    "start_pos": "float64",
    "end_pos": "float64",
}


@dataclass
class LogData:
    """One recorded log, in memory."""

    log_id: str
    map_id: str
    net_file: Path
    objects: pd.DataFrame  # schema.OBJECT_COLUMNS, one row per (step, object)
    agents: pd.DataFrame  # schema.AGENT_COLUMNS, one row per object
    lights: pd.DataFrame  # schema.LIGHT_COLUMNS, one row per (step, tls)
    stopping_places: pd.DataFrame  # STOPPING_PLACE_COLUMNS: bus stops and parking areas of the map


@dataclass(frozen=True)
class MinedWindow:
    """A mined scenario window: steps [start_step, start_step + 150] of the ego's track, with
    20 steps of logged history before ``start_step``."""

    ego_id: str
    start_step: int
    scenario_type: str  # the primary type (the one it was mined for)
    types: tuple[str, ...]  # every type the window fits (primary included), in SCENARIO_TYPES order
    route_edges: tuple[str, ...]  # the ego's normal edges over the window (+2 beyond), in order


@dataclass(frozen=True)
class MiningThresholds:
    """Every number the mining rules use. Steps are 0.1 s ticks."""

    # --- window placement -----------------------------------------------------------------
    event_offset_steps: int = 30
    """The tagged event happens this many steps (3 s) after the window start."""
    scenario_steps: int = schema.SCENARIO_STEPS
    """Window length (150 steps = 15 s); the ego must be logged over [start, start + this]."""
    history_steps: int = schema.HISTORY_STEPS
    """Steps of history the ego must be logged for before the start (2 s)."""
    min_event_separation_steps: int = 150
    """Per (ego, type), events closer than this (15 s) to the last kept one are dropped."""
    tag_horizon_steps: int = 60
    """A window fits a type when that type is active at some step in [start, start + this]."""
    route_extra_edges: int = 2
    """Normal edges beyond the window end appended to route_edges, when logged."""

    # --- candidate egos -------------------------------------------------------------------
    ego_vclasses: tuple[str, ...] = ("passenger", "private", "taxi", "evehicle", "delivery")
    """Car-like SUMO vClasses that may become the ego."""
    ego_min_max_speed: float = 0.5
    """An ego must reach at least this speed somewhere in the log (excludes parked vehicles)."""

    # --- shared speed levels ----------------------------------------------------------------
    stop_speed: float = 0.3
    """Below this (m/s) a vehicle counts as stopped (stopping_with_lead, waiting_for_pedestrian)."""
    stationary_speed: float = 0.1
    """Below this (m/s) a vehicle is stationary (stationary_in_traffic; stopped at a stopping place)."""
    moving_speed: float = 0.3
    """Above this (m/s) a vehicle is moving (near_multiple_vehicles, traversing_pickup_dropoff)."""

    # --- starting_left_turn / starting_right_turn / straight at traffic light ------------------
    left_directions: tuple[str, ...] = ("l", "L")
    right_directions: tuple[str, ...] = ("r", "R")
    straight_directions: tuple[str, ...] = ("s",)

    # --- stopping_with_lead -------------------------------------------------------------------
    stopping_lead_distance: float = 15.0
    """Gap (m, rear bumper of the leader to front bumper of the ego) at the stop."""
    stopping_prior_speed: float = 2.0
    """'Decelerates to a stop': the ego was above this (m/s) within the lookback before stopping."""
    stopping_lookback_steps: int = 50
    """Lookback (5 s) for stopping_prior_speed."""

    # --- high_lateral_acceleration ------------------------------------------------------------
    lateral_accel: float = 1.5
    """abs(speed * yaw rate) above this (m/s^2) ..."""
    lateral_accel_min_steps: int = 10
    """... for at least this many steps (1 s)."""
    heading_smoothing_steps: int = 5
    """Centred moving-average window on the unwrapped heading before differentiating."""

    # --- high_magnitude_speed / low_magnitude_speed ----------------------------------------------
    high_speed: float = 13.9
    """m/s (50 km/h)."""
    high_speed_min_steps: int = 50
    low_speed_min: float = 0.3
    low_speed_max: float = 1.2
    low_speed_min_steps: int = 30

    # --- traversing_pickup_dropoff -------------------------------------------------------------
    pickup_stopped_speed: float = 0.1
    """A vehicle inside a stopping place below this speed (m/s) is stopped there."""

    # --- waiting_for_pedestrian_to_cross --------------------------------------------------------
    crossing_distance: float = 10.0
    """Ego centre within this distance (m) of the crossing's shape."""
    slowing_accel: float = -0.5
    """'Slowing': acceleration below this (m/s^2); 'stopped': speed below stop_speed."""

    # --- behind_long_vehicle ---------------------------------------------------------------------
    long_vehicle_length: float = 8.0
    long_vehicle_distance: float = 20.0

    # --- stationary_in_traffic ---------------------------------------------------------------------
    stationary_min_steps: int = 50
    stationary_neighbours: int = 3
    stationary_radius: float = 15.0

    # --- near_multiple_vehicles ---------------------------------------------------------------------
    near_neighbours: int = 6
    near_radius: float = 8.0

    # --- following_lane_with_lead -------------------------------------------------------------------
    following_speed: float = 3.5
    following_lead_distance: float = 20.0
    following_min_steps: int = 30
    """The ego follows (fast enough, leader close, same lane) for at least this many steps (3 s)."""


THRESHOLDS = MiningThresholds()


def mine_log(log: LogData, thresholds: MiningThresholds = THRESHOLDS) -> list[MinedWindow]:
    """Every window of ``log`` that fits one of the 14 types (first version: speed types)."""
    t = thresholds
    objects = log.objects.sort_values(["id", "step"], kind="stable")
    agents = log.agents.set_index("id")
    candidate_ids = agents.index[
        (agents["kind"] == int(AgentKind.VEHICLE)) & agents["vclass"].isin(t.ego_vclasses)
    ]
    ego_rows = objects[objects["id"].isin(candidate_ids)]
    windows: list[MinedWindow] = []
    for ego_id, track in ego_rows.groupby("id", sort=True):
        steps = track["step"].to_numpy()
        speed = track["speed"].to_numpy()
        if speed.max() < t.ego_min_max_speed:
            continue
        for scenario_type, mask, min_steps in (
            ("high_magnitude_speed", speed > t.high_speed, t.high_speed_min_steps),
            ("low_magnitude_speed", (speed >= t.low_speed_min) & (speed <= t.low_speed_max),
             t.low_speed_min_steps),
        ):
            last = -(10**9)
            for i in range(len(mask) - min_steps + 1):
                if mask[i] and (i == 0 or not mask[i - 1]) and mask[i:i + min_steps].all():
                    start = int(steps[i]) - t.event_offset_steps
                    wanted = np.arange(start - t.history_steps, start + t.scenario_steps + 1)
                    if not np.isin(wanted, steps).all() or steps[i] - last < t.min_event_separation_steps:
                        continue
                    last = int(steps[i])
                    edges = track.loc[(track["step"] >= start) & (track["step"] <= start + t.scenario_steps),
                                      "edge"]
                    route = tuple(dict.fromkeys(e for e in edges if e and not e.startswith(":")))
                    windows.append(MinedWindow(str(ego_id), start, scenario_type, (scenario_type,), route))
    return sorted(windows, key=lambda w: (w.scenario_type, w.start_step, w.ego_id))
