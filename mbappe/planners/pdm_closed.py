"""PDM-Closed (Dauner, Hallgarten, Geiger, Chitta, CoRL 2023; public code tuplan_garage), on the
project's SUMO maps. Spec: shared/specs/pdm-closed.md (design notes, not in the
repository); what SUMO changes: docs/pdm_closed.md.

Each tick:
1. at the first tick only (faithful default; ``recompute_centerline=true`` every tick): route
   correction, the starting lane, the centreline by Dijkstra over the route's lanes (successor
   links only; ``lane_change=true`` adds lane-change edges) and the paths offset by -1 and +1 m;
2. the forecasts: agents within 50 m at constant velocity over 8 s, red lights on the route,
   tracks the ego already overlaps ignored;
3. 15 proposals: IDM at 0.2 .. 1.0 x the starting lane's speed limit along the 3 paths, 4 s;
4. each proposal simulated from the true ego state by the LQR tracker and kinematic bicycle;
5. the PDM scorer; the emergency brake when the best proposal has an at-fault collision
   within 2 s and the ego is slower than 5 m/s; otherwise the best proposal extended to 8 s
   (its IDM poses on the path; ``output=simulated``: the LQR-tracked version of them, for
   ``--controller perfect``, which would otherwise put the ego on the path at once).
"""

from __future__ import annotations

import math
import time

import numpy as np

from mbappe.control import StateIndex, ego_to_rear_axle_state
from mbappe.planners.pdm import centerline as route_search
from mbappe.planners.pdm.geometry import box_corners
from mbappe.planners.pdm.observation import forecast, red_lights, update_collided
from mbappe.planners.pdm.path import PDMPath
from mbappe.planners.pdm.proposals import IDMParameters, ProposalGenerator
from mbappe.planners.pdm.scorer import LaneAreas, score
from mbappe.planners.pdm.simulator import simulate_compiled
from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory

FALLBACK_TARGET_SPEED = 15.0  # m/s when the lane has no speed limit
PROPOSAL_STEPS = 40  # 4 s
# Emergency brake (utils/pdm_emergency_brake.py)
BRAKE_TIME_TO_INFRACTION = 2.0  # s
BRAKE_MAX_EGO_SPEED = 5.0  # m/s
BRAKE_ACCEL_BOUNDS = (-4.05, 2.40)


def brake_trajectory(ego, steps: int = PLAN_STEPS, dt: float = DT) -> Trajectory:
    """The emergency brake's poses: straight ahead from the box centre at the correcting speed
    (P gain 10 above 0.2 m/s, PD 4/1 below); speeds and accelerations 0 in every state."""
    v, a = float(ego.speed), float(ego.acceleration)
    lo, hi = BRAKE_ACCEL_BOUNDS
    if v > 0.2:
        correcting = 1.1 * (v + min(max(-10.0 * v, lo), hi))
    else:
        correcting = min(max(4.0 * (0.0 - v) - a, lo), hi)
    t = dt * np.arange(steps + 1)
    return Trajectory(time=t, x=ego.x + correcting * t * math.cos(ego.heading),
                      y=ego.y + correcting * t * math.sin(ego.heading),
                      heading=np.full(steps + 1, ego.heading), speed=np.zeros(steps + 1),
                      acceleration=np.zeros(steps + 1))


