"""Builds the planner's ``mbappe.types.Observation`` each tick (struct of arrays).

The builder keeps the agent frames and ego states of the last ``HISTORY_STEPS`` ticks (the log's
before tick 0) and, per tick, selects the agents within ``radius`` of the ego at the current
tick and gathers their 21-sample history with a valid mask (an agent not seen at a past tick is
invalid there). Traffic lights are expanded to one row per signalised lane connection through
``RoadMap.tls_links`` (the link table is built once per tls).
"""

from __future__ import annotations

import numpy as np

from mbappe.map.roadmap import RoadMap
from mbappe.types import (
    DT,
    HISTORY_STEPS,
    AgentsHistory,
    EgoState,
    Observation,
    TrafficLights,
    VehicleParameters,
)
from runner.loop.sim import AgentFrame

DEFAULT_RADIUS = 100.0  # m


class LightLinks:
    """The signalised connections of a map's traffic lights, expanded per tick from state strings."""

    def __init__(self, road_map: RoadMap):
        self.road_map = road_map
        self._tables: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._expanded: dict[tuple, TrafficLights] = {}  # light states repeat for many ticks

    def _table(self, tls_id: str):
        table = self._tables.get(tls_id)
        if table is None:
            links = self.road_map.tls_links(tls_id)
            table = (np.array([c.from_lane for c in links], dtype=object),
                     np.array([c.via_lane for c in links], dtype=object),
                     np.array([c.to_lane for c in links], dtype=object),
                     np.array([c.link_index for c in links], dtype=np.int64))
            self._tables[tls_id] = table
        return table

    def expand(self, states: dict[str, str]) -> TrafficLights:
        if not states:
            return TrafficLights.empty()
        key = tuple(sorted(states.items()))
        cached = self._expanded.get(key)
        if cached is None:
            if len(self._expanded) > 4096:
                self._expanded.clear()
            cached = self._expanded[key] = self._expand(states)
        return cached

    def _expand(self, states: dict[str, str]) -> TrafficLights:
        parts = []
        for tls_id in sorted(states):
            from_lane, via_lane, to_lane, index = self._table(tls_id)
            chars = np.array(list(states[tls_id]), dtype=object)
            ok = index < len(chars)  # a state string shorter than the net's links: those stay unknown
            parts.append((from_lane[ok], via_lane[ok], to_lane[ok], chars[index[ok]]))
        if not parts:
            return TrafficLights.empty()
        return TrafficLights(*[np.concatenate([p[i] for p in parts]) for i in range(4)])


class ObservationBuilder:
    def __init__(self, road_map: RoadMap, route_edges: tuple[str, ...], goal: np.ndarray,
                 vehicle: VehicleParameters, radius: float = DEFAULT_RADIUS,
                 history_steps: int = HISTORY_STEPS):
        self.road_map = road_map
        self.route_edges = tuple(route_edges)
        self.goal = np.asarray(goal, dtype=float)
        self.vehicle = vehicle
        self.radius = float(radius)
        self.history_steps = int(history_steps)
        self.lights = LightLinks(road_map)
        self._frames: dict[int, AgentFrame] = {}
        # Agent ids as integer codes, each frame's codes sorted: history lookups by searchsorted.
        self._codes: dict[str, int] = {}
        self._frame_index: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._ego: dict[int, np.ndarray] = {}

    def add_frame(self, tick: int, frame: AgentFrame) -> None:
        self._frames[tick] = frame
        codes = self._encode(frame.ids)
        order = np.argsort(codes, kind="stable")
        self._frame_index[tick] = (codes[order], order)
        for old in [t for t in self._frames if t < tick - self.history_steps]:
            del self._frames[old], self._frame_index[old]

    def _encode(self, ids: np.ndarray) -> np.ndarray:
        codes = self._codes
        return np.array([codes.setdefault(i, len(codes)) for i in ids.tolist()], dtype=np.int64)

    def _lookup(self, tick: int, codes: np.ndarray) -> np.ndarray:
        """Row of each code in the frame of ``tick``, -1 where absent."""
        sorted_codes, order = self._frame_index[tick]
        if sorted_codes.shape[0] == 0:
            return np.full(codes.shape[0], -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(sorted_codes, codes), sorted_codes.shape[0] - 1)
        return np.where(sorted_codes[pos] == codes, order[pos], -1)

    def add_ego(self, tick: int, x: float, y: float, heading: float, speed: float) -> None:
        self._ego[tick] = np.array([x, y, heading, speed], dtype=float)
        for old in [t for t in self._ego if t < tick - self.history_steps]:
            del self._ego[old]

    def build(self, tick: int, ego: EgoState, lights: dict[str, str] | TrafficLights) -> Observation:
        """``lights``: the tls states (expanded here) or already expanded ``TrafficLights``."""
        ticks = np.arange(tick - self.history_steps, tick + 1)
        ego_history = np.stack([self._ego.get(int(t), self._ego[min(self._ego, key=lambda k: abs(k - t))])
                                for t in ticks])
        current = self._frames.get(tick)
        if current is None or current.ids.shape[0] == 0:
            agents = AgentsHistory.empty(len(ticks))
        else:
            near = np.hypot(current.x - ego.x, current.y - ego.y) <= self.radius
            agents = self._history(ticks, current, np.nonzero(near)[0])
        return Observation(tick=tick, time=tick * DT, ego=ego, ego_history=ego_history, agents=agents,
                           lights=lights if isinstance(lights, TrafficLights) else self.lights.expand(lights),
                           route_edges=self.route_edges,
                           goal=self.goal, road_map=self.road_map, vehicle=self.vehicle)

    def _history(self, ticks: np.ndarray, current: AgentFrame, rows: np.ndarray) -> AgentsHistory:
        ids = current.ids[rows]
        codes = self._encode(ids)
        n, h = len(ids), len(ticks)
        x, y = np.zeros((n, h)), np.zeros((n, h))
        heading, speed = np.zeros((n, h)), np.zeros((n, h))
        valid = np.zeros((n, h), dtype=bool)
        for column, t in enumerate(ticks):
            frame = self._frames.get(int(t))
            if frame is None:
                continue
            where = self._lookup(int(t), codes)
            seen = where >= 0
            src = where[seen]
            x[seen, column], y[seen, column] = frame.x[src], frame.y[src]
            heading[seen, column], speed[seen, column] = frame.heading[src], frame.speed[src]
            valid[seen, column] = True
        return AgentsHistory(ids=ids, kind=current.kind[rows].astype(np.int8), length=current.length[rows],
                             width=current.width[rows], x=x, y=y, heading=heading, speed=speed, valid=valid)
