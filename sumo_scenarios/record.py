"""Logged traffic: seeded demand, a libsumo run, every object at 10 Hz into Parquet.

``generate_demand`` writes a route file of mixed traffic for a synthetic map (our own seeded
trip generator: SUMO routes each trip at insertion, so no duarouter run is needed):
cars, trucks (8-12 m), buses (12-15 m), bicycles, pedestrians (SUMO routes their walks over
sidewalks, walking areas and crossings), buses that stop at bus stops, cars that stop a while in
a parking area, vehicles parked for the whole log and cones (both ``AgentKind.STATIC``).

``record_log`` runs SUMO through libsumo with variable subscriptions (one per object, set when
it departs) and writes ``objects.parquet``, ``agents.parquet``, ``lights.parquet`` and
``meta.json`` (see ``schema``) into a temporary folder that is renamed into place at the end.
Positions are converted from SUMO's front bumper to the box centre.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mbappe.errors import MbappeError
from mbappe.types import AgentKind, sumo_angle_to_heading
from sumo_scenarios import schema
from sumo_scenarios.maps import Demand, MapSpec, replace_dir, sha256_file, sumo_version

RECORDER_VERSION = 8  # 7: cars minGap 2.0, decel 2.5; 8: kinematic headings (kinematic_headings)
REAR_AXLE_FRACTION = 0.28  # rear axle behind the box centre, x length (VehicleParameters.from_box)
STATIC_TYPE_PREFIXES = ("parked", "cone")  # vType ids of objects that never move
FLUSH_STEPS = 300  # convert the Python lists of a chunk of steps to numpy arrays this often

VTYPES_XML = "".join(f"  <vType {attrs}/>\n" for attrs in [
    # Drivers of the logs are the experts the planners are scored against: their comfort
    # (accel < 2.4, decel < 4.05 m/s^2) and speeds (never above the limit) must pass the nuPlan
    # metrics, as a human expert mostly does. SUMO's defaults (accel 2.6, decel 4.5, sigma 0.5,
    # speed factors up to 1.3) made the log-replay expert fail comfort in 75 % of val14.
    # Cars stop 2 m behind the car ahead (between VISSIM's 1.5 m and SUMO's 2.5 m) and brake
    # at up to 2.5 m/s^2 to a stop (sumo_scenarios/drivers.py HUMAN_CAR, docs/scenarios.md).
    'id="car" vClass="passenger" length="4.6" width="1.8" accel="1.6" minGap="2.0" '
    'decel="2.5" sigma="0.1" carFollowModel="EIDM" speedFactor="normc(0.92,0.05,0.75,1.0)"',
    'id="car_small" vClass="passenger" length="3.9" width="1.7" accel="1.7" minGap="2.0" '
    'decel="2.5" sigma="0.1" carFollowModel="EIDM" speedFactor="normc(0.92,0.05,0.75,1.0)"',
    'id="truck" vClass="truck" length="9.0" width="2.5" '
    'accel="1.3" decel="4.0" sigma="0.1" maxSpeed="25"',
    'id="truck_long" vClass="truck" length="12.0" width="2.55" '
    'accel="1.1" decel="4.0" sigma="0.1" maxSpeed="25"',
    'id="bus" vClass="bus" length="12.0" width="2.55" accel="1.2" '
    'decel="4.0" sigma="0.1" maxSpeed="22"',
    'id="bus_long" vClass="bus" length="15.0" width="2.55" '
    'accel="1.0" decel="4.0" sigma="0.1" maxSpeed="22"',
    'id="bicycle" vClass="bicycle" length="1.8" width="0.65" '
    'maxSpeed="5.5" speedFactor="normc(1,0.15,0.6,1.4)"',
    'id="parked_car" vClass="passenger" length="4.5" width="1.8"',
    'id="cone" vClass="custom1" length="0.5" width="0.5" minGap="0.2" maxSpeed="2"',
    'id="pedestrian" vClass="pedestrian" length="0.3" width="0.5" speedFactor="normc(1,0.1,0.7,1.3)"',
])


# ------------------------------------------------------------------------------------------
# Demand


def _fringe_edges(net) -> tuple[list[str], list[str]]:
    """(sources, sinks): road edges starting / ending at a dead-end node (typed dead_end, or with
    one neighbour node)."""
    def neighbours(node):
        return {e.getFromNode().getID() for e in node.getIncoming()} | {
            e.getToNode().getID() for e in node.getOutgoing()}

    sources, sinks = [], []
    for edge in net.getEdges():
        if edge.getFunction() or not edge.allows("passenger"):
            continue
        a, b = edge.getFromNode(), edge.getToNode()
        if a.getType() == "dead_end" or len(neighbours(a)) == 1:
            sources.append(edge.getID())
        if b.getType() == "dead_end" or len(neighbours(b)) == 1:
            sinks.append(edge.getID())
    return sorted(sources), sorted(sinks)


def _poisson_times(rng: np.random.Generator, per_hour: float, end_s: float) -> np.ndarray:
    if per_hour <= 0:
        return np.zeros(0)
    n = int(per_hour * end_s / 3600 * 1.5) + 10
    times = np.cumsum(rng.exponential(3600.0 / per_hour, size=n))
    return np.round(times[times < end_s], 1)


def _stops_by_kind(additional_files) -> dict[str, list[dict]]:
    places = read_stopping_places(additional_files)
    return {k: places[places["kind"] == k].to_dict("records") for k in ("bus_stop", "parking", "works")}


def generate_demand(net_file: Path, demand: Demand, seed: int, end_s: float,
                    additional_files=(), begin_s: float = 0.0, perturbation: str | None = None) -> str:
    """Route-file XML of seeded random traffic between ``begin_s`` and ``end_s`` (same seed ->
    same file), with what a ``perturbation`` adds (``perturb.route_entries``)."""
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    rng = np.random.default_rng(seed)
    sources, sinks = _fringe_edges(net)
    if not sources or not sinks:
        raise MbappeError(f"{net_file}: no dead-end road edges to start or end trips on")
    entries: list[tuple[float, str]] = []  # (depart, xml)

    def poisson_times(per_hour: float) -> np.ndarray:
        return _poisson_times(rng, per_hour, end_s - begin_s) + begin_s

    reachable: dict[str, list[str]] = {}

    def sinks_from(edge_id: str) -> list[str]:
        """Sinks a car can reach from this edge (no turnarounds: some pairs are unconnected)."""
        if edge_id not in reachable:
            edge = net.getEdge(edge_id)
            reachable[edge_id] = [
                s for s in sinks
                if s == edge_id or net.getShortestPath(edge, net.getEdge(s), vClass="passenger")[0]]
        return reachable[edge_id]

    def trip(kind_id, vtype, depart, from_edge=None, via_edge=None, body=""):
        """A trip from a source (or from_edge) to a random sink reachable from its last stop's
        edge (``via_edge``), never straight back where it came from when another sink exists."""
        a = from_edge or sources[rng.integers(len(sources))]
        candidates = sinks_from(via_edge or a)
        if not candidates:
            return
        back = net.getEdge(a).getFromNode()
        forward = [s for s in candidates if net.getEdge(s).getToNode() != back] or candidates
        b = forward[rng.integers(len(forward))]
        xml = (f'  <trip id="{kind_id}" type="{vtype}" depart="{depart:.1f}" from="{a}" to="{b}" '
               f'departLane="best" departSpeed="max">{body}</trip>')
        entries.append((depart, xml))

    motor = poisson_times(demand.cars_per_hour)
    shares = rng.random(motor.size)
    for i, t in enumerate(motor):
        if shares[i] < demand.bus_share:
            vtype = "bus" if rng.random() < 0.5 else "bus_long"
        elif shares[i] < demand.bus_share + demand.truck_share:
            vtype = "truck" if rng.random() < 0.6 else "truck_long"
        else:
            vtype = "car" if rng.random() < 0.7 else "car_small"
        trip(f"veh{i}", vtype, t)
    bike_sources = [e for e in sources if net.getEdge(e).allows("bicycle")]
    for i, t in enumerate(poisson_times(demand.bicycles_per_hour)):
        if bike_sources:
            trip(f"bike{i}", "bicycle", t, from_edge=bike_sources[rng.integers(len(bike_sources))])
    walkable = sorted(e.getID() for e in net.getEdges() if not e.getFunction() and e.allows("pedestrian"))
    if walkable:
        for i, t in enumerate(poisson_times(demand.pedestrians_per_hour)):
            a, b = rng.choice(len(walkable), size=2, replace=False) if len(walkable) > 1 else (0, 0)
            pos_a = float(rng.uniform(0.1, 0.9) * net.getEdge(walkable[a]).getLength())
            entries.append((t, f'  <person id="ped{i}" type="pedestrian" depart="{t:.1f}" '
                               f'departPos="{pos_a:.1f}"><walk from="{walkable[a]}" to="{walkable[b]}" '
                               f'arrivalPos="random"/></person>'))
    stops = _stops_by_kind(additional_files)
    for i, t in enumerate(poisson_times(demand.buses_with_stops_per_hour)):
        if stops["bus_stop"]:
            place = stops["bus_stop"][rng.integers(len(stops["bus_stop"]))]
            edge = place["lane"].rsplit("_", 1)[0]
            trip(f"line{i}", "bus" if rng.random() < 0.6 else "bus_long", t, from_edge=edge,
                 via_edge=edge, body=f'<stop busStop="{place["id"]}" duration="{rng.uniform(15, 30):.0f}"/>')
    for i, t in enumerate(poisson_times(demand.pickups_per_hour)):
        if stops["parking"]:
            place = stops["parking"][rng.integers(len(stops["parking"]))]
            edge = place["lane"].rsplit("_", 1)[0]
            upstream = [e.getID() for e in net.getEdge(edge).getIncoming() if e.getID() != edge]
            start = upstream[rng.integers(len(upstream))] if upstream else edge
            trip(f"pickup{i}", "car", t, from_edge=start, via_edge=edge,
                 body=f'<stop parkingArea="{place["id"]}" duration="{rng.uniform(20, 60):.0f}" '
                      f'parking="true"/>')

    def parked(prefix, vtype, count, kind):
        for i in range(count):
            if not stops[kind]:
                return
            place = stops[kind][i % len(stops[kind])]
            edge = place["lane"].rsplit("_", 1)[0]
            entries.append((begin_s, f'  <vehicle id="{prefix}{i}" type="{vtype}" depart="{begin_s:.1f}" '
                                 f'departPos="stop" departSpeed="0"><route edges="{edge}"/>'
                                 f'<stop parkingArea="{place["id"]}" until="{end_s + 3600:.0f}" '
                                 f'parking="true"/></vehicle>'))

    parked("parked", "parked_car", demand.parked_vehicles, "parking")
    parked("cone", "cone", demand.cones, "works")
    extra_vtypes = ""
    if perturbation:
        from sumo_scenarios.perturb import route_entries

        with_crossings = sumolib.net.readNet(str(net_file), withInternal=True)
        extra_vtypes, extra = route_entries(perturbation, with_crossings, seed, begin_s, end_s, VTYPES_XML)
        entries.extend(extra)
    entries.sort(key=lambda e: e[0])  # SUMO wants departures in order (stable: ids keep order)
    return "<routes>\n" + VTYPES_XML + extra_vtypes + "\n".join(x for _, x in entries) + "\n</routes>\n"


def read_stopping_places(additional_files) -> pd.DataFrame:
    """Bus stops and parking areas declared in additional files (columns of mining's
    STOPPING_PLACE_COLUMNS; kind 'works' marks our cone areas, which are not stopping places)."""
    rows = []
    for path in additional_files:
        try:
            root = ET.parse(path).getroot()
        except (OSError, ET.ParseError) as exc:
            raise MbappeError(f"{path}: cannot read additional file ({exc})") from None
        for el in root:
            if el.tag not in ("busStop", "trainStop", "parkingArea"):
                continue
            lane = el.get("lane", "")
            start = float(el.get("startPos", 0.0))
            end = float(el.get("endPos", -1.0))
            kind = "bus_stop" if el.tag != "parkingArea" else (
                "works" if el.get("id", "").startswith("works") else "parking")
            rows.append({"id": el.get("id"), "kind": kind, "lane": lane, "start_pos": start,
                         "end_pos": end})
    return pd.DataFrame(rows, columns=["id", "kind", "lane", "start_pos", "end_pos"]).astype(
        {"start_pos": "float64", "end_pos": "float64"})


# ------------------------------------------------------------------------------------------
# Recording


def front_to_centre(x, y, heading, length):
    """SUMO places a vehicle at its front bumper; the box centre is half a length behind."""
    half = 0.5 * np.asarray(length, dtype=float)
    return x - half * np.cos(heading), y - half * np.sin(heading)


def kinematic_headings(step: np.ndarray, code: np.ndarray, x: np.ndarray, y: np.ndarray,
                       heading: np.ndarray, trail: np.ndarray, moving: np.ndarray,
                       jump_m: float = 3.0) -> np.ndarray:
    """Headings of a car whose rear axle follows its box centre ``trail`` metres behind (a
    tractrix), for states sorted by (step, id): what a bicycle-model vehicle can drive.

    SUMO keeps both bumpers on the lane line and heads the box from back to front, along the
    centre's direction of motion, so in a turn of radius R the rear axle slides outwards at
    asin(trail / R) (12 degrees at R = 6 m): a motion no car with fixed rear wheels makes and
    nuPlan's LQR tracker cannot follow (docs/scenarios.md). Here the centre stays where SUMO put
    it; only the heading changes, to the direction from the trailing rear axle to the centre
    (asin(trail / R) behind the centre's direction, as on a real car). A track restarts from
    SUMO's heading at its first state, after a gap in steps and after a jump (teleport) of more
    than ``jump_m`` beyond the trail. Only ``moving`` states (vehicles) are changed."""
    out = np.asarray(heading, dtype=float).copy()
    if len(step) == 0:
        return out
    n = int(code.max()) + 1
    rear_x, rear_y = np.zeros(n), np.zeros(n)
    last_step = np.full(n, np.iinfo(np.int64).min // 2, dtype=np.int64)
    bounds = np.flatnonzero(np.diff(step)) + 1
    for a, b in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [len(step)]]), strict=True):
        idx = np.arange(a, b)[moving[a:b]]
        if idx.size == 0:
            continue
        c = code[idx]
        dx, dy = x[idx] - rear_x[c], y[idx] - rear_y[c]
        dist = np.hypot(dx, dy)
        fresh = (last_step[c] != step[idx] - 1) | (dist > trail[idx] + jump_m)
        h = out[idx]  # standing still keeps the heading: the centre stays `trail` ahead of the axle
        h[~fresh] = np.arctan2(dy[~fresh], dx[~fresh])
        out[idx] = h
        rear_x[c] = x[idx] - trail[idx] * np.cos(h)
        rear_y[c] = y[idx] - trail[idx] * np.sin(h)
        last_step[c] = step[idx]
    # h_k is the direction the rear axle moved in from step k-1 to k; the heading at step k lies
    # half a step later (between h_k and h_k+1), else a turn's heading lags by half a step's turn.
    by_track = np.lexsort((step, code))
    nxt = np.full(len(step), -1)
    same = (code[by_track][1:] == code[by_track][:-1]) & (step[by_track][1:] == step[by_track][:-1] + 1)
    nxt[by_track[:-1][same]] = by_track[1:][same]
    has_next = moving & (nxt >= 0)
    has_next[has_next] &= moving[nxt[has_next]]
    prv = np.full(len(step), -1)
    prv[by_track[1:][same]] = by_track[:-1][same]
    last = moving & (nxt < 0) & (prv >= 0)  # a track's last state: half its previous step's turn on
    last[last] &= moving[prv[last]]
    centred = out.copy()
    here, ahead = out[has_next], out[nxt[has_next]]
    centred[has_next] = here + 0.5 * np.angle(np.exp(1j * (ahead - here)))
    here, behind = out[last], out[prv[last]]
    centred[last] = here + 0.5 * np.angle(np.exp(1j * (here - behind)))
    changed = has_next | last
    centred[changed] = np.angle(np.exp(1j * centred[changed]))
    return centred


class _Columns:
    """Per-step Python lists, flushed to numpy chunks every FLUSH_STEPS steps."""

    NUMERIC = ("step", "x", "y", "angle", "speed", "accel", "lane_pos")
    STRINGS = ("id", "lane", "edge")

    def __init__(self):
        self.lut = {name: {} for name in self.STRINGS}
        self.chunks: dict[str, list[np.ndarray]] = {n: [] for n in self.NUMERIC + self.STRINGS}
        self.reset()

    def reset(self):
        self.buf = {n: [] for n in self.NUMERIC + self.STRINGS}

    def flush(self):
        for n in self.NUMERIC:  # float32 is plenty for all but the coordinates (memory: 1 h of a city)
            dtype = np.int32 if n == "step" else (np.float64 if n in ("x", "y") else np.float32)
            self.chunks[n].append(np.asarray(self.buf[n], dtype=dtype))
        for n in self.STRINGS:
            lut = self.lut[n]
            self.chunks[n].append(np.fromiter((lut.setdefault(s, len(lut)) for s in self.buf[n]),
                                              dtype=np.int32, count=len(self.buf[n])))
        self.reset()

    def arrays(self) -> dict[str, np.ndarray]:
        self.flush()
        return {n: np.concatenate(c) for n, c in self.chunks.items()}

    def names(self, column: str) -> np.ndarray:
        lut = self.lut[column]
        out = np.empty(len(lut), dtype=object)
        for s, code in lut.items():
            out[code] = s
        return out


def _kind_of(type_id: str, vclass: str) -> int:
    if type_id.startswith(STATIC_TYPE_PREFIXES):
        return int(AgentKind.STATIC)
    if vclass == "bicycle":
        return int(AgentKind.BICYCLE)
    if vclass == "pedestrian":
        return int(AgentKind.PEDESTRIAN)
    return int(AgentKind.VEHICLE)


def _string_array(codes: np.ndarray, names: np.ndarray) -> pa.Array:
    dictionary = pa.array(names.astype(str) if names.size else np.zeros(0, dtype=str), type=pa.string())
    return pa.DictionaryArray.from_arrays(pa.array(codes, type=pa.int32()), dictionary).cast(pa.string())


# Stored precision (a binary fraction, so the low mantissa bits are zero and compress away):
# 1/1024 m for positions, 1/512 m/s, 1/256 m/s^2, 1/4096 rad.
QUANTUM = {"x": 1024.0, "y": 1024.0, "lane_pos": 1024.0, "speed": 512.0, "accel": 256.0,
           "heading": 4096.0}
DICTIONARY_COLUMNS = ["id", "lane", "edge", "kind", "length", "width", "accel", "tls_id", "state",
                      "vclass", "type_id", "route"]
BYTE_STREAM_SPLIT_COLUMNS = ["step", "x", "y", "heading", "speed", "lane_pos"]


def quantise(values: np.ndarray, column: str) -> np.ndarray:
    q = QUANTUM[column]
    return np.round(np.asarray(values, dtype=np.float64) * q) / q


def _write_parquet(table: pa.Table, path: Path) -> None:
    names = set(table.column_names)
    # Row groups of 128 k rows: load_log_window's step filter then reads only the groups it needs.
    pq.write_table(table, path, compression="zstd", row_group_size=1 << 17,
                   use_dictionary=[c for c in DICTIONARY_COLUMNS if c in names],
                   use_byte_stream_split=[c for c in BYTE_STREAM_SPLIT_COLUMNS if c in names])


def run_sumo_and_record(net_file: Path, route_files, additional_files, seed: int, end_s: float,
                        begin_s: float = 0.0, warmup_s: float = 20.0,
                        progress=None, hook=None) -> tuple[pa.Table, pa.Table, pa.Table, dict]:
    """Run one SUMO simulation and return (objects, agents, lights, stats) in the schema.
    Nothing is recorded in the first ``warmup_s`` seconds (parked cars settle into their spaces,
    the network fills). ``hook`` (``perturb.PerturbationHook``) acts on each departed vehicle and
    after each step."""
    import libsumo
    from libsumo import constants as tc

    veh_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_ID,
                tc.VAR_ROAD_ID, tc.VAR_LANEPOSITION]
    per_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LANE_ID, tc.VAR_ROAD_ID,
                tc.VAR_LANEPOSITION]
    cmd = ["sumo", "-n", str(net_file), "--begin", f"{begin_s:g}", "--end", f"{end_s:g}",
           "--step-length", f"{schema.DT}", "--seed", str(int(seed)), "--no-step-log", "true",
           "--no-warnings", "true", "--ignore-route-errors", "true", "--time-to-teleport", "120",
           "--lanechange.duration", "2", "--collision.action", "warn",
           "--duration-log.disable", "true"]
    if route_files:
        cmd += ["-r", ",".join(str(p) for p in route_files)]
    if additional_files:
        cmd += ["-a", ",".join(str(p) for p in additional_files)]
    t0 = time.perf_counter()
    try:
        libsumo.start(cmd)
    except Exception as exc:  # libsumo raises a generic error for bad inputs
        reason = " ".join(str(exc).split())  # SUMO's message spans lines: keep one
        raise MbappeError(f"{net_file}: SUMO could not load the scenario ({reason})") from None
    cols = _Columns()
    agents: dict[str, dict] = {}
    tls_ids = list(libsumo.trafficlight.getIDList())
    for tid in tls_ids:
        libsumo.trafficlight.subscribe(tid, [tc.TL_RED_YELLOW_GREEN_STATE])
    light_steps, light_states = [], []
    invalid = tc.INVALID_DOUBLE_VALUE
    vsub, psub = libsumo.vehicle, libsumo.person
    n_steps = int(round((end_s - begin_s) / schema.DT))
    warmup_steps = int(round(warmup_s / schema.DT))
    try:
        for k in range(n_steps):
            libsumo.simulationStep()
            step = int(round(libsumo.simulation.getTime() / schema.DT))
            if hook is not None:
                hook.on_step(libsumo, step * schema.DT)
            for vid in libsumo.simulation.getDepartedIDList():
                vsub.subscribe(vid, veh_vars)
                type_id, vclass = vsub.getTypeID(vid), vsub.getVehicleClass(vid)
                if hook is not None:
                    hook.on_depart(libsumo, vid, vclass)
                agents[vid] = {"id": vid, "kind": _kind_of(type_id, vclass), "vclass": vclass,
                               "type_id": type_id, "length": vsub.getLength(vid),
                               "width": vsub.getWidth(vid), "route": list(vsub.getRoute(vid))}
            for pid in libsumo.simulation.getDepartedPersonIDList():
                psub.subscribe(pid, per_vars)
                type_id = psub.getTypeID(pid)
                agents[pid] = {"id": pid, "kind": int(AgentKind.PEDESTRIAN), "vclass": "pedestrian",
                               "type_id": type_id, "length": psub.getLength(pid),
                               "width": psub.getWidth(pid), "route": list(psub.getEdges(pid, 0))}
            if k + 1 < warmup_steps:
                continue
            for results, has_accel in ((vsub.getAllSubscriptionResults(), True),
                                       (psub.getAllSubscriptionResults(), False)):
                if not results:
                    continue
                vals = list(results.values())
                buf = cols.buf
                buf["id"].extend(results.keys())
                buf["step"].extend([step] * len(vals))
                pos = [v[tc.VAR_POSITION] for v in vals]
                buf["x"].extend([p[0] for p in pos])
                buf["y"].extend([p[1] for p in pos])
                buf["angle"].extend([v[tc.VAR_ANGLE] for v in vals])
                buf["speed"].extend([v[tc.VAR_SPEED] for v in vals])
                buf["accel"].extend([v[tc.VAR_ACCELERATION] for v in vals] if has_accel
                                    else [np.nan] * len(vals))
                buf["lane"].extend([v[tc.VAR_LANE_ID] for v in vals])
                buf["edge"].extend([v[tc.VAR_ROAD_ID] for v in vals])
                buf["lane_pos"].extend([v[tc.VAR_LANEPOSITION] for v in vals])
            if tls_ids:
                tl = libsumo.trafficlight.getAllSubscriptionResults()
                light_steps.extend([step] * len(tls_ids))
                light_states.extend([tl[t][tc.TL_RED_YELLOW_GREEN_STATE] for t in tls_ids])
            if (k + 1) % FLUSH_STEPS == 0:
                cols.flush()
                if progress is not None:
                    progress(FLUSH_STEPS)
    finally:
        libsumo.close()
    sim_s = time.perf_counter() - t0
    arr = cols.arrays()
    ids = cols.names("id")
    # Drop teleporting objects (SUMO reports an invalid position while they are off the net).
    keep = (arr["x"] > invalid / 2) & np.isfinite(arr["x"])
    arr = {n: a[keep] for n, a in arr.items()}
    # Sort by (step, id): rank the id codes by the id strings.
    order_names = np.argsort(ids.astype(str), kind="stable")
    rank = np.empty(len(ids), dtype=np.int32)
    rank[order_names] = np.arange(len(ids), dtype=np.int32)
    order = np.lexsort((rank[arr["id"]], arr["step"]))
    arr = {n: a[order] for n, a in arr.items()}

    agent_df = pd.DataFrame([agents[i] for i in ids]) if len(ids) else pd.DataFrame(
        columns=list(schema.AGENT_COLUMNS))
    codes = arr["id"]
    length = agent_df["length"].to_numpy(float)[codes] if len(ids) else np.zeros(0)
    width = agent_df["width"].to_numpy(float)[codes] if len(ids) else np.zeros(0)
    kind = agent_df["kind"].to_numpy(np.int8)[codes] if len(ids) else np.zeros(0, np.int8)
    heading = sumo_angle_to_heading(arr["angle"])
    x, y = front_to_centre(arr["x"], arr["y"], heading, length)
    on_wheels = (kind == int(AgentKind.VEHICLE)) | (kind == int(AgentKind.BICYCLE))
    heading = kinematic_headings(arr["step"], codes, x, y, heading, REAR_AXLE_FRACTION * length, on_wheels)
    accel = arr["accel"]
    missing = np.isnan(accel)
    if missing.any():  # persons: SUMO gives no acceleration; finite difference of the speed
        by_id = np.lexsort((arr["step"], codes))
        sp, st, cd = arr["speed"][by_id], arr["step"][by_id], codes[by_id]
        diff = np.zeros_like(sp)
        same = (cd[1:] == cd[:-1]) & (st[1:] == st[:-1] + 1)
        diff[1:] = np.where(same, (sp[1:] - sp[:-1]) / schema.DT, 0.0)
        filled = np.empty_like(diff)
        filled[by_id] = diff
        accel = np.where(missing, filled, accel)

    objects = pa.table({
        "step": pa.array(arr["step"], pa.int32()),
        "id": _string_array(codes, ids),
        "kind": pa.array(kind, pa.int8()),
        "x": pa.array(quantise(x, "x"), pa.float64()),
        "y": pa.array(quantise(y, "y"), pa.float64()),
        "heading": pa.array(np.clip(quantise(heading, "heading"), -np.pi, np.pi).astype(np.float32)),
        "speed": pa.array(quantise(arr["speed"], "speed").astype(np.float32)),
        "accel": pa.array(quantise(accel, "accel").astype(np.float32)),
        "length": pa.array(length.astype(np.float32)),
        "width": pa.array(width.astype(np.float32)),
        "lane": _string_array(arr["lane"], cols.names("lane")),
        "edge": _string_array(arr["edge"], cols.names("edge")),
        "lane_pos": pa.array(quantise(arr["lane_pos"], "lane_pos").astype(np.float32)),
    })
    if len(ids):
        first = np.full(len(ids), -1, np.int64)
        last = np.full(len(ids), -1, np.int64)
        np.maximum.at(last, codes, arr["step"])
        first_init = np.full(len(ids), np.iinfo(np.int64).max)
        np.minimum.at(first_init, codes, arr["step"])
        first = np.where(first_init == np.iinfo(np.int64).max, -1, first_init)
        agent_df["first_step"] = first.astype(np.int32)
        agent_df["last_step"] = last.astype(np.int32)
        agent_df = agent_df[agent_df["first_step"] >= 0].reset_index(drop=True)
    agents_tbl = pa.table({
        "id": pa.array(agent_df["id"].astype(str).tolist(), pa.string()),
        "kind": pa.array(agent_df["kind"].to_numpy(np.int8) if len(agent_df) else [], pa.int8()),
        "vclass": pa.array(agent_df["vclass"].astype(str).tolist(), pa.string()),
        "type_id": pa.array(agent_df["type_id"].astype(str).tolist(), pa.string()),
        "length": pa.array(agent_df["length"].to_numpy(np.float32) if len(agent_df) else [], pa.float32()),
        "width": pa.array(agent_df["width"].to_numpy(np.float32) if len(agent_df) else [], pa.float32()),
        "route": pa.array(agent_df["route"].tolist() if len(agent_df) else [], pa.list_(pa.string())),
        "first_step": pa.array(agent_df["first_step"].to_numpy(np.int32) if len(agent_df) else [],
                               pa.int32()),
        "last_step": pa.array(agent_df["last_step"].to_numpy(np.int32) if len(agent_df) else [],
                              pa.int32()),
    })
    lights = pa.table({"step": pa.array(light_steps, pa.int32()),
                       "tls_id": pa.array(tls_ids * (len(light_steps) // max(len(tls_ids), 1)),
                                          pa.string()),
                       "state": pa.array(light_states, pa.string())})
    stats = {"steps": n_steps, "object_states": int(objects.num_rows), "objects": int(len(agent_df)),
             "tls": len(tls_ids), "simulate_seconds": round(sim_s, 3)}
    return objects, agents_tbl, lights, stats


def log_dir(cache_dir: Path, log_id: str) -> Path:
    return Path(cache_dir) / "logs" / log_id


LOG_FILES = ("objects.parquet", "agents.parquet", "lights.parquet")


def record_log(cache_dir: Path, log_id: str, map_id: str, net_file: Path, seed: int, end_s: float,
               route_files=(), additional_files=(), demand: Demand | None = None,
               spec: MapSpec | None = None, extra_meta: dict | None = None, progress=None,
               begin_s: float = 0.0, warmup_s: float = 20.0, perturbation: str | None = None) -> dict:
    """Record one log of SUMO time ``begin_s`` to ``end_s`` into ``<cache>/logs/<log_id>`` (temp
    folder + rename; steps stay SUMO time / 0.1 s), nothing in its first ``warmup_s``, with the
    named ``perturbation`` (``sumo_scenarios.perturb``; meta key ``perturbation``). Returns meta."""
    hook = None
    if perturbation:
        from sumo_scenarios.perturb import PerturbationHook

        hook = PerturbationHook(perturbation, int(seed))
    final = log_dir(cache_dir, log_id)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{log_id}-", dir=final.parent))
    t0 = time.perf_counter()
    try:
        route_files = list(route_files)
        if demand is not None:
            demand_file = tmp / "demand.rou.xml"
            demand_file.write_text(generate_demand(net_file, demand, seed, end_s, additional_files, begin_s,
                                                   perturbation=perturbation))
            route_files.append(demand_file)
        objects, agents, lights, stats = run_sumo_and_record(
            net_file, route_files, additional_files, seed, end_s, begin_s=begin_s, warmup_s=warmup_s,
            progress=progress, hook=hook)
        for name, table in zip(LOG_FILES, (objects, agents, lights), strict=True):
            _write_parquet(table, tmp / name)
        files = list(LOG_FILES) + (["demand.rou.xml"] if demand is not None else [])
        sizes = {f: (tmp / f).stat().st_size for f in LOG_FILES}
        stats["bytes_per_object_state"] = round(sizes["objects.parquet"] / max(stats["object_states"], 1), 3)
        stats["record_seconds"] = round(time.perf_counter() - t0, 3)
        meta = {"log_id": log_id, "map_id": map_id, "seed": int(seed), "begin_s": begin_s, "end_s": end_s,
                "warmup_s": warmup_s, "dt": schema.DT, "sumo_version": sumo_version(),
                "recorder_version": RECORDER_VERSION,
                "net_file": str(net_file), "route_files": [str(p) for p in route_files if p.parent != tmp],
                "additional_files": [str(p) for p in additional_files],
                "demand": asdict(demand) if demand is not None else None,
                "spec_hash": spec.spec_hash() if spec is not None else None,
                "bytes": sizes, "stats": stats,
                "checksums": {f: sha256_file(tmp / f) for f in files}}
        if hook is not None:
            from sumo_scenarios.perturb import agents_of_types

            ids, type_ids = agents.column("id").to_pylist(), agents.column("type_id").to_pylist()
            types = dict(zip(ids, type_ids, strict=True))
            meta["perturbation"] = hook.record(agents_of_types(perturbation, types))
        if extra_meta:
            meta.update(extra_meta)
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return meta
