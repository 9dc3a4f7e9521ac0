"""Recorded logs (``sumo_scenarios.schema`` layout) as observations and logged futures, for
training and evaluating predictors. Reads the Parquet files directly (``mbappe`` does not import
``sumo_scenarios``): ``<log_dir>/objects.parquet``, ``lights.parquet``, ``agents.parquet``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.errors import InputFileError
from mbappe.map import RoadMap
from mbappe.types import (
    HISTORY_STEPS,
    PLAN_STEPS,
    AgentKind,
    AgentsHistory,
    EgoState,
    Observation,
    TrafficLights,
    VehicleParameters,
)

OBJECT_FIELDS = ["step", "id", "kind", "x", "y", "heading", "speed", "length", "width"]


@dataclass(frozen=True)
class LogSource:
    log_id: str
    log_dir: str
    net_file: str
    map_id: str = ""


@dataclass
class LoggedFuture:
    agents: np.ndarray  # (N, T, 4) x, y, heading, speed of observation.agents' rows
    agents_valid: np.ndarray  # (N, T) bool
    ego: np.ndarray  # (T, 4)
    ego_valid: np.ndarray  # (T,) bool


def _read(path: Path, columns=None) -> pd.DataFrame:
    if not path.exists():
        raise InputFileError(path, "missing (is the log recorded? see `mbappe scenarios build`)")
    try:
        return pd.read_parquet(path, columns=columns)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise InputFileError(path, f"cannot read Parquet: {exc}") from exc


class LogTracks:
    """One log in memory as flat arrays sorted by step, with row offsets per step."""

    def __init__(self, source: LogSource, road_map: RoadMap | None = None) -> None:
        self.source = source
        log_dir = Path(source.log_dir)
        objects = _read(log_dir / "objects.parquet", OBJECT_FIELDS)
        objects = objects.sort_values(["step", "id"], kind="stable").reset_index(drop=True)
        self.step = objects["step"].to_numpy(dtype=np.int64)
        codes, uniques = pd.factorize(objects["id"].astype(str))
        self.codes = codes.astype(np.int64)
        self.ids = np.asarray(uniques, dtype=object)
        self.code_of = {str(i): c for c, i in enumerate(self.ids)}
        self.kind = objects["kind"].to_numpy(dtype=np.int8)
        self.state = objects[["x", "y", "heading", "speed"]].to_numpy(dtype=np.float64)
        self.length = objects["length"].to_numpy(dtype=np.float64)
        self.width = objects["width"].to_numpy(dtype=np.float64)
        self.first_step = int(self.step.min()) if len(self.step) else 0
        self.last_step = int(self.step.max()) if len(self.step) else -1
        self.offsets = np.searchsorted(self.step, np.arange(self.first_step, self.last_step + 2))
        self.road_map = road_map if road_map is not None else RoadMap.load(source.net_file)
        self._load_lights(log_dir)
        routes_path = log_dir / "agents.parquet"
        self.routes: dict[str, tuple[str, ...]] = {}
        if routes_path.exists():
            agents = _read(routes_path, ["id", "route"])
            self.routes = {str(i): tuple(r) if r is not None else () for i, r in
                           zip(agents["id"], agents["route"], strict=True)}

    def _load_lights(self, log_dir: Path) -> None:
        path = log_dir / "lights.parquet"
        self._light_rows: dict[int, dict[str, str]] = {}
        if not path.exists():
            self._links = None
            return
        lights = _read(path, ["step", "tls_id", "state"])
        for step, tls_id, state in zip(lights["step"], lights["tls_id"], lights["state"], strict=True):
            self._light_rows.setdefault(int(step), {})[str(tls_id)] = str(state)
        tls_ids = sorted(set(lights["tls_id"].astype(str)))
        links = []
        for tls_id in tls_ids:
            try:
                connections = self.road_map.tls_links(tls_id)
            except (KeyError, ValueError):
                continue
            links += [(tls_id, c.link_index, c.from_lane, c.via_lane, c.to_lane) for c in connections
                      if c.link_index >= 0]
        self._links = links

    def rows(self, first: int, last: int) -> slice:
        """Rows of steps first..last (inclusive), clipped to the log."""
        first = min(max(first, self.first_step), self.last_step + 1)
        last = min(max(last, self.first_step - 1), self.last_step)
        base = self.first_step
        return slice(int(self.offsets[first - base]), int(self.offsets[last + 1 - base]))

    def lights_at(self, step: int) -> TrafficLights:
        states = self._light_rows.get(step)
        if not states or not self._links:
            return TrafficLights.empty()
        rows = [(f, v, t, states[tls][i]) for tls, i, f, v, t in self._links
                if tls in states and i < len(states[tls])]
        if not rows:
            return TrafficLights.empty()
        arr = np.array(rows, dtype=object)
        return TrafficLights(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3])

    def vehicles_at(self, step: int) -> np.ndarray:
        """Ids of the (non-static) vehicles logged at ``step``."""
        r = self.rows(step, step)
        return self.ids[self.codes[r][self.kind[r] == AgentKind.VEHICLE]]

    def observation(self, step: int, ego_id: str, radius: float = 100.0, future_steps: int = PLAN_STEPS,
                    tick: int = 0) -> tuple[Observation, LoggedFuture]:
        """The observation of ``ego_id`` at ``step`` (agents within ``radius`` m) and the logged
        futures of the ego and of every observed agent."""
        ego_code = self.code_of[ego_id]
        first = step - HISTORY_STEPS
        r = self.rows(first, step + future_steps)
        codes, steps, kind = self.codes[r], self.step[r], self.kind[r]
        state, length, width = self.state[r], self.length[r], self.width[r]
        column = steps - first  # 0..20 history, 21.. future
        now = column == HISTORY_STEPS
        ego_now = now & (codes == ego_code)
        if not ego_now.any():
            raise ValueError(f"{ego_id} is not logged at step {step} of {self.source.log_id}")
        e = state[np.argmax(ego_now)]
        near = now & (codes != ego_code) & (np.hypot(state[:, 0] - e[0], state[:, 1] - e[1]) <= radius)
        agent_codes = codes[near]
        lookup = np.full(len(self.ids), -1)
        lookup[agent_codes] = np.arange(len(agent_codes))
        slots = lookup[codes]
        n, total = len(agent_codes), HISTORY_STEPS + 1 + future_steps
        track = np.zeros((n, total, 4))
        valid = np.zeros((n, total), dtype=bool)
        mine = slots >= 0
        track[slots[mine], column[mine]] = state[mine]
        valid[slots[mine], column[mine]] = True
        ego_rows = codes == ego_code
        ego_track = np.full((total, 4), np.nan)
        ego_valid = np.zeros(total, dtype=bool)
        ego_track[column[ego_rows]] = state[ego_rows]
        ego_valid[column[ego_rows]] = True
        # The ego's history before it appeared: hold its first pose (SUMO inserts at speed 0).
        first_seen = int(np.argmax(ego_valid))
        ego_track[:first_seen] = ego_track[first_seen]
        h = HISTORY_STEPS + 1
        history = AgentsHistory(
            ids=self.ids[agent_codes], kind=kind[near], length=length[near], width=width[near],
            x=track[:, :h, 0], y=track[:, :h, 1], heading=track[:, :h, 2], speed=track[:, :h, 3],
            valid=valid[:, :h])
        ego_state = EgoState(time=0.1 * tick, x=e[0], y=e[1], heading=e[2], speed=e[3])
        ego_length = float(length[np.argmax(ego_now)])
        ego_width = float(width[np.argmax(ego_now)])
        obs = Observation(tick=tick, time=0.1 * tick, ego=ego_state, ego_history=ego_track[:h].copy(),
                          agents=history, lights=self.lights_at(step),
                          route_edges=self.routes.get(ego_id, ()), goal=np.zeros(3),
                          road_map=self.road_map, vehicle=VehicleParameters.from_box(ego_length, ego_width))
        future = LoggedFuture(track[:, h:], valid[:, h:], np.nan_to_num(ego_track[h:]), ego_valid[h:])
        return obs, future

    def window_frame(self, first: int, last: int, start_step: int) -> pd.DataFrame:
        """Logged agents of steps first..last as the DataFrame of ``PlannerContext.logged_agents``
        (a 'tick' column relative to ``start_step``)."""
        r = self.rows(first, last)
        return pd.DataFrame({"tick": self.step[r] - start_step, "id": self.ids[self.codes[r]],
                             "kind": self.kind[r], "x": self.state[r, 0], "y": self.state[r, 1],
                             "heading": self.state[r, 2], "speed": self.state[r, 3],
                             "length": self.length[r], "width": self.width[r]})
