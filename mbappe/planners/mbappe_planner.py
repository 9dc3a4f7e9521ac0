"""MBAPPE: Monte-Carlo tree search in a partially learned world model (the paper's planner).

Each tick: (1) the predictor forecasts every agent for 8 s (and the ego, for P_l); (2) the world
model of the tick is built (``mbappe.mcts.world``); (3) the compiled tree search runs 256
simulations (``mbappe.mcts.search``); (4) the chosen action sequence (max Q) is integrated with
the bicycle model into an 8 s trajectory (81 poses, t = 0 included). The last tree is kept in
``last_tree`` / ``last_world`` for ``mbappe.explain``.

Options (constructor keyword arguments; ``mbappe run --planner mbappe --planner-opt k=v``): every
field of ``mbappe.mcts.config.MctsConfig`` plus ``predictor`` and ``seed``; see docs/mbappe.md.
"""

from __future__ import annotations

import importlib.util
import logging
import time

import numpy as np

from mbappe.errors import MbappeError
from mbappe.mcts.actions import (
    ACCELERATIONS,
    NUM_STEER,
    STEERINGS,
    STEPS_PER_DECISION,
    accel_index,
    rollout,
    steer_index,
    steering_angles,
)
from mbappe.mcts.config import MctsConfig
from mbappe.mcts.prior import continuous_index, crafted_centre, prior_tables
from mbappe.mcts.tree import Tree, grow_tree
from mbappe.mcts.world import WorldModel, build_world
from mbappe.predictors.base import make_predictor
from mbappe.predictors.ego_prior import ego_prior_action
from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory

log = logging.getLogger(__name__)


def default_predictor_name() -> str:
    """The paper's MBAPPE uses a learned predictor: 'learned' once that module exists in the
    project, 'constant_velocity' until then."""
    found = importlib.util.find_spec("mbappe.predictors.learned") is not None
    return "learned" if found else "constant_velocity"


FALLBACK_PREDICTOR = "constant_velocity"


