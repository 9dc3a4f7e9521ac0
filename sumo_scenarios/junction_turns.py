"""Junction turns of imported networks widened to a radius a car can drive (``widen_tight_turns``).

SUMO's ``--default.junctions.radius`` (4 m) is the corner radius of the junction's outline, and an
imported city's edges carry their sidewalk as lane 0, so the outline's corner lies at the
sidewalk's outer edge and the car lane's kerb corner is nearly sharp: netconvert then draws a
right turn whose lane centre has a radius of 3-4 m (right turns of the car lanes, median apex
radius: Wildau 3.4 m, Bologna Acosta 4.6 m; our synthetic maps, which add the sidewalk to the
radius, 9-11 m). No car turns that tight at speed (a compact car's rear axle needs about 4.5 m),
and nuPlan's LQR tracker, following such a turn with its steering lag, leaves it 1 m inside and
onto the footway at the exit: most of the real split's drivable-area failures of the LQR expert
(docs/runner.md, "The expert on real cities").

So each car junction lane that turns by 30-150 degrees with an apex radius under ``radius`` is
redrawn as the circular arc of that radius tangent to the lane before and the lane after (with
straight pieces where one side is longer). Where the junction is too small for that arc, the
lanes either side are cut back by what the arc needs (at most ``MAX_CUT_M`` and ``CUT_SHARE`` of
the lane): every lane of the edge together, so the edge's lanes keep one length and stay side by
side, each lane's ``length`` shortened by the cut, and the piece cut off handed to every junction
lane that leaves from (or arrives at) that lane, so each stays joined to its road lane; the
junction's outline grows by the cut pieces of its car lanes, so the roadway (drivable area) is
the same surface as before. That is what a junction with a real kerb radius looks like: the stop
line a few metres back and a turn that starts before the corner. Edges with a bus stop or other
additional element on them are not cut (their positions would move). Turns that need cuts
beyond the limits get the widest arc the cuts allow.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import shapely

from sumo_scenarios.drivers import apex_radius, lane_allows_cars

TURN_RADIUS_M = 6.0  # lane-centre radius: a kerb radius of about 4.4 m plus half a 3.2 m lane
MIN_TURN_DEG, MAX_TURN_DEG = 30.0, 150.0  # sharper is a U-turn, flatter is not a corner
MAX_CUT_M = 4.0  # never cut more of a road lane than this ...
CUT_SHARE = 0.2  # ... or than this share of its length
SPACING_M = 0.5
WIDEN_VERSION = 1  # bump when the redrawn turns change (part of an imported map's sources)


def _points(shape: str) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")[:2]] for p in shape.split()], dtype=float)


def _shape(points: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def _length(points: np.ndarray) -> float:
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


def _split(points: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """The polyline cut at arc length ``s``: (the part before, the part after), sharing the cut point."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    f = (s - cum[i]) / seg[i] if seg[i] > 0 else 0.0
    cut = points[i] + f * (points[i + 1] - points[i])
    return np.vstack([points[:i + 1], cut]), np.vstack([cut, points[i + 1:]])


def _dedupe(points: np.ndarray, min_gap: float = 0.1) -> np.ndarray:
    """The polyline without points closer than ``min_gap`` to the one kept before (its ends kept):
    SUMO heads a vehicle along the segment it is on, and a centimetre's segment between rounded
    coordinates points anywhere."""
    keep = [0]
    for k in range(1, len(points) - 1):
        if np.hypot(*(points[k] - points[keep[-1]])) >= min_gap:
            keep.append(k)
    if len(keep) > 1 and np.hypot(*(points[-1] - points[keep[-1]])) < min_gap:
        keep.pop()
    return points[keep + [len(points) - 1]]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.hypot(*v)), 1e-12)


def _end_direction(points: np.ndarray) -> np.ndarray:
    """Direction of travel at the last point (over the last 0.5 m or more)."""
    for p in points[-2::-1]:
        if np.hypot(*(points[-1] - p)) >= 0.5:
            return _unit(points[-1] - p)
    return _unit(points[-1] - points[0])


def _start_direction(points: np.ndarray) -> np.ndarray:
    for p in points[1:]:
        if np.hypot(*(p - points[0])) >= 0.5:
            return _unit(p - points[0])
    return _unit(points[-1] - points[0])


def _corner(p0, d0, p1, d1) -> tuple[float, float, float] | None:
    """(turn angle, s, t) with p0 + s d0 = p1 - t d1 the corner of the two lane lines; None when
    the lines are parallel."""
    turn = math.atan2(d0[0] * d1[1] - d0[1] * d1[0], float(d0 @ d1))
    det = d0[0] * d1[1] - d1[0] * d0[1]  # s d0 + t d1 = p1 - p0, by Cramer's rule
    if abs(det) < 1e-9:
        return None
    rhs = p1 - p0
    s = (rhs[0] * d1[1] - d1[0] * rhs[1]) / det
    t = (d0[0] * rhs[1] - d0[1] * rhs[0]) / det
    return turn, float(s), float(t)


