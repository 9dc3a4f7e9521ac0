"""no_ego_at_fault_collisions (NC) and time_to_collision_within_bound (TTC)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mbappe.geometry import box_corners, packed_boxes_overlap, segment_intersects_box
from mbappe.types import AgentKind, wrap_angle

from .lanes import LaneContext
from .tracks import AgentTracks, EgoTrack

STOPPED_SPEED = 0.05  # m/s: ego or object counted as stopped in a collision
TTC_STOPPED_EGO_SPEED = 0.005  # m/s: TTC skips frames where the ego is at rest
TTC_STEP = 0.1  # s
TTC_HORIZON = 3.0  # s (projections at 0.1 ... 2.9 s)
TTC_BOUND = 0.95  # s
AHEAD_ANGLE = np.radians(30.0)
BEHIND_ANGLE = np.radians(150.0)
# At-fault collisions allowed per group before the score drops to 0: score max(0, 1 - n / (thr + 1)).
THRESHOLD_VRU, THRESHOLD_VEHICLE, THRESHOLD_OBJECT = 0, 0, 1

STOPPED_EGO, STOPPED_TRACK, ACTIVE_REAR, ACTIVE_FRONT, ACTIVE_LATERAL = (
    "stopped_ego", "stopped_track", "active_rear", "active_front", "active_lateral")


@dataclass
class CollisionResult:
    score: float
    first_contact: np.ndarray  # (A,) first frame of contact, -1 when never
    at_fault_frames: np.ndarray  # (F,) bool: an at-fault collision starts at this frame
    events: list = field(default_factory=list)  # dicts, in time order

    @property
    def at_fault(self) -> list:
        return [e for e in self.events if e["at_fault"]]


def _bearing_from_rear_axle(ego: EgoTrack, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """|angle| between the ego heading and the direction rear axle -> object centre, (A, F)."""
    rear = ego.rear_axle()
    angle = np.arctan2(y - rear[None, :, 1], x - rear[None, :, 0]) - ego.heading[None, :]
    return np.abs(wrap_angle(angle))


def _overlap(ax, ay, ah, al, aw, bx, by, bh, bl, bw) -> np.ndarray:
    """Broadcast oriented-box overlap from separate arrays (packs them for mbappe.geometry)."""
    a = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (ax, ay, ah, al, aw))), axis=-1)
    b = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (bx, by, bh, bl, bw))), axis=-1)
    return packed_boxes_overlap(a, b)


def _front_edge_hits(ego: EgoTrack, frame: int, corners: np.ndarray) -> bool:
    """nuPlan's front-bumper test: the front-left to front-right segment touches the object."""
    ego_corners = box_corners(ego.x[frame], ego.y[frame], ego.heading[frame], ego.length, ego.width)
    return bool(segment_intersects_box(ego_corners[0], ego_corners[1], corners))


def collision_group(kind: int) -> str:
    if kind in (AgentKind.BICYCLE, AgentKind.PEDESTRIAN):
        return "vru"
    if kind == AgentKind.STATIC:
        return "object"
    return "vehicle"


def no_ego_at_fault_collisions(ego: EgoTrack, agents: AgentTracks, lanes: LaneContext) -> CollisionResult:
    num_frames = ego.num_frames
    in_contact = agents.valid & _overlap(
        ego.x[None], ego.y[None], ego.heading[None], ego.length, ego.width,
        agents.x, agents.y, agents.heading, agents.length, agents.width)
    touched = in_contact.any(axis=1)
    first_contact = np.where(touched, np.argmax(in_contact, axis=1), -1)
    at_fault_frames = np.zeros(num_frames, dtype=bool)
    events = []
    bearing = _bearing_from_rear_axle(ego, agents.x, agents.y)
    for a in np.flatnonzero(touched)[np.argsort(first_contact[touched], kind="stable")]:
        f = int(first_contact[a])
        ego_speed, speed = float(ego.speed[f]), float(agents.speed[a, f])
        kind = int(agents.kind[a])
        if ego_speed <= STOPPED_SPEED:
            kind_of_collision = STOPPED_EGO
        elif kind == AgentKind.STATIC or speed <= STOPPED_SPEED:
            kind_of_collision = STOPPED_TRACK
        elif bearing[a, f] > BEHIND_ANGLE:
            kind_of_collision = ACTIVE_REAR
        elif _front_edge_hits(ego, f, box_corners(agents.x[a, f], agents.y[a, f], agents.heading[a, f],
                                                  agents.length[a, f], agents.width[a, f])):
            kind_of_collision = ACTIVE_FRONT
        else:
            kind_of_collision = ACTIVE_LATERAL
        at_fault = kind_of_collision in (STOPPED_TRACK, ACTIVE_FRONT) or (
            kind_of_collision == ACTIVE_LATERAL and not lanes.common_or_connected[f])
        dpsi = ego.heading[f] - agents.heading[a, f]
        energy = 0.5 * np.sqrt(max(0.0, ego_speed**2 + speed**2 - 2.0 * ego_speed * speed * np.cos(dpsi)))
        events.append({"id": str(agents.ids[a]), "frame": f, "time_s": float(ego.time[f]),
                       "class": kind_of_collision, "at_fault": bool(at_fault), "group": collision_group(kind),
                       "energy": float(energy)})
        if at_fault:
            at_fault_frames[f] = True
    counts = {"vru": 0, "vehicle": 0, "object": 0}
    for event in events:
        if event["at_fault"]:
            counts[event["group"]] += 1
    if sum(counts.values()) == 0:
        score = 1.0
    else:
        score = 1.0
        for group, threshold in (("vru", THRESHOLD_VRU), ("vehicle", THRESHOLD_VEHICLE),
                                 ("object", THRESHOLD_OBJECT)):
            score *= max(0.0, 1.0 - counts[group] / (threshold + 1))
    return CollisionResult(float(score), first_contact, at_fault_frames, events)


