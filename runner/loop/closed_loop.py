"""The closed loop of one scenario: SUMO session, observation, planner, controller, history.

One tick (see docs/runner.md): ``ObservationBuilder.build`` -> ``planner.plan`` (timed, checked)
-> ``controller.step`` -> ``SumoSession.place_ego`` / ``prepare_tick`` -> ``SumoSession.step``
-> the agents' new states are read back (``agent_frame``) and recorded.
"""

from __future__ import annotations

import random
import signal
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from mbappe.control import make_controller
from mbappe.errors import MbappeError
from mbappe.history import AGENT_COLUMNS, EGO_COLUMNS, LIGHT_COLUMNS, PLANNER_COLUMNS, SimulationHistory
from mbappe.map.roadmap import RoadMap
from mbappe.planning import Planner, make_planner
from mbappe.types import DT, EgoState, Observation, PlannerContext, Trajectory
from runner.loop.logdata import ScenarioLog, load_scenario_log
from runner.loop.observation import DEFAULT_RADIUS, ObservationBuilder
from runner.loop.plan_record import PlanRecorder
from runner.loop.sim import AGENT_MODES, AgentFrame, SumoError, SumoSession
from sumo_scenarios.schema import Scenario


@dataclass(frozen=True)
class RunConfig:
    agents: str = "non-reactive"  # or "reactive"
    controller: str = "lqr"  # or "perfect"
    seed: int = 0
    planner_timeout: float | None = None  # s per plan() call; None: no limit
    max_ticks: int | None = None  # stop after this many planner calls (partial runs)
    radius: float = DEFAULT_RADIUS  # m, agents in the observation
    planner_options: dict[str, Any] = field(default_factory=dict)
    record_tree: bool = False  # MBAPPE's tree per tick for the viewer (or MBAPPE_RECORD_TREE=1)

    def __post_init__(self):
        if self.agents not in AGENT_MODES:
            raise MbappeError(f"unknown agents mode '{self.agents}' (choose from {', '.join(AGENT_MODES)})")
        if self.planner_timeout is not None and self.planner_timeout <= 0:
            raise MbappeError(f"planner timeout must be positive, got {self.planner_timeout}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class PlannerFailure(RuntimeError):
    """The planner raised, returned an unusable trajectory, or ran past its time limit."""


class PlannerTimeout(PlannerFailure):
    pass


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch = sys.modules.get("torch")  # only when a planner already uses it
    if torch is not None:
        torch.manual_seed(seed)


@contextmanager
def _time_limit(seconds: float | None, tick: int):
    """Interrupt a plan() call that runs past ``seconds`` (SIGALRM; main thread only). Calls
    that block inside C code are caught when they return, by the elapsed-time check."""
    if seconds is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_alarm(signum, frame):
        raise PlannerTimeout(f"planner exceeded the {seconds:g} s time limit at tick {tick}")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _checked_trajectory(result, tick: int) -> Trajectory:
    if not isinstance(result, Trajectory):
        raise PlannerFailure(f"planner returned {type(result).__name__} at tick {tick}, not a Trajectory")
    try:
        result.validate()
    except ValueError as exc:
        raise PlannerFailure(f"planner returned an invalid trajectory at tick {tick}: {exc}") from exc
    if abs(float(result.time[0])) > 1e-6 or float(result.time[-1]) < DT - 1e-9:
        raise PlannerFailure(f"planner trajectory at tick {tick} must start at t=0 and reach t>=0.1 s "
                             f"(got {float(result.time[0]):g}..{float(result.time[-1]):g})")
    return result


def _frame_rows(tick: int, frame: AgentFrame) -> dict[str, np.ndarray]:
    return {"tick": np.full(frame.ids.shape[0], tick, dtype=np.int64), "id": frame.ids, "kind": frame.kind,
            "x": frame.x, "y": frame.y, "heading": frame.heading, "speed": frame.speed,
            "length": frame.length, "width": frame.width}


def _table(rows: list[dict[str, np.ndarray]], columns: list[str]) -> pd.DataFrame:
    if not rows:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in columns})
    return pd.DataFrame({c: np.concatenate([r[c] for r in rows]) for c in columns})


def _light_rows(tick: int, lights) -> dict[str, np.ndarray]:
    return {"tick": np.full(lights.state.shape[0], tick, dtype=np.int64), "from_lane": lights.from_lane,
            "via_lane": lights.via_lane, "to_lane": lights.to_lane, "state": lights.state}


def _ego_from_row(tick: int, row) -> EgoState:
    return EgoState(time=tick * DT, x=float(row["x"]), y=float(row["y"]), heading=float(row["heading"]),
                    speed=float(row["speed"]), acceleration=float(row["acceleration"]),
                    steering=float(row["steering"]), yaw_rate=float(row["yaw_rate"]))