def turn_arc(p0, d0, p1, d1, radius: float, spacing: float = SPACING_M) -> np.ndarray | None:
    """From ``p0`` heading ``d0`` to ``p1`` heading ``d1``: straight, the arc of ``radius`` (or the
    widest that fits) tangent to both lines, straight; None when the lines do not meet ahead."""
    corner = _corner(p0, d0, p1, d1)
    if corner is None:
        return None
    turn, s, t = corner
    if s <= 0 or t <= 0:
        return None
    half = abs(turn) / 2
    tangent = min(radius * math.tan(half), s, t)
    r = tangent / math.tan(half)
    c = p0 + s * d0
    a0 = c - tangent * d0
    left = np.array([-d0[1], d0[0]]) * math.copysign(1.0, turn)
    centre = a0 + r * left
    start = math.atan2(*(a0 - centre)[::-1])
    count = max(2, math.ceil(r * abs(turn) / spacing) + 1)
    angles = start + np.linspace(0.0, turn, count)
    arc = centre + r * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return _dedupe(np.vstack([p0, arc, p1]))


def _protected_lanes(files) -> set[str]:
    """Lanes that an element of the route or additional files (bus stop, parking area, stop at a
    lane position, ...) sits on: their positions must not move."""
    lanes: set[str] = set()
    for path in files:
        try:
            root = ET.parse(path).getroot()
        except (ET.ParseError, OSError):
            continue
        for el in root.iter():
            if el.get("lane") and el.tag not in ("vehicle", "flow", "trip", "route"):
                lanes.add(el.get("lane"))
    return lanes


