"""Route, starting lane and centreline (tuplan_garage ``abstract_pdm_planner.py``,
``utils/graph_search/dijkstra.py``, ``utils/route_utils.py``) on a SUMO RoadMap.

SUMO -> nuPlan: a normal edge is a roadblock; the internal (':') lanes of the links between two
consecutive route edges form the roadblock connector between them. Lanes are car lanes (vClass
passenger); the graph's edges are the lanes' successors (internal lanes included), restricted
to the route's lanes: no lateral (lane-change) edges, as in the public code."""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from mbappe.planners.pdm.path import PDMPath

SEARCH_DEPTH = 30  # roadblocks ahead of the starting lane's (abstract_pdm_planner.py L92)
HEADING_TOLERANCE = np.pi / 4
BACKWARD_DEPTH = 15  # route correction: backward search from the first route roadblock
FORWARD_DEPTH = 30  # forward search to one of the first 3 route roadblocks


@dataclass(frozen=True)
class RouteGraph:
    edges: tuple[str, ...]  # normal route edges, in order
    roadblocks: tuple[str, ...]  # edge ids and connector ids "edge>next", alternating
    lane_roadblock: dict[str, int]  # on-route car lane -> index into roadblocks
    lanes: frozenset[str]  # every on-route car lane (nuPlan's route_lane_dict)


def road_edges(road_map, route_edges) -> list[str]:
    """Normal edges of a route, unknown ones dropped, consecutive repeats merged."""
    edges = [str(e) for e in route_edges
             if str(e) in road_map.edges and road_map.edge_function.get(str(e)) == ""]
    return [e for k, e in enumerate(edges) if k == 0 or edges[k - 1] != e]


def build_route_graph(road_map, route_edges) -> RouteGraph:
    edges = road_edges(road_map, route_edges)
    roadblocks: list[str] = []
    lane_roadblock: dict[str, int] = {}
    for k, edge in enumerate(edges):
        roadblocks.append(edge)
        for lane_id in road_map.edges[edge]:
            if road_map.lanes[lane_id].allows_car:
                lane_roadblock.setdefault(lane_id, len(roadblocks) - 1)
        if k + 1 < len(edges):
            nxt = edges[k + 1]
            connector = []
            for lane_id in road_map.edges[edge]:
                for conn in road_map.connections_from(lane_id):
                    if road_map.lanes[conn.to_lane].edge_id == nxt:
                        connector.extend(road_map.via_chain(conn))
            if connector:
                roadblocks.append(f"{edge}>{nxt}")
                for lane_id in connector:
                    lane_roadblock.setdefault(lane_id, len(roadblocks) - 1)
    return RouteGraph(tuple(edges), tuple(roadblocks), lane_roadblock, frozenset(lane_roadblock))


def correct_route(road_map, route_edges, rear_xy: np.ndarray, heading: float) -> tuple[str, ...]:
    """Route correction, fix 1 (route_utils.py L142-174): when the ego starts on an edge that is
    not on the route, the edges from the ego's edge to the route are put first: a backward search
    from the first route edge (depth 15), else a forward search from the ego's edge to one of the
    first three route edges (depth 30)."""
    edges = road_edges(road_map, route_edges)
    if not edges:
        return tuple(edges)
    found = road_map.project(np.asarray(rear_xy, dtype=float)[None], heading=np.array([heading]),
                             max_distance=3.0)
    lane = str(found.lane_id[0])
    if not lane or lane.startswith(":"):
        return tuple(edges)
    ego_edge = road_map.lanes[lane].edge_id
    if ego_edge in edges:
        return tuple(edges)

    def next_edges(edge: str) -> set[str]:
        out = set()
        for lane_id in road_map.edges[edge]:
            for conn in road_map.connections_from(lane_id):
                if road_map.lanes[conn.to_lane].allows_car:
                    out.add(road_map.lanes[conn.to_lane].edge_id)
        return out

    def bfs(start: str, goals: set[str], depth: int) -> list[str] | None:
        frontier, parent = [start], {start: None}
        for _ in range(depth):
            following = []
            for edge in frontier:
                for nxt in sorted(next_edges(edge)):
                    if nxt in parent:
                        continue
                    parent[nxt] = edge
                    if nxt in goals:
                        path = [nxt]
                        while parent[path[-1]] is not None:
                            path.append(parent[path[-1]])
                        return path[::-1]
                    following.append(nxt)
            frontier = following
        return None

    # The backward search of the public code, done forward from the ego's edge to the first edge.
    path = bfs(ego_edge, {edges[0]}, BACKWARD_DEPTH)
    if path is not None:
        return tuple(path[:-1] + edges)
    path = bfs(ego_edge, set(edges[:3]), FORWARD_DEPTH)
    if path is not None:
        return tuple(path[:-1] + edges[edges.index(path[-1]):])
    return tuple(edges)


