"""Perturbed scenes recorded in SUMO: the long tail, with an expert that reacts to it.

interPlan edits nuPlan scenes by hand (jaywalkers, stalled cars, cones, assertive agents, more
traffic); there the logged expert never saw the edit. Here each perturbation is a SUMO mechanism
present while the log is recorded, so the logged ego (itself a SUMO vehicle) reacts to it: it
stops for the jaywalker and changes lanes round the stalled car. Each kind (``PERTURBATIONS``):

- ``jaywalker``: pedestrians that ignore vehicles and red lights (vType ``jaywalker``:
  ``jmIgnoreFoeProb=1``, ``jmIgnoreFoeSpeed=50``, ``jmDriveAfterRedTime=300``) stepping onto
  crossings without a gap: on the ``*_midblock`` maps mid-block crossings with no priority for
  pedestrians (drawn ``MIDBLOCK_WEIGHT`` times as often as a junction's), elsewhere the
  junctions' crossings, at red too. SUMO's drivers brake for a person
  on a crossing in front of them.
- ``stalled``: vehicles that stop in a through lane for 60-120 s (``<stop parking="false">``):
  the traffic behind passes them by a lane change (SUMO's LC2013 model), or queues.
- ``cut_in``: half the cars get assertive lane-change and gap parameters (``lcAssertive=5``,
  ``lcCooperative=0``, ``lcSpeedGain=3``, ``lcKeepRight=0``, tau 0.6 s, minGap 1 m), set on
  each departed car through libsumo.
- ``red_runner``: a third of the motor vehicles drive through a light that turned red less than
  4 s ago (vTypes ``<base>@red_runner`` with ``jmDriveAfterRedTime=4``, ``jmDriveRedSpeed=8``,
  given on departure: junction-model parameters exist only as vType attributes).
- ``hard_brake``: every 6 s a moving vehicle with a follower within 30 m brakes at 5-7 m/s^2
  to 0-40 % of its speed (libsumo ``slowDown`` with the vehicle's deceleration limit lifted,
  speedMode 27), then drives on.
- ``cones``: rows of cones (0.5 m boxes every 4 m over 16-32 m) closing one lane of a
  multi-lane road for the whole log (stopped ``cone`` vehicles: ``AgentKind.STATIC``).
- ``dense``, ``dense_x2``: every rate of the map's demand x1.5 and x2.

A perturbed log is ``<map_id>.s<seed>.<perturbation>`` (``PerturbedLogSpec``); its meta names
the perturbation and the agents it made (``perturbed_agents``; for ``hard_brake`` each braking
event). The ``perturbed`` split keeps, per perturbation and type, the scenarios where it
happens near the ego (``involved``). docs/scenarios.md, "Perturbed scenes".
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np

from sumo_scenarios.maps import Demand

PERTURB_VERSION = 1  # bump when a mechanism changes what it records
PERTURBED_SEED = 5  # val14 uses seeds 0-2, test14 3-4
PERTURBED_DURATION_S = 420.0
INVOLVED_RADIUS_M = 30.0  # a perturbing agent this close to the ego ...
INVOLVED_WINDOW_STEPS = 100  # ... in the first 10 s of the scenario: the scene is perturbed
ON_PATH_M = 3.0  # ... and on the path the ego is still to drive (perturb.involved)
PASSING_PATH_M = 4.5  # a blocked lane: the ego's path may pass it one lane over
SCENARIO_STEPS = 150

SIGNALISED = ("grid_tls_a", "grid_tls_b", "grid_tls_c", "arterial_a", "arterial_b")
MULTI_LANE = ("arterial_a", "arterial_b", "grid_tls_b", "grid_tls_c", "curvy_b", "highway_a", "highway_b",
              "bus_stop_b")
WITH_CROSSINGS = ("junctions_a_midblock", "junctions_b_midblock", "grid_tls_a", "grid_tls_b", "bus_stop_a",
                  "bus_stop_b", "arterial_b")
EVERY_FAMILY = ("grid_tls_a", "junctions_a", "arterial_a", "curvy_a", "highway_a", "bus_stop_a",
                "grid_tls_b", "junctions_b", "arterial_b", "curvy_b", "highway_b", "bus_stop_b")

JAYWALKER_VTYPE = ('  <vType id="jaywalker" vClass="pedestrian" length="0.3" width="0.5" '
                   'speedFactor="normc(1.2,0.1,0.9,1.5)" jmIgnoreFoeProb="1" jmIgnoreFoeSpeed="50" '
                   'jmDriveAfterRedTime="300"/>\n')
STALLED_VTYPE = ('  <vType id="stalled_car" vClass="passenger" length="4.6" width="1.8" accel="1.6" '
                 'decel="2.5" minGap="2.0" sigma="0.1" carFollowModel="EIDM"/>\n')
ASSERTIVE = {"laneChangeModel.lcAssertive": "5", "laneChangeModel.lcCooperative": "0",
             "laneChangeModel.lcSpeedGain": "3", "laneChangeModel.lcKeepRight": "0"}
RED_RUNNER_ATTRS = 'jmDriveAfterRedTime="4" jmDriveRedSpeed="8"'
RED_RUNNER_BASES = ("car", "car_small", "truck", "truck_long", "bus", "bus_long")


def _red_runner_vtypes(base_vtypes: str) -> str:
    """Copies of the demand's motor vTypes (``record.VTYPES_XML``) that run red lights: junction
    model parameters are read from vType attributes only (libsumo cannot set them on a vehicle)."""
    out = []
    for line in base_vtypes.splitlines():
        for base in RED_RUNNER_BASES:
            if f'id="{base}"' in line:
                out.append(line.replace(f'id="{base}"', f'id="{base}@red_runner"').replace(
                    "/>", f" {RED_RUNNER_ATTRS}/>"))
    return "\n".join(out) + "\n"
SPEED_MODE_NO_DECEL_LIMIT = 27  # SUMO's 31 without bit 2 ("regard maximum deceleration")
SPEED_MODE_DEFAULT = 31


@dataclass(frozen=True)
class Perturbation:
    name: str
    mechanism: str  # one line: the SUMO mechanism (docs, reports)
    maps: tuple[str, ...]
    demand_scale: float = 1.0


PERTURBATIONS: dict[str, Perturbation] = {p.name: p for p in [
    Perturbation("jaywalker", "pedestrians ignoring vehicles and red lights step onto (mid-block) crossings",
                 WITH_CROSSINGS),
    Perturbation("stalled", "a vehicle stops in a through lane for 60-120 s; traffic passes it", MULTI_LANE),
    Perturbation("cut_in", "half the cars change lanes assertively into small gaps", MULTI_LANE),
    Perturbation("red_runner", "a third of the vehicles drive through a light red for < 4 s", SIGNALISED),
    Perturbation("hard_brake", "a vehicle with a follower brakes at 5-7 m/s^2, every 6 s", EVERY_FAMILY),
    Perturbation("cones", "rows of cones close one lane of a multi-lane road", MULTI_LANE),
    Perturbation("dense", "every demand rate x1.5", EVERY_FAMILY, demand_scale=1.5),
    Perturbation("dense_x2", "every demand rate x2", EVERY_FAMILY, demand_scale=2.0),
]}


def scaled_demand(demand: Demand, scale: float) -> Demand:
    if scale == 1.0:
        return demand
    return replace(demand, cars_per_hour=demand.cars_per_hour * scale,
                   bicycles_per_hour=demand.bicycles_per_hour * scale,
                   pedestrians_per_hour=demand.pedestrians_per_hour * scale,
                   buses_with_stops_per_hour=demand.buses_with_stops_per_hour * scale,
                   pickups_per_hour=demand.pickups_per_hour * scale)


def _unit(seed: int, key: str) -> float:
    """A uniform number in [0, 1) from (seed, key): the same agent gets the same draw."""
    return int(hashlib.sha1(f"{seed}:{key}".encode()).hexdigest()[:8], 16) / 2 ** 32


# ------------------------------------------------------------------------------------------
# Route-file entries (added to the map's own seeded demand)


def _car_lanes(edge) -> list:
    return [lane for lane in edge.getLanes() if lane.allows("passenger")]


def _through_edges(net, min_length: float = 60.0) -> list:
    """Road edges of two car lanes or more (where a blocked lane can be passed)."""
    out = []
    for edge in net.getEdges():
        if edge.getFunction() or edge.getLength() < min_length:
            continue
        if len(_car_lanes(edge)) >= 2:
            out.append(edge)
    return sorted(out, key=lambda e: e.getID())


MIDBLOCK_WEIGHT = 4.0  # a mid-block crossing draws this many walks for one at a junction


def _crossing_walks(net) -> tuple[list[tuple[str, float, str, float]], np.ndarray]:
    """(from_edge, pos, to_edge, pos) walks that cross one road at one crossing: from one
    crossed edge's sidewalk to its reverse's, both 6 m from the crossing's node (``net`` read
    with ``withInternal=True``, so its crossings are edges); with each walk's draw weight
    (``MIDBLOCK_WEIGHT`` at a mid-block node: one whose road edges come from two nodes)."""
    walks, weights = [], []
    crossings = [e for e in net.getEdges(withInternal=True) if e.getFunction() == "crossing"]
    for crossing in sorted(crossings, key=lambda e: e.getID()):
        edges = list(crossing.getCrossingEdges())
        node_id = crossing.getID()[1:].rsplit("_c", 1)[0]  # ":<node>_c<k>"
        if len(edges) != 2 or not all(e.allows("pedestrian") for e in edges):
            continue

        def near(edge, node_id=node_id):
            if edge.getToNode().getID() == node_id:
                return max(0.5, edge.getLength() - 6.0)
            return min(6.0, edge.getLength() - 0.5)

        a, b = sorted(edges, key=lambda e: e.getID())
        walks.append((a.getID(), near(a), b.getID(), near(b)))
        walks.append((b.getID(), near(b), a.getID(), near(a)))
        node = net.getNode(node_id)
        sides = {e.getFromNode().getID() for e in node.getIncoming() if not e.getFunction()}
        weights += [MIDBLOCK_WEIGHT if len(sides) == 2 else 1.0] * 2
    return walks, np.asarray(weights) / max(sum(weights), 1e-9)


def _standing_vehicle(vehicle_id: str, vtype: str, depart: float, edge, lane, pos: float,
                      stop: str, stop_length: float = 1.0) -> tuple[float, str]:
    """A route-file vehicle that appears at ``pos`` of ``lane`` and stands there (``stop``: the
    <stop>'s duration/until attribute; it ends ``stop_length`` beyond ``pos``), not parked: it
    blocks the lane."""
    return depart, (f'  <vehicle id="{vehicle_id}" type="{vtype}" depart="{depart:.1f}" '
                    f'departLane="{lane.getIndex()}" departPos="{pos:.1f}" departSpeed="0">'
                    f'<route edges="{edge.getID()}"/><stop lane="{lane.getID()}" '
                    f'endPos="{pos + stop_length:.1f}" {stop} parking="false"/></vehicle>')


def route_entries(name: str, net, seed: int, begin_s: float, end_s: float,
                  base_vtypes: str = "") -> tuple[str, list[tuple[float, str]]]:
    """(vType XML, [(depart, XML)]) that ``name`` adds to a map's demand (``base_vtypes``: the
    demand's own vTypes, ``record.VTYPES_XML``)."""
    rng = np.random.default_rng([seed, 7919])
    entries: list[tuple[float, str]] = []
    if name == "jaywalker":
        walks, weights = _crossing_walks(net)
        if not walks:
            return JAYWALKER_VTYPE, []
        t = begin_s + 5.0
        i = 0
        while t < end_s:
            a, pa, b, pb = walks[rng.choice(len(walks), p=weights)]
            entries.append((t, f'  <person id="jaywalker{i}" type="jaywalker" depart="{t:.1f}" '
                               f'departPos="{pa:.1f}"><walk from="{a}" to="{b}" '
                               f'arrivalPos="{pb:.1f}"/></person>'))
            i += 1
            t += float(rng.uniform(4.0, 12.0))
        return JAYWALKER_VTYPE, entries
    if name == "stalled":
        edges = _through_edges(net)
        t, i = begin_s + 15.0, 0
        while edges and t < end_s:
            edge = edges[rng.integers(len(edges))]
            lanes = _car_lanes(edge)
            lane = lanes[rng.integers(len(lanes))]
            pos = float(rng.uniform(0.35, 0.7) * edge.getLength())
            duration = float(rng.uniform(60.0, 120.0))
            entries.append(_standing_vehicle(f"stalled{i}", "stalled_car", t, edge, lane, pos,
                                             f'duration="{duration:.0f}"'))
            i += 1
            t += float(rng.uniform(40.0, 80.0))
        return STALLED_VTYPE, entries
    if name == "cones":
        edges = _through_edges(net, min_length=80.0)
        if not edges:
            return "", []
        picks = rng.choice(len(edges), size=min(3, len(edges)), replace=False)
        k = 0
        for e_index in sorted(int(p) for p in picks):
            edge = edges[e_index]
            lanes = _car_lanes(edge)
            lane = lanes[rng.integers(len(lanes))]
            start = float(rng.uniform(0.3, 0.5) * edge.getLength())
            count = int(rng.integers(5, 9))  # 16-32 m of cones, 4 m apart
            for j in range(count):
                pos = min(start + 4.0 * j, edge.getLength() - 1.0)
                entries.append(_standing_vehicle(f"cone_lane{k}", "cone", begin_s, edge, lane, pos,
                                                 f'until="{end_s + 3600:.0f}"', stop_length=0.5))
                k += 1
        return "", entries
    if name == "red_runner":
        return _red_runner_vtypes(base_vtypes), []
    return "", []


# ------------------------------------------------------------------------------------------
# Recording hooks (libsumo calls while the log is recorded)


@dataclass
class PerturbationHook:
    """What a perturbation does while SUMO runs: on each departed vehicle and at each step.
    ``agents`` lists the ids it perturbed, ``events`` the hard-braking events."""

    name: str
    seed: int
    agents: list[str] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    _braking: dict = field(default_factory=dict)
    _next_brake_s: float = 0.0

    def on_depart(self, sumo, vid: str, vclass: str) -> None:
        if self.name == "cut_in" and vclass == "passenger" and _unit(self.seed, vid) < 0.5:
            for key, value in ASSERTIVE.items():
                sumo.vehicle.setParameter(vid, key, value)
            sumo.vehicle.setTau(vid, 0.6)
            sumo.vehicle.setMinGap(vid, 1.0)
            self.agents.append(vid)
        elif self.name == "red_runner" and _unit(self.seed, vid) < 1 / 3:
            type_id = sumo.vehicle.getTypeID(vid)
            if type_id in RED_RUNNER_BASES:
                sumo.vehicle.setType(vid, f"{type_id}@red_runner")
                self.agents.append(vid)

    def on_step(self, sumo, time_s: float) -> None:
        if self.name != "hard_brake":
            return
        for vid, until in list(self._braking.items()):
            if time_s >= until:
                if vid in sumo.vehicle.getIDList():
                    sumo.vehicle.setSpeedMode(vid, SPEED_MODE_DEFAULT)
                del self._braking[vid]
        if time_s < self._next_brake_s:
            return
        rng = np.random.default_rng([self.seed, int(round(time_s * 10))])
        ids = sorted(sumo.vehicle.getIDList())
        candidates = []
        for vid in ids:
            if vid in self._braking or sumo.vehicle.getVehicleClass(vid) not in ("passenger", "truck", "bus"):
                continue
            if sumo.vehicle.getSpeed(vid) < 7.0:
                continue
            follower, gap = sumo.vehicle.getFollower(vid, 30.0)
            if follower and 0.0 < gap <= 30.0:
                candidates.append((vid, follower, gap))
        if not candidates:
            self._next_brake_s = time_s + 1.0
            return
        vid, follower, gap = candidates[rng.integers(len(candidates))]
        v0 = sumo.vehicle.getSpeed(vid)
        target = float(v0 * rng.uniform(0.0, 0.4))
        decel = float(rng.uniform(5.0, 7.0))
        duration = (v0 - target) / decel
        sumo.vehicle.setSpeedMode(vid, SPEED_MODE_NO_DECEL_LIMIT)
        sumo.vehicle.slowDown(vid, target, duration)
        self._braking[vid] = time_s + duration + 0.5
        self.agents.append(vid)
        self.events.append({"id": vid, "t": round(time_s, 1), "speed": round(v0, 2),
                            "target": round(target, 2), "decel": round(decel, 2), "follower": follower,
                            "gap_m": round(gap, 1)})
        self._next_brake_s = time_s + 6.0

    def record(self, vtype_agents: list[str]) -> dict:
        return {"name": self.name, "version": PERTURB_VERSION,
                "perturbed_agents": sorted(set(self.agents) | set(vtype_agents)), "events": self.events}


def agents_of_types(name: str, agent_types: dict[str, str]) -> list[str]:
    """The ids of the agents a route-file perturbation added (by their vType / id prefix)."""
    if name == "jaywalker":
        return sorted(a for a, t in agent_types.items() if t == "jaywalker")
    if name == "stalled":
        return sorted(a for a, t in agent_types.items() if t == "stalled_car")
    if name == "cones":
        return sorted(a for a in agent_types if a.startswith("cone_lane"))
    return []


# ------------------------------------------------------------------------------------------
# Which mined scenarios the perturbation is part of


def involved(name: str, scenario_rows, objects, meta: dict) -> np.ndarray:
    """For each scenario (rows with ego_id, start_step), whether the perturbation happens near
    its ego in the first ``INVOLVED_WINDOW_STEPS`` steps, within ``INVOLVED_RADIUS_M``
    (``objects``: step, id, x, y, lane of the log):

    - jaywalker: a jaywalker on a crossing, red_runner: a red runner inside a junction,
      hard_brake: a vehicle whose braking event starts in that time; each where the ego is still
      to drive (within ``ON_PATH_M`` of its positions from then to the scenario's end);
    - stalled, cones: the stalled car or a cone on an edge of the ego's route, ahead of it
      (within ``PASSING_PATH_M`` of its path to come: in its lane or the one it passes in);
    - cut_in: an assertive car entering the ego's lane (its lane 1 s before was another);
    - dense, dense_x2: every scenario.
    ``scenario_rows`` also needs ``route_edges`` for stalled and cones."""
    n = len(scenario_rows)
    if PERTURBATIONS[name].demand_scale != 1.0:
        return np.ones(n, dtype=bool)
    perturbed = set(meta.get("perturbed_agents", []))
    out = np.zeros(n, dtype=bool)
    if not perturbed:
        return out
    objects = objects[["step", "id", "x", "y", "lane"]]
    pert = objects[objects["id"].isin(perturbed)]
    lane = pert["lane"].astype(str)
    if name == "jaywalker":
        pert = pert[lane.str.startswith(":") & lane.str.contains("_c")]
    elif name == "red_runner":
        pert = pert[lane.str.startswith(":")]
    elif name == "cut_in":
        before = pert[["step", "id", "lane"]].assign(step=pert["step"] + 10)
        before = before.rename(columns={"lane": "lane_before"})
        pert = pert.merge(before, on=["step", "id"])
        pert = pert[(pert["lane"] != pert["lane_before"]) & ~pert["lane"].astype(str).str.startswith(":")
                    & ~pert["lane_before"].astype(str).str.startswith(":")]
    events = meta.get("events", [])
    egos = set(scenario_rows["ego_id"])
    tracks = {k: (g["step"].to_numpy(), g["x"].to_numpy(), g["y"].to_numpy(), g["lane"].to_numpy())
              for k, g in objects[objects["id"].isin(egos)].groupby("id", sort=False)}
    by_step = {int(k): (g["id"].to_numpy(), g["x"].to_numpy(), g["y"].to_numpy(), g["lane"].to_numpy())
               for k, g in pert.groupby("step", sort=False)}
    braking_at = [(int(round(e["t"] * 10)), e["id"]) for e in events]
    for i, row in enumerate(scenario_rows.itertuples(index=False)):
        lo, hi = int(row.start_step), int(row.start_step) + INVOLVED_WINDOW_STEPS
        if row.ego_id not in tracks:
            continue
        steps, ex, ey, elane = tracks[row.ego_id]
        window = (steps >= lo) & (steps < hi)
        whole = (steps >= lo) & (steps < lo + SCENARIO_STEPS)
        path = np.stack([ex[whole], ey[whole]], axis=1)
        route = set(getattr(row, "route_edges", ()))
        braking = {vid for step, vid in braking_at if lo <= step < hi} if name == "hard_brake" else None
        for step, x, y, lane_now in zip(steps[window], ex[window], ey[window], elane[window], strict=True):
            here = by_step.get(int(step))
            if here is None:
                continue
            ids, px, py, plane = here
            ok = (ids != row.ego_id) & (np.hypot(px - x, py - y) <= INVOLVED_RADIUS_M)
            if braking is not None:
                ok &= np.isin(ids, list(braking))
            if name == "cut_in":
                ok &= plane == lane_now
            else:
                if name in ("stalled", "cones"):
                    ok &= np.isin([str(lane).rsplit("_", 1)[0] for lane in plane], list(route))
                if ok.any():  # where the ego is still to drive (in a lane beside, for a blocked lane)
                    ahead = path[steps[whole] >= step]
                    dx, dy = px[ok, None] - ahead[None, :, 0], py[ok, None] - ahead[None, :, 1]
                    reach = PASSING_PATH_M if name in ("stalled", "cones") else ON_PATH_M
                    ok[np.flatnonzero(ok)[np.hypot(dx, dy).min(axis=1) > reach]] = False
            if ok.any():
                out[i] = True
                break
    return out


# ------------------------------------------------------------------------------------------
# What the recorded traffic did about it (tests, docs/scenarios.md's table)


def reactions(folder, net_file) -> dict:
    """Facts of one perturbed log (``<cache>/logs/<log_id>``) that show SUMO's traffic, the
    logged experts included, reacting to its perturbation; keys depend on the kind."""
    import json
    from pathlib import Path

    import pandas as pd

    folder = Path(folder)
    meta = json.loads((folder / "meta.json").read_text())
    pert = meta.get("perturbation") or {}
    name = pert.get("name", "")
    objects = pd.read_parquet(folder / "objects.parquet",
                              columns=["step", "id", "kind", "x", "y", "heading", "speed", "accel", "length",
                                       "width", "lane", "lane_pos"])
    perturbed = set(pert.get("perturbed_agents", []))
    vehicles = objects[objects["kind"] == 0]
    others = vehicles[~vehicles["id"].isin(perturbed)]
    out: dict = {"perturbation": name, "perturbed_agents": len(perturbed),
                 "objects": int(objects["id"].nunique())}
    if name == "jaywalker":
        walkers = objects[objects["id"].isin(perturbed) & objects["lane"].astype(str).str.contains("_c")]
        out["jaywalker_states_on_crossings"] = int(len(walkers))
        boxes = others[["step", "id", "x", "y", "heading", "speed", "length", "width"]]
        near = walkers[["step", "id", "x", "y"]].merge(boxes, on="step", suffixes=("_p", ""))
        dx, dy = near["x_p"] - near["x"], near["y_p"] - near["y"]
        close = near[np.hypot(dx, dy) < 15.0]
        out["vehicles_slow_near_a_jaywalker"] = int(close[close["speed"] < 3.0]["id"].nunique())
        # a jaywalker inside a vehicle's box (+0.25 m, its own half size): SUMO lets a pedestrian
        # that ignores vehicles walk into a standing one
        along = dx * np.cos(near["heading"]) + dy * np.sin(near["heading"])
        across = -dx * np.sin(near["heading"]) + dy * np.cos(near["heading"])
        inside = (along.abs() < 0.5 * near["length"] + 0.25) & (across.abs() < 0.5 * near["width"] + 0.25)
        out["jaywalker_vehicle_overlaps"] = int(near[inside][["id_p", "id"]].drop_duplicates().shape[0])
    elif name in ("stalled", "cones"):
        blocks = objects[objects["id"].isin(perturbed) & (objects["speed"] < 0.1)]
        passed = set()
        for (_, lane), g in blocks.groupby(["id", "lane"]):
            edge = str(lane).rsplit("_", 1)[0]
            pos, lo, hi = float(g["lane_pos"].median()), int(g["step"].min()), int(g["step"].max())
            on_edge = others[(others["lane"].astype(str).str.rsplit("_", n=1).str[0] == edge)
                             & (others["step"] >= lo) & (others["step"] <= hi)]
            first = on_edge.groupby("id")["lane_pos"].min()
            last = on_edge.groupby("id")["lane_pos"].max()
            passed |= set(first[(first < pos - 5.0) & (last > pos + 5.0)].index)
        out["standing_agents"] = int(blocks["id"].nunique())
        out["vehicles_passing_them"] = len(passed)
    elif name == "cut_in":
        by_id = vehicles.sort_values(["id", "step"])
        lane, before = by_id["lane"].astype(str), by_id["lane"].shift().astype(str)
        changed = ((by_id["id"] == by_id["id"].shift()) & (lane != before) & ~lane.str.startswith(":")
                   & ~before.str.startswith(":"))
        changes = by_id[changed][["id", "step", "lane", "lane_pos", "length"]]
        # the gap a lane change took: bumper to bumper to the nearest vehicle in the new lane
        beside = changes.merge(vehicles[["id", "step", "lane", "lane_pos", "length"]], on=["step", "lane"],
                               suffixes=("", "_o"))
        beside = beside[beside["id"] != beside["id_o"]]
        beside = beside.assign(gap=(beside["lane_pos"] - beside["lane_pos_o"]).abs()
                               - 0.5 * (beside["length"] + beside["length_o"]))
        gap = beside.groupby(["id", "step"])["gap"].min()
        out["lane_change_gap_median_m"] = {}
        for label, ids in (("assertive", perturbed), ("others", set(vehicles["id"]) - perturbed)):
            taken = gap[gap.index.get_level_values("id").isin(ids)]
            out["lane_change_gap_median_m"][label] = round(float(taken.median()), 2) if len(taken) else None
    elif name == "red_runner":
        import sumolib

        net = sumolib.net.readNet(str(net_file), withInternal=True)
        via = {}
        for edge in net.getEdges():
            for conn in edge.getOutgoing().values() if isinstance(edge.getOutgoing(), dict) else []:
                for c in conn:
                    if c.getTLSID() and c.getViaLaneID():
                        via[c.getViaLaneID()] = (c.getTLSID(), c.getTLLinkIndex())
        lights = pd.read_parquet(folder / "lights.parquet").set_index(["step", "tls_id"])["state"]
        by_id = vehicles.sort_values(["id", "step"])
        entering = by_id[(by_id["id"] == by_id["id"].shift()) & by_id["lane"].isin(list(via))
                         & ~by_id["lane"].shift().astype(str).str.startswith(":")]
        red = {"runners": 0, "others": 0}
        for r in entering.itertuples(index=False):
            tls, index = via[r.lane]
            state = lights.get((int(r.step), tls))
            if state is not None and index < len(state) and state[index] in "rR":
                red["runners" if r.id in perturbed else "others"] += 1
        out["junction_entries_on_red"] = red
    elif name == "hard_brake":
        events = pert.get("events", [])
        follower_min, leader_min, gaps = [], [], []
        for e in events:
            s0 = int(round(e["t"] * 10))
            lead = vehicles[(vehicles["id"] == e["id"]) & (vehicles["step"].between(s0, s0 + 30))]
            foll = vehicles[(vehicles["id"] == e["follower"]) & (vehicles["step"].between(s0, s0 + 40))]
            if lead.empty or foll.empty:
                continue
            leader_min.append(float(lead["accel"].min()))
            follower_min.append(float(foll["accel"].min()))
            both = foll[["step", "x", "y", "length"]].merge(lead[["step", "x", "y", "length"]], on="step",
                                                            suffixes=("_f", "_l"))
            centre = np.hypot(both["x_f"] - both["x_l"], both["y_f"] - both["y_l"])
            bumper_gap = centre - 0.5 * (both["length_f"] + both["length_l"])
            gaps.append(float(bumper_gap.min()) if len(both) else np.nan)
        out["events"] = len(events)
        out["leader_min_accel_median"] = round(float(np.median(leader_min)), 2) if leader_min else None
        out["follower_min_accel_median"] = round(float(np.median(follower_min)), 2) if follower_min else None
        out["follower_gap_min_m"] = round(float(np.nanmin(gaps)), 2) if gaps else None
        out["follower_collisions"] = int(np.sum(np.asarray(gaps) < 0.0))
    else:
        out["object_states"] = int(len(objects))
    return out


def summarise_reactions(cache, log_ids):
    """One row per perturbation kind over the perturbed logs among ``log_ids``: how many logs and
    perturbing agents, and what the traffic did about them (``reactions``), in words."""
    import json
    from pathlib import Path

    import pandas as pd

    cache = Path(cache)
    facts: dict[str, list[dict]] = {}
    for log_id in log_ids:
        folder = cache / "logs" / log_id
        meta = json.loads((folder / "meta.json").read_text())
        name = (meta.get("perturbation") or {}).get("name")
        if name:
            net_file = cache / "maps" / meta["map_id"] / "net.net.xml"
            facts.setdefault(name, []).append(reactions(folder, net_file))
    rows = []
    for name in [n for n in PERTURBATIONS if n in facts]:
        f = facts[name]

        def total(key, items=f):
            return sum(x[key] for x in items)

        if name == "jaywalker":
            what = (f"{total('vehicles_slow_near_a_jaywalker')} vehicles slowed below 3 m/s within 15 m of a "
                    f"jaywalker on a crossing; {total('jaywalker_vehicle_overlaps')} jaywalker-vehicle "
                    "pairs overlapped (a jaywalker walking into a car)")
        elif name in ("stalled", "cones"):
            what = (f"{total('standing_agents')} standing in a lane, "
                    f"{total('vehicles_passing_them')} vehicles passed them "
                    "(from behind to ahead while they stood)")
        elif name == "cut_in":
            gaps = {k: np.median([x["lane_change_gap_median_m"][k] for x in f
                                  if x["lane_change_gap_median_m"][k] is not None])
                    for k in ("assertive", "others")}
            what = (f"median gap to the nearest car in the lane changed into: assertive "
                    f"{gaps['assertive']:.1f} m, others {gaps['others']:.1f} m")
        elif name == "red_runner":
            red = {k: sum(x["junction_entries_on_red"][k] for x in f) for k in ("runners", "others")}
            what = f"junction entries on red: runners {red['runners']}, others {red['others']}"
        elif name == "hard_brake":
            lead = np.median([x["leader_min_accel_median"] for x in f
                              if x["leader_min_accel_median"] is not None])
            foll = np.median([x["follower_min_accel_median"] for x in f
                              if x["follower_min_accel_median"] is not None])
            gap = min(x["follower_gap_min_m"] for x in f if x["follower_gap_min_m"] is not None)
            what = (f"{total('events')} braking events; median peak deceleration: braking vehicle "
                    f"{lead:.1f}, its follower {foll:.1f} m/s^2; smallest follower gap {gap:.1f} m; "
                    f"{total('follower_collisions')} followers ran into the braking car")
        else:
            what = f"{total('objects') / len(f):.0f} objects a log"
        rows.append({"perturbation": name, "logs": len(f), "perturbing_agents": total("perturbed_agents"),
                     "what_the_traffic_did": what})
    return pd.DataFrame(rows)
