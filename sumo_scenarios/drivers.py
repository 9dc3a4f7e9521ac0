"""How the logged drivers drive: turn speeds from a lateral-acceleration budget, human car types.

The logged drivers are the experts every planner is scored against, and nuPlan's LQR tracker
follows them the way it follows human drivers only if they drive as humans do. Two pieces, used
by the synthetic maps (``maps.build_map``) and by imports of real maps (``sumo_inputs.copy_inputs``):

- ``humanise_turn_speeds(net_file)``: every junction-internal lane that cars use gets the speed
  ``min(speed, sqrt(TURN_LATERAL_ACCEL * R))`` with ``R`` the radius at the tightest point of
  its shape (curvature over a car length). Only speeds change; shapes, lanes and connections
  stay as they are. netconvert's ``--junctions.limit-turn-speed`` works from the turn's *average*
  radius, while SUMO's junction lanes are Bezier curves about twice as curved at their apex, so
  a turn "for 3 m/s^2" reached 4.5-8.5 m/s^2 at its apex.
- ``humanise_vtypes(path)``: car vTypes of an additional file get the human driver parameters
  of ``HUMAN_CAR`` (EIDM, accel, decel, sigma, speed factor, standstill gap), other classes keep
  theirs.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

DRIVERS_VERSION = 1  # bump when humanise_* change what they write (part of the catalogue version)
TURN_LATERAL_ACCEL = 2.5  # m/s^2 at the apex of a junction turn (drivers use 2-3 in urban turns)
CURVATURE_WINDOW_M = 4.0  # curvature is measured over about a car length
CAR_VCLASSES = ("passenger", "private", "taxi", "evehicle", "delivery")
HUMANISED_VCLASSES = CAR_VCLASSES + ("ignoring",)  # Bologna's cars that may use bus lanes
# The car drivers of the logs (synthetic maps and humanised imports). SUMO's defaults (accel 2.6,
# decel 4.5, sigma 0.5, speed factor up to 1.3) are not how people drive; see docs/scenarios.md.
HUMAN_CAR = {"carFollowModel": "EIDM", "accel": "1.6", "decel": "2.5", "sigma": "0.1",
             "minGap": "2.0", "speedFactor": "normc(0.92,0.05,0.75,1.0)"}


def apex_radius(shape: np.ndarray, window_m: float = CURVATURE_WINDOW_M) -> float:
    """Smallest radius (m) of a polyline, each heading change taken over about ``window_m``."""
    shape = np.asarray(shape, dtype=float)
    if len(shape) < 3:
        return math.inf
    seg = np.hypot(*np.diff(shape, axis=0).T)
    keep = seg > 1e-6
    if keep.sum() < 2:
        return math.inf
    d = np.diff(shape, axis=0)[keep]
    seg = seg[keep]
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    mid = 0.5 * (s[:-1] + s[1:])  # arc length at each segment's middle
    if mid[-1] - mid[0] < 1e-6:
        return math.inf
    half = 0.5 * min(window_m, mid[-1] - mid[0])
    centres = np.linspace(mid[0] + half, mid[-1] - half, max(2, int(math.ceil((mid[-1] - mid[0]) / 0.5))))
    dh = np.abs(np.interp(centres + half, mid, heading) - np.interp(centres - half, mid, heading))
    kappa = dh.max() / (2 * half) if half > 0 else 0.0
    return math.inf if kappa < 1e-9 else 1.0 / kappa


def lane_allows_cars(lane: ET.Element) -> bool:
    allow, disallow = lane.get("allow"), lane.get("disallow")
    if allow is not None:
        return any(c in allow.split() for c in CAR_VCLASSES) or allow == "all"
    if disallow is not None:
        return "passenger" not in disallow.split()
    return True


def cap_lane_speed(lane: ET.Element, lateral_accel: float = TURN_LATERAL_ACCEL) -> bool:
    """Cap a ``<lane>``'s speed at sqrt(a R_apex) (in place); True when it was slowed."""
    pts = np.array([[float(v) for v in p.split(",")[:2]] for p in lane.get("shape", "").split()])
    radius = apex_radius(pts)
    cap = math.sqrt(lateral_accel * radius) if math.isfinite(radius) else math.inf
    if cap < float(lane.get("speed")) - 1e-3:
        lane.set("speed", f"{max(cap, 1.0):.2f}")
        return True
    return False


def humanise_turn_speeds(net_file: Path, lateral_accel: float = TURN_LATERAL_ACCEL) -> dict:
    """Cap the speed of every internal (junction) lane that cars use at sqrt(a R_apex); rewrites
    ``net_file`` in place. Returns counts for the meta (lanes seen, lanes slowed)."""
    net_file = Path(net_file)
    tree = ET.parse(net_file)
    seen = slowed = 0
    for edge in tree.getroot().iter("edge"):
        if edge.get("function") != "internal":
            continue
        for lane in edge.iter("lane"):
            if not lane_allows_cars(lane):
                continue
            seen += 1
            slowed += cap_lane_speed(lane, lateral_accel)
    tree.write(net_file, encoding="UTF-8", xml_declaration=True)
    return {"internal_car_lanes": seen, "slowed": slowed, "lateral_accel": lateral_accel}


def humanise_vtypes(path: Path) -> int:
    """Give every car vType of a route/additional file the human parameters (in place).
    Returns how many vTypes changed."""
    path = Path(path)
    try:
        tree = ET.parse(path)
    except ET.ParseError:
        return 0
    changed = 0
    for vtype in tree.getroot().iter("vType"):
        if vtype.get("vClass", "passenger") not in HUMANISED_VCLASSES:
            continue
        for key, value in HUMAN_CAR.items():
            vtype.set(key, value)
        changed += 1
    if changed:
        tree.write(path, encoding="UTF-8", xml_declaration=True)
    return changed