class PDMClosedPlanner:
    name = "pdm_closed"

    def __init__(self, recompute_centerline: bool = False, lane_change: bool = False,
                 lane_change_cost: float = 50.0, lateral_offsets: tuple | str = (-1.0, 1.0),
                 speed_fractions: tuple | str = (0.2, 0.4, 0.6, 0.8, 1.0), emergency_brake: bool = True,
                 leader_at_first_step: bool = True, output: str = "path"):
        def floats(value, name):
            if isinstance(value, str):
                value = [v for v in value.replace(";", ",").split(",") if v.strip()]
            elif isinstance(value, (int, float)):
                value = [value]
            try:
                return tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be numbers separated by commas, got {value!r}") from None

        flags = {"recompute_centerline": recompute_centerline, "lane_change": lane_change,
                 "emergency_brake": emergency_brake, "leader_at_first_step": leader_at_first_step}
        for name, flag in flags.items():
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be true or false, got {flag!r}")
        if output not in ("path", "simulated"):
            raise ValueError(f"output must be 'path' or 'simulated', got {output!r}")
        self.output = output
        self.recompute_centerline, self.lane_change = recompute_centerline, lane_change
        self.lane_change_cost = float(lane_change_cost)
        self.lateral_offsets = floats(lateral_offsets, "lateral_offsets")
        fractions = floats(speed_fractions, "speed_fractions")
        if not fractions or min(fractions) <= 0:
            raise ValueError("speed_fractions must be positive")
        self.idm = IDMParameters(fractions=fractions)
        self.emergency_brake = emergency_brake
        self.leader_at_first_step = leader_at_first_step
        self._road_map = None
        self._route: tuple[str, ...] = ()
        self.last: dict = {}

    def initialize(self, context: PlannerContext) -> None:
        self._road_map = context.road_map
        self._route = tuple(context.route_edges)
        self._vehicle = context.vehicle
        self._graph = None
        self._areas = None
        self._paths: list[PDMPath] | None = None
        self._ignored: set[str] = set()
        self._iteration = 0

    # --- centreline -------------------------------------------------------------------------
    def _rear_axle(self, observation: Observation) -> np.ndarray:
        ego, r2c = observation.ego, observation.vehicle.rear_axle_to_center
        return np.array([ego.x - r2c * math.cos(ego.heading), ego.y - r2c * math.sin(ego.heading)])

    def _prepare_route(self, observation: Observation) -> None:
        road_map = observation.road_map
        route = tuple(observation.route_edges) or self._route
        route = route_search.correct_route(road_map, route, self._rear_axle(observation),
                                           observation.ego.heading)
        self._graph = route_search.build_route_graph(road_map, route)
        self._areas = LaneAreas(road_map, self._graph.lanes)

    def _start_lane(self, observation: Observation) -> str:
        ego = observation.ego
        return route_search.starting_lane(observation.road_map, self._graph, self._rear_axle(observation),
                                          np.array([ego.x, ego.y]), ego.heading)

    def _build_paths(self, observation: Observation, start_lane: str) -> None:
        road_map = observation.road_map
        rear = self._rear_axle(observation)
        centre = None
        if start_lane:
            lanes, found = route_search.dijkstra(road_map, self._graph, start_lane, self.lane_change,
                                                 self.lane_change_cost)
            s_from = float(road_map.project_on_lane(start_lane, rear[None]).s[0])
            centre = route_search.centerline_from_lanes(road_map, lanes, s_from)
            self.last.update(centerline_lanes=lanes, centerline_found=found)
        if centre is None or centre.length < 1.0:  # no route: straight ahead
            heading = observation.ego.heading
            direction = np.array([math.cos(heading), math.sin(heading)])
            centre = PDMPath(rear[None] + np.array([[-5.0], [200.0]]) * direction[None])
        self._paths = [centre] + [centre.offset(offset) for offset in self.lateral_offsets]

    # --- plan -------------------------------------------------------------------------------
    def plan(self, observation: Observation) -> Trajectory:
        started = time.perf_counter()
        road_map = observation.road_map
        ego, vehicle = observation.ego, observation.vehicle
        if self._graph is None or road_map is not self._road_map:
            self._road_map = road_map
            self._prepare_route(observation)
        start_lane = self._start_lane(observation)
        if self._paths is None or self.recompute_centerline:
            self._build_paths(observation, start_lane)
        speed_limit = float(road_map.speed_limit(start_lane)) if start_lane else 0.0
        if not speed_limit > 0:
            speed_limit = FALLBACK_TARGET_SPEED

        # observation: collided memory, forecasts, red lights
        ego_corners = box_corners(ego.x, ego.y, ego.heading, vehicle.length / 2, vehicle.width / 2)
        lights = red_lights(observation, self._graph.lanes, self._ignored)
        update_collided(observation, ego_corners, self._ignored, lights)
        lights = [light for light in lights if light.token not in self._ignored]
        agents = forecast(observation, self._ignored)

        # proposals
        rear = self._rear_axle(observation)
        generator = ProposalGenerator(self._paths, rear, float(ego.speed), speed_limit, agents, lights,
                                      vehicle, self.idm, DT, PLAN_STEPS,
                                      leader_at_first_step=self.leader_at_first_step)
        every = np.arange(len(generator.lateral))
        generator.unroll(every, 1, PROPOSAL_STEPS)
        proposals = generator.poses(every, PROPOSAL_STEPS + 1)

        # simulation and scoring
        state = ego_to_rear_axle_state(ego, vehicle)
        # the compiled loop: simulate()'s arithmetic (tests/test_pdm_closed.py), 9 of PDM's 23 ms a
        # tick as a numpy loop over the 40 steps
        states = simulate_compiled(state, proposals, vehicle.wheelbase)
        result = score(states, vehicle, agents, self._areas, self._paths[0], self._ignored, DT)
        best = int(np.argmax(result.scores))
        self.last.update(scores=result.scores, result=result, best=best, start_lane=start_lane,
                         proposals=proposals, states=states, speed_limit=speed_limit, braking=False)
        self._iteration += 1

        if (self.emergency_brake and result.time_to_at_fault_collision(best) <= BRAKE_TIME_TO_INFRACTION
                and ego.speed <= BRAKE_MAX_EGO_SPEED):
            self.last.update(braking=True, plan_ms=1e3 * (time.perf_counter() - started))
            return brake_trajectory(ego)

        generator.unroll(np.array([best]), PROPOSAL_STEPS + 1, PLAN_STEPS)
        poses = generator.poses(np.array([best]), PLAN_STEPS + 1)[0]  # rear axle
        r2c = vehicle.rear_axle_to_center
        if self.output == "simulated":  # what the LQR tracker would make of the path, 8 s
            sim = simulate_compiled(state, poses[None], vehicle.wheelbase)[0]
            self.last.update(plan_ms=1e3 * (time.perf_counter() - started))
            heading = sim[:, StateIndex.HEADING]
            return Trajectory(time=DT * np.arange(PLAN_STEPS + 1), x=sim[:, 0] + r2c * np.cos(heading),
                              y=sim[:, 1] + r2c * np.sin(heading), heading=heading,
                              speed=sim[:, StateIndex.SPEED], acceleration=sim[:, StateIndex.ACCELERATION],
                              steering=sim[:, StateIndex.STEERING])
        speed = generator.speed[best]
        accel = np.append(np.diff(speed) / DT, 0.0)
        self.last.update(plan_ms=1e3 * (time.perf_counter() - started))
        return Trajectory(time=DT * np.arange(PLAN_STEPS + 1), x=poses[:, 0] + r2c * np.cos(poses[:, 2]),
                          y=poses[:, 1] + r2c * np.sin(poses[:, 2]),
                          heading=np.angle(np.exp(1j * poses[:, 2])), speed=np.maximum(speed, 0.0),
                          acceleration=accel)