def widen_tight_turns(net_file: Path, input_files=(), radius: float = TURN_RADIUS_M) -> dict:
    """Redraw the tight car turns of ``net_file`` in place (module doc). Returns counts for the
    map's meta."""
    net_file = Path(net_file)
    tree = ET.parse(net_file)
    root = tree.getroot()
    lanes: dict[str, ET.Element] = {}
    edge_of: dict[str, ET.Element] = {}
    internal: set[str] = set()
    for edge in root.iter("edge"):
        for lane in edge.iter("lane"):
            lanes[lane.get("id")] = lane
            edge_of[lane.get("id")] = edge
            if edge.get("function") == "internal":
                internal.add(lane.get("id"))
    before: dict[str, str] = {}
    after: dict[str, str] = {}
    links = []  # (road lane from, first junction lane, road lane to)
    for conn in root.iter("connection"):
        src = f"{conn.get('from')}_{conn.get('fromLane')}"
        dst = conn.get("via") or f"{conn.get('to')}_{conn.get('toLane')}"
        if conn.get("via"):
            before.setdefault(conn.get("via"), src)
        if src in internal:
            after.setdefault(src, dst)
        if src not in internal and conn.get("via"):
            links.append((src, conn.get("via"), f"{conn.get('to')}_{conn.get('toLane')}"))
    protected = _protected_lanes(input_files)
    shapes = {lane_id: _points(lane.get("shape", "")) for lane_id, lane in lanes.items()}

    def edge_cut_allowed(edge: ET.Element) -> float:
        if edge.get("function") not in (None, "", "normal"):
            return 0.0
        own = [lane.get("id") for lane in edge.iter("lane")]
        if any(lane_id in protected for lane_id in own):
            return 0.0
        return min(MAX_CUT_M, CUT_SHARE * min(_length(shapes[lane_id]) for lane_id in own))

    # 1. The turns to widen and the cuts they ask of the road lanes either side.
    turns = []
    end_cut: dict[str, float] = {}  # edge id -> metres cut off its end
    start_cut: dict[str, float] = {}
    for src, via, dst in links:
        chain = [via]
        while after.get(chain[-1]) in internal and len(chain) < 8:
            chain.append(after[chain[-1]])
        if after.get(chain[-1]) != dst or not (lane_allows_cars(lanes[src]) and lane_allows_cars(lanes[dst])):
            continue
        if any(len(shapes[k]) < 2 for k in chain):
            continue
        pts, a, b = _dedupe(np.vstack([shapes[k] for k in chain])), shapes[src], shapes[dst]
        if len(pts) < 2 or len(a) < 2 or len(b) < 2 or apex_radius(pts) >= radius - 0.05:
            continue
        d0, d1 = _end_direction(a), _start_direction(b)
        corner = _corner(pts[0], d0, pts[-1], d1)
        if corner is None:
            continue
        turn, s, t = corner
        if not (MIN_TURN_DEG <= math.degrees(abs(turn)) <= MAX_TURN_DEG) or s <= 0 or t <= 0:
            continue
        need = radius * math.tan(abs(turn) / 2)
        src_edge, dst_edge = edge_of[src], edge_of[dst]
        if need > s:
            cut = min(need - s, edge_cut_allowed(src_edge))
            end_cut[src_edge.get("id")] = max(end_cut.get(src_edge.get("id"), 0.0), cut)
        if need > t:
            cut = min(need - t, edge_cut_allowed(dst_edge))
            start_cut[dst_edge.get("id")] = max(start_cut.get(dst_edge.get("id"), 0.0), cut)
        turns.append((src, tuple(chain), dst, apex_radius(pts)))

    # 2. Cut the road lanes (every lane of an edge by the same length) and keep the cut pieces.
    end_piece: dict[str, np.ndarray] = {}
    start_piece: dict[str, np.ndarray] = {}
    junction_growth: dict[str, list] = {}
    for edge in root.iter("edge"):
        eid = edge.get("id")
        e_end, e_start = end_cut.get(eid, 0.0), start_cut.get(eid, 0.0)
        if e_end < 0.05 and e_start < 0.05:
            continue
        for lane in edge.iter("lane"):
            lane_id = lane.get("id")
            pts = shapes[lane_id]
            total = _length(pts)
            if e_end >= 0.05:
                pts, end_piece[lane_id] = _split(pts, total - e_end)
            if e_start >= 0.05:
                start_piece[lane_id], pts = _split(pts, e_start)
            pts = _dedupe(pts)
            shapes[lane_id] = pts
            lane.set("shape", _shape(pts))
            scale = float(lane.get("length")) / max(total, 1e-9)
            lane.set("length", f"{_length(pts) * scale:.2f}")
            width = float(lane.get("width", 3.2))
            if lane_allows_cars(lane):
                for piece, node in ((end_piece.get(lane_id), edge.get("to")),
                                    (start_piece.get(lane_id), edge.get("from"))):
                    if piece is not None and _length(piece) > 0.05:
                        junction_growth.setdefault(node, []).append(
                            shapely.LineString(piece).buffer(width / 2, cap_style="flat"))

    # 3. Redraw the tight turns as arcs; join every other junction lane to its cut road lanes.
    widened = set()
    radii_before, radii_after = [], []
    split_points: dict[str, np.ndarray] = {}  # junction lane -> where it now ends (internal junctions)
    for src, chain, dst, old_radius in turns:
        a, b = shapes[src], shapes[dst]
        arc = turn_arc(a[-1], _end_direction(a), b[0], _start_direction(b), radius)
        if arc is None:
            continue
        # a chain through an internal junction keeps its pieces' shares of the length
        old = np.array([_length(shapes[k]) for k in chain])
        rest, total = arc, _length(arc)
        for k, lane_id in enumerate(chain):
            if k == len(chain) - 1:
                shapes[lane_id] = _dedupe(rest)
                break
            piece, rest = _split(rest, total * old[k] / max(old.sum(), 1e-9))
            total -= _length(piece)
            old[k] = 0.0
            shapes[lane_id] = _dedupe(piece)
            rest = _dedupe(rest)
            split_points[lane_id] = piece[-1]
        widened.update(chain)
        radii_before.append(old_radius)
        radii_after.append(apex_radius(arc))
    joined = 0
    for lane_id in sorted(internal - widened):
        pts = shapes[lane_id]
        head, tail = end_piece.get(before.get(lane_id, "")), start_piece.get(after.get(lane_id, ""))
        if head is None and tail is None:
            continue
        if head is not None:
            pts = np.vstack([head, pts])
        if tail is not None:
            pts = np.vstack([pts, tail])
        shapes[lane_id] = _dedupe(pts)
        joined += 1
    touched = {k for k in internal - widened
               if before.get(k, "") in end_piece or after.get(k, "") in start_piece}
    for lane_id in sorted(widened) + sorted(touched):
        lanes[lane_id].set("shape", _shape(shapes[lane_id]))
        lanes[lane_id].set("length", f"{max(_length(shapes[lane_id]), 0.1):.2f}")

    # 4. The junctions' outlines take in the cut pieces of their car lanes; internal junctions
    # (where a turn waits inside the junction) move to where their lane now ends.
    grown = 0
    for junction in root.iter("junction"):
        incoming = (junction.get("incLanes") or "").split()
        if junction.get("type") == "internal" and len(incoming) == 1 and incoming[0] in split_points:
            x, y = split_points[incoming[0]]
            junction.set("x", f"{x:.2f}")
            junction.set("y", f"{y:.2f}")
        extra = junction_growth.get(junction.get("id"))
        if not extra or not junction.get("shape"):
            continue
        outline = shapely.Polygon(_points(junction.get("shape")))
        merged = shapely.union_all([shapely.make_valid(outline), *extra]).buffer(0.01).buffer(-0.01)
        if merged.geom_type == "MultiPolygon":
            merged = max(merged.geoms, key=lambda g: g.area)
        ring = np.asarray(merged.simplify(0.02).exterior.coords)
        junction.set("shape", _shape(ring))
        grown += 1
    tree.write(net_file, encoding="UTF-8", xml_declaration=True)
    return {"turns_widened": len(widened), "junction_lanes_joined": joined,
            "edges_cut": sum(max(end_cut.get(e, 0.0), start_cut.get(e, 0.0)) >= 0.05
                             for e in {*end_cut, *start_cut}),
            "max_cut_m": round(max([0.0, *end_cut.values(), *start_cut.values()]), 2),
            "apex_radius_median_before": round(float(np.median(radii_before)), 2) if radii_before else None,
            "apex_radius_median_after": round(float(np.median(radii_after)), 2) if radii_after else None,
            "radius_m": radius, "junctions_grown": grown}
