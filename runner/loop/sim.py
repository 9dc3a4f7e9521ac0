"""One libsumo session per scenario: the logged traffic around a simulated ego.

SUMO time ``(start_step + tick) * 0.1`` is the scenario's ``tick``. The session starts one step
before tick 0 so that everything present at tick 0 is inserted by the first ``simulationStep``.

Modes:
- ``non-reactive`` (default): every tick each logged agent within ``REPLAY_RADIUS_M`` of the ego
  is placed at its logged state (``vehicle.moveToXY`` keepRoute=2 + ``setSpeed``), added on
  its first appearance and removed when it leaves the log or that radius; traffic lights follow the log
  (``trafficlight.setRedYellowGreenState``).
- ``reactive``: vehicles and bicycles are inserted at their exact logged state (lane position,
  speed, logged route and vType) when they appear in the log, then driven by SUMO's models
  (car following, yielding, lane changes); traffic lights run SUMO's programs, synchronised to
  the logged phase at tick 0. Static objects are replayed from the log in both modes (a parked
  car must not drive off).

Pedestrians are not put into SUMO: they come from the log in both modes (observation, history,
metrics). Remote-controlling persons (person.moveToXY every tick) crashed SUMO 1.28 (SIGSEGV
inside simulationStep) on the smoke grid and arterial maps, so reactive vehicles do not yield to
them; SUMO's pedestrian model is the log's own anyway. Trains (vClass rail*) are log-only too:
moving one with moveToXY crashes SUMO 1.28 the same way (Wildau's regional trains).

The ego is the SUMO vehicle ``EGO_ID``, moved to its simulated pose every tick (moveToXY
keepRoute=2, speed mode 0, lane changes off), so reactive agents follow it and yield to it.
SUMO positions are front bumpers; the project's are box centres: converted here.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.errors import MbappeError
from mbappe.types import DT, AgentKind, EgoState, heading_to_sumo_angle, sumo_angle_to_heading
from runner.loop.agent_modes import AGENT_MODES, AGENT_PROFILES
from runner.loop.logdata import ScenarioLog

log = logging.getLogger(__name__)

EGO_ID = "__ego__"
REPLAY_RADIUS_M = 100.0  # non-reactive: logged agents within this of the ego are put into SUMO (as observed)



class SumoError(RuntimeError):
    """SUMO failed (the scenario is recorded as failed)."""


@dataclass(frozen=True)
class AgentFrame:
    """Every other object at one tick (struct of arrays, box centres)."""

    ids: np.ndarray  # (N,) object
    kind: np.ndarray  # (N,) int8
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray

    @classmethod
    def from_table(cls, table: pd.DataFrame) -> AgentFrame:
        return cls(ids=table["id"].to_numpy(object), kind=table["kind"].to_numpy(np.int8),
                   x=table["x"].to_numpy(float), y=table["y"].to_numpy(float),
                   heading=table["heading"].to_numpy(float), speed=table["speed"].to_numpy(float),
                   length=table["length"].to_numpy(float), width=table["width"].to_numpy(float))

    @classmethod
    def concat(cls, frames: list[AgentFrame]) -> AgentFrame:
        return cls(*[np.concatenate([getattr(f, name) for f in frames]) for name in
                     ("ids", "kind", "x", "y", "heading", "speed", "length", "width")])


@dataclass(frozen=True)
class _Record:
    id: str
    kind: int
    x: float
    y: float
    heading: float
    speed: float
    length: float
    width: float
    lane: str
    edge: str


def _split_by_tick(objects: pd.DataFrame) -> tuple[dict[int, AgentFrame], dict[int, list[_Record]]]:
    """Per tick, the logged objects as an AgentFrame (arrays) and as plain records (for the
    per-agent SUMO calls): converted once, iterating pandas rows every tick is too slow."""
    objects = objects.sort_values(["tick", "id"], kind="stable")
    ticks = objects["tick"].to_numpy(np.int64)
    columns = {c: objects[c].to_numpy(float) for c in ("x", "y", "heading", "speed", "length", "width")}
    ids = objects["id"].astype(object).to_numpy()
    kind = objects["kind"].to_numpy(np.int8)
    text = {c: np.array([v if isinstance(v, str) else "" for v in objects[c].astype(object)], dtype=object)
            for c in ("lane", "edge")}
    frames, records = {}, {}
    bounds = np.flatnonzero(np.diff(ticks)) + 1
    for rows in np.split(np.arange(len(ticks)), bounds) if len(ticks) else []:
        tick = int(ticks[rows[0]])
        sl = slice(int(rows[0]), int(rows[-1]) + 1)
        frames[tick] = AgentFrame(ids[sl], kind[sl], *(columns[c][sl] for c in
                                                       ("x", "y", "heading", "speed", "length", "width")))
        records[tick] = [_Record(*values) for values in zip(
            ids[sl].tolist(), kind[sl].tolist(), *(columns[c][sl].tolist() for c in
                                                   ("x", "y", "heading", "speed", "length", "width")),
            text["lane"][sl].tolist(), text["edge"][sl].tolist(), strict=True)]
    return frames, records


def _move_to_xy(vehicle_id: str, x: float, y: float, angle: float, keep_route: int) -> None:
    """``vehicle.moveToXY`` that first searches lanes within 5 m only: the default 100 m search
    cost 1.3 ms a call on a grid map (18x more); an object off every lane falls back to it."""
    import libsumo

    try:
        libsumo.vehicle.moveToXY(vehicle_id, "", -1, float(x), float(y), float(angle), keepRoute=keep_route,
                                 matchThreshold=5.0)
    except libsumo.TraCIException:
        libsumo.vehicle.moveToXY(vehicle_id, "", -1, float(x), float(y), float(angle), keepRoute=keep_route)


def _text(value) -> str:
    """A string column value ('' for missing)."""
    return value if isinstance(value, str) else ""


def _front(x, y, heading, length):
    return x + 0.5 * length * np.cos(heading), y + 0.5 * length * np.sin(heading)


def _vtype_definitions(map_dir: Path) -> list[ET.Element]:
    """The <vType> elements of the map's demand/additional files (car-following parameters)."""
    found: list[ET.Element] = []
    for path in sorted(map_dir.glob("*.xml")):
        if path.name.endswith(".net.xml"):
            continue
        try:
            root = ET.parse(path).getroot()
        except (ET.ParseError, OSError):
            continue
        found.extend(root.iter("vType"))
    return found


