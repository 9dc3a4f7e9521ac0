"""Planning types shared by the planner library, the closed-loop runner and the reports.

Conventions (everywhere in the project):
- positions are SUMO network coordinates in metres, of the **centre of the object's box**
  (SUMO reports the front bumper of vehicles; the recorder converts);
- headings are radians, counter-clockwise from +x (SUMO's angle is degrees clockwise from north:
  ``heading = radians(90 - angle)``), wrapped to (-pi, pi];
- time advances in ticks of ``DT = 0.1`` s; ``step`` is an integer tick index of a log.

Arrays are struct-of-arrays (Waymax style): shapes are given in comments, ``N`` agents,
``H`` history samples (oldest first, the last one is the current tick), ``T`` future samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from mbappe.map.roadmap import RoadMap

DT = 0.1  # s, simulation and planning tick
HISTORY_STEPS = 20  # 2 s of history before the current tick (21 samples with the current one)
SCENARIO_STEPS = 150  # 15 s scenarios: 150 ticks, 151 samples
PLAN_STEPS = 80  # planned trajectories cover 8 s at 0.1 s (plus the current pose at index 0)


class AgentKind(IntEnum):
    """Kind of a tracked object. Stored as int8 in logs and arrays."""

    VEHICLE = 0  # cars, trucks, buses, motorcycles
    BICYCLE = 1  # vulnerable road user on the road
    PEDESTRIAN = 2  # vulnerable road user (SUMO person)
    STATIC = 3  # parked vehicles, cones, barriers: never move in the scenario


VULNERABLE_KINDS = (AgentKind.BICYCLE, AgentKind.PEDESTRIAN)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle), 2.0 * np.pi)


def sumo_angle_to_heading(angle_deg: np.ndarray | float) -> np.ndarray | float:
    """SUMO angle (degrees, clockwise from north) to heading (radians, ccw from +x)."""
    return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, dtype=float)))


def heading_to_sumo_angle(heading: np.ndarray | float) -> np.ndarray | float:
    return np.mod(90.0 - np.degrees(np.asarray(heading, dtype=float)), 360.0)


@dataclass(frozen=True)
class VehicleParameters:
    """Ego geometry. Wheelbase rule (documented in docs/architecture.md): the reference code's
    Pacifica has L = 3.1 m for a 5.176 m box with the rear axle 1.461 m behind the box centre,
    so we scale by the ego's own SUMO length: L = 0.6 * length, rear axle 0.28 * length behind
    the centre."""

    length: float = 5.0
    width: float = 1.8
    wheelbase: float = 3.0
    rear_axle_to_center: float = 1.4

    @classmethod
    def from_box(cls, length: float, width: float) -> VehicleParameters:
        return cls(float(length), float(width), 0.6 * float(length), 0.28 * float(length))


@dataclass(frozen=True)
class EgoState:
    """The ego at one tick. (x, y) is the box centre."""

    time: float  # s since the scenario start
    x: float
    y: float
    heading: float
    speed: float  # m/s, >= 0
    acceleration: float = 0.0  # m/s^2, longitudinal
    steering: float = 0.0  # rad, front wheel angle
    yaw_rate: float = 0.0  # rad/s

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.heading, self.speed, self.acceleration, self.steering,
                         self.yaw_rate], dtype=float)


@dataclass(frozen=True)
class AgentsHistory:
    """Every observed agent (not the ego) over the last ``H`` ticks, current tick last."""

    ids: np.ndarray  # (N,) str
    kind: np.ndarray  # (N,) int8 AgentKind
    length: np.ndarray  # (N,) m, current box size
    width: np.ndarray  # (N,) m
    x: np.ndarray  # (N, H) box centre
    y: np.ndarray  # (N, H)
    heading: np.ndarray  # (N, H) rad
    speed: np.ndarray  # (N, H) m/s
    valid: np.ndarray  # (N, H) bool: the agent was observed at that tick

    @property
    def num_agents(self) -> int:
        return int(self.ids.shape[0])

    @classmethod
    def empty(cls, history: int = HISTORY_STEPS + 1) -> AgentsHistory:
        z = np.zeros((0, history))
        return cls(np.zeros(0, dtype=object), np.zeros(0, dtype=np.int8), np.zeros(0), np.zeros(0),
                   z, z.copy(), z.copy(), z.copy(), np.zeros((0, history), dtype=bool))


@dataclass(frozen=True)
class TrafficLights:
    """State of every signalised lane connection at the current tick (one row per link)."""

    from_lane: np.ndarray  # (K,) str, incoming normal lane
    via_lane: np.ndarray  # (K,) str, junction internal lane ('' when the net has none)
    to_lane: np.ndarray  # (K,) str, outgoing normal lane
    state: np.ndarray  # (K,) str, one SUMO signal char: r, y, g, G, s, u, o, O

    @property
    def is_stop(self) -> np.ndarray:
        """(K,) bool: links the ego must not enter (red, red-yellow, yellow treated as stop)."""
        return np.isin(self.state, ["r", "u", "y"])

    @classmethod
    def empty(cls) -> TrafficLights:
        e = np.zeros(0, dtype=object)
        return cls(e, e.copy(), e.copy(), e.copy())


@dataclass(frozen=True)
class Observation:
    """What a planner sees at one tick."""

    tick: int  # tick index since the scenario start (0 at the start)
    time: float  # s since the scenario start
    ego: EgoState
    ego_history: np.ndarray  # (H, 4) x, y, heading, speed of the ego, current tick last
    agents: AgentsHistory
    lights: TrafficLights
    route_edges: tuple[str, ...]  # the ego's route: normal SUMO edge ids, in order
    goal: np.ndarray  # (3,) x, y, heading: the expert's pose at the scenario end
    road_map: RoadMap
    vehicle: VehicleParameters = field(default_factory=VehicleParameters)


@dataclass(frozen=True)
class Trajectory:
    """A planned trajectory: poses at 0.1 s from the current tick (index 0 = now)."""

    time: np.ndarray  # (T,) s relative to the current tick, time[0] = 0
    x: np.ndarray  # (T,)
    y: np.ndarray  # (T,)
    heading: np.ndarray  # (T,)
    speed: np.ndarray  # (T,)
    acceleration: np.ndarray | None = None  # (T,)
    steering: np.ndarray | None = None  # (T,)

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def validate(self, min_steps: int = 2) -> None:
        """Raise ValueError with a one-line reason when the trajectory cannot be tracked."""
        arrays = {"time": self.time, "x": self.x, "y": self.y, "heading": self.heading,
                  "speed": self.speed}
        if self.acceleration is not None:
            arrays["acceleration"] = self.acceleration
        if self.steering is not None:
            arrays["steering"] = self.steering
        n = np.shape(self.time)
        for name, arr in arrays.items():
            arr = np.asarray(arr)
            if arr.ndim != 1 or arr.shape != n:
                raise ValueError(f"trajectory field '{name}' has shape {arr.shape}, expected {n}")
            if not np.all(np.isfinite(arr.astype(float))):
                raise ValueError(f"trajectory field '{name}' has non-finite values (NaN or inf)")
        if n[0] < min_steps:
            raise ValueError(f"trajectory has {n[0]} poses, at least {min_steps} are needed")
        if np.any(np.diff(self.time) <= 0):
            raise ValueError("trajectory times are not strictly increasing")

    def as_array(self) -> np.ndarray:
        """(T, 5): time, x, y, heading, speed."""
        return np.stack([self.time, self.x, self.y, self.heading, self.speed], axis=1)


@dataclass(frozen=True)
class PlannerContext:
    """Given once per scenario to ``Planner.initialize``."""

    scenario_id: str
    road_map: RoadMap
    route_edges: tuple[str, ...]
    vehicle: VehicleParameters
    expert: Trajectory  # the logged ego over the whole scenario (absolute-time-free, t from 0)
    seed: int = 0
    # The whole logged window of the other agents (columns of sumo_scenarios.schema.OBJECT_COLUMNS
    # plus 'tick' relative to the scenario start). Only the oracle predictor may read the future.
    logged_agents: pd.DataFrame | None = None
    # The controller that will drive the plans ('lqr', 'perfect', 'lqr_lateral'; None: not said),
    # part of the ego's known dynamics, as the vehicle is: a planner may plan for its tracker.
    controller: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
