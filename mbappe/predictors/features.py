"""Vectorised scene features for the learned predictor (Urban Driver style), in the ego frame.

A scene is the ego plus up to ``max_agents - 1`` other agents (nearest first, within
``agent_radius``), each a polyline of its 2 s history (21 points), and up to ``max_lanes`` lane
chunks (<= 20 m, 10 points, nearest first within ``lane_radius``) with their traffic-light state.
All coordinates are in the frame of the ego's current pose, scaled by POSITION_SCALE.

Per history point (every HISTORY_STRIDE-th sample; AGENT_POINT_FEATURES): x, y, cos h, sin h,
speed / 10, valid, time / 2 s.
Per agent (AGENT_ATTR_FEATURES): one-hot vehicle, bicycle, pedestrian, static, ego; length / 5;
width / 2.
Per lane point (LANE_POINT_FEATURES): x, y, cos, sin of the centreline direction.
Per lane chunk (LANE_ATTR_FEATURES): signalised, any green, any yellow, any red, internal,
crossing, on the ego's route, speed limit / 20.
Per agent, the anchor: the lane-following future (x, y, heading at 0.1 ... 8 s) in the agent's
own current frame; the model predicts a correction to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mbappe.predictors.lane_following import lane_following_futures
from mbappe.predictors.lanes import CHUNK_POINTS, lane_geometry
from mbappe.types import HISTORY_STEPS, PLAN_STEPS, AgentKind, Observation

POSITION_SCALE = 20.0  # m
AGENT_POINT_FEATURES = 7
AGENT_ATTR_FEATURES = 7
LANE_POINT_FEATURES = 4
LANE_ATTR_FEATURES = 8
HISTORY_POINTS = HISTORY_STEPS + 1
HISTORY_STRIDE = 2  # the encoder sees the history at 5 Hz (11 points): half the compute, same 2 s
EGO_KIND = 4  # one-hot slot of the ego, after the four AgentKind values

GREEN, YELLOW, RED = "Gg", "ys", "ru"


@dataclass
class SceneFeatures:
    agent_points: np.ndarray  # (A, 11, 7) float32: the history at 5 Hz, current point last
    agent_point_mask: np.ndarray  # (A, 11) bool
    agent_attrs: np.ndarray  # (A, 7) float32
    agent_mask: np.ndarray  # (A,) bool: a real token (row 0 is the ego, always present)
    agent_rows: np.ndarray  # (A,) int: row in observation.agents, -1 for the ego and padding
    agent_state: np.ndarray  # (A, 4) current x, y, heading, speed in the ego frame (metres, rad)
    lane_points: np.ndarray  # (L, P, 4) float32
    lane_attrs: np.ndarray  # (L, 8) float32
    lane_mask: np.ndarray  # (L,) bool
    origin: np.ndarray  # (3,) ego x, y, heading in map coordinates
    anchor: np.ndarray  # (A, T, 3) float32 lane-following x, y, heading in each agent's frame


def to_frame(x, y, heading, origin):
    """Map coordinates -> the frame of ``origin`` (x, y, heading)."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    dx, dy = x - origin[0], y - origin[1]
    return c * dx + s * dy, -s * dx + c * dy, heading - origin[2]


def from_frame(x, y, heading, origin):
    c, s = np.cos(origin[2]), np.sin(origin[2])
    return origin[0] + c * x - s * y, origin[1] + s * x + c * y, heading + origin[2]


def lane_light_states(observation: Observation) -> dict[str, np.ndarray]:
    """lane id -> (4,) signalised, any green, any yellow, any red: a via lane gets its link's
    state, an incoming lane the states of all its links (a left-turn arrow can differ)."""
    lights = observation.lights
    result: dict[str, np.ndarray] = {}
    for lanes in (lights.from_lane, lights.via_lane):
        for lane_id, state in zip(lanes, lights.state, strict=True):
            if not lane_id:
                continue
            flags = result.setdefault(str(lane_id), np.zeros(4, dtype=np.float32))
            flags[0] = 1.0
            flags[1] = max(flags[1], float(state in GREEN))
            flags[2] = max(flags[2], float(state in YELLOW))
            flags[3] = max(flags[3], float(state in RED))
    return result