class MbappePlanner:
    name = "mbappe"

    def __init__(
        self, predictor: str | None = None, seed: int = 0, predictor_checkpoint: str | None = None, **options
    ):
        self.config = MctsConfig.from_options(**options)
        # An explicit predictor (or checkpoint) must work; the default one ('learned') falls back
        # to constant velocity, with a warning, only when no checkpoint was named.
        self.predictor_explicit = bool(predictor) or bool(predictor_checkpoint)
        self.predictor_name = str(predictor) if predictor else default_predictor_name()
        self.predictor_checkpoint = predictor_checkpoint
        self.seed = int(seed)
        self.predictor = None
        self.context: PlannerContext | None = None
        self.route_edges: tuple[str, ...] = ()
        self.previous_action: tuple[int, int] | None = None  # executed (accel bin, steer bin)
        self.previous_steerings: np.ndarray = STEERINGS  # the steering grid previous_action indexes
        self.last_tree: Tree | None = None
        self.last_world: WorldModel | None = None
        self.last_prediction = None
        self.last_observation: Observation | None = None
        self.last_timing: dict[str, float] = {}

    # --- protocol -------------------------------------------------------------------------------
    def initialize(self, context: PlannerContext) -> None:
        self.context = context
        self.route_edges = tuple(context.route_edges)
        self.previous_action = None
        self.previous_steerings = STEERINGS
        self.last_tree = None
        if self.predictor is None:
            self.predictor = self._make_predictor()
        self.predictor.initialize(context)

    def preflight(self) -> None:
        """Build the predictor (load its checkpoint) now: the runner calls this in the parent, so a
        bad predictor option fails once, before any worker starts (mbappe.planning.preflight_planner)."""
        if self.predictor_checkpoint and self.predictor_name != "learned":
            raise MbappeError(f"predictor_checkpoint is only read by predictor=learned, "
                              f"not predictor={self.predictor_name}")
        if self.predictor is None:
            self.predictor = self._make_predictor()

    def _make_predictor(self):
        kwargs = {}
        if self.predictor_checkpoint and self.predictor_name == "learned":
            kwargs["checkpoint"] = self.predictor_checkpoint
        try:
            return make_predictor(self.predictor_name, **kwargs)
        except MbappeError as exc:
            if self.predictor_explicit or self.predictor_name == FALLBACK_PREDICTOR:
                raise
            log.warning(
                "mbappe planner: default predictor '%s' unavailable (%s); using '%s'",
                self.predictor_name,
                exc,
                FALLBACK_PREDICTOR,
            )
            self.predictor_name = FALLBACK_PREDICTOR
            return make_predictor(FALLBACK_PREDICTOR)

    def plan(self, observation: Observation) -> Trajectory:
        if self.predictor is None:
            raise MbappeError("mbappe planner: plan() called before initialize()")
        timing = {}
        t0 = time.perf_counter()
        prediction = self.predictor.predict(observation, PLAN_STEPS)
        t1 = time.perf_counter()
        route = tuple(observation.route_edges) or self.route_edges
        world = build_world(
            observation,
            prediction,
            route,
            self.config.raster_resolution,
            self.config.horizon,
            self.config.collision_margins,
            self.config.route_junctions,
            self.config.centreline,
            self.config.speed_limit,
        )
        t2 = time.perf_counter()
        ego = observation.ego
        steerings = self.steerings(ego.speed, observation.vehicle.wheelbase)
        early, late = self.prior_tables(observation, prediction, world, steerings)
        tree = grow_tree(
            world,
            observation.vehicle,
            (ego.x, ego.y, ego.heading),
            ego.speed,
            self.config,
            early,
            late,
            self.previous_action,
            steerings,
        )
        t3 = time.perf_counter()
        trajectory = self.trajectory(tree, observation)
        if tree.chosen.size:
            first = int(tree.chosen[0])
            self.previous_action = (
                accel_index(float(tree.state[first, 4])),
                int(tree.action[first]) % NUM_STEER,
            )
            self.previous_steerings = tree.steerings
        t4 = time.perf_counter()
        timing.update(
            predict_ms=1e3 * (t1 - t0),
            world_ms=1e3 * (t2 - t1),
            search_ms=1e3 * (t3 - t2),
            extract_ms=1e3 * (t4 - t3),
            total_ms=1e3 * (t4 - t0),
            nodes=tree.num_nodes,
            agents=int(world.agent_x.shape[0]),
        )
        self.last_tree, self.last_world, self.last_prediction = tree, world, prediction
        self.last_observation, self.last_timing = observation, timing
        return trajectory

    # --- steps ----------------------------------------------------------------------------------
    def steerings(self, speed: float, wheelbase: float) -> np.ndarray:
        """The tick's 13 steering angles (``steering_grid``; uniform: the paper's constant)."""
        config = self.config
        return steering_angles(
            config.steering_grid, speed, wheelbase, config.steering_lat_accel, config.steering_speed_floor
        )

    def prior_tables(self, observation: Observation, prediction, world: WorldModel, steerings=None):
        config = self.config
        ego = observation.ego
        learned = None
        if config.prior in ("both", "learned") and prediction.ego is not None and len(prediction.ego):
            accel, steer = ego_prior_action(
                prediction.ego, ego.speed, observation.vehicle.wheelbase, DT, STEPS_PER_DECISION
            )
            grid = None if steerings is None or steerings is STEERINGS else steerings
            learned = continuous_index(accel, steer, grid)
        crafted = crafted_centre(config.crafted_centre, ego.speed, world.default_speed_limit)
        return prior_tables(config.prior, crafted, learned, config.prior_sigma2, config.prior_kernel)

    def trajectory(self, tree: Tree, observation: Observation) -> Trajectory:
        """The chosen actions, each held 10 steps, integrated for 8 s; a path shorter than 8 s
        holds its last action (straight coasting, a = 0, when nothing was chosen)."""
        ego = observation.ego
        vehicle = observation.vehicle
        chosen = [int(n) for n in tree.chosen]
        accels = np.zeros(PLAN_STEPS)
        steers = np.zeros(PLAN_STEPS)
        for level in range(PLAN_STEPS // STEPS_PER_DECISION):
            if chosen:
                node = chosen[min(level, len(chosen) - 1)]
                accels[level * STEPS_PER_DECISION : (level + 1) * STEPS_PER_DECISION] = ACCELERATIONS[
                    tree.action[node] // NUM_STEER
                ]
                steers[level * STEPS_PER_DECISION : (level + 1) * STEPS_PER_DECISION] = tree.steerings[
                    tree.action[node] % NUM_STEER
                ]
        r2c = vehicle.rear_axle_to_center
        rear = rollout(
            ego.x - r2c * np.cos(ego.heading),
            ego.y - r2c * np.sin(ego.heading),
            ego.heading,
            max(0.0, ego.speed),
            accels,
            steers,
            vehicle.wheelbase,
            DT,
        )
        heading = rear[:, 2]
        applied = np.concatenate([[accels[0]], accels])
        # The speed clamp at 0 m/s: report the acceleration actually achieved.
        achieved = np.concatenate([[(rear[1, 3] - rear[0, 3]) / DT], np.diff(rear[:, 3]) / DT])
        return Trajectory(
            time=DT * np.arange(PLAN_STEPS + 1),
            x=rear[:, 0] + r2c * np.cos(heading),
            y=rear[:, 1] + r2c * np.sin(heading),
            heading=np.pi - np.mod(np.pi - heading, 2 * np.pi),
            speed=rear[:, 3],
            acceleration=np.where(applied < 0, achieved, applied),
            steering=np.concatenate([[steers[0]], steers]),
        )


def executed_action(planner: MbappePlanner) -> tuple[float, float] | None:
    """(acceleration, steering) of the last tick's first chosen decision, or None."""
    if planner.previous_action is None:
        return None
    steering = planner.previous_steerings[planner.previous_action[1]]
    return float(ACCELERATIONS[planner.previous_action[0]]), float(steering)


__all__ = ["MbappePlanner", "default_predictor_name", "executed_action", "steer_index"]