class ClosedLoop:
    """State of one closed-loop simulation (used by ``run_scenario`` and ``collect_observations``)."""

    def __init__(self, scenario: Scenario, config: RunConfig, log_data: ScenarioLog | None = None,
                 road_map: RoadMap | None = None):
        self.scenario = scenario
        self.config = config
        self.log = log_data if log_data is not None else load_scenario_log(scenario)
        self.road_map = road_map if road_map is not None else RoadMap.load(self.log.net_file)
        self.expert_table = self.log.expert_table()
        self.expert = self.log.expert_trajectory()
        self.vehicle = self.log.vehicle
        self.route_edges = tuple(scenario.route_edges) or tuple(dict.fromkeys(
            e for e in self.log.ego_track["edge"].astype(str) if e and not e.startswith(":")))
        last = self.expert_table.iloc[-1]
        self.goal = np.array([last["x"], last["y"], last["heading"]], dtype=float)
        self.builder = ObservationBuilder(self.road_map, self.route_edges, self.goal, self.vehicle,
                                          radius=config.radius)
        self._tmp = tempfile.TemporaryDirectory(prefix="mbappe-sumo-")
        self.session = SumoSession(self.log, config.agents, config.seed, work_dir=self._tmp.name)
        first = self.expert_table.iloc[0]
        self.ego = _ego_from_row(0, first)
        self.tick = 0
        self.ego_rows: list[np.ndarray] = []
        self.agent_rows: list[dict[str, np.ndarray]] = []
        self.light_rows: list[dict[str, np.ndarray]] = []
        self.lights_now: dict[str, str] = {}

    @property
    def num_ticks(self) -> int:
        total = self.log.num_ticks
        if self.config.max_ticks is not None:
            total = min(total, int(self.config.max_ticks))
        return total

    def planner_context(self, options: dict[str, Any] | None = None) -> PlannerContext:
        return PlannerContext(scenario_id=self.scenario.scenario_id, road_map=self.road_map,
                              route_edges=self.route_edges, vehicle=self.vehicle, expert=self.expert,
                              seed=self.config.seed, logged_agents=self.log.logged_agents(),
                              options=dict(options or {}), controller=self.config.controller)

    # --- the loop -----------------------------------------------------------------------------
    def start(self) -> None:
        # History before tick 0 is the log's.
        for tick in range(-self.builder.history_steps, 0):
            self.builder.add_frame(tick, self.session.logged_frame(tick))
            row = self.log.ego_track[self.log.ego_track["tick"] == tick]
            if len(row):
                r = row.iloc[0]
                self.builder.add_ego(tick, float(r["x"]), float(r["y"]), float(r["heading"]),
                                     float(r["speed"]))
        self.session.start()
        self.session.place_ego(self.ego, self.vehicle.length, self.route_edges, first=True)
        self.session.prepare_tick(0, self.road_map)
        self.session.step()
        self._record_tick(0)

    def _record_tick(self, tick: int) -> None:
        frame = self.session.agent_frame(tick)
        self.builder.add_frame(tick, frame)
        e = self.ego
        self.builder.add_ego(tick, e.x, e.y, e.heading, e.speed)
        self.ego_rows.append(np.array([tick, e.x, e.y, e.heading, e.speed, e.acceleration, e.steering,
                                       e.yaw_rate], dtype=float))
        self.agent_rows.append(_frame_rows(tick, frame))
        self.lights_now = self.session.light_states(tick)
        self._lights_obs = self.builder.lights.expand(self.lights_now)
        self.light_rows.append(_light_rows(tick, self._lights_obs))

    def observation(self) -> Observation:
        return self.builder.build(self.tick, self.ego, self._lights_obs)

    def advance(self, next_ego: EgoState) -> None:
        """Put the ego at its new state, step SUMO one tick, record."""
        self.ego = next_ego
        self.tick += 1
        try:
            self.session.place_ego(self.ego, self.vehicle.length, self.route_edges)
            self.session.prepare_tick(self.tick, self.road_map)
            self.session.step()
        except SumoError:
            raise
        except Exception as exc:  # libsumo's TraCIException / FatalTraCIError (SUMO died or refused)
            raise SumoError(f"SUMO failed at tick {self.tick}: {type(exc).__name__}: {exc}") from exc
        self._record_tick(self.tick)

    def close(self) -> None:
        self.session.close()
        self._tmp.cleanup()

    def history(self, plan_times: list[float], extra: dict[str, Any]) -> SimulationHistory:
        ego = pd.DataFrame(np.stack(self.ego_rows), columns=EGO_COLUMNS)
        ego["tick"] = ego["tick"].astype(np.int64)
        agents = _table(self.agent_rows, AGENT_COLUMNS)
        lights = _table(self.light_rows, LIGHT_COLUMNS)
        planner = pd.DataFrame({"tick": np.arange(len(plan_times), dtype=np.int64),
                                "plan_time_s": np.asarray(plan_times, dtype=float)}, columns=PLANNER_COLUMNS)
        extra = dict(extra)
        extra["sumo_rejected_agents"] = len(self.session.rejected)
        return SimulationHistory(
            scenario_id=self.scenario.scenario_id, scenario_type=self.scenario.scenario_type,
            map_id=self.scenario.map_id, net_file=self.log.net_file, route_edges=self.route_edges,
            ego_length=self.vehicle.length, ego_width=self.vehicle.width, ego=ego,
            expert=self.expert_table.copy(), agents=agents, lights=lights, planner=planner,
            agents_mode=self.config.agents, extra=extra)