def _perturbing_agents(scenario) -> set[str]:
    """The ids a perturbed log's meta lists (``perturbation.perturbed_agents``); none elsewhere."""
    import json

    if not getattr(scenario, "perturbation", ""):
        return set()
    try:
        meta = json.loads((Path(scenario.log_dir) / "meta.json").read_text())
    except (OSError, ValueError):
        return set()
    return set((meta.get("perturbation") or {}).get("perturbed_agents", []))


class SumoSession:
    """A libsumo simulation of one scenario; use as a context manager (always closed)."""

    def __init__(self, log_data: ScenarioLog, agents_mode: str = "non-reactive", seed: int = 0,
                 work_dir: str | Path | None = None):
        if agents_mode not in AGENT_MODES:
            raise MbappeError(f"unknown agents mode '{agents_mode}' (choose from {', '.join(AGENT_MODES)})")
        self.log = log_data
        self.mode, _, self.profile = agents_mode.partition(":")  # "reactive", "assertive"
        self.seed = int(seed)
        self.work_dir = Path(work_dir) if work_dir is not None else None
        self.tick = -1
        self._started = False
        self._frames_by_tick, self._records_by_tick = _split_by_tick(log_data.objects)
        self._lights_by_tick = {int(t): dict(zip(g["tls_id"], g["state"], strict=False))
                                for t, g in log_data.lights.groupby("tick", sort=True)}
        agents = log_data.agents.set_index("id")
        self._agent_info = agents
        self._in_sumo: set[str] = set()  # agents we placed or inserted that SUMO holds
        self._driven: set[str] = set()  # reactive: agents handed to SUMO's models
        self._released: set[str] = set()  # reactive: every agent ever handed to SUMO
        self._route_count = 0
        self._box: dict[str, tuple[int, float, float]] = {}  # driven agent -> kind, length, width
        self._ego_route: list[str] = []
        self._vtypes: set[str] = set()
        self._known_vtypes: set[str] = set()
        self.rejected: dict[str, str] = {}  # agent id -> why SUMO refused it (kept log-only)
        self._ego_xy: tuple[float, float] | None = None  # the ego's centre as last placed
        # Trains stay in the log only: moveToXY of a rail vehicle (Wildau's 135 m regional
        # trains) crashes SUMO 1.28 in its next simulationStep (SIGSEGV); no road user shares
        # their lanes, so SUMO loses nothing it would simulate.
        vclass = agents["vclass"].astype(str) if "vclass" in agents else pd.Series(dtype=str)
        self.log_only: set[str] = set(agents.index[vclass.str.startswith("rail").to_numpy()])
        # The agents a perturbation made or changed (stalled cars, red runners, assertive cars,
        # hard brakers: sumo_scenarios/perturb.py) keep their logged behaviour in reactive runs
        # too, as interPlan's edited agents do: handed to SUMO they would drive on as ordinary
        # drivers (the route-file stops and vTypes of the recording are not in the closed loop).
        self.log_only |= _perturbing_agents(log_data.scenario) & set(agents.index)

    # --- lifecycle ----------------------------------------------------------------------------
    def __enter__(self) -> SumoSession:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        import libsumo

        scenario = self.log.scenario
        begin = max(scenario.start_step - 1, 0) * DT
        args = ["sumo", "-n", self.log.net_file, "--step-length", f"{DT}", "--no-step-log", "true",
                "--begin", f"{begin:.1f}", "--seed", str(self.seed), "--no-warnings", "true",
                "--collision.action", "none", "--time-to-teleport", "-1", "--ignore-route-errors", "true",
                "--duration-log.disable", "true", "--device.rerouting.probability", "0"]
        additional = self._write_vtypes()
        if additional is not None:
            args += ["-a", str(additional)]
        try:
            libsumo.start(args)
        except Exception as exc:  # libsumo raises TraCIException or a plain error on a bad net
            raise SumoError(f"SUMO did not start on {self.log.net_file}: {exc}") from exc
        self._started = True
        self._known_vtypes = set(libsumo.vehicletype.getIDList())

    def close(self) -> None:
        if self._started:
            import libsumo

            try:
                libsumo.close()
            except Exception:  # closing must never mask the real error
                log.debug("libsumo.close failed", exc_info=True)
            self._started = False

    def _write_vtypes(self) -> Path | None:
        """Copy the map's vType definitions into a small additional file (no demand)."""
        if self.work_dir is None:
            return None
        elements = _vtype_definitions(Path(self.log.net_file).parent)
        if not elements:
            return None
        seen, root = set(), ET.Element("additional")
        for element in elements:
            if element.get("id") in seen:
                continue
            seen.add(element.get("id"))
            root.append(element)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        path = self.work_dir / "vtypes.add.xml"
        ET.ElementTree(root).write(path)
        return path

    # --- helpers ------------------------------------------------------------------------------
    def _vtype_for(self, type_id: str, vclass: str, kind: int, length: float, width: float) -> str:
        """A vType of the logged type with the logged box (copied when the size differs)."""
        import libsumo

        base = type_id if type_id in self._known_vtypes else (
            "DEFAULT_BIKETYPE" if kind == AgentKind.BICYCLE else "DEFAULT_VEHTYPE")
        same_size = (base in self._known_vtypes and
                     abs(libsumo.vehicletype.getLength(base) - length) < 0.01 and
                     abs(libsumo.vehicletype.getWidth(base) - width) < 0.01)
        if same_size and base == type_id:
            return base
        name = f"{type_id or base}@{length:.2f}x{width:.2f}"
        if name not in self._vtypes:
            libsumo.vehicletype.copy(base, name)
            libsumo.vehicletype.setLength(name, float(length))
            libsumo.vehicletype.setWidth(name, float(width))
            if vclass and base != type_id:
                try:
                    libsumo.vehicletype.setVehicleClass(name, vclass)
                except libsumo.TraCIException:
                    pass
            self._vtypes.add(name)
        return name

    def _profiled(self, vtype: str) -> str:
        """A copy of ``vtype`` with the session's driver profile (``AGENT_PROFILES``)."""
        import libsumo

        name = f"{vtype}#{self.profile}"
        if name not in self._vtypes:
            libsumo.vehicletype.copy(vtype, name)
            for key, value in AGENT_PROFILES[self.profile].items():
                if "." not in key:  # model parameters go on each vehicle (_add_vehicle)
                    getattr(libsumo.vehicletype, f"set{key[0].upper()}{key[1:]}")(name, float(value))
            self._vtypes.add(name)
        return name

    def _info(self, agent_id: str):
        return self._agent_info.loc[agent_id] if agent_id in self._agent_info.index else None

    def _logged_route(self, agent_id: str) -> list[str]:
        info = self._info(agent_id)
        if info is None or info["route"] is None:
            return []
        return [str(edge) for edge in info["route"]]

    def _route_from(self, agent_id: str, edge: str, lane: str, road_map) -> list[str]:
        """The logged route cut to start at the agent's current edge (internal lane: the edge
        before the junction)."""
        route = self._logged_route(agent_id)
        start_edge = edge
        if lane.startswith(":") and road_map is not None:
            connection = road_map.connection_via(lane)
            start_edge = connection.from_lane.rsplit("_", 1)[0] if connection is not None else ""
        if start_edge in route:
            return route[route.index(start_edge):]
        if start_edge and not start_edge.startswith(":"):
            return [start_edge]
        return route[:1]

    def _add_vehicle(self, agent_id: str, row, route: list[str], driven: bool) -> None:
        import libsumo

        info = self._info(agent_id)
        type_id = str(info["type_id"]) if info is not None else ""
        vclass = str(info["vclass"]) if info is not None else ""
        vtype = self._vtype_for(type_id, vclass, int(row.kind), float(row.length), float(row.width))
        route_id = self._new_route_id(agent_id)
        if driven and self.profile:
            vtype = self._profiled(vtype)
        libsumo.route.add(route_id, route)
        libsumo.vehicle.add(agent_id, route_id, vtype, depart="now",
                            departSpeed=f"{max(float(row.speed), 0.0)}", departLane="best", departPos="base")
        if not driven:
            libsumo.vehicle.setSpeedMode(agent_id, 0)
            libsumo.vehicle.setLaneChangeMode(agent_id, 0)
        elif self.profile and int(row.kind) == AgentKind.VEHICLE:
            for key, value in AGENT_PROFILES[self.profile].items():
                if key.startswith("laneChangeModel."):
                    libsumo.vehicle.setParameter(agent_id, key, f"{value:g}")
        fx, fy = _front(row.x, row.y, row.heading, row.length)
        # moveToXY before insertion inserts exactly there (no insertion-gap checks): keepRoute=1
        # keeps a driven vehicle on its route, 2 lets a replayed one sit anywhere.
        _move_to_xy(agent_id, fx, fy, heading_to_sumo_angle(row.heading), 1 if driven else 2)
        if not driven:
            libsumo.vehicle.setSpeed(agent_id, float(row.speed))

    # --- per tick -----------------------------------------------------------------------------
    def place_ego(self, ego: EgoState, length: float, route_edges, first: bool = False) -> None:
        import libsumo

        fx, fy = _front(ego.x, ego.y, ego.heading, length)
        angle = float(heading_to_sumo_angle(ego.heading))
        self._ego_xy = (float(ego.x), float(ego.y))
        if first:
            self._ego_route = [e for e in route_edges if e]
            if not self._ego_route:
                ticks = self.log.ego_track["tick"] == 0
                self._ego_route = [str(self.log.ego_track.loc[ticks, "edge"].iloc[0])]
            self._add_ego(ego.speed, length)
        try:
            _move_to_xy(EGO_ID, fx, fy, angle, 2)
        except libsumo.TraCIException:
            # SUMO dropped the ego (moved past the end of its route onto a dead end): add it again.
            self._add_ego(ego.speed, length)
            _move_to_xy(EGO_ID, fx, fy, angle, 2)
        libsumo.vehicle.setSpeed(EGO_ID, float(max(ego.speed, 0.0)))

    def _add_ego(self, speed: float, length: float) -> None:
        import libsumo

        vtype = self._vtype_for(self.log.ego_type_id, "passenger", int(AgentKind.VEHICLE), length,
                                self.log.vehicle.width)
        route_id = self._new_route_id("ego")
        libsumo.route.add(route_id, list(self._ego_route))
        libsumo.vehicle.add(EGO_ID, route_id, vtype, depart="now", departSpeed=f"{max(speed, 0.0)}")
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)
        libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)

    def _new_route_id(self, name: str) -> str:
        self._route_count += 1
        return f"__r{self._route_count}_{name}"

    def _place_logged(self, agent_id: str, row: _Record, driven: bool, road_map) -> None:
        """Insert an agent on its first appearance, else move a replayed one to its logged state."""
        import libsumo

        if agent_id in self._in_sumo:
            fx, fy = _front(row.x, row.y, row.heading, row.length)
            try:
                _move_to_xy(agent_id, fx, fy, heading_to_sumo_angle(row.heading), 2)
                libsumo.vehicle.setSpeed(agent_id, float(row.speed))
                return
            except libsumo.TraCIException:
                self._in_sumo.discard(agent_id)  # SUMO dropped it (end of a dead end): add it again
        route = self._route_from(agent_id, row.edge, row.lane, road_map)
        if not route:
            raise SumoError("no route")
        try:
            self._add_vehicle(agent_id, row, route, driven)
        except libsumo.TraCIException:
            try:  # a half-added vehicle would be inserted later at its route start: remove it
                libsumo.vehicle.remove(agent_id)
            except libsumo.TraCIException:
                pass
            raise
        self._in_sumo.add(agent_id)
        if driven:
            self._driven.add(agent_id)
            self._released.add(agent_id)
            self._box[agent_id] = (int(row.kind), float(row.length), float(row.width))
            # Read back once per tick for all driven vehicles (getAllSubscriptionResults).
            c = libsumo.constants
            libsumo.vehicle.subscribe(agent_id, [c.VAR_POSITION, c.VAR_ANGLE, c.VAR_SPEED])

    def prepare_tick(self, tick: int, road_map=None) -> None:
        """Set the logged agents and lights for ``tick`` (executed by the next ``step``)."""
        import libsumo

        records = self._records_by_tick.get(tick, [])
        if self.mode == "non-reactive" and self._ego_xy is not None:
            # Nothing of a replayed agent is read back from SUMO (observation, history and
            # metrics take the log's own): only those near the ego are worth a moveToXY. On a
            # city (Bologna: ~900 objects a tick at 0.12 ms each) this was half of a tick's time.
            ex, ey = self._ego_xy
            records = [r for r in records if (r.x - ex) ** 2 + (r.y - ey) ** 2 <= REPLAY_RADIUS_M ** 2]
        present = {r.id for r in records}
        for row in records:
            agent_id = row.id
            if agent_id in self.rejected or row.kind == AgentKind.PEDESTRIAN or agent_id in self.log_only:
                continue  # pedestrians and trains: log only (see the module docstring)
            if agent_id in self._driven or (agent_id in self._released and agent_id not in self._in_sumo):
                continue  # SUMO drives it, or already drove it to the end of its route
            driven = self.mode == "reactive" and row.kind != AgentKind.STATIC
            try:
                self._place_logged(agent_id, row, driven, road_map)
            except (libsumo.TraCIException, SumoError) as exc:
                # SUMO refused this agent (e.g. no usable route): it stays in the log only.
                self.rejected[agent_id] = str(exc)
                self._in_sumo.discard(agent_id)
                self._driven.discard(agent_id)
        # Replayed agents that left the log leave the simulation.
        for agent_id in list(self._in_sumo - self._driven - present):
            try:
                libsumo.vehicle.remove(agent_id)
            except libsumo.TraCIException:
                pass
            self._in_sumo.discard(agent_id)
        states = self._lights_by_tick.get(tick, {})
        if self.mode == "non-reactive":
            for tls_id, state in states.items():
                libsumo.trafficlight.setRedYellowGreenState(tls_id, state)
        elif tick == 0:
            self._sync_programs(states)

    def _sync_programs(self, states: dict[str, str]) -> None:
        """Reactive: start each SUMO program in the logged phase, with the logged time left."""
        import libsumo

        for tls_id, state in states.items():
            try:
                logic = libsumo.trafficlight.getAllProgramLogics(tls_id)
                program_id = libsumo.trafficlight.getProgram(tls_id)
                logic = next((lg for lg in logic if lg.programID == program_id), logic[0] if logic else None)
                if logic is None:
                    continue
                matches = [i for i, phase in enumerate(logic.phases) if phase.state == state]
                if not matches:
                    continue
                phase = matches[0]
                elapsed = self.log.tls_elapsed.get(tls_id, 0) * DT
                libsumo.trafficlight.setPhase(tls_id, phase)
                left = max(float(logic.phases[phase].duration) - elapsed, DT)
                libsumo.trafficlight.setPhaseDuration(tls_id, left)
            except libsumo.TraCIException:
                log.debug("cannot synchronise tls %s", tls_id, exc_info=True)

    def step(self) -> None:
        import libsumo

        try:
            libsumo.simulationStep()
        except Exception as exc:
            raise SumoError(f"SUMO step failed at tick {self.tick + 1}: {exc}") from exc
        self.tick += 1
        if self.mode == "reactive":
            # Driven vehicles SUMO has removed (arrived, teleported away) are gone for good.
            alive = set(libsumo.vehicle.getIDList())
            self._driven &= alive
            self._in_sumo = {a for a in self._in_sumo if a in alive}

    # --- reading the state back ---------------------------------------------------------------
    def logged_frame(self, tick: int) -> AgentFrame:
        frame = self._frames_by_tick.get(tick)
        return frame if frame is not None else AgentFrame.from_table(self.log.objects.iloc[:0])

    def agent_frame(self, tick: int) -> AgentFrame:
        """The other agents at ``tick`` as simulated: the log (non-reactive), or SUMO's driven
        vehicles plus the replayed objects (reactive)."""
        logged = self.logged_frame(tick)
        if self.mode == "non-reactive" or not self._driven:
            return logged
        import libsumo

        c = libsumo.constants
        results = libsumo.vehicle.getAllSubscriptionResults()
        ids = sorted(a for a in self._driven if a in results)
        box = np.array([self._box[a] for a in ids], dtype=float).reshape(-1, 3)
        kind = box[:, 0].astype(np.int8)
        length, width = box[:, 1], box[:, 2]
        pos = np.array([results[a][c.VAR_POSITION] for a in ids], dtype=float).reshape(-1, 2)
        angle = np.array([results[a][c.VAR_ANGLE] for a in ids], dtype=float)
        speed = np.array([results[a][c.VAR_SPEED] for a in ids], dtype=float)
        heading = sumo_angle_to_heading(angle)
        cx = pos[:, 0] - 0.5 * length * np.cos(heading)
        cy = pos[:, 1] - 0.5 * length * np.sin(heading)
        driven = AgentFrame(np.array(ids, dtype=object), kind, cx, cy, np.asarray(heading, float), speed,
                            length, width)
        keep = ~np.isin(logged.ids, ids)
        replayed = AgentFrame(*[getattr(logged, n)[keep] for n in
                                ("ids", "kind", "x", "y", "heading", "speed", "length", "width")])
        return AgentFrame.concat([driven, replayed])

    def light_states(self, tick: int) -> dict[str, str]:
        if self.mode == "non-reactive":
            return dict(self._lights_by_tick.get(tick, {}))
        import libsumo

        return {tls: libsumo.trafficlight.getRedYellowGreenState(tls)
                for tls in libsumo.trafficlight.getIDList()}

    def ego_sumo_pose(self) -> tuple[float, float]:
        import libsumo

        return libsumo.vehicle.getPosition(EGO_ID)