def starting_lane(road_map, graph: RouteGraph, rear_xy: np.ndarray, centre_xy: np.ndarray,
                  heading: float) -> str:
    """abstract_pdm_planner.py L119-194: the on-route lane containing the rear axle with the
    smallest heading error, else the first containing the centre, else the nearest on-route lane."""
    if not graph.lanes:
        return ""
    containing = [lane for lane in road_map.lanes_at(rear_xy[None])[0] if lane in graph.lanes]
    if containing:
        errors = []
        for lane in containing:
            projection = road_map.project_on_lane(lane, rear_xy[None])
            errors.append(abs(float(np.angle(np.exp(1j * (heading - projection.heading[0]))))))
        return containing[int(np.argmin(errors))]
    containing = [lane for lane in road_map.lanes_at(centre_xy[None])[0] if lane in graph.lanes]
    if containing:
        return containing[0]
    nearest = road_map.project(rear_xy[None], lane_ids=sorted(graph.lanes), max_distance=1e9)
    return str(nearest.lane_id[0])


def _lane_length(road_map, lane_id: str) -> float:
    shape = road_map.lanes[lane_id].shape
    return float(np.linalg.norm(np.diff(shape, axis=0), axis=1).sum())


def dijkstra(road_map, graph: RouteGraph, start_lane: str, lateral_edges: bool = False,
             lane_change_cost: float = 50.0) -> tuple[list[str], bool]:
    """Lanes from ``start_lane`` to a lane of the last roadblock of the search window (the route
    roadblocks from the start lane's on, ``SEARCH_DEPTH`` of them). Cost: lane lengths (start at
    1). When the target cannot be reached: the cheapest of the deepest expanded lanes.
    ``lateral_edges`` (not in the public code) adds lane changes to the neighbouring lanes of the
    same edge at ``lane_change_cost`` m."""
    first = graph.lane_roadblock[start_lane]
    target = min(first + SEARCH_DEPTH - 1, len(graph.roadblocks) - 1)
    dist = {start_lane: 1.0}
    depth = {start_lane: 1}
    parent: dict[str, str | None] = {start_lane: None}
    expanded: list[str] = []
    queue = [(1.0, 0, start_lane)]
    counter = 1
    end, found = start_lane, False
    done: set[str] = set()
    while queue:
        d, _, lane = heapq.heappop(queue)
        if lane in done or d > dist[lane]:
            continue
        done.add(lane)
        if graph.lane_roadblock[lane] == target:
            end, found = lane, True
            break
        expanded.append(lane)
        following = [(n, _lane_length(road_map, n)) for n in road_map.lanes[lane].successors]
        if lateral_edges and not road_map.lanes[lane].is_internal:
            index = road_map.lanes[lane].index
            for sibling in road_map.edges[road_map.lanes[lane].edge_id]:
                if abs(road_map.lanes[sibling].index - index) == 1:
                    following.append((sibling, lane_change_cost))
        for nxt, cost in following:
            if nxt not in graph.lanes or nxt in done:
                continue
            alt = d + cost
            if alt < dist.get(nxt, np.inf):
                dist[nxt], depth[nxt], parent[nxt] = alt, depth[lane] + 1, lane
                heapq.heappush(queue, (alt, counter, nxt))
                counter += 1
    if not found:
        deepest = max(depth[lane] for lane in expanded)
        end = min((lane for lane in expanded if depth[lane] == deepest), key=lambda lane: dist[lane])
    path = [end]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    return path[::-1], found


def centerline_from_lanes(road_map, lanes: list[str], s_from: float = 0.0) -> PDMPath:
    """The lanes' shapes concatenated (``baseline_path.discrete_path`` of each lane on the path).
    A lane change (two lanes of the same edge in a row, only with lateral edges) blends from the
    first lane into the second over up to 30 m ending 5 m before the lane end, not before
    ``s_from`` (the ego's arc length on the first lane)."""
    pieces = []
    for k, lane_id in enumerate(lanes):
        shape = np.asarray(road_map.lanes[lane_id].shape, dtype=float)
        if k and road_map.lanes[lanes[k - 1]].edge_id == road_map.lanes[lane_id].edge_id:
            pieces.append(_blend(pieces.pop(), shape, s_from if k == 1 else 0.0))
            continue
        pieces.append(shape)
    return PDMPath(np.vstack(pieces))


def _arc(shape: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])


def _blend(source: np.ndarray, target: np.ndarray, s_from: float, length: float = 30.0,
           margin: float = 5.0) -> np.ndarray:
    s_source, s_target = _arc(source), _arc(target)
    total = s_source[-1]
    end = max(min(s_from, total), total - margin)
    begin = max(min(s_from, total), end - length)
    s = np.linspace(0.0, total, max(int(np.ceil(total / 0.5)), 1) + 1)
    on_source = np.stack([np.interp(s, s_source, source[:, 0]), np.interp(s, s_source, source[:, 1])], axis=1)
    q = s / max(total, 1e-9) * s_target[-1]
    on_target = np.stack([np.interp(q, s_target, target[:, 0]), np.interp(q, s_target, target[:, 1])], axis=1)
    w = np.clip((s - begin) / (end - begin), 0.0, 1.0) if end > begin else (s >= end).astype(float)
    w = (w * w * (3.0 - 2.0 * w))[:, None]
    return (1.0 - w) * on_source + w * on_target
