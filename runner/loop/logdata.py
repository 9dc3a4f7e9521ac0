"""The logged data of one scenario, in the runner's tick frame (tick 0 = scenario start).

Reads the log tables of ``sumo_scenarios.schema`` through the catalogue's loaders when they exist
(``sumo_scenarios.catalogue.load_log_window`` / ``load_agents``), else straight from the
Parquet files of the log folder. Either way the window is cut here to the ticks the closed
loop needs: ``-HISTORY_STEPS .. duration_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.errors import InputFileError, MbappeError
from mbappe.types import DT, HISTORY_STEPS, Trajectory, VehicleParameters, wrap_angle
from sumo_scenarios.schema import Scenario


@dataclass(frozen=True)
class ScenarioLog:
    scenario: Scenario
    net_file: str
    objects: pd.DataFrame  # schema OBJECT_COLUMNS + 'tick', every object but the ego, ticks -20..T
    ego_track: pd.DataFrame  # the logged ego, same columns, ticks -20..T
    agents: pd.DataFrame  # schema AGENT_COLUMNS, one row per object of the window (ego included)
    lights: pd.DataFrame  # step, tls_id, state + 'tick'
    vehicle: VehicleParameters  # the ego's geometry (its logged box)
    ego_type_id: str
    # ticks each traffic light has shown its tick-0 state before tick 0 (reactive mode starts
    # SUMO's program in that phase with the time left)
    tls_elapsed: dict[str, int] = field(default_factory=dict)

    @property
    def num_ticks(self) -> int:
        return int(self.scenario.duration_steps)

    def expert_table(self) -> pd.DataFrame:
        """The logged ego on ticks 0..T in ``mbappe.history.EGO_COLUMNS`` (box centre). Steering
        and yaw rate are not logged: estimated from the heading change (bicycle relation)."""
        track = self.ego_track.sort_values("tick")
        heading = track["heading"].to_numpy(float)
        speed = track["speed"].to_numpy(float)
        yaw_rate = np.gradient(np.unwrap(heading), DT) if len(heading) > 1 else np.zeros_like(heading)
        moving = np.maximum(speed, 0.5)
        steering = np.where(speed > 0.5, np.arctan(self.vehicle.wheelbase * yaw_rate / moving), 0.0)
        table = pd.DataFrame({
            "tick": track["tick"].to_numpy(np.int64), "x": track["x"].to_numpy(float),
            "y": track["y"].to_numpy(float), "heading": heading, "speed": speed,
            "acceleration": track["accel"].to_numpy(float), "steering": steering, "yaw_rate": yaw_rate,
        })
        return table[table["tick"] >= 0].reset_index(drop=True)

    def expert_trajectory(self) -> Trajectory:
        table = self.expert_table()
        return Trajectory(time=DT * table["tick"].to_numpy(float), x=table["x"].to_numpy(),
                          y=table["y"].to_numpy(), heading=table["heading"].to_numpy(),
                          speed=table["speed"].to_numpy(), acceleration=table["acceleration"].to_numpy(),
                          steering=table["steering"].to_numpy())

    def logged_agents(self) -> pd.DataFrame:
        """What ``PlannerContext.logged_agents`` holds: the window's objects (ego excluded)."""
        return self.objects


def _read_parquet(path: Path) -> pd.DataFrame:
    if not path.exists():
        raise InputFileError(path, "missing (build the scenarios first: mbappe scenarios build)")
    try:
        return pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a corrupt file
        raise InputFileError(path, f"cannot be read as Parquet: {exc}") from exc


def _load_tables(scenario: Scenario) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    try:
        from sumo_scenarios import catalogue  # the scenario engineer's loaders, when present
    except ImportError:
        catalogue = None
    if catalogue is not None and hasattr(catalogue, "load_log_window") and hasattr(catalogue, "load_agents"):
        objects, lights = catalogue.load_log_window(scenario)
        agents = catalogue.load_agents(scenario)
        return objects, lights, agents
    log_dir = Path(scenario.log_dir)
    return (_read_parquet(log_dir / "objects.parquet"), _read_parquet(log_dir / "lights.parquet"),
            _read_parquet(log_dir / "agents.parquet"))


def _lights_before(scenario: Scenario, window: pd.DataFrame, steps: int = 3000) -> pd.DataFrame:
    """The log's light states over the ``steps`` before the start (a window of 2 s is too short
    to know how long the current phase has lasted)."""
    path = Path(scenario.log_dir) / "lights.parquet"
    if not path.exists():
        return window
    import pyarrow.parquet as pq

    filters = [("step", ">=", scenario.start_step - steps), ("step", "<=", scenario.start_step)]
    try:
        return pq.read_table(path, filters=filters).to_pandas()
    except Exception:  # unreadable here means unreadable for the loader too: it has reported it
        return window


def _tls_elapsed(lights: pd.DataFrame, start_step: int) -> dict[str, int]:
    """Per traffic light, for how many steps before ``start_step`` its state was unchanged."""
    elapsed: dict[str, int] = {}
    before = lights[lights["step"] <= start_step]
    for tls_id, group in before.groupby("tls_id", sort=True):
        group = group.sort_values("step")
        states = group["state"].to_numpy(object)
        steps = group["step"].to_numpy(np.int64)
        changed = np.nonzero(states != states[-1])[0]
        since = steps[changed[-1] + 1] if len(changed) else steps[0]
        elapsed[str(tls_id)] = int(start_step - since)
    return elapsed


def load_scenario_log(scenario: Scenario) -> ScenarioLog:
    objects, lights, agents = _load_tables(scenario)
    first, last = scenario.start_step - HISTORY_STEPS, scenario.start_step + scenario.duration_steps
    objects = objects[(objects["step"] >= first) & (objects["step"] <= last)].copy()
    objects["tick"] = (objects["step"] - scenario.start_step).astype(np.int64)
    objects["heading"] = wrap_angle(objects["heading"].to_numpy(float))
    tls_elapsed = _tls_elapsed(_lights_before(scenario, lights), scenario.start_step)
    lights = lights[(lights["step"] >= first) & (lights["step"] <= last)].copy()
    lights["tick"] = (lights["step"] - scenario.start_step).astype(np.int64)
    is_ego = (objects["id"] == scenario.ego_id).to_numpy()
    ego_track = objects[is_ego].sort_values("tick").reset_index(drop=True)
    objects = objects[~is_ego].sort_values(["tick", "id"]).reset_index(drop=True)
    ticks = set(ego_track["tick"].tolist())
    missing = [t for t in range(0, scenario.duration_steps + 1) if t not in ticks]
    if missing:
        raise MbappeError(f"scenario {scenario.scenario_id}: the ego '{scenario.ego_id}' is missing from "
                          f"its log at {len(missing)} ticks (first: tick {missing[0]})")
    agents = agents[agents["id"].isin(set(objects["id"].unique()) | {scenario.ego_id})].reset_index(drop=True)
    ego_row = agents[agents["id"] == scenario.ego_id]
    length = float(ego_track["length"].iloc[0])
    width = float(ego_track["width"].iloc[0])
    type_id = str(ego_row["type_id"].iloc[0]) if len(ego_row) else "DEFAULT_VEHTYPE"
    net_file = str(scenario.net_file)
    if not Path(net_file).exists():
        raise InputFileError(net_file, "network file of the scenario's map is missing")
    return ScenarioLog(scenario=scenario, net_file=net_file, objects=objects, ego_track=ego_track,
                       agents=agents, lights=lights, vehicle=VehicleParameters.from_box(length, width),
                       ego_type_id=type_id, tls_elapsed=tls_elapsed)
