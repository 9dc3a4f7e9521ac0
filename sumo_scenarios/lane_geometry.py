"""The lanes of an imported network drawn as a car can drive them: smooth junction lanes
(``smooth_internal_lanes``), rounded bends in the roads (``round_lane_bends``) and bend speeds
(``cap_bend_speeds``).

*Junction lanes.*

netconvert computes each junction lane as a smooth Bezier curve from the end of the incoming lane
to the start of the outgoing one, then keeps ``--junctions.internal-link-detail`` points of it (5
by default; our synthetic maps use 20). Real-city networks come with the default, so a right turn
of radius 5-8 m is 4 chords with 20-30 degree kinks between them. SUMO drives a vehicle's front
bumper along those chords, so the logged expert's heading jumps at each vertex, and nuPlan's LQR
tracker, following that heading, weaves: 1-2 m of cross-track error at the turn exit (corners off
the roadway) where the same turn drawn with 20 points is tracked to a few decimetres
(docs/scenarios.md, "Real cities").

Re-running netconvert on a real network is not a fix: it recomputes junction shapes and edge
lengths as the running version does (Wildau's netedit-1.8 network lost up to 49 m of some lanes
and 830 m^2 of one junction). So only the junction lanes' shapes are redrawn here, through the
points netconvert kept (they lie on its curve): a centripetal Catmull-Rom spline per lane whose
end tangents continue the lane before and the lane after (so a turn leaves its incoming lane and
joins its outgoing one without a kink), sampled every ``spacing`` metres. Ids, widths,
connections, junction shapes and every other element stay as they were; each redrawn junction
lane's ``length`` becomes its new shape's length (a fraction of a percent longer: the arcs
between the old vertices).

*Bends in the roads.* OpenStreetMap draws a bend in a street as a polyline, so a real network's
lanes have kinks of 20-60 degrees between straight pieces (Bologna: 23 car lanes, Wildau: 48),
and SUMO drives through a kink at the lane's full speed with the heading turning in one step: a
"high lateral acceleration" no car reaches (Bologna's 12.5 m/s through an 86-degree bend in 1 s)
and an expert the LQR tracker follows with 2.5 m of weave. ``round_lane_bends`` redraws each
road lane (not a junction lane) with a kink over 3 degrees as the same kind of spline through its
points, sampled every ``spacing`` metres; the lane keeps its points, its ends and its
``length``. ``cap_bend_speeds`` then gives each road lane whose tightest
radius R (over 4 m, as ``drivers.apex_radius`` measures) allows less than its limit the speed
sqrt(a R) (``drivers.TURN_LATERAL_ACCEL``, 2.5 m/s^2), as junction lanes get: SUMO's drivers
slow down before the lane, a human's way through a bend (at the cost of the whole lane at that
speed: SUMO has no speed limit within a lane).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from sumo_scenarios.drivers import TURN_LATERAL_ACCEL, cap_lane_speed, lane_allows_cars

JUNCTION_LANES_VERSION = 2  # bump when the redrawn shapes change (part of an imported map's sources)
MIN_BEND_DEG = 3.0  # kinks below this stay as they are
SPACING_M = 0.5  # about what --junctions.internal-link-detail 20 gives on a 10 m turn
MAX_POINTS = 60


def _points(shape: str) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")[:2]] for p in shape.split()], dtype=float)


def _shape(points: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def _away(points: np.ndarray, anchor: np.ndarray, from_end: bool, min_gap: float = 0.1) -> np.ndarray | None:
    """The point of ``points`` next to ``anchor`` (its last or first point) at least ``min_gap`` away."""
    sequence = points[::-1] if from_end else points
    for p in sequence:
        if np.hypot(*(p - anchor)) >= min_gap:
            return p
    return None


def catmull_rom(points: np.ndarray, before: np.ndarray | None, after: np.ndarray | None,
                spacing: float = SPACING_M) -> np.ndarray:
    """A centripetal Catmull-Rom spline through ``points`` (n, 2), its end tangents given by the
    phantom points ``before`` and ``after`` (mirrored end points when None), sampled about every
    ``spacing`` metres; the original points are kept."""
    p = np.asarray(points, dtype=float)
    first = before if before is not None else 2 * p[0] - p[1]
    last = after if after is not None else 2 * p[-1] - p[-2]
    ext = np.vstack([first, p, last])
    out = [p[0]]
    for i in range(1, len(ext) - 2):
        p0, p1, p2, p3 = ext[i - 1], ext[i], ext[i + 1], ext[i + 2]
        t0 = 0.0
        t1 = t0 + max(np.hypot(*(p1 - p0)), 1e-6) ** 0.5
        t2 = t1 + max(np.hypot(*(p2 - p1)), 1e-6) ** 0.5
        t3 = t2 + max(np.hypot(*(p3 - p2)), 1e-6) ** 0.5
        count = max(1, math.ceil(np.hypot(*(p2 - p1)) / spacing))
        for t in np.linspace(t1, t2, count + 1)[1:]:
            a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
            a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
            a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
            b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
            b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
            out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    out[-1] = p[-1]
    return np.array(out)


def smooth_internal_lanes(net_file: Path, spacing: float = SPACING_M) -> dict:
    """Redraw every junction lane of ``net_file`` (in place) as described in the module doc.
    Returns counts for the map's meta."""
    net_file = Path(net_file)
    tree = ET.parse(net_file)
    root = tree.getroot()
    lanes: dict[str, ET.Element] = {}
    internal: set[str] = set()
    for edge in root.iter("edge"):
        for lane in edge.iter("lane"):
            lanes[lane.get("id")] = lane
            if edge.get("function") == "internal":
                internal.add(lane.get("id"))
    before: dict[str, str] = {}  # junction lane -> the lane it continues
    after: dict[str, str] = {}  # junction lane -> the lane that continues it
    for conn in root.iter("connection"):
        src = f"{conn.get('from')}_{conn.get('fromLane')}"
        dst = conn.get("via") or f"{conn.get('to')}_{conn.get('toLane')}"
        if conn.get("via"):
            before.setdefault(conn.get("via"), src)
        if src in internal:
            after.setdefault(src, dst)
    redrawn = points_before = points_after = 0
    for lane_id in sorted(internal):
        lane = lanes[lane_id]
        pts = _points(lane.get("shape", ""))
        if len(pts) < 3:
            continue  # a straight link: nothing to smooth
        prev = lanes.get(before.get(lane_id, ""))
        nxt = lanes.get(after.get(lane_id, ""))
        prev_pt = _away(_points(prev.get("shape")), pts[0], from_end=True) if prev is not None else None
        next_pt = _away(_points(nxt.get("shape")), pts[-1], from_end=False) if nxt is not None else None
        curve = catmull_rom(pts, prev_pt, next_pt, spacing)
        if len(curve) > MAX_POINTS:
            curve = catmull_rom(pts, prev_pt, next_pt, spacing * len(curve) / MAX_POINTS)
        lane.set("shape", _shape(curve))
        lane.set("length", f"{np.hypot(*np.diff(curve, axis=0).T).sum():.2f}")
        redrawn += 1
        points_before += len(pts)
        points_after += len(curve)
    tree.write(net_file, encoding="UTF-8", xml_declaration=True)
    return {"junction_lanes_redrawn": redrawn, "points_before": points_before, "points_after": points_after,
            "spacing_m": spacing}


