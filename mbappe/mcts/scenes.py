"""Hand-built observations (for the behaviour tests and the planner benchmark) and a tiny closed
loop with perfect tracking and constant-velocity agents. No SUMO simulation involved."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mbappe.types import (
    DT,
    HISTORY_STEPS,
    AgentKind,
    AgentsHistory,
    EgoState,
    Observation,
    PlannerContext,
    TrafficLights,
    Trajectory,
    VehicleParameters,
    wrap_angle,
)

DEFAULT_SIZES = {
    AgentKind.VEHICLE: (4.5, 1.8),
    AgentKind.BICYCLE: (1.8, 0.6),
    AgentKind.PEDESTRIAN: (0.5, 0.5),
    AgentKind.STATIC: (4.5, 1.8),
}


@dataclass(frozen=True)
class AgentSpec:
    id: str
    x: float
    y: float
    heading: float = 0.0
    speed: float = 0.0
    kind: int = AgentKind.VEHICLE
    length: float | None = None
    width: float | None = None


def agents_history(specs: list[AgentSpec], steps: int = HISTORY_STEPS + 1) -> AgentsHistory:
    """Agents that moved at constant velocity up to now (current tick last)."""
    if not specs:
        return AgentsHistory.empty(steps)
    back = DT * np.arange(-(steps - 1), 1)  # (H,) <= 0
    x = np.array([[s.x + s.speed * np.cos(s.heading) * t for t in back] for s in specs])
    y = np.array([[s.y + s.speed * np.sin(s.heading) * t for t in back] for s in specs])
    sizes = [DEFAULT_SIZES[AgentKind(s.kind)] for s in specs]
    return AgentsHistory(
        ids=np.array([s.id for s in specs], dtype=object),
        kind=np.array([s.kind for s in specs], dtype=np.int8),
        length=np.array(
            [s.length if s.length is not None else size[0] for s, size in zip(specs, sizes, strict=True)]
        ),
        width=np.array(
            [s.width if s.width is not None else size[1] for s, size in zip(specs, sizes, strict=True)]
        ),
        x=x,
        y=y,
        heading=np.array([[s.heading] * steps for s in specs]),
        speed=np.array([[s.speed] * steps for s in specs]),
        valid=np.ones((len(specs), steps), dtype=bool),
    )


def tls_lights(road_map, tls_id: str, state: str | dict[str, str]) -> TrafficLights:
    """Every link of a traffic light in one state char, or per from-lane ({lane: char}, else 'G')."""
    links = road_map.tls_links(tls_id)
    if isinstance(state, str):
        states = [state] * len(links)
    else:
        states = [state.get(link.from_lane, "G") for link in links]
    return TrafficLights(
        from_lane=np.array([c.from_lane for c in links], dtype=object),
        via_lane=np.array([c.via_lane for c in links], dtype=object),
        to_lane=np.array([c.to_lane for c in links], dtype=object),
        state=np.array(states, dtype=object),
    )


def observation(
    road_map,
    ego: tuple[float, float, float, float],
    route_edges: tuple[str, ...],
    agents: list[AgentSpec] | AgentsHistory | None = None,
    lights: TrafficLights | None = None,
    vehicle: VehicleParameters | None = None,
    tick: int = 0,
    acceleration: float = 0.0,
    steering: float = 0.0,
) -> Observation:
    """An observation with the ego at (x, y, heading, speed), box centre."""
    x, y, heading, speed = ego
    vehicle = vehicle or VehicleParameters.from_box(5.0, 1.8)
    back = DT * np.arange(-HISTORY_STEPS, 1)
    history = np.column_stack(
        [
            x + speed * np.cos(heading) * back,
            y + speed * np.sin(heading) * back,
            np.full(len(back), heading),
            np.full(len(back), speed),
        ]
    )
    if agents is None or isinstance(agents, list):
        agents = agents_history(agents or [])
    return Observation(
        tick=tick,
        time=tick * DT,
        ego=EgoState(tick * DT, x, y, heading, speed, acceleration, steering),
        ego_history=history,
        agents=agents,
        lights=lights or TrafficLights.empty(),
        route_edges=tuple(route_edges),
        goal=np.array([x, y, heading]),
        road_map=road_map,
        vehicle=vehicle,
    )


def context(
    road_map, route_edges: tuple[str, ...], vehicle: VehicleParameters | None = None, seed: int = 0,
    controller: str | None = "perfect",
) -> PlannerContext:
    """A hand-made scene's context. ``controller``: what will drive the plans, as the runner says
    it (``closed_loop`` tracks perfectly unless given a controller: then say ``"lqr"``)."""
    vehicle = vehicle or VehicleParameters.from_box(5.0, 1.8)
    expert = Trajectory(
        time=np.zeros(1), x=np.zeros(1), y=np.zeros(1), heading=np.zeros(1), speed=np.zeros(1)
    )
    return PlannerContext(
        scenario_id="hand_made",
        road_map=road_map,
        route_edges=tuple(route_edges),
        vehicle=vehicle,
        expert=expert,
        seed=seed,
        controller=controller,
    )


def step_agents(agents: AgentsHistory) -> AgentsHistory:
    """Advance every non-static agent one tick at constant velocity (history shifted)."""
    if agents.num_agents == 0:
        return agents
    moving = agents.kind != AgentKind.STATIC
    speed = np.where(moving, agents.speed[:, -1], 0.0)
    nx = agents.x[:, -1] + speed * np.cos(agents.heading[:, -1]) * DT
    ny = agents.y[:, -1] + speed * np.sin(agents.heading[:, -1]) * DT

    def shift(array, new):
        return np.concatenate([array[:, 1:], new[:, None]], axis=1)

    return replace(
        agents,
        x=shift(agents.x, nx),
        y=shift(agents.y, ny),
        heading=shift(agents.heading, agents.heading[:, -1]),
        speed=shift(agents.speed, speed),
        valid=shift(agents.valid, agents.valid[:, -1]),
    )


def closed_loop(planner, first: Observation, ticks: int, lights_at=None, controller=None):
    """Run ``ticks`` ticks with perfect tracking (the ego takes the plan's pose at 0.1 s), or
    with ``controller`` (``mbappe.control``: e.g. ``LQRController(first.vehicle)``) driving each
    plan. ``lights_at(tick)`` may give the TrafficLights of each tick. Returns the observations
    and plans."""
    obs = first
    observations, plans = [], []
    for k in range(ticks):
        trajectory = planner.plan(obs)
        observations.append(obs)
        plans.append(trajectory)
        nxt = controller.step(obs.ego, trajectory) if controller is not None else EgoState(
            obs.time + DT,
            float(trajectory.x[1]),
            float(trajectory.y[1]),
            float(wrap_angle(trajectory.heading[1])),
            float(trajectory.speed[1]),
            float(trajectory.acceleration[1]) if trajectory.acceleration is not None else 0.0,
            float(trajectory.steering[1]) if trajectory.steering is not None else 0.0,
        )
        history = np.concatenate([obs.ego_history[1:], [[nxt.x, nxt.y, nxt.heading, nxt.speed]]])
        lights = lights_at(k + 1) if lights_at is not None else obs.lights
        obs = replace(
            obs,
            tick=obs.tick + 1,
            time=obs.time + DT,
            ego=nxt,
            ego_history=history,
            agents=step_agents(obs.agents),
            lights=lights,
        )
    return observations, plans