def _on_route(lane, route: set[str]) -> bool:
    if lane.edge_id in route:
        return True
    if lane.is_internal:  # a junction lane joining two route edges
        def edge(lane_id: str) -> str:
            return lane_id.rsplit("_", 1)[0]
        return (any(edge(p) in route for p in lane.predecessors)
                or any(edge(s) in route for s in lane.successors))
    return False


def encode_scene(observation: Observation, max_agents: int = 24, max_lanes: int = 48,
                 agent_radius: float = 60.0, lane_radius: float = 60.0,
                 route_edges: tuple[str, ...] | None = None, future_steps: int = PLAN_STEPS,
                 lane_futures: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> SceneFeatures:
    """The features of one observation. ``route_edges`` overrides ``observation.route_edges``;
    ``lane_futures`` (x, y, heading, each (N, future_steps), of every observed agent) is the
    lane-following forecast when the caller already has it (it is computed otherwise)."""
    ego = observation.ego
    origin = np.array([ego.x, ego.y, ego.heading], dtype=float)
    agents = observation.agents

    # --- agent selection: the ego, then the nearest valid agents ---------------------------
    if agents.num_agents:
        distance = np.hypot(agents.x[:, -1] - ego.x, agents.y[:, -1] - ego.y)
        eligible = np.nonzero(agents.valid[:, -1] & (distance <= agent_radius))[0]
        chosen = eligible[np.argsort(distance[eligible], kind="stable")][: max_agents - 1]
    else:
        chosen = np.zeros(0, dtype=int)
    n = 1 + len(chosen)
    hx = np.zeros((max_agents, HISTORY_POINTS))
    hy, hh, hv = hx.copy(), hx.copy(), hx.copy()
    valid = np.zeros((max_agents, HISTORY_POINTS), dtype=bool)
    # Histories longer than 2 s keep their last 21 samples; shorter ones are padded as unobserved
    # at the old end (the current sample is always the last column).
    eh = np.asarray(observation.ego_history, dtype=float)[-HISTORY_POINTS:]
    k = eh.shape[0]
    hx[0, -k:], hy[0, -k:], hh[0, -k:], hv[0, -k:] = eh[:, 0], eh[:, 1], eh[:, 2], eh[:, 3]
    valid[0, -k:] = np.all(np.isfinite(eh), axis=1)
    k = min(agents.x.shape[1], HISTORY_POINTS)
    hx[1:n, -k:], hy[1:n, -k:] = agents.x[chosen, -k:], agents.y[chosen, -k:]
    hh[1:n, -k:], hv[1:n, -k:] = agents.heading[chosen, -k:], agents.speed[chosen, -k:]
    valid[1:n, -k:] = agents.valid[chosen, -k:]
    hx, hy, hh, hv = (np.nan_to_num(a) for a in (hx, hy, hh, hv))
    fx, fy, fh = to_frame(hx, hy, hh, origin)
    times = np.linspace(-HISTORY_STEPS * 0.1, 0.0, HISTORY_POINTS)
    points = np.stack([fx / POSITION_SCALE, fy / POSITION_SCALE, np.cos(fh), np.sin(fh), hv / 10.0,
                       np.ones_like(fx), np.broadcast_to(times / 2.0, fx.shape)], axis=-1)
    points = np.where(valid[..., None], points, 0.0).astype(np.float32)[:, ::HISTORY_STRIDE]
    attrs = np.zeros((max_agents, AGENT_ATTR_FEATURES), dtype=np.float32)
    attrs[0, EGO_KIND] = 1.0
    attrs[0, 5] = observation.vehicle.length / 5.0
    attrs[0, 6] = observation.vehicle.width / 2.0
    kinds = np.clip(agents.kind[chosen].astype(int), 0, 3)
    attrs[np.arange(1, n), kinds] = 1.0
    attrs[1:n, 5] = agents.length[chosen] / 5.0
    attrs[1:n, 6] = agents.width[chosen] / 2.0
    agent_mask = np.zeros(max_agents, dtype=bool)
    agent_mask[:n] = True
    rows = np.full(max_agents, -1)
    rows[1:n] = chosen
    state = np.stack([fx[:, -1], fy[:, -1], fh[:, -1], hv[:, -1]], axis=1)
    state[~agent_mask] = 0.0

    # --- anchors: lane following from each token's current state, in its own frame ----------
    if lane_futures is None:
        token_kind = np.concatenate([[int(AgentKind.VEHICLE)], agents.kind[chosen].astype(int)])
        ax, ay, ah, _ = lane_following_futures(observation.road_map, hx[:n, -1], hy[:n, -1], hh[:n, -1],
                                               hv[:n, -1], token_kind, future_steps)
    else:
        ego_x, ego_y, ego_h, _ = lane_following_futures(observation.road_map, hx[:1, -1], hy[:1, -1],
                                                        hh[:1, -1], hv[:1, -1],
                                                        np.array([int(AgentKind.VEHICLE)]), future_steps)
        ax, ay, ah = (np.concatenate([e, f[chosen]]) for e, f in zip((ego_x, ego_y, ego_h), lane_futures,
                                                                   strict=True))
    pose = (hx[:n, -1:], hy[:n, -1:], hh[:n, -1:])
    lx, ly, lh = to_frame(ax, ay, ah, pose)
    anchor = np.zeros((max_agents, future_steps, 3), dtype=np.float32)
    anchor[:n] = np.stack([lx, ly, np.arctan2(np.sin(lh), np.cos(lh))], axis=-1)

    # --- lanes ---------------------------------------------------------------------------------
    lane_points = np.zeros((max_lanes, CHUNK_POINTS, LANE_POINT_FEATURES), dtype=np.float32)
    lane_attrs = np.zeros((max_lanes, LANE_ATTR_FEATURES), dtype=np.float32)
    lane_mask = np.zeros(max_lanes, dtype=bool)
    if observation.road_map is not None:
        geometry = lane_geometry(observation.road_map)
        chunk_points, owners, _, tree = geometry.chunks()
        if tree is not None:
            k = min(max_lanes, len(owners))
            dist, idx = tree.query(origin[:2], k=k, distance_upper_bound=lane_radius)
            idx = np.atleast_1d(idx)[np.isfinite(np.atleast_1d(dist))]
            m = len(idx)
            px, py, _ = to_frame(chunk_points[idx, :, 0], chunk_points[idx, :, 1], 0.0, origin)
            d = np.diff(np.stack([px, py], axis=-1), axis=1)
            d = np.concatenate([d, d[:, -1:]], axis=1)
            direction = np.arctan2(d[..., 1], d[..., 0])
            lane_points[:m] = np.stack([px / POSITION_SCALE, py / POSITION_SCALE, np.cos(direction),
                                        np.sin(direction)], axis=-1)
            lane_mask[:m] = True
            lights = lane_light_states(observation)
            route = set(observation.route_edges if route_edges is None else route_edges)
            lanes = observation.road_map.lanes
            for j, lane_id in enumerate(owners[idx]):
                lane = lanes[lane_id]
                lane_attrs[j, :4] = lights.get(lane_id, 0.0)
                lane_attrs[j, 4] = float(lane.is_internal)
                lane_attrs[j, 5] = float(lane.is_crossing)
                lane_attrs[j, 6] = float(_on_route(lane, route))
                lane_attrs[j, 7] = lane.speed_limit / 20.0
    return SceneFeatures(points, valid[:, ::HISTORY_STRIDE], attrs, agent_mask, rows, state, lane_points,
                         lane_attrs, lane_mask, origin, anchor)


def stack_scenes(scenes: list[SceneFeatures]) -> dict[str, np.ndarray]:
    """A batch: each field stacked on a new first axis."""
    return {name: np.stack([getattr(s, name) for s in scenes])
            for name in ("agent_points", "agent_point_mask", "agent_attrs", "agent_mask", "agent_state",
                         "lane_points", "lane_attrs", "lane_mask", "anchor")}


def agent_kinds(scene: SceneFeatures) -> np.ndarray:
    """(A,) AgentKind of each token, EGO_KIND for the ego, -1 for padding."""
    kinds = np.argmax(scene.agent_attrs[:, :5], axis=1)
    return np.where(scene.agent_mask, kinds, -1)


__all__ = ["AgentKind", "SceneFeatures", "agent_kinds", "encode_scene", "from_frame", "stack_scenes",
           "to_frame"]