def _road_lanes(root: ET.Element):
    """The ``<lane>`` elements of road edges (not junction lanes) that cars may use."""
    for edge in root.iter("edge"):
        if edge.get("function") in (None, "", "normal"):
            yield from (lane for lane in edge.iter("lane") if lane_allows_cars(lane))


def round_lane_bends(net_file: Path, spacing: float = SPACING_M) -> dict:
    """Redraw every road lane of ``net_file`` that bends (in place; see the module doc) as the
    centripetal Catmull-Rom spline through its points, sampled about every ``spacing`` metres."""
    net_file = Path(net_file)
    tree = ET.parse(net_file)
    rounded = lanes_seen = 0
    for lane in _road_lanes(tree.getroot()):
        lanes_seen += 1
        pts = _points(lane.get("shape", ""))
        if len(pts) < 3:
            continue
        d = np.diff(pts, axis=0)
        turns = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(d[:, 1], d[:, 0])))))
        if turns.max() < math.radians(MIN_BEND_DEG):
            continue  # straight, or bends too slight to matter
        curve = catmull_rom(pts, None, None, spacing)
        if len(curve) > 4 * MAX_POINTS:
            curve = catmull_rom(pts, None, None, spacing * len(curve) / (4 * MAX_POINTS))
        lane.set("shape", _shape(curve))
        rounded += 1
    tree.write(net_file, encoding="UTF-8", xml_declaration=True)
    return {"road_lanes": lanes_seen, "rounded": rounded}


def cap_bend_speeds(net_file: Path, lateral_accel: float | None = None) -> dict:
    """Road lanes (not junction lanes) whose tightest bend allows less than their limit get the
    speed sqrt(a R) (in place). Junction lanes: ``drivers.humanise_turn_speeds``."""
    accel = TURN_LATERAL_ACCEL if lateral_accel is None else lateral_accel
    net_file = Path(net_file)
    tree = ET.parse(net_file)
    slowed = sum(cap_lane_speed(lane, accel) for lane in _road_lanes(tree.getroot()))
    tree.write(net_file, encoding="UTF-8", xml_declaration=True)
    return {"slowed_road_lanes": slowed, "lateral_accel": accel}
