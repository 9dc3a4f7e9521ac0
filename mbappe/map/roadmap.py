"""RoadMap: the known map of a SUMO network, read with sumolib, for planners and metrics.

API CONTRACT (signatures fixed; the implementation is being written): other modules code
against these names. Lanes include junction internal lanes (ids starting with ':').
Everything is built once per network file and cached (``RoadMap.load``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


class RoadMap:
    net_file: str
    lanes: dict[str, Lane]
    edges: dict[str, tuple[str, ...]]  # edge id -> lane ids ordered by index (internal edges too)
    edge_function: dict[str, str]  # '' normal, 'internal', 'crossing', 'walkingarea'
    connections: tuple[Connection, ...]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax

    @classmethod
    def load(cls, net_file: str) -> RoadMap:
        """Read (and cache per resolved path and mtime) a .net.xml or .net.xml.gz.
        Raises mbappe.errors.InputFileError naming the file when it is missing or corrupt."""
        raise NotImplementedError

    # --- polygons -----------------------------------------------------------------------
    def lane_polygon(self, lane_id: str):
        """shapely Polygon: the centreline buffered by width/2 (flat caps)."""
        raise NotImplementedError

    @property
    def drivable_area(self):
        """shapely (Multi)Polygon: union of car lanes (normal + internal) and junction shapes."""
        raise NotImplementedError

    def is_drivable(self, points: np.ndarray) -> np.ndarray:
        """(M, 2) -> (M,) bool, vectorised."""
        raise NotImplementedError

    def lanes_at(self, points: np.ndarray, car_only: bool = True) -> list[tuple[str, ...]]:
        """(M, 2) -> for each point, the lanes whose polygon contains it."""
        raise NotImplementedError

    # --- centreline queries ---------------------------------------------------------------
    def project(self, points: np.ndarray, lane_ids=None, heading: np.ndarray | None = None,
                max_distance: float = 10.0) -> LaneProjection:
        """Nearest centreline of each point among ``lane_ids`` (default: all car lanes).
        With ``heading``, lanes whose direction differs by more than 90 deg are ignored."""
        raise NotImplementedError

    def project_on_lane(self, lane_id: str, points: np.ndarray) -> LaneProjection:
        """Projection of points on one given lane's centreline."""
        raise NotImplementedError

    def speed_limit(self, lane_id: str) -> float:
        """Lane speed; for an internal lane the max over its incoming and outgoing lanes."""
        raise NotImplementedError

    # --- routes ------------------------------------------------------------------------------
    def route_lanes(self, route_edges) -> frozenset[str]:
        """Every lane of the route's edges plus the internal lanes joining consecutive edges."""
        raise NotImplementedError

    def route_centerline(self, route_edges, start_xy: np.ndarray) -> np.ndarray:
        """(P, 2) polyline sampled every ~0.5 m along the route: from the lane nearest to start_xy,
        through the lanes that connect to the next route edge (internal lanes included)."""
        raise NotImplementedError

    def connections_from(self, lane_id: str) -> tuple[Connection, ...]:
        raise NotImplementedError

    def connection_via(self, internal_lane_id: str) -> Connection | None:
        """The connection whose internal lane chain contains this internal lane."""
        raise NotImplementedError

    def tls_links(self, tls_id: str) -> tuple[Connection, ...]:
        """The connections of a traffic light, ordered by link index."""
        raise NotImplementedError

    @property
    def crossings(self) -> tuple[str, ...]:
        """Lane ids of the pedestrian crossings."""
        raise NotImplementedError