def run_scenario(scenario: Scenario, planner: Planner | str, config: RunConfig | None = None, *,
                 log_data: ScenarioLog | None = None, road_map: RoadMap | None = None) -> SimulationHistory:
    """Simulate ``scenario`` in closed loop with ``planner`` (an instance or a planner name, built
    with ``config.planner_options``). Raises ``PlannerFailure`` (planner error, invalid output,
    timeout), ``runner.loop.sim.SumoError`` or ``MbappeError`` (bad input); SUMO is always closed."""
    config = config or RunConfig()
    seed_everything(config.seed)
    if isinstance(planner, str):
        planner = make_planner(planner, config.planner_options)
    loop = ClosedLoop(scenario, config, log_data=log_data, road_map=road_map)
    controller = make_controller(config.controller, loop.vehicle)
    plan_times: list[float] = []
    recorder = PlanRecorder(config.record_tree)  # plans (and predictions, trees) for the run viewer
    try:
        try:
            planner.initialize(loop.planner_context(config.planner_options))
        except Exception as exc:
            raise PlannerFailure(f"planner initialize() failed: {type(exc).__name__}: {exc}") from exc
        loop.start()
        for _ in range(loop.num_ticks):
            observation = loop.observation()
            started = time.perf_counter()
            try:
                with _time_limit(config.planner_timeout, loop.tick):
                    result = planner.plan(observation)
            except PlannerFailure:
                raise
            except Exception as exc:
                raise PlannerFailure(f"planner raised at tick {loop.tick}: "
                                     f"{type(exc).__name__}: {exc}") from exc
            elapsed = time.perf_counter() - started
            if config.planner_timeout is not None and elapsed > config.planner_timeout:
                raise PlannerTimeout(f"planner exceeded the {config.planner_timeout:g} s time limit at tick "
                                     f"{loop.tick} ({elapsed:.3f} s)")
            plan_times.append(elapsed)
            trajectory = _checked_trajectory(result, loop.tick)
            recorder.record(loop.tick, trajectory, planner, observation)
            loop.advance(controller.step(loop.ego, trajectory))
        return recorder.attach(loop.history(plan_times, {
            "controller": config.controller, "seed": config.seed,
            "planner": getattr(planner, "name", type(planner).__name__), "ticks": loop.tick}))
    except Exception as exc:
        exc.ticks_done = loop.tick  # how far the scenario got (the batch row's ``ticks``)
        if isinstance(exc, PlannerFailure) and loop.tick > 0:
            try:  # the ticks before the failure, for the viewer (runner/batch/worker.py saves it)
                exc.partial_history = recorder.attach(loop.history(plan_times, {
                    "controller": config.controller, "seed": config.seed, "partial": True,
                    "planner": getattr(planner, "name", type(planner).__name__), "ticks": loop.tick}))
            except Exception:  # noqa: BLE001 - the failure itself is what the row reports
                pass
        raise
    finally:
        loop.close()


def collect_observations(scenario: Scenario, ticks=None, agents_mode: str = "non-reactive",
                         radius: float = DEFAULT_RADIUS) -> list[Observation]:
    """The observations along the expert's own drive (the ego replays the log): for planner
    benchmarks and ``mbappe explain``. ``ticks``: the ticks to return (default: all 0..T-1)."""
    config = RunConfig(agents=agents_mode, controller="perfect", radius=radius)
    loop = ClosedLoop(scenario, config)
    wanted = set(range(loop.num_ticks)) if ticks is None else {int(t) for t in ticks}
    bad = sorted(t for t in wanted if not 0 <= t < loop.num_ticks)
    if bad:
        loop._tmp.cleanup()
        raise MbappeError(f"scenario {scenario.scenario_id}: ticks {bad[:5]} are outside "
                          f"0..{loop.num_ticks - 1}")
    expert = loop.expert_table.set_index("tick")
    out: list[Observation] = []
    try:
        loop.start()
        last = max(wanted) if wanted else -1
        while True:
            if loop.tick in wanted:
                out.append(loop.observation())
            if loop.tick >= last:
                break
            loop.advance(_ego_from_row(loop.tick + 1, expert.loc[loop.tick + 1]))
        return out
    finally:
        loop.close()
