"""Mining the 14 scenario types of ``shared/specs/scenarios.md`` (the project's design notes) from
recorded logs.

Contract (used by the catalogue builder):

- ``LogData``: one recorded log in memory (frames with the ``schema`` columns).
- ``MinedWindow``: one mined 15 s window, the ego, its primary type and every type it fits.
- ``THRESHOLDS``: every number of the rules, in one documented place (``MiningThresholds``).
- ``mine_log(log, thresholds=THRESHOLDS) -> list[MinedWindow]``, sorted by
  (scenario_type, start_step, ego_id).

See docs/mining.md for the rules, their thresholds and how a window is placed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import shapely
import sumolib

from mbappe.errors import InputFileError, MbappeError
from mbappe.types import AgentKind, wrap_angle
from sumo_scenarios import schema

STOPPING_PLACE_KINDS = ("bus_stop", "parking")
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
    max_step_jump: float = 8.0
    """Consecutive positions further apart than speed * dt + this (m) are a SUMO teleport: the
    ego's track is split there and no window spans it."""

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

    # --- leading vehicle (stopping_with_lead, behind_long_vehicle, following_lane_with_lead) -------
    lead_lookahead_lanes: int = 3
    """With no leader on its own lane, the next lanes the ego is logged on (up to this many,
    junction internal lanes included) are searched for the rear-most vehicle."""
    min_lead_gap: float = -0.5
    """A 'leader' closer than this (m; negative = overlapping) is not one."""


THRESHOLDS = MiningThresholds()

_VEHICLE = int(AgentKind.VEHICLE)
_BICYCLE = int(AgentKind.BICYCLE)
_PEDESTRIAN = int(AgentKind.PEDESTRIAN)
_STATIC = int(AgentKind.STATIC)
_LEAD_KINDS = (_VEHICLE, _BICYCLE)  # what counts as a leading vehicle on a lane
_NEIGHBOUR_KINDS = (_VEHICLE,)  # what the 'vehicles within r' counts count (parked/cones are STATIC)
_PARKED_KINDS = (_VEHICLE, _STATIC)  # what may stand in a bus stop / parking area
_NEIGHBOUR_CHUNK = 200_000  # query rows per pass of the neighbour count


# ---------------------------------------------------------------------------------------------
# Network facts the rules need (read once per network file with sumolib)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetFacts:
    """What mining needs from a SUMO network."""

    connections: dict[tuple[str, str], tuple[str, str]]  # (from lane, to lane) -> (dir, tls id or '')
    via_lanes: dict[str, tuple[str, str]]  # first internal lane of a connection -> (dir, tls id or '')
    lane_length: dict[str, float]  # every lane, internal ones included
    lane_edge: dict[str, str]
    crossing_of_lane: dict[str, str]  # lane of a 'crossing' edge -> that edge
    crossing_shape: dict[str, np.ndarray]  # crossing edge -> (n, 2) centreline
    crossed_edges: dict[str, tuple[str, ...]]  # crossing edge -> the road edges it crosses
    internal_exit_edge: dict[str, str]  # internal lane -> the normal edge its connection leads to


