"""Small hand-made SUMO networks for tests, built with ``netconvert`` from plain XML.

Each function writes ``<name>.nod.xml`` / ``<name>.edg.xml`` (and ``.con.xml`` where needed) into
``directory`` and returns the path (str) of ``<name>.net.xml``. Coordinates are kept exactly as
written (``--offset.disable-normalization``), so tests can use the numbers given in each
docstring. The generated file is byte-identical for the same arguments (the netconvert header
comment, which holds the date and absolute paths, is removed).

Defaults: lane width 3.2 m, speed 13.89 m/s (50 km/h), sidewalks 2.0 m, no turnarounds.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

LANE_WIDTH = 3.2
SIDEWALK_WIDTH = 2.0
DEFAULT_SPEED = 13.89


def netconvert_binary() -> str:
    """The venv's netconvert (beside the interpreter), else the one on PATH."""
    beside_python = Path(sys.executable).parent / "netconvert"
    if beside_python.exists():
        return str(beside_python)
    found = shutil.which("netconvert")
    if found is None:
        raise RuntimeError("netconvert not found: install eclipse-sumo in the venv")
    return found


def _write(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")


def _nodes_xml(nodes: list[tuple[str, float, float, str]]) -> str:
    rows = "\n".join(f'    <node id="{nid}" x="{x:.2f}" y="{y:.2f}" type="{kind}"/>'
                     for nid, x, y, kind in nodes)
    return f"<nodes>\n{rows}\n</nodes>\n"


def _edges_xml(edges: list[dict]) -> str:
    rows = []
    for edge in edges:
        attrs = " ".join(f'{key}="{value}"' for key, value in edge.items())
        rows.append(f"    <edge {attrs}/>")
    return "<edges>\n" + "\n".join(rows) + "\n</edges>\n"


def _edge(edge_id: str, from_node: str, to_node: str, lanes: int, speed: float, *, priority: int = 1,
          sidewalks: bool = False, shape: str | None = None) -> dict:
    edge = {"id": edge_id, "from": from_node, "to": to_node, "numLanes": lanes, "speed": f"{speed:.2f}",
            "priority": priority, "width": f"{LANE_WIDTH:.2f}"}
    if sidewalks:
        edge["sidewalkWidth"] = f"{SIDEWALK_WIDTH:.2f}"
    if shape is not None:
        edge["shape"] = shape
    return edge


def _netconvert(directory, name: str, nodes: str, edges: str, connections: str | None = None,
                extra_options: tuple[str, ...] = ()) -> str:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    node_file, edge_file = directory / f"{name}.nod.xml", directory / f"{name}.edg.xml"
    net_file = directory / f"{name}.net.xml"
    _write(node_file, nodes)
    _write(edge_file, edges)
    command = [netconvert_binary(), "--node-files", str(node_file), "--edge-files", str(edge_file),
               "--output-file", str(net_file), "--offset.disable-normalization", "--no-turnarounds",
               "--no-warnings", "--xml-validation", "never", *extra_options]
    if connections is not None:
        connection_file = directory / f"{name}.con.xml"
        _write(connection_file, connections)
        command += ["--connection-files", str(connection_file)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"netconvert failed for {name}: {result.stderr.strip()}")
    text = net_file.read_text(encoding="utf-8")
    # The header comment holds the date and absolute paths: drop it so the file is reproducible.
    text = re.sub(r"<!--.*?-->\s*", "", text, count=1, flags=re.S)
    _write(net_file, text)
    return str(net_file)


def straight_road(directory, length: float = 300.0, lanes: int = 1, speed: float = DEFAULT_SPEED,
                  name: str = "straight") -> str:
    """One edge ``E0`` from node ``A`` (0, 0) to ``B`` (length, 0), heading east, ``lanes`` lanes.

    Lanes lie right of the node line (y < 0) as SUMO draws them, lane 0 the rightmost: lane
    ``E0_i`` centreline at y = -(lanes - i - 0.5) * 3.2. No junction internal lanes (dead ends)."""
    nodes = _nodes_xml([("A", 0.0, 0.0, "priority"), ("B", float(length), 0.0, "priority")])
    edges = _edges_xml([_edge("E0", "A", "B", lanes, speed)])
    return _netconvert(directory, name, nodes, edges)


def two_lane_road(directory, length: float = 300.0, speed: float = DEFAULT_SPEED,
                  name: str = "two_lane") -> str:
    """``straight_road`` with 2 lanes in the same direction: ``E0_0`` (rightmost) at y = -4.8,
    ``E0_1`` at y = -1.6."""
    return straight_road(directory, length=length, lanes=2, speed=speed, name=name)


def two_way_road(directory, length: float = 300.0, speed: float = DEFAULT_SPEED,
                 name: str = "two_way") -> str:
    """One lane each way between ``A`` (0, 0) and ``B`` (length, 0): ``E0`` east (``E0_0`` at
    y = -1.6) and ``-E0`` west (``-E0_0`` at y = 1.6), a road whose overtakes use the oncoming lane."""
    nodes = _nodes_xml([("A", 0.0, 0.0, "priority"), ("B", float(length), 0.0, "priority")])
    edges = _edges_xml([_edge("E0", "A", "B", 1, speed), _edge("-E0", "B", "A", 1, speed)])
    return _netconvert(directory, name, nodes, edges)


def four_way_junction(directory, traffic_light: bool = True, sidewalks: bool = True, crossings: bool = True,
                      lanes: int = 1, arm_length: float = 100.0, speed: float = DEFAULT_SPEED,
                      minor_speed: float | None = None, internal_links: bool = True,
                      name: str | None = None) -> str:
    """A cross at node ``C`` (0, 0) with arms to ``N`` (0, L), ``E`` (L, 0), ``S`` (0, -L), ``W`` (-L, 0).

    Edges: ``<arm>_in`` (arm node -> C) and ``<arm>_out`` (C -> arm node) for arm in
    north/east/south/west, each with ``lanes`` car lanes (plus a sidewalk at index 0 when
    ``sidewalks``). Every incoming edge connects straight, left and right (no U-turns).
    East/west edges have ``speed``, north/south ones ``minor_speed`` (default: ``speed``).
    ``traffic_light``: C is a static SUMO traffic light with id ``C``; otherwise a priority
    junction with the east-west road as the main road. ``crossings``: guessed pedestrian
    crossings on all four arms (needs sidewalks). ``internal_links=False``: no junction internal
    lanes (netconvert ``--no-internal-links``), connections then have no ``via``."""
    length = float(arm_length)
    arms = {"north": ("N", 0.0, length), "east": ("E", length, 0.0), "south": ("S", 0.0, -length),
            "west": ("W", -length, 0.0)}
    node_rows = [("C", 0.0, 0.0, "traffic_light" if traffic_light else "priority")]
    node_rows += [(node, x, y, "priority") for node, x, y in arms.values()]
    edge_rows = []
    for arm, (node, _, _) in arms.items():
        major = arm in ("east", "west")
        priority = 2 if major else 1
        arm_speed = speed if major or minor_speed is None else minor_speed
        edge_rows.append(_edge(f"{arm}_in", node, "C", lanes, arm_speed, priority=priority,
                               sidewalks=sidewalks))
        edge_rows.append(_edge(f"{arm}_out", "C", node, lanes, arm_speed, priority=priority,
                               sidewalks=sidewalks))
    options: list[str] = []
    if traffic_light:
        options += ["--tls.default-type", "static"]
    if crossings:
        if not sidewalks:
            raise ValueError("crossings need sidewalks")
        options += ["--crossings.guess"]
    if not internal_links:
        options += ["--no-internal-links"]
    if name is None:
        name = "".join(["junction", "_tls" if traffic_light else "_prio", "_sw" if sidewalks else "",
                        "_cr" if crossings else "", f"_{lanes}l",
                        "" if minor_speed is None else f"_{minor_speed:g}",
                        "" if internal_links else "_noint"])
    return _netconvert(directory, name, _nodes_xml(node_rows), _edges_xml(edge_rows),
                       extra_options=tuple(options))


def t_junction(directory, arm_length: float = 100.0, speed: float = DEFAULT_SPEED,
               name: str = "t_junction") -> str:
    """An unsignalised priority T at node ``C`` (0, 0): a main road ``W`` (-L, 0) <-> ``E`` (L, 0)
    (edges ``west_in``, ``west_out``, ``east_in``, ``east_out``, priority 2) and a minor stem from
    ``S`` (0, -L) (``south_in``, ``south_out``, priority 1). One car lane each, no sidewalks."""
    length = float(arm_length)
    nodes = _nodes_xml([("C", 0.0, 0.0, "priority"), ("W", -length, 0.0, "priority"),
                        ("E", length, 0.0, "priority"), ("S", 0.0, -length, "priority")])
    edges = _edges_xml([
        _edge("west_in", "W", "C", 1, speed, priority=2), _edge("west_out", "C", "W", 1, speed, priority=2),
        _edge("east_in", "E", "C", 1, speed, priority=2), _edge("east_out", "C", "E", 1, speed, priority=2),
        _edge("south_in", "S", "C", 1, speed, priority=1), _edge("south_out", "C", "S", 1, speed, priority=1),
    ])
    return _netconvert(directory, name, nodes, edges)


def curve(directory, radius: float = 50.0, lead_length: float = 50.0, speed: float = DEFAULT_SPEED,
          name: str = "curve") -> str:
    """A left-hand quarter circle between two straights, one lane each:
    ``approach`` (-lead, 0) -> (0, 0) heading east; ``arc`` centred on (0, radius) from (0, 0)
    to (radius, radius), ending heading north; ``exit`` (radius, radius) -> (radius, radius + lead).
    The arc's shape is written every 3 degrees; its lane centreline lies 1.6 m outside the node
    line, i.e. at radius + 1.6 from the centre."""
    r = float(radius)
    angles = [math.radians(-90.0 + 3.0 * k) for k in range(31)]
    shape = " ".join(f"{r * math.cos(a):.3f},{r + r * math.sin(a):.3f}" for a in angles)
    nodes = _nodes_xml([("A", -float(lead_length), 0.0, "priority"), ("B", 0.0, 0.0, "priority"),
                        ("C", r, r, "priority"), ("D", r, r + float(lead_length), "priority")])
    edges = _edges_xml([_edge("approach", "A", "B", 1, speed), _edge("arc", "B", "C", 1, speed, shape=shape),
                        _edge("exit", "C", "D", 1, speed)])
    return _netconvert(directory, name, nodes, edges)
