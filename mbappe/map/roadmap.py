"""RoadMap: the known map of a SUMO network, read with sumolib, for planners and metrics.

API CONTRACT (signatures fixed): other modules code against these names. Lanes include
junction internal lanes (ids starting with ':'). Everything is built once per network file and
cached in the process (``RoadMap.load``, keyed by resolved path, mtime and size).

Geometry conventions: ``s`` is the arc length along a lane's *drawn* centreline (it can differ
slightly from SUMO's ``length`` attribute, which netconvert may keep from the edge), headings
are radians counter-clockwise from +x, lateral offsets are positive to the left of the lane.
See docs/map.md for the SUMO -> nuPlan mapping.
"""

from __future__ import annotations

import threading
import xml.sax
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from mbappe.errors import InputFileError
from mbappe.paths import default_cache_dir

EGO_VCLASS = "passenger"
# The roadway (drivable area): lanes of any road motor vehicle, so bus lanes count as in nuPlan's
# drivable area; sidewalks, bicycle-only lanes and rails do not.
ROAD_VCLASSES = frozenset({"passenger", "private", "taxi", "bus", "coach", "delivery", "truck", "trailer",
                           "emergency", "evehicle", "hov", "motorcycle", "authority", "army", "vip"})
_MIN_SEGMENT = 1e-9


@dataclass(frozen=True)
class Lane:
    id: str
    edge_id: str
    index: int  # lane index on its edge (0 = rightmost)
    shape: np.ndarray  # (n, 2) centreline polyline
    width: float
    speed_limit: float  # m/s (SUMO lane speed)
    length: float
    is_internal: bool  # a junction internal lane (nuPlan's lane connector)
    allows_car: bool  # vClass passenger allowed (drivable for the ego)
    is_crossing: bool  # a pedestrian crossing
    is_sidewalk: bool  # pedestrians only
    successors: tuple[str, ...]  # lanes reachable next (internal lanes included when the net has them)
    predecessors: tuple[str, ...]


@dataclass(frozen=True)
class Connection:
    """A link from an incoming normal lane to an outgoing normal lane through a junction."""

    from_lane: str
    to_lane: str
    via_lane: str  # first internal lane ('' if the net has none)
    direction: str  # SUMO dir: s, l, L, r, R, t (turn), or '' unknown
    tls_id: str  # '' when not signalised
    link_index: int  # index into the tls state string, -1 when not signalised
    junction_id: str


@dataclass(frozen=True)
class LaneProjection:
    lane_id: np.ndarray  # (M,) str, '' where nothing within max_distance
    distance: np.ndarray  # (M,) m, unsigned distance to the centreline
    lateral: np.ndarray  # (M,) m, signed (left positive)
    s: np.ndarray  # (M,) m along the lane
    heading: np.ndarray  # (M,) rad, centreline heading at s


@dataclass(frozen=True)
class _Segments:
    """All centreline segments of a set of lanes, flattened for vectorised projection."""

    start: np.ndarray  # (S, 2)
    vector: np.ndarray  # (S, 2) end - start
    length: np.ndarray  # (S,)
    s_start: np.ndarray  # (S,) arc length of the segment start along its lane
    heading: np.ndarray  # (S,)
    lane: np.ndarray  # (S,) int index into RoadMap.lane_ids


_cache: dict[tuple[str, int, int], RoadMap] = {}
_cache_lock = threading.Lock()


def _as_points(points) -> np.ndarray:
    array = np.asarray(points, dtype=float)
    if array.ndim == 1:
        array = array.reshape(1, 2)
    return array.reshape(-1, 2)


def _clean_polyline(shape) -> np.ndarray:
    """(n, 2) float array without repeated consecutive points (at least 2 points kept)."""
    array = np.asarray(shape, dtype=float).reshape(-1, 2)
    if len(array) < 2:
        return np.vstack([array, array])[:2]
    keep = np.ones(len(array), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(array, axis=0), axis=1) > 1e-6
    cleaned = array[keep]
    if len(cleaned) < 2:
        cleaned = array[[0, -1]]
    return cleaned