def load_net_facts(net_file: str | Path) -> NetFacts:
    """Read (cached per path, size and mtime) the facts of a .net.xml[.gz].

    Raises InputFileError naming the file when it is missing or not a readable SUMO network."""
    path = Path(net_file)
    if not path.is_file():
        raise InputFileError(path, "network file not found")
    stat = path.stat()
    return _load_net_facts(str(path.resolve()), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _load_net_facts(path: str, _mtime_ns: int, _size: int) -> NetFacts:
    try:
        net = sumolib.net.readNet(path, withInternal=True)
    except Exception as exc:  # sumolib raises whatever its XML parser raises
        raise InputFileError(path, f"not a readable SUMO network ({type(exc).__name__}: {exc})") from exc
    connections: dict[tuple[str, str], tuple[str, str]] = {}
    via_lanes: dict[str, tuple[str, str]] = {}
    lane_length: dict[str, float] = {}
    lane_edge: dict[str, str] = {}
    crossing_of_lane: dict[str, str] = {}
    crossing_shape: dict[str, np.ndarray] = {}
    crossed_edges: dict[str, tuple[str, ...]] = {}
    internal_exit_edge: dict[str, str] = {}
    for edge in net.getEdges(withInternal=True):
        function = edge.getFunction()
        for lane in edge.getLanes():
            lane_length[lane.getID()] = float(lane.getLength())
            lane_edge[lane.getID()] = edge.getID()
            if function == "crossing":
                crossing_of_lane[lane.getID()] = edge.getID()
                crossing_shape[edge.getID()] = np.asarray(lane.getShape(), dtype=np.float64)
                crossed_edges[edge.getID()] = tuple(
                    e if isinstance(e, str) else e.getID() for e in edge.getCrossingEdges())
            if function != "":
                continue
            for connection in lane.getOutgoing():
                to_lane = connection.getToLane()
                if to_lane.getEdge().getFunction() != "":
                    continue  # sidewalk -> walking area: pedestrians only
                value = (connection.getDirection(), connection.getTLSID() or "")
                connections[(lane.getID(), to_lane.getID())] = value
                via = connection.getViaLaneID()
                if via:
                    via_lanes[via] = value
                for _ in range(8):  # the chain of internal lanes of this connection
                    if not via or via in internal_exit_edge:
                        break
                    internal_exit_edge[via] = to_lane.getEdge().getID()
                    via = next((c.getViaLaneID() for c in net.getLane(via).getOutgoing()), "")
    return NetFacts(connections, via_lanes, lane_length, lane_edge, crossing_of_lane, crossing_shape,
                    crossed_edges, internal_exit_edge)


# ---------------------------------------------------------------------------------------------
# Per-row helpers on the ego table (rows sorted by ego id then step)
# ---------------------------------------------------------------------------------------------


def _shift(values: np.ndarray, fill) -> np.ndarray:
    """values[i - 1] at i (fill at 0)."""
    out = np.empty_like(values)
    out[0:1] = fill
    out[1:] = values[:-1]
    return out


def _qualifying_runs(mask: np.ndarray, new_segment: np.ndarray,
                     min_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(active, onset): rows inside runs of ``mask`` of at least ``min_steps`` consecutive rows of
    one segment, and the first row of each such run."""
    if len(mask) == 0:
        return mask.copy(), mask.copy()
    run_start = mask & (new_segment | ~_shift(mask, False))
    run_id = np.cumsum(run_start) - 1
    lengths = np.bincount(run_id[mask], minlength=max(int(run_id[-1]) + 1, 1))
    active = mask & (lengths[np.maximum(run_id, 0)] >= min_steps)
    return active, run_start & active


def _windowed(values: np.ndarray, seg_lo: np.ndarray, seg_hi: np.ndarray, before: int, after: int):
    """Index bounds [lo, hi] of the window [i - before, i + after] clipped to each row's segment."""
    index = np.arange(len(values))
    return np.maximum(index - before, seg_lo), np.minimum(index + after, seg_hi)


def _lateral_acceleration(heading, speed, new_segment, seg_lo, seg_hi, dt, smoothing_steps):
    """speed * yaw rate, the yaw rate from the unwrapped, moving-average-smoothed heading."""
    step_turn = np.where(new_segment, 0.0, wrap_angle(np.diff(heading, prepend=heading[:1])))
    unwrapped = np.cumsum(step_turn)  # a constant offset per segment: differentiation ignores it
    half = max(int(smoothing_steps) // 2, 0)
    lo, hi = _windowed(unwrapped, seg_lo, seg_hi, half, half)
    sums = np.concatenate([[0.0], np.cumsum(unwrapped)])
    smooth = (sums[hi + 1] - sums[lo]) / (hi - lo + 1)
    lo, hi = _windowed(smooth, seg_lo, seg_hi, 1, 1)
    span = (hi - lo) * dt
    yaw_rate = np.divide(smooth[hi] - smooth[lo], span, out=np.zeros_like(smooth), where=span > 0)
    return speed * yaw_rate


# ---------------------------------------------------------------------------------------------
# mine_log
# ---------------------------------------------------------------------------------------------


def mine_log(log: LogData, thresholds: MiningThresholds = THRESHOLDS) -> list[MinedWindow]:
    """Every window of ``log`` in which a car-like logged vehicle does one of the 14 types.

    Per (candidate ego, type): the event steps of the type on the ego's track (rules in
    docs/mining.md), a window starting ``event_offset_steps`` before each event, kept when the
    ego is logged without a gap over [start - history, start + scenario_steps] and the event is
    at least ``min_event_separation_steps`` after the last kept one. Each window is tagged with
    every type active over [start, start + tag_horizon_steps]. Sorted by (type, start, ego)."""
    t = thresholds
    objects = log.objects
    missing = [column for column in schema.OBJECT_COLUMNS if column not in objects.columns]
    if missing:
        raise MbappeError(f"log {log.log_id}: objects table lacks columns {', '.join(missing)}")
    missing = [column for column in ("id", "kind", "vclass") if column not in log.agents.columns]
    if missing:
        raise MbappeError(f"log {log.log_id}: agents table lacks columns {', '.join(missing)}")
    if len(objects) == 0:
        return []
    net = load_net_facts(log.net_file)

    # --- whole-log arrays (codes for the strings) ------------------------------------------------
    step = objects["step"].to_numpy(np.int64)
    # float32 where the log stores float32 (speeds, lengths, positions along lanes: cm precision);
    # a one-hour Bologna log has ~17 M rows, so every full-length array counts.
    kind = objects["kind"].to_numpy(np.int8)
    x = objects["x"].to_numpy(np.float64)
    y = objects["y"].to_numpy(np.float64)
    speed = objects["speed"].to_numpy(np.float32)
    accel = objects["accel"].to_numpy(np.float32)
    length = objects["length"].to_numpy(np.float32)
    lane_pos = objects["lane_pos"].to_numpy(np.float32)
    id_code, id_names = pd.factorize(objects["id"].astype(str), sort=True)
    id_names = np.asarray(id_names, dtype=object)
    id_code = id_code.astype(np.int32)
    lane_code, lane_names = pd.factorize(objects["lane"].fillna("").astype(str), sort=True)
    edge_code, edge_names = pd.factorize(objects["edge"].fillna("").astype(str), sort=True)
    lane_code, edge_code = lane_code.astype(np.int32), edge_code.astype(np.int32)
    lane_names = np.asarray(lane_names, dtype=object)
    edge_names = np.asarray(edge_names, dtype=object)
    n_lanes = len(lane_names)
    lane_is_set = np.array([name != "" for name in lane_names], dtype=bool)
    lane_is_internal = np.array([name.startswith(":") for name in lane_names], dtype=bool)
    lane_is_normal = lane_is_set & ~lane_is_internal
    edge_is_normal = np.array([name != "" and not name.startswith(":") for name in edge_names], dtype=bool)
    lane_length = np.array([net.lane_length.get(name, np.nan) for name in lane_names], dtype=np.float64)

    # --- candidate egos ----------------------------------------------------------------------
    agents = log.agents
    car_like = agents[(agents["kind"] == _VEHICLE) & agents["vclass"].astype(str).isin(t.ego_vclasses)]
    candidate_id = np.isin(id_names, car_like["id"].astype(str).to_numpy())
    max_speed = np.full(len(id_names), -np.inf)
    np.maximum.at(max_speed, id_code, speed)
    candidate_id &= max_speed >= t.ego_min_max_speed
    order = np.lexsort((step, id_code))
    # Rows off the road (lane '': parked in a parking area) are no ego rows: no window spans them.
    ego = order[candidate_id[id_code[order]] & (kind[order] == _VEHICLE) & lane_is_set[lane_code[order]]]
    if len(ego) == 0:
        return []

    e_id, e_step, e_speed = id_code[ego], step[ego], speed[ego]
    e_lane, e_edge = lane_code[ego], edge_code[ego]
    new_segment = np.ones(len(ego), dtype=bool)
    jump = np.hypot(np.diff(x[ego]), np.diff(y[ego]))
    reach = np.maximum(e_speed[1:], e_speed[:-1]) * schema.DT + t.max_step_jump
    new_segment[1:] = (e_id[1:] != e_id[:-1]) | (e_step[1:] != e_step[:-1] + 1) | (jump > reach)
    seg = np.cumsum(new_segment) - 1
    seg_first_row = np.flatnonzero(new_segment)
    seg_last_row = np.concatenate([seg_first_row[1:] - 1, [len(ego) - 1]])
    seg_lo, seg_hi = seg_first_row[seg], seg_last_row[seg]
    prev_lane = np.where(new_segment, -1, _shift(e_lane, -1))
    prev_edge = np.where(new_segment, -1, _shift(e_edge, -1))
    prev_speed = np.where(new_segment, np.nan, _shift(e_speed, np.nan))
    cur_normal = lane_is_normal[e_lane]
    prev_normal = (prev_lane >= 0) & lane_is_normal[np.maximum(prev_lane, 0)]

    # --- leading vehicle: same lane, else the rear-most one on the ego's next lane ----------------
    sorted_rows, sorted_key = _lane_sorted_rows(step, kind, lane_code, lane_pos, lane_is_set, n_lanes)
    lead_gap, lead_length = _leaders(sorted_rows, sorted_key, lane_pos, length, len(step))
    e_gap, e_lead_length = lead_gap[ego], lead_length[ego]
    _leaders_ahead_on_path(e_gap, e_lead_length, e_step, e_lane, lane_pos[ego], new_segment, seg, lane_length,
                           _rear_most(sorted_rows, sorted_key, lane_pos, length), n_lanes,
                           t.lead_lookahead_lanes)
    # A leader overlapping the ego (gap below min_lead_gap) is no leader: on a lane ahead, its
    # rear lies on another approach to the junction.
    has_lead = ~np.isnan(e_gap) & (e_gap >= t.min_lead_gap)

    # --- junction entries (turn direction) and lane changes ----------------------------------------
    entry = (~new_segment) & prev_normal & (e_lane != prev_lane) & (
        lane_is_internal[e_lane] | (cur_normal & (e_edge != prev_edge)))
    direction, signalised = _entry_connections(np.flatnonzero(entry), prev_lane, e_lane, cur_normal,
                                               new_segment, seg_hi, lane_names, net)
    entry_rows = np.flatnonzero(entry)
    lane_change = (~new_segment) & cur_normal & prev_normal & (e_edge == prev_edge) & (e_lane != prev_lane)

    # --- neighbour counts (per-step grid) ---------------------------------------------------------------
    e_x, e_y = x[ego], y[ego]
    stationary = e_speed < t.stationary_speed
    moving = e_speed > t.moving_speed
    # Only rows that can still qualify are queried (stationary: inside a long enough run).
    stationary_long, _ = _qualifying_runs(stationary, new_segment, t.stationary_min_steps)
    crowded_stationary = _has_neighbours(step, kind, x, y, ego, stationary_long, t.stationary_radius,
                                         t.stationary_neighbours)
    crowded_moving = _has_neighbours(step, kind, x, y, ego, moving, t.near_radius, t.near_neighbours)

    route_blocks = _route_blocks(e_edge, edge_is_normal, new_segment)
    # Edges of the ego's path: logged ones, and for rows inside a junction the connection's exit
    # edge (known even when the log ends there). Codes index ``all_edges`` (log edges first).
    net_only_edges = sorted(set(net.lane_edge.values()) - set(edge_names))
    all_edges = np.array(list(edge_names) + net_only_edges, dtype=object)
    all_edge_index = {name: i for i, name in enumerate(all_edges)}
    edge_here, edge_next = _path_edges(route_blocks, seg_lo, seg_hi)
    exit_edge = np.array([all_edge_index.get(net.internal_exit_edge.get(name, ""), -1)
                          for name in lane_names], dtype=np.int64)
    edge_next = np.where(lane_is_internal[e_lane] & (exit_edge[e_lane] >= 0), exit_edge[e_lane], edge_next)

    # --- the 14 masks: (active rows, onset rows) per type --------------------------------------------
    masks: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def point_event(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        flags = np.zeros(len(ego), dtype=bool)
        flags[rows] = True
        return flags, flags

    masks["starting_left_turn"] = point_event(entry_rows[np.isin(direction, t.left_directions)])
    masks["starting_right_turn"] = point_event(entry_rows[np.isin(direction, t.right_directions)])
    masks["starting_straight_traffic_light_intersection_traversal"] = point_event(
        entry_rows[np.isin(direction, t.straight_directions) & signalised])

    stop_onset = np.flatnonzero((e_speed < t.stop_speed) & (prev_speed >= t.stop_speed) & has_lead
                                & (e_gap <= t.stopping_lead_distance))
    if len(stop_onset):
        back = stop_onset[:, None] - np.arange(t.stopping_lookback_steps + 1)[None, :]
        in_segment = back >= seg_lo[stop_onset][:, None]
        prior = np.where(in_segment, e_speed[np.maximum(back, 0)], -np.inf).max(axis=1)
        stop_onset = stop_onset[prior >= t.stopping_prior_speed]
    masks["stopping_with_lead"] = point_event(stop_onset)

    e_heading = objects["heading"].to_numpy()[ego].astype(np.float64)  # float64: unwrapped sums
    lateral = _lateral_acceleration(e_heading, e_speed.astype(np.float64), new_segment,
                                    seg_lo, seg_hi, schema.DT, t.heading_smoothing_steps)
    masks["high_lateral_acceleration"] = _qualifying_runs(np.abs(lateral) > t.lateral_accel, new_segment,
                                                          t.lateral_accel_min_steps)
    masks["high_magnitude_speed"] = _qualifying_runs(e_speed > t.high_speed, new_segment,
                                                     t.high_speed_min_steps)
    masks["low_magnitude_speed"] = _qualifying_runs(
        (e_speed >= t.low_speed_min) & (e_speed <= t.low_speed_max), new_segment, t.low_speed_min_steps)
    masks["traversing_pickup_dropoff"] = _qualifying_runs(
        moving & _beside_occupied_stopping_place(log.stopping_places, net, step, kind, lane_code, lane_pos,
                                                 length, speed, ego, e_edge, edge_names, lane_names, t),
        new_segment, 1)
    slowing = (e_speed < t.stop_speed) | (accel[ego] < t.slowing_accel)
    masks["waiting_for_pedestrian_to_cross"] = _qualifying_runs(
        slowing & _near_occupied_crossing(net, step, kind, lane_code, lane_names, all_edges, ego, e_x, e_y,
                                          e_heading,
                                          (edge_here, edge_next), slowing, t.crossing_distance),
        new_segment, 1)
    masks["behind_long_vehicle"] = _qualifying_runs(
        has_lead & (e_lead_length >= t.long_vehicle_length) & (e_gap <= t.long_vehicle_distance),
        new_segment, 1)
    masks["stationary_in_traffic"] = _qualifying_runs(
        stationary & crowded_stationary, new_segment, t.stationary_min_steps)
    masks["near_multiple_vehicles"] = _qualifying_runs(moving & crowded_moving,
                                                       new_segment, 1)
    masks["changing_lane"] = point_event(np.flatnonzero(lane_change))
    masks["following_lane_with_lead"] = _qualifying_runs(
        (e_speed > t.following_speed) & has_lead & (e_gap <= t.following_lead_distance) & ~lane_change,
        new_segment, t.following_min_steps)

    # --- windows -------------------------------------------------------------------------------------
    seg_first_step, seg_last_step = e_step[seg_first_row], e_step[seg_last_row]
    active_rows = {name: np.flatnonzero(active) for name, (active, _) in masks.items()}
    windows: list[MinedWindow] = []
    for scenario_type in schema.SCENARIO_TYPES:
        onset_rows = np.flatnonzero(masks[scenario_type][1])
        start = e_step[onset_rows] - t.event_offset_steps
        covered = ((seg_first_step[seg[onset_rows]] <= start - t.history_steps)
                   & (seg_last_step[seg[onset_rows]] >= start + t.scenario_steps))
        kept = _separated(onset_rows[covered], e_id, e_step, t.min_event_separation_steps)
        first_rows = kept - t.event_offset_steps  # the segment is gap-free: rows are steps
        tag_end = np.minimum(first_rows + t.tag_horizon_steps, seg_hi[kept]) + 1
        fits = {name: np.searchsorted(rows, tag_end) > np.searchsorted(rows, first_rows)
                for name, rows in active_rows.items()}
        for k, row in enumerate(kept):
            types = tuple(name for name in schema.SCENARIO_TYPES if fits[name][k] or name == scenario_type)
            route = _route_edges(route_blocks, int(first_rows[k]), int(first_rows[k]) + t.scenario_steps,
                                 int(seg_hi[row]), t.route_extra_edges, edge_names)
            windows.append(MinedWindow(str(id_names[e_id[row]]), int(e_step[row] - t.event_offset_steps),
                                       scenario_type, types, route))
    windows.sort(key=lambda w: (w.scenario_type, w.start_step, w.ego_id))
    return windows


def _lane_sorted_rows(step, kind, lane_code, lane_pos, lane_is_set, n_lanes):
    """Rows of lead-kind objects on a lane, sorted by (step, lane, lane_pos), and their
    (step, lane) keys step * n_lanes + lane."""
    rows = np.flatnonzero(np.isin(kind, _LEAD_KINDS) & lane_is_set[lane_code])
    key = step[rows] * n_lanes + lane_code[rows]
    if len(rows) == 0:
        return rows, key
    pos = lane_pos[rows].astype(np.float64)
    pos -= pos.min()
    span = float(np.ceil(pos.max())) + 1.0
    if float(key.max()) * span < 2.0**44:  # one sort on key * span + pos: exact to < 1 mm
        order = np.argsort(key * span + pos, kind="stable")
    else:
        order = np.lexsort((pos, key))
    return rows[order], key[order]


def _leaders(sorted_rows, sorted_key, lane_pos, length, n):
    """Per row: gap (m, leader's rear bumper - own front bumper) to the next lead-kind object ahead
    on the same lane at the same step, and that leader's length (NaN when none)."""
    gap, lead_length = np.full(n, np.nan, dtype=np.float32), np.full(n, np.nan, dtype=np.float32)
    same = sorted_key[1:] == sorted_key[:-1]
    follower, leader = sorted_rows[:-1][same], sorted_rows[1:][same]
    gap[follower] = lane_pos[leader] - length[leader] - lane_pos[follower]
    lead_length[follower] = length[leader]
    return gap, lead_length


def _rear_most(sorted_rows, sorted_key, lane_pos, length):
    """Sorted keys of every (step, lane) holding a lead-kind object, with the lane_pos and length
    of the rear-most one there."""
    first = np.ones(len(sorted_rows), dtype=bool)
    first[1:] = sorted_key[1:] != sorted_key[:-1]
    rows = sorted_rows[first]
    return sorted_key[first], lane_pos[rows], length[rows]


def _leaders_ahead_on_path(e_gap, e_lead_length, e_step, e_lane, e_pos, new_segment, seg, lane_length,
                           rear_most, n_lanes, lookahead):
    """Fill (in place) the leader of ego rows that have none on their own lane with the rear-most
    lead-kind object on the next ``lookahead`` lanes the ego is logged on later in its segment;
    the gap adds the rest of the own lane and the lengths of the lanes in between."""
    if lookahead <= 0 or not np.isnan(e_gap).any():
        return
    rear_key, rear_pos, rear_length = rear_most
    if len(rear_key) == 0:
        return
    block_start = new_segment | (e_lane != _shift(e_lane, -1))
    starts = np.flatnonzero(block_start)
    block = np.cumsum(block_start) - 1
    block_lane, block_seg = e_lane[starts], seg[starts]
    offset = lane_length[e_lane] - e_pos  # rest of the own lane
    for k in range(1, lookahead + 1):
        later = np.minimum(block + k, len(starts) - 1)
        on_path = (block + k < len(starts)) & (block_seg[later] == seg)
        ahead_lane = block_lane[later]
        rows = np.flatnonzero(np.isnan(e_gap) & on_path)
        key = e_step[rows] * n_lanes + ahead_lane[rows]
        where = np.minimum(np.searchsorted(rear_key, key), len(rear_key) - 1)
        found = rear_key[where] == key
        rows, where = rows[found], where[found]
        e_gap[rows] = offset[rows] + rear_pos[where] - rear_length[where]
        e_lead_length[rows] = rear_length[where]
        offset = offset + lane_length[ahead_lane]


def _entry_connections(entry_rows, prev_lane, e_lane, cur_normal, new_segment, seg_hi, lane_names, net):
    """Direction and signalised flag of the connection each junction entry uses: looked up by
    (last normal lane, next normal lane) of the ego, else by the internal lane entered."""
    n = len(e_lane)
    index = np.where(cur_normal, np.arange(n), n)
    next_normal_row = np.minimum.accumulate(index[::-1])[::-1]  # first normal row at or after i
    directions = np.full(len(entry_rows), "", dtype=object)
    tls = np.full(len(entry_rows), "", dtype=object)
    for k, row in enumerate(entry_rows):  # one per junction passage: few, dict look-ups
        to_row = next_normal_row[row]
        value = None
        if to_row <= seg_hi[row]:
            value = net.connections.get((lane_names[prev_lane[row]], lane_names[e_lane[to_row]]))
        if value is None:
            value = net.via_lanes.get(lane_names[e_lane[row]])
        if value is not None:
            directions[k], tls[k] = value
    return directions.astype(str), tls.astype(str) != ""


def _has_neighbours(step, kind, x, y, ego, query, radius, at_least):
    """Per ego row (False where not ``query``): at least ``at_least`` neighbour-kind objects
    (itself excluded) have their centre within ``radius`` at the same step.

    A grid of ``radius`` cells per step: a query row can only see the points of its 3 x 3 cells
    (three runs of consecutive sorted keys, found by searchsorted). Rows whose cells hold too few
    points are decided from the cell counts alone; the others check the distances."""
    result = np.zeros(len(ego), dtype=bool)
    others = np.flatnonzero(np.isin(kind, _NEIGHBOUR_KINDS))
    rows = ego[query]
    if len(rows) == 0 or len(others) == 0:
        return result
    cell_x = np.floor(x / radius).astype(np.int64)
    cell_y = np.floor(y / radius).astype(np.int64)
    x0, y0 = cell_x[others].min() - 1, cell_y[others].min() - 1
    width = cell_x[others].max() - x0 + 2
    height = cell_y[others].max() - y0 + 2

    def cell_key(index):
        return (step[index] * width + (cell_x[index] - x0)) * height + (cell_y[index] - y0)

    point_key = cell_key(others)
    order = np.argsort(point_key, kind="stable")
    sorted_key = point_key[order]
    # Coordinates relative to the grid origin fit float32 (mm precision at city scale), in key
    # order so that candidate reads are near-contiguous.
    origin_x, origin_y = x0 * radius, y0 * radius
    sorted_x = (x[others[order]] - origin_x).astype(np.float32)
    sorted_y = (y[others[order]] - origin_y).astype(np.float32)
    # Queries in key order (searchsorted on sorted needles is cache-friendly), in chunks that
    # bound the candidate arrays in dense traffic.
    rows = rows[np.argsort(cell_key(rows), kind="stable")]
    has = np.zeros(len(rows), dtype=bool)
    radius_sq = np.float32(radius * radius)
    for chunk_start in range(0, len(rows), _NEIGHBOUR_CHUNK):
        chunk = rows[chunk_start:chunk_start + _NEIGHBOUR_CHUNK]
        itself = np.isin(kind[chunk], _NEIGHBOUR_KINDS).astype(np.int64)
        ranges = []
        own_key = cell_key(chunk)
        for dx in (-1, 0, 1):  # cell (dx, dy) has key own + dx * height + dy: a column is one range
            lo = np.searchsorted(sorted_key, own_key + (dx * height - 1), side="left")
            ranges.append((lo, np.searchsorted(sorted_key, own_key + (dx * height + 1), side="right") - lo))
        in_cells = sum(n for _, n in ranges) - itself
        open_rows = np.flatnonzero(in_cells >= at_least)  # the others cannot reach at_least
        if len(open_rows) == 0:
            continue
        query_x = (x[chunk[open_rows]] - origin_x).astype(np.float32)
        query_y = (y[chunk[open_rows]] - origin_y).astype(np.float32)
        found = -itself[open_rows]
        for lo, n_in_cells in ranges:
            lo, n_in_cells = lo[open_rows], n_in_cells[open_rows]
            total = int(n_in_cells.sum())
            if total == 0:
                continue
            first = np.cumsum(n_in_cells) - n_in_cells
            candidate = np.repeat(lo - first, n_in_cells) + np.arange(total)
            close = ((sorted_x[candidate] - np.repeat(query_x, n_in_cells)) ** 2
                     + (sorted_y[candidate] - np.repeat(query_y, n_in_cells)) ** 2) <= radius_sq
            close_sum = np.concatenate([[0], np.cumsum(close)])  # a query's candidates are one range
            found = found + close_sum[first + n_in_cells] - close_sum[first]
        has[chunk_start + open_rows] = found >= at_least
    has_by_row = np.zeros(len(step), dtype=bool)
    has_by_row[rows] = has
    result[query] = has_by_row[ego[query]]
    return result


def _path_edges(blocks, seg_lo, seg_hi) -> tuple[np.ndarray, np.ndarray]:
    """Per ego row: the normal edge it is on or last was on, and the next other normal edge it is
    logged on, in its segment (edge codes, -1 when none)."""
    block_first, block_last, block_edge = blocks
    n = len(seg_lo)
    if len(block_first) == 0:
        return np.full(n, -1), np.full(n, -1)
    later = np.searchsorted(block_first, np.arange(n), side="right")  # first block starting after i
    current = later - 1
    has_current = (current >= 0) & (block_last[np.maximum(current, 0)] >= seg_lo)
    has_next = (later < len(block_first)) & (block_first[np.minimum(later, len(block_first) - 1)] <= seg_hi)
    return (np.where(has_current, block_edge[np.maximum(current, 0)], -1),
            np.where(has_next, block_edge[np.minimum(later, len(block_first) - 1)], -1))


def _near_occupied_crossing(net, step, kind, lane_code, lane_names, edge_names, ego, e_x, e_y, e_heading,
                            path_edges, query, distance):
    """Per ego row: some pedestrian is on a crossing of the ego's path (it crosses the edge the ego
    is on or the next one it drives) whose shape is within ``distance`` of the ego centre and
    ahead of it (only rows in ``query`` are checked)."""
    near = np.zeros(len(ego), dtype=bool)
    if not net.crossing_shape:
        return near
    crossings = sorted(net.crossing_shape)
    crossing_index = {name: i for i, name in enumerate(crossings)}
    lane_crossing = np.array([crossing_index.get(net.crossing_of_lane.get(name, ""), -1)
                              for name in lane_names], dtype=np.int64)
    walkers = np.flatnonzero((kind == _PEDESTRIAN) & (lane_crossing[lane_code] >= 0))
    rows = np.flatnonzero(query)
    if len(walkers) == 0 or len(rows) == 0:
        return near
    occupied = pd.DataFrame({"step": step[walkers], "crossing": lane_crossing[lane_code[walkers]]})
    occupied = occupied.drop_duplicates()
    pairs = pd.DataFrame({"step": step[ego[rows]], "row": rows}).merge(occupied, on="step")
    if len(pairs) == 0:
        return near
    row, crossing = pairs["row"].to_numpy(), pairs["crossing"].to_numpy()
    lines = np.array([shapely.LineString(net.crossing_shape[name]) for name in crossings], dtype=object)
    centre = np.array([net.crossing_shape[name].mean(axis=0) for name in crossings])
    ahead = ((centre[crossing, 0] - e_x[row]) * np.cos(e_heading[row])
             + (centre[crossing, 1] - e_y[row]) * np.sin(e_heading[row])) > 0
    row, crossing = row[ahead], crossing[ahead]
    edge_index = {name: i for i, name in enumerate(edge_names)}
    n_edges = max(len(edge_names), 1)
    crossed_keys = np.array(sorted({c * n_edges + edge_index[e] for c, name in enumerate(crossings)
                                    for e in net.crossed_edges.get(name, ()) if e in edge_index}),
                            dtype=np.int64)
    edge_here, edge_next = path_edges
    on_path = (np.isin(crossing * n_edges + edge_here[row], crossed_keys) & (edge_here[row] >= 0)) | (
        np.isin(crossing * n_edges + edge_next[row], crossed_keys) & (edge_next[row] >= 0))
    row, crossing = row[on_path], crossing[on_path]
    close = shapely.distance(shapely.points(e_x[row], e_y[row]), lines[crossing]) <= distance
    near[row[close]] = True
    return near


def _beside_occupied_stopping_place(places, net, step, kind, lane_code, lane_pos, length, speed, ego, e_edge,
                                    edge_names, lane_names, t):
    """Per ego row: its front bumper is within [start_pos, end_pos] of a stopping place on a lane
    of its edge while another vehicle stands (speed < pickup_stopped_speed) inside that place."""
    beside = np.zeros(len(ego), dtype=bool)
    if places is not None and "kind" in places.columns:
        places = places[places["kind"].isin(STOPPING_PLACE_KINDS)]  # e.g. not the recorder's 'works'
    if places is None or len(places) == 0:
        return beside
    place_lane = places["lane"].astype(str).to_numpy()
    lane_index = {name: i for i, name in enumerate(lane_names)}
    edge_index = {name: i for i, name in enumerate(edge_names)}
    table = pd.DataFrame({
        "place": np.arange(len(places)),
        "lane": [lane_index.get(name, -1) for name in place_lane],
        "edge": [edge_index.get(net.lane_edge.get(name, name.rsplit("_", 1)[0]), -1) for name in place_lane],
        "start_pos": _from_lane_start(places["start_pos"].to_numpy(np.float64), place_lane, net),
        "end_pos": _from_lane_start(places["end_pos"].to_numpy(np.float64), place_lane, net),
    })
    stopped = np.flatnonzero(np.isin(kind, _PARKED_KINDS) & (speed < t.pickup_stopped_speed))
    standing = pd.DataFrame({"step": step[stopped], "lane": lane_code[stopped], "front": lane_pos[stopped],
                             "rear": lane_pos[stopped] - length[stopped]}).merge(table, on="lane")
    overlaps = (standing["front"] >= standing["start_pos"]) & (standing["rear"] <= standing["end_pos"])
    standing = standing[overlaps]
    if len(standing) == 0:
        return beside
    occupied = standing[["step", "place"]].drop_duplicates()
    near = np.flatnonzero(np.isin(e_edge, table["edge"].to_numpy()))
    passing = pd.DataFrame({"row": near, "step": step[ego[near]], "edge": e_edge[near],
                            "pos": lane_pos[ego[near]]}).merge(table.drop(columns="lane"), on="edge")
    passing = passing[(passing["pos"] >= passing["start_pos"]) & (passing["pos"] <= passing["end_pos"])]
    passing = passing.merge(occupied, on=["step", "place"])
    beside[passing["row"].to_numpy()] = True
    return beside


def _from_lane_start(positions: np.ndarray, lanes: np.ndarray, net: NetFacts) -> np.ndarray:
    """SUMO's stopping-place positions: negative ones count from the lane end."""
    lane_length = np.array([net.lane_length.get(lane, np.nan) for lane in lanes], dtype=np.float64)
    return np.where(positions < 0, lane_length + positions, positions)


def _separated(rows: np.ndarray, e_id: np.ndarray, e_step: np.ndarray, separation: int) -> np.ndarray:
    """Greedy, earliest first: per ego, keep events at least ``separation`` steps after the last kept."""
    kept: list[int] = []
    last_id, last_step = -1, 0
    for row in rows:  # rows are sorted by (ego, step); one per candidate event
        if e_id[row] != last_id or e_step[row] - last_step >= separation:
            kept.append(int(row))
            last_id, last_step = e_id[row], e_step[row]
    return np.asarray(kept, dtype=np.int64)


def _route_blocks(e_edge, edge_is_normal, new_segment):
    """Runs of one normal edge in the ego table: (first row, last row, edge code), sorted."""
    normal_rows = np.flatnonzero(edge_is_normal[e_edge])
    if len(normal_rows) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    edge = e_edge[normal_rows]
    start = np.ones(len(normal_rows), dtype=bool)
    start[1:] = ((edge[1:] != edge[:-1]) | new_segment[normal_rows[1:]]
                 | (normal_rows[1:] != normal_rows[:-1] + 1))
    first_index = np.flatnonzero(start)
    last_index = np.append(first_index[1:] - 1, len(normal_rows) - 1)
    return normal_rows[first_index], normal_rows[last_index], edge[first_index]


def _route_edges(blocks, first_row, last_row, segment_last_row, extra, edge_names) -> tuple[str, ...]:
    """Normal edges over rows [first_row, last_row] and up to ``extra`` more edges after it (same
    segment), in order, without duplicates."""
    block_first, block_last, block_edge = blocks
    lo = np.searchsorted(block_last, first_row)  # first block ending at or after first_row
    hi = np.searchsorted(block_first, last_row, side="right")  # blocks starting up to last_row
    names = list(dict.fromkeys(str(edge_names[code]) for code in block_edge[lo:hi]))
    added = 0
    for k in range(hi, len(block_first)):
        if added >= extra or block_first[k] > segment_last_row:
            break
        name = str(edge_names[block_edge[k]])
        if name not in names:
            names.append(name)
            added += 1
    return tuple(names)
