"""Map-based metrics: drivable_area_compliance, driving_direction_compliance,
speed_limit_compliance and ego_progress_along_expert_route."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ._geometry import project_on_polyline
from .lanes import LaneContext
from .tracks import EgoTrack

log = logging.getLogger(__name__)

DAC_TOLERANCE = 0.3  # m: a corner this close to the drivable area is not a violation
DDC_WINDOW_S = 1.0
DDC_COMPLIANT, DDC_VIOLATION = 2.0, 6.0  # m of backward progress within the window
SLC_MAX_OVERSPEED = 2.23  # m/s
EP_MIN_PROGRESS = 2.0  # m
EMP_MIN_RATIO = 0.2


def _first_time(ego: EgoTrack, failing: np.ndarray) -> float:
    return float(ego.time[int(np.argmax(failing))]) if failing.any() else float("nan")


@dataclass(frozen=True)
class DrivableArea:
    score: float
    max_violation_m: float  # largest distance of a corner outside the drivable area (0 when none)
    first_failure_s: float


def distance_outside_drivable_area(road_map, lanes: LaneContext) -> np.ndarray:
    """(F,) the largest distance of an ego corner outside the drivable area, 0 inside: what DAC
    compares with its 0.3 m tolerance. The ego centre's lane polygon lies inside the drivable
    area, so this is the smaller of nuPlan's two distances (own lane, nearest drivable polygon)."""
    distance = road_map.distance_outside(lanes.corners.reshape(-1, 2))
    return distance.reshape(-1, 4).max(axis=1)


def drivable_area_compliance(road_map, ego: EgoTrack, lanes: LaneContext) -> DrivableArea:
    per_frame = distance_outside_drivable_area(road_map, lanes)
    failing = per_frame > DAC_TOLERANCE
    return DrivableArea(0.0 if failing.any() else 1.0, float(per_frame.max()), _first_time(ego, failing))


@dataclass(frozen=True)
class DrivingDirection:
    score: float
    max_backward_m: float  # |min over 1 s windows of the progress along the lane baselines|
    first_failure_s: float  # first frame whose window reaches 2 m backward


def centre_on_lanes(road_map, ego: EgoTrack, lanes: LaneContext) -> tuple[np.ndarray, np.ndarray]:
    """(s, lateral), each (F,): the ego centre projected on its lane's centreline (arc length, and
    the signed offset from the centreline, left positive); NaN off lane."""
    s = np.full(ego.num_frames, np.nan)
    lateral = np.full(ego.num_frames, np.nan)
    centre_lane = lanes.centre_lane
    for lane_id in np.unique(centre_lane[centre_lane != ""]):
        frames = np.flatnonzero(centre_lane == lane_id)
        projection = road_map.project_on_lane(str(lane_id), ego.centres[frames])
        s[frames], lateral[frames] = projection.s, projection.lateral
    return s, lateral


def centre_progress_along_lanes(road_map, ego: EgoTrack, lanes: LaneContext) -> np.ndarray:
    """(F,) per-frame progress of the centre along its lane's centreline; 0 on lane changes or off lane."""
    s, _ = centre_on_lanes(road_map, ego, lanes)
    centre_lane = lanes.centre_lane
    progress = np.zeros(ego.num_frames)
    same_lane = (centre_lane[1:] == centre_lane[:-1]) & (centre_lane[1:] != "")
    progress[1:] = np.where(same_lane, np.diff(s), 0.0)
    return np.nan_to_num(progress)


