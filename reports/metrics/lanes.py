"""Lane assignment of the ego per frame (the helper several nuPlan metrics share).

- ``centre_lane``: the lane (or junction internal lane, nuPlan's lane connector) holding the
  ego's box centre. Where lanes overlap (junctions) the previous frame's lane is kept, else a
  successor of it, else the lane whose direction is closest to the ego heading.
- ``common_or_connected``: all four corners lie in lanes and every two corners share a lane or
  sit on lanes connected to each other (directly or through one internal lane).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mbappe.geometry import box_corners
from mbappe.types import wrap_angle

from .tracks import EgoTrack


@dataclass(frozen=True)
class LaneContext:
    corners: np.ndarray  # (F, 4, 2) front-left, front-right, rear-right, rear-left
    centre_lane: np.ndarray  # (F,) object str, '' on no lane
    corner_lanes: list  # F lists of 4 tuples of lane ids
    common_or_connected: np.ndarray  # (F,) bool
    in_junction: np.ndarray  # (F,) bool: the centre is on a junction internal lane


class _Links:
    """Cached lane connectivity on a RoadMap."""

    def __init__(self, road_map):
        self.road_map = road_map
        self._cache: dict[tuple[str, str], bool] = {}

    def successors(self, lane_id: str) -> tuple[str, ...]:
        lane = self.road_map.lanes.get(lane_id)
        return lane.successors if lane is not None else ()

    def _reachable_within_internal_hop(self, a: str, b: str) -> bool:
        for nxt in self.successors(a):
            if nxt == b:
                return True
            lane = self.road_map.lanes.get(nxt)
            if lane is not None and lane.is_internal and b in self.successors(nxt):
                return True
        return False

    def linked(self, a: str, b: str) -> bool:
        if a == b:
            return True
        key = (a, b) if a < b else (b, a)
        found = self._cache.get(key)
        if found is None:
            found = self._reachable_within_internal_hop(a, b) or self._reachable_within_internal_hop(b, a)
            self._cache[key] = found
        return found

    def sets_linked(self, first: tuple[str, ...], second: tuple[str, ...]) -> bool:
        if set(first) & set(second):
            return True
        return any(self.linked(a, b) for a in first for b in second)


def _lane_heading_at(road_map, lane_id: str, point: np.ndarray) -> float:
    return float(road_map.project_on_lane(lane_id, point[None, :]).heading[0])


def assign_lanes(road_map, ego: EgoTrack) -> LaneContext:
    num_frames = ego.num_frames
    corners = box_corners(ego.x, ego.y, ego.heading, ego.length, ego.width)  # (F, 4, 2)
    points = np.concatenate([ego.centres, corners.reshape(-1, 2)], axis=0)
    found = road_map.lanes_at(points, car_only=True)
    centre_candidates = found[:num_frames]
    corner_lanes = [list(found[num_frames + 4 * f: num_frames + 4 * f + 4]) for f in range(num_frames)]
    links = _Links(road_map)

    # Sequential by nature (each frame keeps the previous lane): a short loop over frames, the
    # map queries above are the batched part.
    centre_lane = np.full(num_frames, "", dtype=object)
    previous = ""
    for f in range(num_frames):
        candidates = tuple(centre_candidates[f])
        if not candidates:
            choice = ""
        elif len(candidates) == 1:
            choice = candidates[0]
        elif previous in candidates:
            choice = previous
        else:
            following = tuple(c for c in candidates if previous and links.linked(previous, c))
            pool = following or candidates
            if len(pool) == 1:
                choice = pool[0]
            else:
                point = ego.centres[f]
                errors = [abs(wrap_angle(_lane_heading_at(road_map, c, point) - ego.heading[f]))
                          for c in pool]
                choice = pool[int(np.argmin(errors))]
        centre_lane[f] = choice
        previous = choice

    common = np.zeros(num_frames, dtype=bool)
    for f, lanes in enumerate(corner_lanes):
        if not all(lanes):
            continue
        common[f] = all(links.sets_linked(lanes[i], lanes[j]) for i in range(4) for j in range(i + 1, 4))
    in_junction = np.array([bool(lane) and road_map.lanes[lane].is_internal for lane in centre_lane],
                           dtype=bool)
    return LaneContext(corners, centre_lane, corner_lanes, common, in_junction)