def time_to_collision(ego: EgoTrack, agents: AgentTracks, lanes: LaneContext,
                      collisions: CollisionResult) -> np.ndarray:
    """(F,) TTC per frame in s: 0 at an at-fault collision frame, inf where nothing is hit in 2.9 s."""
    return time_to_collision_with_agents(ego, agents, lanes, collisions)[0]


def time_to_collision_with_agents(ego: EgoTrack, agents: AgentTracks, lanes: LaneContext,
                                  collisions: CollisionResult) -> tuple[np.ndarray, np.ndarray]:
    """(TTC per frame, the index in ``agents`` of the object it is measured to, -1 where none;
    at an at-fault collision frame the object first touched there)."""
    num_frames = ego.num_frames
    ttc = np.full(num_frames, np.inf)
    party = np.full(num_frames, -1, dtype=np.int64)
    frames = np.arange(num_frames)
    # Objects leave the analysis from their first contact frame on (nuPlan excludes collided tracks).
    first = collisions.first_contact[:, None]
    not_collided = (first < 0) | (frames[None, :] < first)
    bearing = _bearing_from_rear_axle(ego, agents.x, agents.y)
    wide_search = (~lanes.common_or_connected) | lanes.in_junction  # (F,)
    candidate = agents.valid & not_collided & (
        (bearing < AHEAD_ANGLE) | (wide_search[None, :] & (bearing <= BEHIND_ANGLE)))
    moving = ego.speed > TTC_STOPPED_EGO_SPEED
    candidate &= (moving & ~collisions.at_fault_frames)[None, :]
    a_idx, f_idx = np.nonzero(candidate)
    # Broad phase: a pair can only meet within the horizon if the centres are closer than both
    # travel distances plus both bounding radii (nuPlan filters with elongated boxes instead).
    horizon = TTC_HORIZON - TTC_STEP
    reach = (ego.speed[f_idx] + agents.speed[a_idx, f_idx]) * horizon + 0.5 * (
        np.hypot(ego.length, ego.width) + np.hypot(agents.length[a_idx, f_idx], agents.width[a_idx, f_idx]))
    gap = np.hypot(agents.x[a_idx, f_idx] - ego.x[f_idx], agents.y[a_idx, f_idx] - ego.y[f_idx])
    near = gap <= reach
    a_idx, f_idx = a_idx[near], f_idx[near]
    if a_idx.size:
        steps = np.arange(TTC_STEP, TTC_HORIZON, TTC_STEP)[None, :]  # (1, T)
        ex = ego.x[f_idx, None] + np.cos(ego.heading[f_idx, None]) * ego.speed[f_idx, None] * steps
        ey = ego.y[f_idx, None] + np.sin(ego.heading[f_idx, None]) * ego.speed[f_idx, None] * steps
        h = agents.heading[a_idx, f_idx][:, None]
        v = agents.speed[a_idx, f_idx][:, None]
        ax = agents.x[a_idx, f_idx][:, None] + np.cos(h) * v * steps
        ay = agents.y[a_idx, f_idx][:, None] + np.sin(h) * v * steps
        hit = _overlap(ex, ey, ego.heading[f_idx, None], ego.length, ego.width, ax, ay, h,
                            agents.length[a_idx, f_idx][:, None], agents.width[a_idx, f_idx][:, None])
        any_hit = hit.any(axis=1)
        first_hit = np.where(any_hit, steps[0, np.argmax(hit, axis=1)], np.inf)
        np.minimum.at(ttc, f_idx, first_hit)
        order = np.lexsort((first_hit, f_idx))  # per frame, the pair that hits first
        lead = order[np.concatenate([[True], f_idx[order][1:] != f_idx[order][:-1]])]
        lead = lead[np.isfinite(first_hit[lead])]
        party[f_idx[lead]] = a_idx[lead]
    ttc[collisions.at_fault_frames] = 0.0
    for event in collisions.events:
        if event["at_fault"]:
            party[event["frame"]] = int(np.flatnonzero(agents.ids == event["id"])[0]) if (
                agents.ids == event["id"]).any() else -1
    return ttc, party


LEAD_RANGE_M = 80.0  # m: farther than this, no lead


def lead_gap(ego: EgoTrack, agents: AgentTracks) -> tuple[np.ndarray, np.ndarray]:
    """(gap, index), each (F,): the bumper-to-bumper gap (m) to the nearest object ahead whose
    centre lies in the ego's corridor (a straight strip along its heading, as wide as the two
    boxes' half widths together; static objects included), and its index in ``agents``; NaN and
    -1 where none within ``LEAD_RANGE_M``. Centre-based: the object's heading is ignored."""
    num_frames = ego.num_frames
    gap = np.full(num_frames, np.nan)
    index = np.full(num_frames, -1, dtype=np.int64)
    if agents.num_agents == 0:
        return gap, index
    c, s = np.cos(ego.heading)[None, :], np.sin(ego.heading)[None, :]
    dx, dy = agents.x - ego.x[None, :], agents.y - ego.y[None, :]
    ahead, side = dx * c + dy * s, -dx * s + dy * c
    between = ahead - 0.5 * (ego.length + agents.length)
    lead = agents.valid & (ahead > 0) & (np.abs(side) < 0.5 * (ego.width + agents.width)) & (
        between < LEAD_RANGE_M)
    between = np.where(lead, between, np.inf)
    best = np.argmin(between, axis=0)
    frames = np.flatnonzero(lead.any(axis=0))
    gap[frames] = np.maximum(0.0, between[best[frames], frames])
    index[frames] = best[frames]
    return gap, index