def _polyline_polygon(shape: np.ndarray, width: float):
    if np.linalg.norm(shape[-1] - shape[0]) < 1e-6 and len(shape) <= 2:
        return shapely.Polygon()
    line = shapely.LineString(shape)
    # Flat caps so consecutive lanes abut without overlapping; mitre joins keep the lane edges
    # straight on gentle bends, the limit stops spikes on sharp internal-lane kinks.
    return line.buffer(width / 2.0, cap_style="flat", join_style="mitre", mitre_limit=2.0)


def _walking_area_polygon(shape: np.ndarray, width: float):
    """A walking area's shape is its outline, not a centreline; a degenerate outline (the
    fringe ones are flat) is widened like a lane, with round joins to avoid mitre spikes."""
    if len(shape) >= 3:
        polygon = shapely.Polygon(shape)
        if polygon.is_valid and polygon.area > 1e-6:
            return polygon
    return shapely.LineString(shape).buffer(width / 2.0, cap_style="flat", join_style="round")


class RoadMap:
    net_file: str
    lanes: dict[str, Lane]
    edges: dict[str, tuple[str, ...]]  # edge id -> lane ids ordered by index (internal edges too)
    edge_function: dict[str, str]  # '' normal, 'internal', 'crossing', 'walkingarea'
    connections: tuple[Connection, ...]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    # Added by the implementation (not in the original contract):
    lane_ids: np.ndarray  # (L,) str, every lane in a fixed order; lane_index[id] is its position
    lane_index: dict[str, int]
    junction_shapes: dict[str, object]  # junction id -> shapely Polygon (junctions with car links)

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def load(cls, net_file: str) -> RoadMap:
        """Read (and cache per resolved path and mtime) a .net.xml or .net.xml.gz.
        Raises mbappe.errors.InputFileError naming the file when it is missing or corrupt."""
        path = Path(net_file).expanduser()
        try:
            resolved = path.resolve(strict=True)
            stat = resolved.stat()
        except (FileNotFoundError, NotADirectoryError):
            raise InputFileError(net_file, "network file not found") from None
        except OSError as exc:
            raise InputFileError(net_file, f"cannot read the network file ({exc.strerror})") from None
        if not resolved.is_file():
            raise InputFileError(net_file, "not a file")
        key = (str(resolved), stat.st_mtime_ns, stat.st_size)
        with _cache_lock:
            cached = _cache.get(key)
        if cached is not None:
            return cached
        road_map = cls._build(str(resolved))
        with _cache_lock:
            # Drop stale versions of the same file.
            for old in [k for k in _cache if k[0] == key[0]]:
                del _cache[old]
            _cache[key] = road_map
        return road_map

    @classmethod
    def _read_sumo_net(cls, path: str):
        import sumolib  # local: only needed while building

        try:
            net = sumolib.net.readNet(path, withInternal=True, withPedestrianConnections=True)
        except xml.sax.SAXParseException as exc:
            raise InputFileError(path, f"not a valid SUMO network (XML error line {exc.getLineNumber()}: "
                                       f"{exc.getMessage()})") from None
        except (OSError, EOFError) as exc:
            raise InputFileError(path, f"cannot read the network file ({exc})") from None
        except Exception as exc:  # noqa: BLE001 - sumolib raises bare KeyError/ValueError on bad content
            raise InputFileError(path, f"not a valid SUMO network ({type(exc).__name__}: {exc})") from None
        if not net.getEdges(withInternal=True):
            raise InputFileError(path, "the network has no edges")
        return net

    @classmethod
    def _build(cls, path: str) -> RoadMap:
        net = cls._read_sumo_net(path)
        self = cls.__new__(cls)
        self.net_file = path

        sumo_edges = sorted(net.getEdges(withInternal=True), key=lambda e: e.getID())
        self.edge_function = {e.getID(): e.getFunction() or "" for e in sumo_edges}
        self.edges = {}
        sumo_lanes = []
        for edge in sumo_edges:
            lanes = sorted(edge.getLanes(), key=lambda ln: ln.getIndex())
            self.edges[edge.getID()] = tuple(ln.getID() for ln in lanes)
            sumo_lanes.extend(lanes)

        # Successor links (lane level, internal lanes included) and the junction connections.
        successors: dict[str, list[str]] = {ln.getID(): [] for ln in sumo_lanes}
        predecessors: dict[str, list[str]] = {ln.getID(): [] for ln in sumo_lanes}
        next_internal: dict[str, str] = {}  # internal lane -> the internal lane after it ('' at the end)
        links = []
        for lane in sumo_lanes:
            lane_id = lane.getID()
            for conn in lane.getOutgoing():
                to_id = conn.getToLane().getID()
                via = conn.getViaLaneID() or ""
                following = via or to_id
                if following not in successors[lane_id]:
                    successors[lane_id].append(following)
                    predecessors.setdefault(following, []).append(lane_id)
                from_function = self.edge_function[lane.getEdge().getID()]
                if lane_id.startswith(":") and from_function == "internal":
                    next_internal[lane_id] = via
                    continue
                is_normal_link = from_function == "" and self.edge_function.get(conn.getTo().getID()) == ""
                # Signalised pedestrian links (walking area -> crossing) are kept too: they own tls indices.
                is_tls_pedestrian_link = bool(conn.getTLSID()) and not is_normal_link
                if is_normal_link or is_tls_pedestrian_link:
                    links.append(Connection(
                        from_lane=lane_id, to_lane=to_id, via_lane=via, direction=conn.getDirection() or "",
                        tls_id=conn.getTLSID() or "", link_index=int(conn.getTLLinkIndex()),
                        junction_id=conn.getJunction().getID()))
        self.connections = tuple(links)

        self._connections_from: dict[str, list[Connection]] = {}
        self._connections_to: dict[str, list[Connection]] = {}
        self._via_chain: dict[Connection, tuple[str, ...]] = {}
        self._connection_of_internal: dict[str, Connection] = {}
        self._tls_links: dict[str, list[Connection]] = {}
        for conn in self.connections:
            self._connections_from.setdefault(conn.from_lane, []).append(conn)
            self._connections_to.setdefault(conn.to_lane, []).append(conn)
            chain = []
            current = conn.via_lane
            while current and current not in chain:
                chain.append(current)
                current = next_internal.get(current, "")
            self._via_chain[conn] = tuple(chain)
            for internal in chain:
                self._connection_of_internal.setdefault(internal, conn)
            if conn.tls_id:
                self._tls_links.setdefault(conn.tls_id, []).append(conn)
        for tls_links in self._tls_links.values():
            tls_links.sort(key=lambda c: c.link_index)

        # Lane records.
        self.lanes = {}
        self._permissions: dict[str, frozenset[str]] = {}
        for lane in sumo_lanes:
            lane_id = lane.getID()
            function = self.edge_function[lane.getEdge().getID()]
            allows_car = bool(lane.allows(EGO_VCLASS)) and function in ("", "internal")
            allowed = frozenset(lane.getPermissions())
            self._permissions[lane_id] = allowed
            is_sidewalk = function == "" and allowed == {"pedestrian"}
            self.lanes[lane_id] = Lane(
                id=lane_id, edge_id=lane.getEdge().getID(), index=lane.getIndex(),
                shape=_readonly(_clean_polyline(lane.getShape())), width=float(lane.getWidth()),
                speed_limit=float(lane.getSpeed()), length=float(lane.getLength()),
                is_internal=lane_id.startswith(":"), allows_car=allows_car,
                is_crossing=function == "crossing", is_sidewalk=is_sidewalk,
                successors=tuple(successors.get(lane_id, ())),
                predecessors=tuple(predecessors.get(lane_id, ())))

        self.lane_ids = np.array(list(self.lanes), dtype=object)
        self.lane_index = {lane_id: i for i, lane_id in enumerate(self.lane_ids)}
        self._car_lane_mask = np.array([self.lanes[i].allows_car for i in self.lane_ids], dtype=bool)
        self._road_lane_mask = np.array([
            self.edge_function[self.lanes[i].edge_id] in ("", "internal")
            and bool(self._permissions[i] & ROAD_VCLASSES) for i in self.lane_ids], dtype=bool)

        # Polygons.
        def lane_polygon(lane: Lane):
            if self.edge_function[lane.edge_id] == "walkingarea":
                return _walking_area_polygon(lane.shape, lane.width)
            return _polyline_polygon(lane.shape, lane.width)

        self._lane_polygons = np.array([lane_polygon(self.lanes[i]) for i in self.lane_ids], dtype=object)
        self.junction_shapes = {}
        car_junctions = {c.junction_id for c in self.connections
                         if self.lanes[c.from_lane].allows_car and self.lanes[c.to_lane].allows_car}
        for node in net.getNodes():
            shape = node.getShape()
            if node.getID() in car_junctions and len(shape) >= 3:
                polygon = shapely.make_valid(shapely.Polygon(shape))
                polygon = shapely.union_all([g for g in shapely.get_parts(polygon)
                                             if g.geom_type in ("Polygon", "MultiPolygon")])
                if not polygon.is_empty:
                    self.junction_shapes[node.getID()] = polygon
        self._drivable_area = None
        self._lane_trees: dict[bool, tuple[object, np.ndarray]] = {}
        self._segment_tree = None

        self._segments = self._make_segments(np.arange(len(self.lane_ids)))
        shapes = [p for p in self._lane_polygons if not p.is_empty] + list(self.junction_shapes.values())
        if shapes:
            corners = shapely.bounds(np.array(shapes, dtype=object))
            xmin, ymin = corners[:, 0].min(), corners[:, 1].min()
            xmax, ymax = corners[:, 2].max(), corners[:, 3].max()
        else:
            points = np.vstack([lane.shape for lane in self.lanes.values()])
            (xmin, ymin), (xmax, ymax) = points.min(axis=0), points.max(axis=0)
        self.bounds = (float(xmin), float(ymin), float(xmax), float(ymax))
        return self

    def _make_segments(self, lane_indices: np.ndarray) -> _Segments:
        starts, vectors, s_starts, owners = [], [], [], []
        for index in lane_indices:
            shape = self.lanes[self.lane_ids[index]].shape
            vector = np.diff(shape, axis=0)
            lengths = np.linalg.norm(vector, axis=1)
            starts.append(shape[:-1])
            vectors.append(vector)
            s_starts.append(np.concatenate([[0.0], np.cumsum(lengths)[:-1]]))
            owners.append(np.full(len(vector), index, dtype=np.int64))
        if not starts:
            empty = np.zeros((0, 2))
            return _Segments(empty, empty, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
        start = np.vstack(starts)
        vector = np.vstack(vectors)
        length = np.linalg.norm(vector, axis=1)
        return _Segments(start=start, vector=vector, length=length, s_start=np.concatenate(s_starts),
                         heading=np.arctan2(vector[:, 1], vector[:, 0]), lane=np.concatenate(owners))

    def __repr__(self) -> str:
        return f"RoadMap({self.net_file!r}, {len(self.lanes)} lanes, {len(self.connections)} connections)"

    # --- polygons -----------------------------------------------------------------------
    def lane_polygon(self, lane_id: str):
        """shapely Polygon: the centreline buffered by width/2 (flat caps)."""
        return self._lane_polygons[self._index_of(lane_id)]

    @property
    def drivable_area(self):
        """shapely (Multi)Polygon: union of the road lanes (normal + internal lanes of any road
        motor vehicle: car lanes and bus lanes, not sidewalks or cycle tracks) and junction shapes."""
        if self._drivable_area is None:
            parts = list(self._lane_polygons[self._road_lane_mask]) + list(self.junction_shapes.values())
            area = shapely.union_all(parts) if parts else shapely.Polygon()
            shapely.prepare(area)
            self._drivable_area = area
        return self._drivable_area

    def is_drivable(self, points: np.ndarray) -> np.ndarray:
        """(M, 2) -> (M,) bool, vectorised."""
        array = np.asarray(points, dtype=float)
        flat = array.reshape(-1, 2)
        inside = shapely.contains_xy(self.drivable_area, flat[:, 0], flat[:, 1])
        return inside.reshape(array.shape[:-1])

    def distance_outside(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) -> (...) distance to the drivable area, 0 inside (exact; shapely only for the
        points outside, which are few)."""
        array = np.asarray(points, dtype=float)
        flat = array.reshape(-1, 2)
        distance = np.zeros(len(flat))
        outside = np.flatnonzero(~shapely.contains_xy(self.drivable_area, flat[:, 0], flat[:, 1]))
        if outside.size:
            distance[outside] = shapely.distance(shapely.points(flat[outside]), self.drivable_area)
        return distance.reshape(array.shape[:-1])

    def _lane_tree(self, car_only: bool):
        if car_only not in self._lane_trees:
            indices = np.flatnonzero(self._car_lane_mask) if car_only else np.arange(len(self.lane_ids))
            self._lane_trees[car_only] = (shapely.STRtree(self._lane_polygons[indices]), indices)
        return self._lane_trees[car_only]

    def lanes_at(self, points: np.ndarray, car_only: bool = True) -> list[tuple[str, ...]]:
        """(M, 2) -> for each point, the lanes whose polygon contains it (boundary included)."""
        flat = _as_points(points)
        tree, indices = self._lane_tree(car_only)
        point_index, tree_index = tree.query(shapely.points(flat), predicate="intersects")
        found: list[list[str]] = [[] for _ in range(len(flat))]
        order = np.lexsort((tree_index, point_index))
        for p, t in zip(point_index[order], tree_index[order], strict=True):
            found[p].append(self.lane_ids[indices[t]])
        return [tuple(lanes) for lanes in found]

    # --- centreline queries ---------------------------------------------------------------
    def _index_of(self, lane_id: str) -> int:
        try:
            return self.lane_index[lane_id]
        except KeyError:
            raise KeyError(f"unknown lane {lane_id!r} in {self.net_file}") from None

    def _project_pairs(self, points: np.ndarray, point_index: np.ndarray, segment_index: np.ndarray,
                       segments: _Segments):
        """Distance, lateral, s, heading of points[point_index] on segments[segment_index]."""
        start = segments.start[segment_index]
        vector = segments.vector[segment_index]
        length = segments.length[segment_index]
        offset = points[point_index] - start
        safe_length_sq = np.maximum(length * length, _MIN_SEGMENT)
        t = np.clip(np.einsum("ij,ij->i", offset, vector) / safe_length_sq, 0.0, 1.0)
        foot = start + t[:, None] * vector
        delta = points[point_index] - foot
        distance = np.hypot(delta[:, 0], delta[:, 1])
        cross = vector[:, 0] * offset[:, 1] - vector[:, 1] * offset[:, 0]
        lateral = np.where(cross >= 0.0, distance, -distance)
        s = segments.s_start[segment_index] + t * length
        return distance, lateral, s, segments.heading[segment_index]

    @staticmethod
    def _best_per_point(count: int, point_index: np.ndarray, distance: np.ndarray) -> np.ndarray:
        """Index into the pair arrays of each point's nearest pair (-1 where the point has none)."""
        best = np.full(count, -1, dtype=np.int64)
        if len(point_index) == 0:
            return best
        # Sort by (point, distance); the first pair of each point is its nearest.
        order = np.lexsort((distance, point_index))
        first = np.ones(len(order), dtype=bool)
        first[1:] = point_index[order][1:] != point_index[order][:-1]
        best[point_index[order][first]] = order[first]
        return best

    def _segment_strtree(self):
        if self._segment_tree is None:
            ends = self._segments.start + self._segments.vector
            lines = shapely.linestrings(np.stack([self._segments.start, ends], axis=1))
            self._segment_tree = shapely.STRtree(lines)
        return self._segment_tree

    def project(self, points: np.ndarray, lane_ids=None, heading: np.ndarray | None = None,
                max_distance: float = 10.0) -> LaneProjection:
        """Nearest centreline of each point among ``lane_ids`` (default: all car lanes).
        With ``heading``, lanes whose direction differs by more than 90 deg are ignored."""
        flat = _as_points(points)
        count = len(flat)
        if lane_ids is None:
            allowed = self._car_lane_mask
        else:
            allowed = np.zeros(len(self.lane_ids), dtype=bool)
            allowed[[self._index_of(i) for i in lane_ids]] = True
        point_index, segment_index = self._segment_strtree().query(
            shapely.points(flat), predicate="dwithin", distance=float(max_distance))
        keep = allowed[self._segments.lane[segment_index]]
        if heading is not None:
            headings = np.broadcast_to(np.asarray(heading, dtype=float).reshape(-1), (count,))
            difference = np.angle(np.exp(1j * (headings[point_index]
                                               - self._segments.heading[segment_index])))
            keep &= np.abs(difference) <= np.pi / 2
        point_index, segment_index = point_index[keep], segment_index[keep]
        distance, lateral, s, seg_heading = self._project_pairs(flat, point_index, segment_index,
                                                                self._segments)
        best = self._best_per_point(count, point_index, distance)
        found = best >= 0
        chosen = best[found]
        lane_out = np.full(count, "", dtype=object)
        lane_out[found] = self.lane_ids[self._segments.lane[segment_index[chosen]]]
        out = {name: np.full(count, np.nan) for name in ("distance", "lateral", "s", "heading")}
        out["distance"][found] = distance[chosen]
        out["lateral"][found] = lateral[chosen]
        out["s"][found] = s[chosen]
        out["heading"][found] = seg_heading[chosen]
        return LaneProjection(lane_id=lane_out, **out)

    def project_on_lane(self, lane_id: str, points: np.ndarray) -> LaneProjection:
        """Projection of points on one given lane's centreline."""
        flat = _as_points(points)
        index = self._index_of(lane_id)
        segment_index = np.flatnonzero(self._segments.lane == index)
        count = len(flat)
        point_index = np.repeat(np.arange(count), len(segment_index))
        pair_segments = np.tile(segment_index, count)
        distance, lateral, s, seg_heading = self._project_pairs(flat, point_index, pair_segments,
                                                                self._segments)
        best = self._best_per_point(count, point_index, distance)
        return LaneProjection(lane_id=np.full(count, lane_id, dtype=object), distance=distance[best],
                              lateral=lateral[best], s=s[best], heading=seg_heading[best])

    def speed_limit(self, lane_id: str) -> float:
        """Lane speed; for an internal lane the max over its incoming and outgoing lanes."""
        lane = self.lanes[self.lane_ids[self._index_of(lane_id)]]
        if not lane.is_internal:
            return lane.speed_limit
        conn = self._connection_of_internal.get(lane_id)
        if conn is not None:
            return max(self.lanes[conn.from_lane].speed_limit, self.lanes[conn.to_lane].speed_limit)
        neighbours = [self.lanes[i].speed_limit for i in lane.predecessors + lane.successors]
        return max(neighbours) if neighbours else lane.speed_limit

    # --- routes ------------------------------------------------------------------------------
    def _check_edges(self, route_edges) -> list[str]:
        edges = [str(e) for e in route_edges]
        unknown = [e for e in edges if e not in self.edges]
        if unknown:
            from mbappe.errors import MbappeError

            raise MbappeError(f"route edge {unknown[0]!r} is not in {self.net_file}")
        return edges

    def _route_road_edges(self, edges: list[str]) -> list[str]:
        """The route's normal edges: internal edges (which a route built from poses may list)
        are implied by the links between normal edges; repeated consecutive edges are merged."""
        road = [e for e in edges if self.edge_function[e] == ""]
        return [e for k, e in enumerate(road) if k == 0 or road[k - 1] != e]

    def via_chain(self, connection: Connection) -> tuple[str, ...]:
        """The internal lanes of a connection, in driving order (empty without internal lanes)."""
        return self._via_chain.get(connection, ())

    def _entry_connections(self, first_lanes) -> list[Connection]:
        """The links into the route's first edge: a route mined from a start inside a junction
        lists the edges after it, while nuPlan's route holds the roadblock the ego starts in, so
        the junction's connectors into the first edge belong to the route."""
        road = [i for i in sorted(first_lanes)
                if not (self.lanes[i].is_sidewalk or self.lanes[i].is_crossing)]
        return [c for lane_id in road for c in self._connections_to.get(lane_id, ())
                if self._via_chain[c]]

    def route_lanes(self, route_edges) -> frozenset[str]:
        """Every lane of the route's edges plus the internal lanes joining consecutive edges and
        those leading into the first edge (``_entry_connections``). Internal edges in the route
        are allowed (their lanes are included)."""
        listed = self._check_edges(route_edges)
        lanes: set[str] = set()
        for edge in listed:
            lanes.update(self.edges[edge])
        edges = self._route_road_edges(listed)
        if edges:
            for conn in self._entry_connections(self.edges[edges[0]]):
                lanes.update(self._via_chain[conn])
        for edge, next_edge in zip(edges[:-1], edges[1:], strict=True):
            for lane_id in self.edges[edge]:
                for conn in self._connections_from.get(lane_id, ()):
                    if self.lanes[conn.to_lane].edge_id == next_edge:
                        lanes.update(self._via_chain[conn])
        return frozenset(lanes)

    def allows(self, lane_id: str, vclass: str) -> bool:
        """The lane admits the SUMO vehicle class (e.g. 'passenger', 'bus', 'bicycle')."""
        return vclass in self._permissions[self.lane_ids[self._index_of(lane_id)]]

    def _route_drivable(self, edges: list[str], vclass: str = EGO_VCLASS) -> dict[int, set[str]]:
        """For each route index, the lanes a vehicle of ``vclass`` may use (road lanes only), or,
        for a route with no such lane at all, every road lane that is not for pedestrians."""
        def road_lane(lane: Lane) -> bool:
            return not (lane.is_sidewalk or lane.is_crossing or self.edge_function[lane.edge_id])

        admitted = any(vclass in self._permissions[i] and road_lane(self.lanes[i])
                       for e in edges for i in self.edges[e])

        def drivable(lane_id: str) -> bool:
            lane = self.lanes[lane_id]
            return road_lane(lane) and (not admitted or vclass in self._permissions[lane_id])

        return {k: {i for i in self.edges[e] if drivable(i)} for k, e in enumerate(edges)}

    def _links_to_next(self, lane_id: str, k: int, usable: dict[int, set[str]]) -> list[Connection]:
        """Links from a lane of route edge k to a usable lane of route edge k + 1."""
        targets = usable.get(k + 1, set())
        return [c for c in self._connections_from.get(lane_id, ()) if c.to_lane in targets]

    def route_centerline(self, route_edges, start_xy: np.ndarray, spacing: float = 0.5,
                         vclass: str = EGO_VCLASS) -> np.ndarray:
        """(P, 2) polyline sampled every ~0.5 m along the route: from the lane nearest to start_xy,
        through the lanes that connect to the next route edge (internal lanes included).

        The start is the projection of ``start_xy`` on the nearest car lane of the route (or an
        internal lane joining two route edges). At each junction the link is taken that needs no
        lane change on the next edge, then keeps the lane index closest. Where the current lane
        has no link to the next route edge but a sibling lane has, the line blends into that
        sibling over up to ``LANE_CHANGE_LENGTH`` metres ending ``LANE_CHANGE_MARGIN`` before the
        lane end. Where no lane of an edge links to the next route edge the line stops there.
        ``vclass`` (SUMO vehicle class, default passenger) chooses the lanes and links used."""
        edges = self._route_road_edges(self._check_edges(route_edges))
        if not edges:
            return np.zeros((0, 2))
        start = _as_points(start_xy)[:1]
        usable = self._route_drivable(edges, vclass)
        last = len(edges) - 1
        # Internal lanes of the route's links, with the route index of the edge they lead to.
        internal_target: dict[str, tuple[int, Connection]] = {}
        for k in range(last):
            for lane_id in sorted(usable[k]):
                for conn in self._links_to_next(lane_id, k, usable):
                    for internal in self._via_chain[conn]:
                        internal_target.setdefault(internal, (k + 1, conn))
        for conn in self._entry_connections(usable[0]):
            for internal in self._via_chain[conn]:
                internal_target.setdefault(internal, (0, conn))
        candidates = sorted({i for lanes in usable.values() for i in lanes}) + sorted(internal_target)
        if not candidates:
            return np.zeros((0, 2))
        nearest = self.project(start, lane_ids=candidates, max_distance=1e9)
        current, s_from = str(nearest.lane_id[0]), float(nearest.s[0])

        pieces: list[np.ndarray] = []
        if current in internal_target:
            k, conn = internal_target[current]
            chain = self._via_chain[conn]
            pieces.append(_polyline_from(self.lanes[current].shape, s_from))
            pieces.extend(self.lanes[i].shape for i in chain[chain.index(current) + 1:])
            current, s_from = conn.to_lane, 0.0
        else:
            k = next(k for k in range(len(edges)) if current in usable[k])
        while True:
            links = self._links_to_next(current, k, usable) if k < last else []
            if not links and k < last:
                siblings = [i for i in usable[k] if self._links_to_next(i, k, usable)]
                if siblings:
                    index = self.lanes[current].index
                    target = min(siblings, key=lambda i: (abs(self.lanes[i].index - index), i))
                    pieces.append(self._lane_change_piece(current, target, s_from))
                    current, s_from = target, None
                    links = self._links_to_next(current, k, usable)
            if s_from is not None:
                pieces.append(_polyline_from(self.lanes[current].shape, s_from))
            if not links:
                break
            index = self.lanes[current].index

            def preference(conn: Connection, k: int = k, index: int = index):
                needs_change = k + 1 < last and not self._links_to_next(conn.to_lane, k + 1, usable)
                return needs_change, abs(self.lanes[conn.to_lane].index - index), conn.to_lane

            conn = min(links, key=preference)
            pieces.extend(self.lanes[i].shape for i in self._via_chain[conn])
            current, s_from, k = conn.to_lane, 0.0, k + 1
        return _resample(np.vstack(pieces), spacing)

    LANE_CHANGE_LENGTH = 30.0
    LANE_CHANGE_MARGIN = 5.0

    def _lane_change_piece(self, from_lane: str, to_lane: str, s_from: float) -> np.ndarray:
        """From s_from on from_lane to the end of to_lane (a sibling on the same edge), blending
        sideways with a smoothstep over the last LANE_CHANGE_LENGTH m before the margin."""
        source, target = self.lanes[from_lane].shape, self.lanes[to_lane].shape
        source_length = _polyline_length(source)
        s_from = float(np.clip(s_from, 0.0, source_length))
        end = max(s_from, source_length - self.LANE_CHANGE_MARGIN)
        begin = max(s_from, end - self.LANE_CHANGE_LENGTH)
        count = max(int(np.ceil((source_length - s_from) / 0.25)), 1)
        s = np.linspace(s_from, source_length, count + 1)
        fraction = s / source_length if source_length > 0 else np.ones_like(s)
        on_source = _polyline_at(source, s)
        on_target = _polyline_at(target, fraction * _polyline_length(target))
        if end > begin:
            w = np.clip((s - begin) / (end - begin), 0.0, 1.0)
        else:
            w = (s >= end).astype(float)
        w = w * w * (3.0 - 2.0 * w)
        return (1.0 - w)[:, None] * on_source + w[:, None] * on_target

    def connections_from(self, lane_id: str) -> tuple[Connection, ...]:
        return tuple(self._connections_from.get(lane_id, ()))

    def connection_via(self, internal_lane_id: str) -> Connection | None:
        """The connection whose internal lane chain contains this internal lane."""
        return self._connection_of_internal.get(internal_lane_id)

    def tls_links(self, tls_id: str) -> tuple[Connection, ...]:
        """The connections of a traffic light, ordered by link index."""
        return tuple(self._tls_links.get(tls_id, ()))

    @property
    def tls_ids(self) -> tuple[str, ...]:
        return tuple(sorted(self._tls_links))

    @property
    def crossings(self) -> tuple[str, ...]:
        """Lane ids of the pedestrian crossings."""
        return tuple(i for i in self.lane_ids if self.lanes[i].is_crossing)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _polyline_length(shape: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(shape, axis=0), axis=1).sum())