def driving_direction_compliance(road_map, ego: EgoTrack, lanes: LaneContext) -> DrivingDirection:
    progress = centre_progress_along_lanes(road_map, ego, lanes)
    window = max(1, int(round(DDC_WINDOW_S / ego.dt)))
    # Trailing sums of `window` per-frame progresses (1 s of motion) ending at each frame.
    cumulative = np.concatenate([[0.0], np.cumsum(progress)])
    ends = np.arange(1, ego.num_frames + 1)
    window_sums = cumulative[ends] - cumulative[np.maximum(0, ends - window)]
    backward = max(0.0, -float(window_sums.min()))
    if backward < DDC_COMPLIANT:
        score = 1.0
    elif backward < DDC_VIOLATION:
        score = 0.5
    else:
        score = 0.0
    return DrivingDirection(score, backward, _first_time(ego, window_sums <= -DDC_COMPLIANT))


@dataclass(frozen=True)
class SpeedLimit:
    score: float
    overspeed_integral: float  # m: sum of max(0, v - limit) * dt
    max_overspeed_mps: float
    first_failure_s: float  # first frame above the limit


def speed_limit_compliance(road_map, ego: EgoTrack, lanes: LaneContext) -> SpeedLimit:
    limit = np.full(ego.num_frames, np.inf)  # frames on no lane count no violation
    for lane_id in np.unique(lanes.centre_lane[lanes.centre_lane != ""]):
        limit[lanes.centre_lane == lane_id] = road_map.speed_limit(str(lane_id))
    overspeed = np.maximum(0.0, ego.speed - limit)
    integral = float(overspeed.sum() * ego.dt)
    duration = ego.dt * (ego.num_frames - 1)
    if integral <= 0.0:
        score = 1.0
    else:
        score = max(0.0, 1.0 - integral / (SLC_MAX_OVERSPEED * max(duration, ego.dt)))
    return SpeedLimit(float(score), integral, float(overspeed.max()), _first_time(ego, overspeed > 0))


@dataclass(frozen=True)
class Progress:
    ratio: float
    ego_progress_m: float
    expert_progress_m: float
    has_route: bool


def expert_route_polyline(road_map, route_edges, expert: EgoTrack | None) -> np.ndarray | None:
    """The centreline of the expert's route from its start, or None when none can be built."""
    if expert is None or not route_edges:
        return None
    try:
        line = np.asarray(road_map.route_centerline(tuple(route_edges), expert.centres[0]), dtype=float)
    except Exception as exc:  # noqa: BLE001 - any map failure means "no route": ratio 1 (nuPlan's rule)
        log.warning("no expert route polyline for %s: %s", list(route_edges)[:3], exc)
        return None
    if line.ndim != 2 or line.shape[0] < 2:
        return None
    return line


def ego_progress_along_expert_route(road_map, ego: EgoTrack, expert: EgoTrack | None,
                                    route_edges) -> Progress:
    line = expert_route_polyline(road_map, route_edges, expert)
    if line is None:
        return Progress(1.0, float("nan"), float("nan"), False)
    s_ego, _ = project_on_polyline(ego.centres, line)
    s_expert, _ = project_on_polyline(expert.centres, line)
    ego_progress = float(np.sum(np.diff(s_ego)))
    expert_progress = float(np.sum(np.diff(s_expert)))
    if ego_progress < -EP_MIN_PROGRESS:
        ratio = 0.0
    else:
        ratio = min(1.0, max(ego_progress, EP_MIN_PROGRESS) / max(expert_progress, EP_MIN_PROGRESS))
    return Progress(float(ratio), ego_progress, expert_progress, True)


def route_progress(road_map, ego: EgoTrack, expert: EgoTrack | None,
                   route_edges) -> tuple[np.ndarray, np.ndarray] | None:
    """(ego, expert): the progress (m) along the expert route's centreline since the first frame,
    per frame, as EP measures it (its last values are ``ego_progress_m``, ``expert_progress_m``);
    None where EP has no route (ratio 1)."""
    line = expert_route_polyline(road_map, route_edges, expert)
    if line is None:
        return None
    s_ego, _ = project_on_polyline(ego.centres, line)
    s_expert, _ = project_on_polyline(expert.centres, line)
    return s_ego - s_ego[0], s_expert - s_expert[0]
