"""Synthetic SUMO maps: versioned specs, built with SUMO's own tools into the cache.

Six families (``FAMILIES``), several variants each (``MAP_SPECS``). A spec is plain data; its
builder turns it into node/edge(/connection) XML and runs ``netconvert`` (the grid uses
``netgenerate --grid``), then writes the additional file (bus stops, parking areas) from the
built network, so lane ids are the real ones. Output: ``<cache>/maps/<map_id>/``:

- ``net.net.xml``: the network; ``stops.add.xml``: bus stops / parking areas (bus_stop family);
- ``meta.json``: the spec, its hash, SUMO's version and a sha256 per file.

A map is rebuilt only when its folder is missing, its spec hash changed or a checksum fails.
Everything goes to a temporary folder first and is renamed into place (no partial map).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from mbappe.errors import MbappeError
from sumo_scenarios.drivers import TURN_LATERAL_ACCEL, humanise_turn_speeds

SPEC_VERSION = 3  # bump when a builder changes what it writes for the same spec
# 3: per-family corner radii and lane widths (GEOMETRY), arterial turn bays in a median,
#    turn speeds for 2.5 m/s^2 of lateral acceleration
FAMILIES = ("grid_tls", "junctions", "arterial", "curvy", "highway", "bus_stop")


@dataclass(frozen=True)
class Demand:
    """Seeded random demand of a map (rates per hour; see record.generate_demand)."""

    cars_per_hour: float = 600.0
    truck_share: float = 0.08  # of motor vehicles: trucks 8-12 m
    bus_share: float = 0.04  # of motor vehicles: buses 12-15 m (through traffic)
    bicycles_per_hour: float = 0.0
    pedestrians_per_hour: float = 0.0
    buses_with_stops_per_hour: float = 0.0  # buses that stop at the map's bus stops
    pickups_per_hour: float = 0.0  # cars that stop 20-60 s in a parking area and leave
    parked_vehicles: int = 0  # parked for the whole log (STATIC)
    cones: int = 0  # placed obstacles in the works area (STATIC)


@dataclass(frozen=True)
class MapSpec:
    map_id: str
    family: str
    params: dict = field(default_factory=dict)
    demand: Demand = field(default_factory=Demand)

    def spec_hash(self) -> str:
        known = self.map_id in MAP_SPECS or self.map_id in VARIANT_SPECS
        geometry = asdict(map_geometry(self.map_id)) if known else None
        payload = json.dumps({"version": SPEC_VERSION, **asdict(self), "geometry": geometry,
                              "turn_lateral_accel": TURN_LATERAL_ACCEL}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _spec(map_id, family, demand, **params) -> MapSpec:
    return MapSpec(map_id, family, params, demand)


# Variants: "_a" of each family is small (the smoke split uses it).
MAP_SPECS: dict[str, MapSpec] = {s.map_id: s for s in [
    _spec("grid_tls_a", "grid_tls", Demand(700, bicycles_per_hour=60, pedestrians_per_hour=500),
          nx=3, ny=3, length=110.0, lanes=1, speed=13.89, attach=70.0),
    _spec("grid_tls_b", "grid_tls", Demand(1100, bicycles_per_hour=80, pedestrians_per_hour=600),
          nx=4, ny=3, length=140.0, lanes=2, speed=13.89, attach=90.0),
    _spec("grid_tls_c", "grid_tls", Demand(900, bicycles_per_hour=100, pedestrians_per_hour=800),
          nx=3, ny=3, length=100.0, lanes=2, speed=11.11, attach=80.0, turn_lanes=1),
    _spec("junctions_a", "junctions", Demand(650, bicycles_per_hour=60, pedestrians_per_hour=400),
          junction_type="priority", lanes=1, speed=13.89, side_speed=11.11, sidewalks=True),
    _spec("junctions_b", "junctions", Demand(550, bicycles_per_hour=60, pedestrians_per_hour=300),
          junction_type="right_before_left", lanes=1, speed=11.11, side_speed=11.11, sidewalks=True),
    _spec("junctions_c", "junctions", Demand(500, bicycles_per_hour=30),
          junction_type="allway_stop", lanes=1, speed=13.89, side_speed=11.11, sidewalks=False),
    _spec("arterial_a", "arterial", Demand(1500, truck_share=0.1, bicycles_per_hour=20),
          junctions=2, spacing=250.0, lanes=2, speed=16.67, side_lanes=1, side_speed=11.11),
    _spec("arterial_b", "arterial", Demand(3000, truck_share=0.12, pedestrians_per_hour=300),
          junctions=3, spacing=220.0, lanes=3, speed=16.67, side_lanes=1, side_speed=11.11,
          sidewalks=True),
    _spec("curvy_a", "curvy", Demand(500, truck_share=0.1),
          radii=[150.0, 60.0, 30.0, 90.0], sweep_deg=75.0, lanes=1, speed=19.44, lateral_accel=3.0),
    _spec("curvy_b", "curvy", Demand(700, truck_share=0.1, bicycles_per_hour=20),
          radii=[120.0, 45.0, 80.0, 35.0, 150.0], sweep_deg=85.0, lanes=2, speed=22.22,
          lateral_accel=3.5),
    _spec("highway_a", "highway", Demand(2000, truck_share=0.15, bus_share=0.03),
          lanes=2, speed=27.78, ramp_speed=16.67, accel_lane_length=250.0),
    _spec("highway_b", "highway", Demand(3000, truck_share=0.15, bus_share=0.03),
          lanes=3, speed=33.33, ramp_speed=19.44, accel_lane_length=200.0),
    _spec("bus_stop_a", "bus_stop", Demand(500, bicycles_per_hour=40, pedestrians_per_hour=300,
                                           buses_with_stops_per_hour=60, pickups_per_hour=60,
                                           parked_vehicles=4, cones=3),
          lanes=1, speed=13.89, length=280.0),
    _spec("bus_stop_b", "bus_stop", Demand(900, bicycles_per_hour=40, pedestrians_per_hour=300,
                                           buses_with_stops_per_hour=50, pickups_per_hour=90,
                                           parked_vehicles=6, cones=4),
          lanes=2, speed=13.89, length=320.0),
]}


# Maps for perturbed scenes only (sumo_scenarios/perturb.py), never in val14 or test14.
VARIANT_SPECS: dict[str, MapSpec] = {s.map_id: s for s in [
    MapSpec(f"{base}_midblock", MAP_SPECS[base].family,
            {**MAP_SPECS[base].params, "midblock": [100.0, 310.0, 520.0]}, MAP_SPECS[base].demand)
    for base in ("junctions_a", "junctions_b")
]}


def spec_of(map_id: str) -> MapSpec:
    """The spec of a synthetic map, benchmark or perturbation variant (KeyError if neither)."""
    return MAP_SPECS[map_id] if map_id in MAP_SPECS else VARIANT_SPECS[map_id]


# Road geometry per family: kerb radius at the junction corners (m; netconvert's
# --default.junctions.radius is the corner of the junction shape, which includes the sidewalks,
# so the 2 m sidewalk is added where there is one; SUMO's default is 4 m) and lane width (m,
# SUMO's default 3.2).
# Values from urban road design guidance (docs/scenarios.md, "Road geometry"): kerb-return radii
# of 8-12 m where buses and trucks turn on main and suburban streets, tighter (5-6 m) in old town
# centres; lane widths 3.0-3.5 m in towns, 3.5-3.75 m on rural roads and motorways.


@dataclass(frozen=True)
class Geometry:
    corner_radius: float  # kerb radius (m)
    lane_width: float
    label: str


GEOMETRY: dict[str, Geometry] = {
    "grid_tls": Geometry(9.0, 3.25, "urban grid: signalised four-way junctions"),
    "grid_tls_c": Geometry(6.0, 3.0, "old town: narrow lanes, tight corners, 40 km/h"),
    "junctions": Geometry(10.0, 3.25, "suburban priority / right-before-left / all-way stop"),
    "arterial": Geometry(12.0, 3.25, "arterial: buses and trucks turn"),
    "curvy": Geometry(10.0, 3.5, "rural road"),
    "highway": Geometry(12.0, 3.75, "motorway"),
    "bus_stop": Geometry(10.0, 3.25, "urban street with a bus route"),
}


SIDEWALK_WIDTH = 2.0


def _has_sidewalks(spec: MapSpec) -> bool:
    return spec.family in ("grid_tls", "bus_stop") or bool(spec.params.get("sidewalks"))


def map_geometry(map_id: str) -> Geometry:
    """Corner radius and lane width of a synthetic map (variant entry first, then its family)."""
    spec = spec_of(map_id)
    return GEOMETRY.get(map_id) or GEOMETRY[spec.family]


def map_family(map_id: str) -> str:
    spec = MAP_SPECS.get(map_id) or VARIANT_SPECS.get(map_id)
    return spec.family if spec else "real"


# ------------------------------------------------------------------------------------------
# Plain XML writers


def _attrs(**kv) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kv.items() if v is not None)


class _Plain:
    """Collects nodes, edges and connections, writes SUMO plain XML."""

    def __init__(self):
        self.nodes: list[str] = []
        self.edges: list[str] = []
        self.connections: list[str] = []
        self.crossings: list[str] = []

    def node(self, node_id, x, y, node_type="priority"):
        attrs = _attrs(id=node_id, x=f"{x:.2f}", y=f"{y:.2f}", type=node_type)
        self.nodes.append(f"  <node {attrs}/>")

    def edge(self, a, b, lanes, speed, priority=1, shape=None, sidewalk=False, edge_id=None,
             disallow=None):
        shape_txt = " ".join(f"{x:.2f},{y:.2f}" for x, y in shape) if shape else None
        attrs = _attrs(id=edge_id or f"{a}_{b}", **{"from": a}, to=b, numLanes=lanes,
                       speed=f"{speed:.2f}", priority=priority, shape=shape_txt,
                       sidewalkWidth="2.0" if sidewalk else None, disallow=disallow)
        self.edges.append(f"  <edge {attrs}/>")

    def both(self, a, b, lanes, speed, priority=1, shape=None, sidewalk=False):
        self.edge(a, b, lanes, speed, priority, shape, sidewalk)
        self.edge(b, a, lanes, speed, priority, shape[::-1] if shape else None, sidewalk)

    def connection(self, from_edge, to_edge, from_lane, to_lane):
        attrs = _attrs(**{"from": from_edge}, to=to_edge, fromLane=from_lane, toLane=to_lane)
        self.connections.append(f"  <connection {attrs}/>")

    def crossing(self, node, edges):
        """A pedestrian crossing over ``edges`` at ``node`` where vehicles keep priority."""
        self.crossings.append(f"  <crossing {_attrs(node=node, edges=' '.join(edges), priority='false')}/>")

    def write(self, folder: Path) -> list[str]:
        (folder / "plain.nod.xml").write_text("<nodes>\n" + "\n".join(self.nodes) + "\n</nodes>\n")
        (folder / "plain.edg.xml").write_text("<edges>\n" + "\n".join(self.edges) + "\n</edges>\n")
        args = ["--node-files", "plain.nod.xml", "--edge-files", "plain.edg.xml"]
        if self.connections or self.crossings:
            (folder / "plain.con.xml").write_text(
                "<connections>\n" + "\n".join(self.connections + self.crossings) + "\n</connections>\n")
            args += ["--connection-files", "plain.con.xml"]
        return args


# ------------------------------------------------------------------------------------------
# Families: each returns the tool ("netconvert"/"netgenerate") and its arguments


def _grid_tls(p: dict, folder: Path):
    args = ["--grid", "--grid.x-number", str(p["nx"]), "--grid.y-number", str(p["ny"]),
            "--grid.length", str(p["length"]), "--grid.attach-length", str(p["attach"]),
            "--default.lanenumber", str(p["lanes"]), "--default.speed", str(p["speed"]),
            "--default-junction-type", "traffic_light", "--tls.default-type", "static",
            "--sidewalks.guess", "--crossings.guess", "--no-turnarounds"]
    if p.get("turn_lanes"):
        args += ["--turn-lanes", str(p["turn_lanes"]), "--turn-lanes.length", "30"]
    return "netgenerate", args


def _junctions(p: dict, folder: Path):
    """A main road through a T junction (J1) and a four-way junction (J2)."""
    g = _Plain()
    jt = p["junction_type"]
    for nid, x, y, t in [("W", 0, 0, "priority"), ("J1", 200, 0, jt), ("J2", 420, 0, jt),
                         ("E", 620, 0, "priority"), ("S1", 200, -160, "priority"),
                         ("N2", 420, 160, "priority"), ("S2", 420, -160, "priority")]:
        g.node(nid, x, y, t)
    sw = bool(p.get("sidewalks"))
    # Mid-block crossings (perturbation maps, sumo_scenarios/perturb.py): a node on the main
    # road at each x, a crossing there where vehicles keep priority.
    along = {"W": 0.0, "J1": 200.0, "J2": 420.0, "E": 620.0}
    for k, x in enumerate(p.get("midblock", [])):
        g.node(f"X{k}", x, 0, "priority")
        along[f"X{k}"] = float(x)
    main = sorted(along, key=along.get)
    for a, b in zip(main, main[1:], strict=False):
        g.both(a, b, p["lanes"], p["speed"], priority=3, sidewalk=sw)
        if a.startswith("X"):
            g.crossing(a, [f"{a}_{b}", f"{b}_{a}"])
    for a, b in [("S1", "J1"), ("N2", "J2"), ("S2", "J2")]:
        g.both(a, b, 1, p["side_speed"], priority=1, sidewalk=sw)
    args = g.write(folder) + ["--no-turnarounds"]
    if sw:
        args += ["--crossings.guess"]
    return "netconvert", args


def _arterial(p: dict, folder: Path):
    """A multi-lane signalised arterial with side streets. Each main approach gains a left-turn
    lane over its last ``turn_length`` metres (an extra node where the lane opens). The two
    directions are one lane width apart (a painted median) and each turn bay opens into that
    median, so the through lanes run straight past the node where the bay opens (SUMO spreads
    lanes to the right of an edge's line: with both directions on one line the extra lane pushed
    every through lane one lane width sideways there, an S-bend at arterial speed)."""
    g = _Plain()
    n, d, turn = p["junctions"], p["spacing"], p.get("turn_length", 50.0)
    half = 0.5 * p["lane_width"]

    def line(xa, xb, left: bool):
        """Edge line from xa to xb, half a lane width left (the bay) or right of the road axis."""
        side = 1.0 if xb > xa else -1.0  # +y is left when driving towards +x
        y = half * side * (1.0 if left else -1.0)
        return [(xa, y), (xb, y)]

    xs = [0.0] + [d * (i + 1) for i in range(n)] + [d * (n + 1)]
    main = ["W"] + [f"A{i}" for i in range(n)] + ["E"]
    g.node("W", 0, 0)
    for i in range(n):
        g.node(f"A{i}", xs[i + 1], 0, "traffic_light")
        g.node(f"N{i}", xs[i + 1], 160, "priority")
        g.node(f"S{i}", xs[i + 1], -160, "priority")
    g.node("E", xs[-1], 0)
    sw = bool(p.get("sidewalks"))
    lanes = p["lanes"]
    for k in range(len(main) - 1):
        for a, b, xa, xb in [(main[k], main[k + 1], xs[k], xs[k + 1]),
                             (main[k + 1], main[k], xs[k + 1], xs[k])]:
            if b.startswith("A"):  # approach to a signalised junction: add the turn lane
                xt = xb - math.copysign(turn, xb - xa)
                tid = f"T{a}{b}"
                g.node(tid, xt, 0)
                g.edge(a, tid, lanes, p["speed"], priority=3, sidewalk=sw, edge_id=f"{a}_{b}",
                       shape=line(xa, xt, left=False))
                g.edge(tid, b, lanes + 1, p["speed"], priority=3, sidewalk=sw, edge_id=f"{a}_{b}_turn",
                       shape=line(xt, xb, left=True))
                lane0 = 1 if sw else 0  # lane 0 is the sidewalk where there is one
                for k in range(lanes):  # through lanes go straight on; the bay is reached by a lane change
                    g.connection(f"{a}_{b}", f"{a}_{b}_turn", lane0 + k, lane0 + k)
            else:
                g.edge(a, b, lanes, p["speed"], priority=3, sidewalk=sw, shape=line(xa, xb, left=False))
    for i in range(n):
        g.both(f"N{i}", f"A{i}", p["side_lanes"], p["side_speed"], sidewalk=sw)
        g.both(f"S{i}", f"A{i}", p["side_lanes"], p["side_speed"], sidewalk=sw)
    args = g.write(folder) + ["--no-turnarounds", "--tls.default-type", "static"]
    if sw:
        args += ["--crossings.guess"]
    return "netconvert", args


def _arc_points(x, y, heading, radius, sweep, left: bool, step_m=5.0):
    """Points of a circular arc starting at (x, y) with heading; returns points and end pose."""
    n = max(2, int(math.ceil(radius * sweep / step_m)))
    sign = 1.0 if left else -1.0
    cx = x - sign * radius * math.sin(heading)
    cy = y + sign * radius * math.cos(heading)
    pts = []
    for k in range(1, n + 1):
        h = heading + sign * sweep * k / n
        pts.append((cx + sign * radius * math.sin(h), cy - sign * radius * math.cos(h)))
    return pts, pts[-1][0], pts[-1][1], heading + sign * sweep


def _curvy(p: dict, folder: Path):
    """Straight lead-in, then arcs of the given radii, alternating left/right, joined by 60 m
    straights. Each arc is its own edge with its speed limit set so v^2/R = lateral_accel."""
    g = _Plain()
    x, y, h = 0.0, 0.0, 0.0
    nodes = [("C0", x, y)]
    segments = []  # (shape points, speed)
    x, y = 150.0, 0.0
    nodes.append(("C1", x, y))
    segments.append(([(0.0, 0.0), (x, y)], p["speed"]))
    sweep = math.radians(p["sweep_deg"])
    for i, r in enumerate(p["radii"]):
        pts, x2, y2, h = _arc_points(x, y, h, r, sweep, left=(i % 2 == 0))
        speed = min(p["speed"], math.sqrt(p["lateral_accel"] * r))
        segments.append(([(x, y)] + pts, speed))
        x, y = x2, y2
        nodes.append((f"C{len(nodes)}", x, y))
        x2, y2 = x + 60.0 * math.cos(h), y + 60.0 * math.sin(h)
        segments.append(([(x, y), (x2, y2)], p["speed"]))
        x, y = x2, y2
        nodes.append((f"C{len(nodes)}", x, y))
    for nid, nx, ny in nodes:
        g.node(nid, nx, ny)
    for k, (shape, speed) in enumerate(segments):
        g.both(nodes[k][0], nodes[k + 1][0], p["lanes"], speed, shape=shape)
    return "netconvert", g.write(folder) + ["--no-turnarounds", "--geometry.remove", "false"]


def _highway(p: dict, folder: Path):
    """One carriageway: on-ramp R0->M1 feeding an acceleration lane M1->M2 that ends (the merge:
    its vehicles must change left), then an off-ramp at M3."""
    g = _Plain()
    lanes, acc = p["lanes"], p["accel_lane_length"]
    m1 = 700.0
    m2 = m1 + acc
    m3 = m2 + 500.0
    for nid, x, y in [("W", 0, 0), ("M1", m1, 0), ("M2", m2, 0), ("M3", m3, 0), ("E", m3 + 500, 0),
                      ("R0", m1 - 300, -60), ("X", m3 + 280, -70)]:
        g.node(nid, x, y)
    no_vru = "pedestrian bicycle"
    g.edge("W", "M1", lanes, p["speed"], priority=3, disallow=no_vru)
    g.edge("M1", "M2", lanes + 1, p["speed"], priority=3, disallow=no_vru)
    g.edge("M2", "M3", lanes, p["speed"], priority=3, disallow=no_vru)
    g.edge("M3", "E", lanes, p["speed"], priority=3, disallow=no_vru)
    # Ramps are smooth (half a cosine wave, tangent to the main road where they meet it; largest
    # curvature 1/300 m): a polyline with corners turns a vehicle's heading in jumps.
    def ramp(x0, y0, x1, y1, n=24):
        t = np.linspace(0.0, 1.0, n + 1)
        return [(x0 + (x1 - x0) * tk, y0 + (y1 - y0) * (1 - np.cos(np.pi * tk)) / 2) for tk in t]

    # The on-ramp ends beside the main lanes, in line with the acceleration lane; the off-ramp
    # starts in line with the right lane it forks from.
    w = p["lane_width"]
    g.edge("R0", "M1", 1, p["ramp_speed"], priority=1, disallow=no_vru,
           shape=ramp(m1 - 300, -60, m1, -lanes * w))
    g.edge("M3", "X", 1, p["ramp_speed"], priority=1, disallow=no_vru,
           shape=ramp(m3, -(lanes - 1) * w, m3 + 280, -70))
    g.connection("R0_M1", "M1_M2", 0, 0)
    for lane in range(lanes):
        g.connection("W_M1", "M1_M2", lane, lane + 1)
        g.connection("M1_M2", "M2_M3", lane + 1, lane)
        g.connection("M2_M3", "M3_E", lane, lane)
    g.connection("M2_M3", "M3_X", 0, 0)
    return "netconvert", g.write(folder) + ["--no-turnarounds"]


def _bus_stop(p: dict, folder: Path):
    """A street W-M-E with a side street at M; bus stops and parking areas go in stops.add.xml."""
    g = _Plain()
    length = p["length"]
    for nid, x, y in [("W", 0, 0), ("M", length, 0), ("E", 2 * length, 0), ("S", length, -150)]:
        g.node(nid, x, y)
    g.both("W", "M", p["lanes"], p["speed"], priority=3, sidewalk=True)
    g.both("M", "E", p["lanes"], p["speed"], priority=3, sidewalk=True)
    g.both("S", "M", 1, 11.11, priority=1, sidewalk=True)
    return "netconvert", g.write(folder) + ["--no-turnarounds", "--crossings.guess"]


BUILDERS = {"grid_tls": _grid_tls, "junctions": _junctions, "arterial": _arterial, "curvy": _curvy,
            "highway": _highway, "bus_stop": _bus_stop}


def _road_lane(net, edge_id: str) -> str:
    """The rightmost lane of an edge that buses may use (index 0 is the sidewalk when present)."""
    for lane in net.getEdge(edge_id).getLanes():
        if lane.allows("bus"):
            return lane.getID()
    raise MbappeError(f"edge {edge_id} has no lane for buses")


def stops_additional(spec: MapSpec, net) -> str:
    """Bus stops and parking areas of a bus_stop map, on the real lane ids of the built net."""
    if spec.family != "bus_stop":
        return ""
    length = spec.params["length"]
    lines = ["<additional>"]
    for k, edge in enumerate(["W_M", "E_M"]):
        lines.append(f'  <busStop id="bus_stop_{k}" lane="{_road_lane(net, edge)}" '
                     f'startPos="{length * 0.45:.1f}" endPos="{length * 0.45 + 20:.1f}"/>')
    for k, edge in enumerate(["M_E", "M_W"]):
        lines.append(f'  <parkingArea id="parking_{k}" lane="{_road_lane(net, edge)}" '
                     f'startPos="{length * 0.25:.1f}" endPos="{length * 0.25 + 60:.1f}" '
                     f'roadsideCapacity="9" angle="0"/>')
    # A works area for the cones: small stationary boxes beside the lane.
    lines.append(f'  <parkingArea id="works_0" lane="{_road_lane(net, "W_M")}" '
                 f'startPos="{length * 0.15:.1f}" endPos="{length * 0.15 + 8:.1f}" roadsideCapacity="8" '
                 f'angle="0" width="1.0"/>')
    lines.append("</additional>")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------
# Building and validating


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sumo_version() -> str:
    import sumolib

    return str(getattr(sumolib, "__version__", "")) or "unknown"


def map_dir(cache_dir: Path, map_id: str) -> Path:
    return Path(cache_dir) / "maps" / map_id


def read_meta(folder: Path) -> dict | None:
    try:
        return json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return None


def checksums_ok(folder: Path, meta: dict | None) -> bool:
    if not meta or "checksums" not in meta:
        return False
    for name, digest in meta["checksums"].items():
        path = folder / name
        if not path.is_file() or sha256_file(path) != digest:
            return False
    return True


def is_map_valid(cache_dir: Path, spec: MapSpec) -> bool:
    folder = map_dir(cache_dir, spec.map_id)
    meta = read_meta(folder)
    return bool(meta) and meta.get("spec_hash") == spec.spec_hash() and checksums_ok(folder, meta)


def replace_dir(tmp: Path, final: Path) -> None:
    """Move a finished temp folder into place. An existing one is moved aside first; when
    another process wins the race the folders are equivalent (same inputs), so ours is dropped."""
    tmp.chmod(0o755)  # mkdtemp makes 0700 folders
    try:
        tmp.rename(final)
        return
    except OSError:
        pass
    old = final.with_name(".old-" + final.name + "-" + tmp.name[-8:])
    try:
        final.rename(old)
        tmp.rename(final)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)


def _run_tool(tool: str, args: list[str], cwd: Path) -> None:
    exe = shutil.which(tool)
    if exe is None:
        raise MbappeError(f"{tool} not found on PATH (install eclipse-sumo)")
    proc = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        msg = (proc.stderr or proc.stdout).strip().splitlines()
        raise MbappeError(f"{tool} failed in {cwd}: {msg[-1] if msg else 'exit ' + str(proc.returncode)}")


def build_map(spec: MapSpec, cache_dir: Path, force: bool = False) -> Path:
    """Build one map into ``<cache>/maps/<map_id>`` unless it is already built and valid."""
    final = map_dir(cache_dir, spec.map_id)
    if not force and is_map_valid(cache_dir, spec):
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{spec.map_id}-", dir=final.parent))
    try:
        geometry = map_geometry(spec.map_id)
        tool, args = BUILDERS[spec.family]({**spec.params, "lane_width": geometry.lane_width}, tmp)
        args = args + ["-o", "net.net.xml", "--no-warnings", "--junctions.corner-detail", "8",
                       "--default.junctions.radius",
                       f"{geometry.corner_radius + (SIDEWALK_WIDTH if _has_sidewalks(spec) else 0.0):g}",
                       "--default.lanewidth", f"{geometry.lane_width:g}",
                       # smooth junction lanes: coarse ones make headings turn in steps
                       # (the expert then fails the yaw-rate/yaw-acceleration comfort bounds)
                       "--junctions.internal-link-detail", "20",
                       # turn speeds for 2.5 m/s^2 of lateral acceleration (SUMO: 5.5), what
                       # drivers use in urban turns (docs/scenarios.md)
                       "--junctions.limit-turn-speed", f"{TURN_LATERAL_ACCEL:g}"]
        _run_tool(tool, args, tmp)
        turn_speeds = humanise_turn_speeds(tmp / "net.net.xml")
        files = ["net.net.xml"]
        if spec.family == "bus_stop":
            import sumolib

            net = sumolib.net.readNet(str(tmp / "net.net.xml"))
            (tmp / "stops.add.xml").write_text(stops_additional(spec, net))
            files.append("stops.add.xml")
        meta = {"map_id": spec.map_id, "family": spec.family, "spec": asdict(spec),
                "geometry": asdict(geometry), "turn_speeds": turn_speeds,
                "spec_hash": spec.spec_hash(), "sumo_version": sumo_version(),
                "net_file": "net.net.xml", "additional_files": files[1:], "route_files": [],
                "checksums": {f: sha256_file(tmp / f) for f in files}}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