def _polyline_at(shape: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s (clipped to the polyline) -> (len(s), 2)."""
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
    return np.stack([np.interp(s, cumulative, shape[:, 0]), np.interp(s, cumulative, shape[:, 1])], axis=1)


def _polyline_from(shape: np.ndarray, s: float) -> np.ndarray:
    """The part of a polyline after arc length s."""
    lengths = np.linalg.norm(np.diff(shape, axis=0), axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    s = float(np.clip(s, 0.0, cumulative[-1]))
    after = cumulative > s
    start_point = np.array([np.interp(s, cumulative, shape[:, 0]), np.interp(s, cumulative, shape[:, 1])])
    return np.vstack([start_point[None], shape[after]])


def _resample(polyline: np.ndarray, spacing: float) -> np.ndarray:
    polyline = _clean_polyline(polyline)
    lengths = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    total = cumulative[-1]
    if total <= 0.0:
        return polyline[:1].copy()
    count = max(int(np.ceil(total / spacing)), 1)
    samples = np.linspace(0.0, total, count + 1)
    return np.stack([np.interp(samples, cumulative, polyline[:, 0]),
                     np.interp(samples, cumulative, polyline[:, 1])], axis=1)


def cache_dir() -> Path:
    """The project cache folder (``mbappe.paths.default_cache_dir``)."""
    return default_cache_dir()
