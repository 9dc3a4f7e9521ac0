"""Histories as arrays: the ego (F,) and every other object pivoted to (A, F) over the ego's ticks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from mbappe.errors import MbappeError
from mbappe.types import AgentKind

REQUIRED_EGO_COLUMNS = ("x", "y", "heading", "speed")
REQUIRED_AGENT_COLUMNS = ("tick", "id", "x", "y", "heading", "speed", "length", "width")


@dataclass(frozen=True)
class EgoTrack:
    tick: np.ndarray  # (F,) int
    time: np.ndarray  # (F,) s since the scenario start
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    acceleration: np.ndarray  # (F,) longitudinal, NaN where unknown
    length: float
    width: float
    dt: float

    @property
    def num_frames(self) -> int:
        return int(self.x.shape[0])

    @property
    def centres(self) -> np.ndarray:
        return np.stack([self.x, self.y], axis=1)

    def rear_axle(self) -> np.ndarray:
        """(F, 2): 0.28 * length behind the box centre (docs/architecture.md convention)."""
        back = 0.28 * self.length
        return np.stack([self.x - back * np.cos(self.heading), self.y - back * np.sin(self.heading)], axis=1)


@dataclass(frozen=True)
class AgentTracks:
    ids: np.ndarray  # (A,) str
    kind: np.ndarray  # (A,) int AgentKind (the first recorded)
    x: np.ndarray  # (A, F)
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray  # (A, F)
    width: np.ndarray
    valid: np.ndarray  # (A, F) bool

    @property
    def num_agents(self) -> int:
        return int(self.ids.shape[0])


def _check_columns(frame: pd.DataFrame, columns, what: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise MbappeError(f"{what} table lacks column(s) {', '.join(missing)}")


def ego_track(ego: pd.DataFrame, length: float, width: float, dt: float = 0.1, what: str = "ego") -> EgoTrack:
    _check_columns(ego, REQUIRED_EGO_COLUMNS, what)
    if len(ego) < 2:
        raise MbappeError(f"{what} table has {len(ego)} rows: at least 2 poses are needed")
    if "tick" in ego.columns:
        ego = ego.sort_values("tick", kind="stable")
        tick = ego["tick"].to_numpy(dtype=np.int64)
    else:
        tick = np.arange(len(ego), dtype=np.int64)
    values = {c: ego[c].to_numpy(dtype=float) for c in REQUIRED_EGO_COLUMNS}
    for name, arr in values.items():
        if not np.all(np.isfinite(arr)):
            raise MbappeError(f"{what} column '{name}' has non-finite values")
    if "acceleration" in ego.columns:
        accel = ego["acceleration"].to_numpy(dtype=float)
    else:
        accel = np.full(len(ego), np.nan)
    if not (length > 0 and width > 0):
        raise MbappeError(f"ego box {length} x {width} m is not a positive size")
    return EgoTrack(tick, tick * dt, values["x"], values["y"], values["heading"], values["speed"], accel,
                    float(length), float(width), float(dt))


def agent_tracks(agents: pd.DataFrame | None, ticks: np.ndarray) -> AgentTracks:
    """Pivot the long agents table onto the ego ticks (rows at other ticks are dropped)."""
    num_frames = ticks.shape[0]
    if agents is None or len(agents) == 0:
        empty = np.zeros((0, num_frames))
        return AgentTracks(np.zeros(0, dtype=object), np.zeros(0, dtype=int), empty, empty, empty, empty,
                           empty, empty, np.zeros((0, num_frames), dtype=bool))
    _check_columns(agents, REQUIRED_AGENT_COLUMNS, "agents")
    codes, uniques = pd.factorize(agents["id"].astype(str), sort=True)
    agent_ticks = agents["tick"].to_numpy(dtype=np.int64)
    frame = np.clip(np.searchsorted(ticks, agent_ticks), 0, num_frames - 1)
    keep = ticks[frame] == agent_ticks
    codes, frame = codes[keep], frame[keep]
    num_agents = len(uniques)
    shape = (num_agents, num_frames)

    def pivot(column: str, fill: float = np.nan) -> np.ndarray:
        out = np.full(shape, fill)
        out[codes, frame] = agents[column].to_numpy(dtype=float)[keep]
        return out

    valid = np.zeros(shape, dtype=bool)
    valid[codes, frame] = True
    if "kind" in agents.columns:
        kinds = np.full(num_agents, int(AgentKind.VEHICLE))
        kind_values = agents["kind"].to_numpy(dtype=int)[keep]
        # The first recorded kind of each object (rows are in any order: take the lowest frame).
        order = np.lexsort((frame, codes))[::-1]
        kinds[codes[order]] = kind_values[order]
    else:
        kinds = np.full(num_agents, int(AgentKind.VEHICLE))
    tracks = AgentTracks(np.asarray(uniques, dtype=object), kinds, pivot("x"), pivot("y"), pivot("heading"),
                         pivot("speed", 0.0), pivot("length", 0.0), pivot("width", 0.0), valid)
    return tracks
