"""The on-disk format of the scenario catalogue: logs, scenarios, cache folders.

A **log** is one recorded SUMO run of one map with one seed, at 10 Hz, stored in
``<cache>/logs/<log_id>/``:

- ``objects.parquet``: one row per (step, object), columns ``OBJECT_COLUMNS``, sorted by step, id.
  Positions are box centres, headings radians ccw from +x (see ``mbappe.types``).
- ``agents.parquet``: one row per object: ``AGENT_COLUMNS`` (its type, size and route), what the
  reactive mode needs to hand the object to SUMO's driver models.
- ``lights.parquet``: one row per (step, traffic light): ``LIGHT_COLUMNS``; ``state`` is SUMO's
  link-state string, char i = link index i of that tls (``sumolib`` gives the lanes of each link).
- ``meta.json``: map id, network file, seed, steps, SUMO version, and a checksum per file.

A **map** lives in ``<cache>/maps/<map_id>/`` with ``net.net.xml`` (+ demand files) and ``meta.json``.

A **scenario** (``Scenario`` below) is a 15 s window of a log with one logged vehicle as the ego.
The catalogue of every mined scenario is ``<cache>/catalogue.parquet`` (``Scenario`` fields as
columns); splits are ``<cache>/splits/<split>.txt`` (one scenario id a line).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mbappe.paths import default_cache_dir  # noqa: F401 (the cache rule, re-exported here)

DT = 0.1
HISTORY_STEPS = 20
SCENARIO_STEPS = 150

OBJECT_COLUMNS = {
    "step": "int32",  # tick index in the log (time = step * 0.1 s)
    "id": "string",  # SUMO vehicle/person id (dictionary-encoded in Parquet)
    "kind": "int8",  # mbappe.types.AgentKind
    "x": "float64",  # box centre, m (float64: network offsets can be large)
    "y": "float64",
    "heading": "float32",  # rad, ccw from +x
    "speed": "float32",  # m/s
    "accel": "float32",  # m/s^2
    "length": "float32",
    "width": "float32",
    "lane": "string",  # SUMO lane id ('' for pedestrians off lanes); ':...' inside junctions
    "edge": "string",
    "lane_pos": "float32",  # m along the lane of the front bumper (SUMO's lanePosition)
}

AGENT_COLUMNS = {
    "id": "string",
    "kind": "int8",
    "vclass": "string",  # SUMO vClass: passenger, truck, bus, bicycle, pedestrian, ...
    "type_id": "string",  # SUMO vType id
    "length": "float32",
    "width": "float32",
    "route": "list<string>",  # edge ids of its route (persons: the edges they walk)
    "first_step": "int32",
    "last_step": "int32",
}

LIGHT_COLUMNS = {"step": "int32", "tls_id": "string", "state": "string"}

SPLITS = ("smoke", "val14", "real", "test14", "full", "perturbed", "pool")
# Splits that ship as a list of ids drawn from a built-in split (sumo_scenarios/splits/<name>.txt,
# how they were drawn in <name>.json): `mbappe scenarios build --split hard14` records only the pool
# logs they come from and writes the shipped ids into the cache. `select-hard --name hard14`
# may draw it again into a cache (from runs of the pool); a build writes the shipped list back.
SHIPPED_SPLITS = {"hard14": "pool"}
BUILDABLE_SPLITS = SPLITS + tuple(SHIPPED_SPLITS)  # what `mbappe scenarios build --split` takes

SCENARIO_TYPES = (
    "starting_left_turn",
    "starting_right_turn",
    "starting_straight_traffic_light_intersection_traversal",
    "stopping_with_lead",
    "high_lateral_acceleration",
    "high_magnitude_speed",
    "low_magnitude_speed",
    "traversing_pickup_dropoff",
    "waiting_for_pedestrian_to_cross",
    "behind_long_vehicle",
    "stationary_in_traffic",
    "near_multiple_vehicles",
    "changing_lane",
    "following_lane_with_lead",
)




@dataclass(frozen=True)
class Scenario:
    """One mined scenario: a 15 s window of a log with a logged vehicle as the ego."""

    scenario_id: str  # stable: f"{log_id}-{ego_id}-{start_step}" sanitised
    scenario_type: str  # the primary type (the one it was mined for)
    types: tuple[str, ...]  # every type the window fits (nuPlan tags a window with each)
    map_id: str
    log_id: str
    ego_id: str
    start_step: int  # log step of the scenario start (tick 0); history starts 20 steps before
    duration_steps: int = SCENARIO_STEPS
    route_edges: tuple[str, ...] = ()  # normal edges the expert drives, in order
    map_family: str = ""
    seed: int = 0
    perturbation: str = ""  # the log's perturbation (sumo_scenarios.perturb), "" for none
    cache_dir: str = field(default="", compare=False)

    @property
    def start_time(self) -> float:
        return self.start_step * DT

    @property
    def duration(self) -> float:
        return self.duration_steps * DT

    @property
    def log_dir(self) -> Path:
        return Path(self.cache_dir) / "logs" / self.log_id

    @property
    def net_file(self) -> Path:
        return Path(self.cache_dir) / "maps" / self.map_id / "net.net.xml"
