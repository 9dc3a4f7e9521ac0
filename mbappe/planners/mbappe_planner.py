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

import dataclasses
import importlib.util
import logging
import math
import time

import numpy as np

from mbappe.control import (
    BicycleParameters,
    LQRParameters,
    StateIndex,
    centre_poses_to_rear_axle,
    ego_to_rear_axle_state,
    rear_axle_poses_to_centre,
    wrap_angle,
)
from mbappe.errors import MbappeError
from mbappe.geometry import box_corners, boxes_overlap
from mbappe.mcts.actions import (
    ACCELERATIONS,
    NUM_STEER,
    STEERINGS,
    STEPS_PER_DECISION,
    accel_index,
    steer_index,
    steering_angles,
)
from mbappe.mcts.config import MctsConfig
from mbappe.mcts.prior import continuous_index, crafted_centre, prior_tables
from mbappe.mcts.reference import ReferencePath, route_from_ego
from mbappe.mcts.search import (
    CAUSE_COLLISION,
    CAUSE_COLLISION_STATIC,
    CAUSE_OFFROAD,
    F_JERK_LIMIT,
    I_RAMP_STEPS,
    ST_ACHIEVED,
    ST_OFFSET,
    extend_path,
    lateral_offset,
    nearest_ref_global,
)
from mbappe.mcts.tree import PENALTY_STATIC, Tree, grow_tree
from mbappe.mcts.world import WorldModel, build_world, reach_radius
from mbappe.planners.pdm.simulator import simulate_compiled
from mbappe.predictors.base import make_predictor
from mbappe.predictors.ego_prior import ego_prior_action
from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, Trajectory

EMERGENCY_JERK = 20.0  # m/s^3: an emergency stop reaches its deceleration in a few tenths of a second
# tracked_check: how far ahead the LQR-tracked plans are checked, and what counts as off the road
TRACKED_STEPS = 30  # 3 s: the tracker's error builds over its 1 s look-ahead; later the plan is redone
TRACKED_OFFROAD_M = 0.3  # nuPlan's drivable-area compliance threshold
# at a standstill the devkit's lateral LQR has no authority and a 3 s open-loop rollout of a
# pull-away swings wide where the re-planned closed loop does not: it held queued egos at a stop
TRACKED_MIN_SPEED = 0.5  # m/s
# tracked_output=compensated: fixed-point passes and how far a pose may be moved
COMPENSATE_PASSES = 3
COMPENSATE_MAX_M = 1.5
COMPENSATE_MAX_RAD = 0.35
# start_jerk_limit holds this long: nuPlan's jerk filter (windows 7 and 15 frames) fits the first
# 1.4 s of a history with one polynomial
START_JERK_S = 1.5
# compensate_speed: the speed-loop command asked for, m/s^2 (emergency stops are not re-timed)
RETIME_COMMAND_BOUNDS = (-8.0, 4.0)
IMMINENT_DECISIONS = 2  # stop_over_failure: a failure within 2 s of the chosen path (1 s decisions)

log = logging.getLogger(__name__)


def default_predictor_name() -> str:
    """The paper's MBAPPE uses a learned predictor: 'learned' once that module exists in the
    project, 'constant_velocity' until then."""
    found = importlib.util.find_spec("mbappe.predictors.learned") is not None
    return "learned" if found else "constant_velocity"


FALLBACK_PREDICTOR = "constant_velocity"

# The planner's own options (MbappePlanner's keyword arguments; every other --planner-opt is a
# field of MctsConfig): their one-line help, for the options table of docs/mbappe.md
# (python -m mbappe.planners.options_doc).
PLANNER_OPTION_HELP = {
    "predictor": "any predictor name (`constant_velocity`, `lane_following`, `oracle`, `learned`, a dotted "
                 "path); unset: `learned` (the paper's MBAPPE is Urban Driver + MCTS), which falls back to "
                 "`constant_velocity` with a warning while no checkpoint has been trained (an explicit "
                 "`predictor=learned` fails instead)",
    "predictor_checkpoint": "checkpoint file of the learned predictor (predictor=learned only)",
    "seed": "kept for the record: the search draws no random numbers",
}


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
        self.predictor_fallback = ""  # why the default predictor was replaced, when it was
        self.seed = int(seed)
        self.predictor = None
        self.context: PlannerContext | None = None
        self.route_edges: tuple[str, ...] = ()
        self.previous_action: tuple[int, int] | None = None  # executed (accel bin, steer bin)
        self.previous_steerings: np.ndarray = STEERINGS  # the steering grid previous_action indexes
        self.reference: ReferencePath | None = None  # steering_grid=lane: the route centreline
        self.previous_offset: float | None = None  # lateral-offset target of the last plan at 0.1 s
        self._route_key, self._route = None, ()  # the observation's route and route_for's answer
        self.last_tree: Tree | None = None
        self.last_world: WorldModel | None = None
        self.last_prediction = None
        self.last_observation: Observation | None = None
        self.last_timing: dict[str, float] = {}

    # --- protocol -------------------------------------------------------------------------------
    def initialize(self, context: PlannerContext) -> None:
        self.context = context
        self.route_edges = tuple(context.route_edges)
        # compensated output is for nuPlan's LQR tracker; a perfect tracker drives the plan as drawn
        self.compensate = (self.config.tracked_output == "compensated"
                           and context.controller in (None, "lqr", "lqr_lateral"))
        # the speed loop is the full LQR's; lqr_lateral tracks the plan's speed perfectly
        self.compensate_speed = (self.compensate and self.config.compensate_speed
                                 and context.controller in (None, "lqr"))
        self.previous_action = None
        self.previous_steerings = STEERINGS
        self.previous_offset = None
        self._route_key, self._route = None, ()
        self.last_tree = None
        self.reference = (ReferencePath(context.road_map, self.route_edges)
                          if self.config.steering_grid == "lane" else None)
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

    def record(self) -> dict[str, str]:
        """The predictor this planner uses, after any fallback, and its checkpoint's sha256
        (``mbappe.planning.planner_record``: run.json and every row keep it)."""
        return {"predictor": self.predictor_name, "predictor_fallback": self.predictor_fallback,
                "predictor_checkpoint_sha256": getattr(self.predictor, "checkpoint_sha256", "")}

    def nondeterminism(self) -> str | None:
        """Why the same seed can give other results (``mbappe.planning.planner_nondeterminism``)."""
        if self.config.time_budget_ms > 0:
            return (f"time_budget_ms={self.config.time_budget_ms:g}: the search stops on the wall clock, so "
                    f"how many simulations a tick runs, and the plan, depend on the machine's speed and load")
        return None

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
            self.predictor_fallback = f"default predictor '{self.predictor_name}' unavailable: {exc}"
            self.predictor_name = FALLBACK_PREDICTOR
            return make_predictor(FALLBACK_PREDICTOR)

    def plan(self, observation: Observation) -> Trajectory:
        if self.predictor is None:
            raise MbappeError("mbappe planner: plan() called before initialize()")
        timing = {}
        t0 = time.perf_counter()
        prediction = self.predictor.predict(observation, PLAN_STEPS)
        t1 = time.perf_counter()
        route = self.route_for(observation)
        ego, vehicle = observation.ego, observation.vehicle
        path_behind, table = None, None
        if self.config.steering_grid == "lane":
            if self.reference is None or self.reference.route_edges != route:
                self.reference = ReferencePath(observation.road_map, route)
            table = self.reference.table  # a path built from here on resets the offset (below)
            if self.config.path_followers and self.config.ignore_followers:
                r2c = vehicle.rear_axle_to_center
                path_behind = self.reference.behind(ego.x - r2c * np.cos(ego.heading),
                                                    ego.y - r2c * np.sin(ego.heading), ego.heading)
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
            self.config.red_light_wall,
            self.config.pedestrian_margin,
            self.config.ignore_followers,
            self.config.forecast_growth,
            self.config.brake_growth,
            self.config.hedge_horizon,
            brake_decel=self.config.brake_decel,
            hedge_stopped=self.config.hedge_stopped,
            hedge_turn=self.config.hedge_turn,
            path_behind=path_behind,
        )
        t2 = time.perf_counter()
        ego = observation.ego
        vehicle = observation.vehicle
        steerings = self.steerings(ego.speed, vehicle.wheelbase)
        reference = None
        if self.config.steering_grid == "lane":
            r2c = vehicle.rear_axle_to_center
            ahead = reach_radius(ego.speed, world.default_speed_limit, self.config.horizon) + 20.0
            reference = self.reference.window(ego.x - r2c * np.cos(ego.heading),
                                              ego.y - r2c * np.sin(ego.heading), ego.heading, ahead=ahead)
            if self.reference.table is not table:
                self.previous_offset = None  # a new path: offsets are measured from it now
        early, late = self.prior_tables(observation, prediction, world, steerings, reference)
        root_action = self.root_window_centre(observation, steerings, reference)

        config = self.config
        if config.start_jerk_limit > 0 and observation.time < START_JERK_S:  # time 0: the first tick
            config = dataclasses.replace(config, jerk_limit=config.start_jerk_limit)
        if config.start_jerk_rise > 0 and observation.time >= START_JERK_S:
            config = dataclasses.replace(config, start_jerk_rise=0.0)  # the start's limit is over

        def search(root, config=config):
            return grow_tree(world, vehicle, (ego.x, ego.y, ego.heading), ego.speed, config, early, late,
                             root, steerings, reference, (float(ego.acceleration), float(ego.steering)),
                             self.speed_cap(observation, world), self.previous_offset)

        tree = search(root_action)
        widened = False
        if self.config.widen_when_doomed and root_action is not None and self.config.tree_constraint \
                and self._doomed(tree, self.forfeit_bound):
            # every branch the tree constraint allows ends in a collision (e.g. it centres on last
            # tick's acceleration and a lead brakes hard): search again with the whole grid at
            # the root, so that a hard brake is among the choices
            full = dataclasses.replace(self.config, start_jerk_rise=0.0) if self.config.start_jerk_rise \
                else self.config
            tree, widened = search(None, full), True  # the whole grid at full jerk
        braking = False
        if self.config.widen_when_doomed and self._doomed(tree, self.forfeit_bound):
            # still no branch without a collision: every choice is as bad to the tree, which then
            # picks by progress and drives on through what it hits. Brake as hard as the grid
            # allows and keep the lateral target, to end the danger (and any damage) soonest.
            tree.chosen, braking = self._hardest_brake(tree), True
        elif widened and self.config.stop_over_failure and self.config.emergency_decel > 0 \
                and self._fails(tree, IMMINENT_DECISIONS):
            # the tree constraint's branches all collided and the widened tree's best leaves the
            # road or collides within 2 s: no comfort-ramped brake stops in time. The emergency
            # stop is outside the grid, so it is checked here, as the LQR tracker would drive it
            # (only when widened: a turn the branches leave the road in, with no agent in the way,
            # must not make the ego stop in it; only imminent: a failure 5 s on is re-planned)
            brake_path = self._hardest_brake(tree)
            chosen, tree.chosen = tree.chosen, brake_path
            stop = self.emergency_stop(tree, observation)
            if self._clean(observation, world, stop, tracked=ego.speed >= TRACKED_MIN_SPEED)[0]:
                braking = True
            else:
                tree.chosen = chosen
        tracked_switch, trajectory = False, None
        moving = ego.speed >= TRACKED_MIN_SPEED
        if self.config.tracked_check > 0 and not braking and tree.chosen.size and moving:
            path, trajectory = self.tracked_choice(tree, observation, world)  # compensated there
            if path is not None:
                tree.chosen, tracked_switch = path, True
        t3 = time.perf_counter()
        if braking and self.config.emergency_decel > 0:
            trajectory = self.emergency_stop(tree, observation)
        elif trajectory is None:
            trajectory = self.trajectory(tree, observation)
            if self.compensate and not braking:
                trajectory = self.compensated(observation, trajectory, speed=self.compensate_speed)[0]
        if self.config.tracked_output == "tracked" and not braking and moving:
            trajectory = self.as_tracked(observation, trajectory)
        if tree.chosen.size:
            first = int(tree.chosen[0])
            # the tree constraint's centre at the next tick: the action executed now (with ramps,
            # the bin aimed at; held actions: what the segment achieved, a stop clamping a brake)
            achieved = ACCELERATIONS[tree.action[first] // NUM_STEER] if self.config.ramp_steps else \
                float(tree.state[first, ST_ACHIEVED])
            self.previous_action = (accel_index(float(achieved)), int(tree.action[first]) % NUM_STEER)
            self.previous_steerings = tree.steerings
            if tree.lane_offsets:
                self.previous_offset = float(tree.controls[first, 0, 3])
        t4 = time.perf_counter()
        timing.update(
            predict_ms=1e3 * (t1 - t0),
            world_ms=1e3 * (t2 - t1),
            search_ms=1e3 * (t3 - t2),
            extract_ms=1e3 * (t4 - t3),
            total_ms=1e3 * (t4 - t0),
            nodes=tree.num_nodes,
            simulations=tree.simulations,
            **tree_depths(tree),
            agents=int(world.agent_x.shape[0]),
            widened=widened,
            emergency_brake=braking,
            tracked_switch=tracked_switch,
        )
        self.last_tree, self.last_world, self.last_prediction = tree, world, prediction
        self.last_observation, self.last_timing = observation, timing
        return trajectory

    # --- steps ----------------------------------------------------------------------------------
    def _hardest_brake(self, tree: Tree) -> np.ndarray:
        """[the root child with the lowest acceleration, and among those the steering value
        nearest to holding course: the current lateral target (lane bins) or straight wheels]."""
        kids = tree.children(0)
        if not len(kids):
            return tree.chosen
        accel_bins = tree.action[kids] // NUM_STEER
        kids = kids[accel_bins == accel_bins.min()]
        hold = self.previous_offset if tree.lane_offsets and self.previous_offset is not None else 0.0
        values = np.asarray(tree.steerings)[tree.action[kids] % NUM_STEER]
        return np.array([int(kids[int(np.argmin(np.abs(values - hold)))])], dtype=np.int64)

    @staticmethod
    def _fails(tree: Tree, decisions: int) -> bool:
        """The chosen path's first ``decisions`` nodes end in a collision or off the road."""
        bad = (CAUSE_COLLISION, CAUSE_COLLISION_STATIC, CAUSE_OFFROAD)
        return bool(tree.chosen.size) and bool(np.isin(tree.cause[tree.chosen[:decisions]], bad).any())

    def _clean(self, observation: Observation, world: WorldModel, *plans: Trajectory,
               steps: int = PLAN_STEPS, tracked: bool = False) -> np.ndarray:
        """(K,) bool: each plan's first ``steps`` poses stay on the road (every corner within
        TRACKED_OFFROAD_M) and clear of the world's agents while the ego moves. ``tracked``: the
        plans as nuPlan's LQR tracker would drive them from the measured state, not as drawn."""
        vehicle = observation.vehicle
        if tracked:
            reference = np.stack([np.stack([p.x, p.y, p.heading], axis=-1)[: steps + 11] for p in plans])
            states = simulate_compiled(ego_to_rear_axle_state(observation.ego, vehicle),
                                       centre_poses_to_rear_axle(reference, vehicle), vehicle.wheelbase,
                                       steps)[:, 1:]
            cx, cy, heading = np.moveaxis(rear_axle_poses_to_centre(states, vehicle), -1, 0)
            speed = states[..., 3]
        else:
            cx, cy, heading, speed = (np.stack([getattr(p, name)[1: steps + 1] for p in plans])
                                      for name in ("x", "y", "heading", "speed"))
        corners = box_corners(cx, cy, heading, vehicle.length, vehicle.width)  # (K, S, 4, 2)
        outside = observation.road_map.distance_outside(corners).max(axis=-1)  # (K, S): worst corner
        offroad = (outside > TRACKED_OFFROAD_M).any(axis=1)
        collides = np.zeros(len(plans), dtype=bool)
        if world.agent_x.shape[0]:
            t = np.arange(1, steps + 1)
            ax, ay = world.agent_x[:, t], world.agent_y[:, t]  # (A, S)
            reach = 0.5 * math.hypot(vehicle.length, vehicle.width) + world.agent_radius[:, t]
            near = np.hypot(cx[:, None, :] - ax[None], cy[:, None, :] - ay[None]) < reach[None]  # (K, A, S)
            # a stopped ego is not at fault (the tree's own rule, stopped_ego_speed)
            near &= (speed > self.config.stopped_ego_speed)[:, None, :]
            k, a, j = np.nonzero(near)
            if k.size:
                agent_heading = np.arctan2(world.agent_sin[a, t[j]], world.agent_cos[a, t[j]])
                length, width = 2.0 * world.agent_half_length_t[a, t[j]], 2.0 * world.agent_half_width[a]
                agents = box_corners(ax[a, j], ay[a, j], agent_heading, length, width)
                hit = boxes_overlap(corners[k, j], agents)
                np.logical_or.at(collides, k[hit], True)
        return ~(offroad | collides)

    @property
    def forfeit_bound(self) -> float:
        """What a failed child's terminal_forfeit can add to its value at most (<= 0): with a
        bounded forfeit a road exit that is also close to a car is worth -1 - 1 - 1, below a
        static collision, and must not read as doomed."""
        config = self.config
        if not config.terminal_forfeit or config.forfeit_decisions <= 0:
            return 0.0
        return config.forfeit_decisions * min(config.headway_penalty, config.ttc_penalty)

    @staticmethod
    def _doomed(tree: Tree, forfeit: float = 0.0) -> bool:
        """The chosen path ends in a collision, or the best root child is worth no more than a
        collision with a static object (its best continuation collides: backup=best values),
        ``forfeit`` (a bounded terminal_forfeit, <= 0) included."""
        if not tree.chosen.size:
            return False
        if np.isin(tree.cause[tree.chosen], (CAUSE_COLLISION, CAUSE_COLLISION_STATIC)).any():
            return True
        return float(tree.q[int(tree.chosen[0])]) <= PENALTY_STATIC + forfeit

    def route_for(self, observation: Observation) -> tuple[str, ...]:
        """The observation's route, with the ego's own edge first when the route starts past it
        (``reference.route_from_ego``; worked out once per route)."""
        route = tuple(observation.route_edges) or self.route_edges
        if self._route_key != route:
            ego, r2c = observation.ego, observation.vehicle.rear_axle_to_center
            self._route_key = route
            self._route = route_from_ego(observation.road_map, route, ego.x - r2c * math.cos(ego.heading),
                                         ego.y - r2c * math.sin(ego.heading), ego.heading)
        return self._route

    def steerings(self, speed: float, wheelbase: float) -> np.ndarray:
        """The tick's 13 steering angles (``steering_grid``; uniform: the paper's constant)."""
        config = self.config
        return steering_angles(
            config.steering_grid, speed, wheelbase, config.steering_lat_accel, config.steering_speed_floor
        )

    def prior_tables(self, observation: Observation, prediction, world: WorldModel, steerings=None,
                     reference=None):
        config = self.config
        ego = observation.ego
        learned = None
        if config.prior in ("both", "learned") and prediction.ego is not None and len(prediction.ego):
            accel, steer = ego_prior_action(
                prediction.ego, ego.speed, observation.vehicle.wheelbase, DT, STEPS_PER_DECISION
            )
            grid = None if steerings is None or steerings is STEERINGS else steerings
            if reference is not None and len(reference):
                # lane-relative bins: P_l centred on the predicted ego's lateral offset at 1 s
                px, py = (float(v) for v in prediction.ego[STEPS_PER_DECISION - 1, :2])
                steer = float(lateral_offset(reference, nearest_ref_global(reference, px, py), px, py))
            learned = continuous_index(accel, steer, grid)
        crafted = crafted_centre(config.crafted_centre, ego.speed, world.default_speed_limit)
        if steerings is not None and steerings is not STEERINGS:
            crafted = (crafted[0], continuous_index(0.0, 0.0, steerings)[1])
        return prior_tables(config.prior, crafted, learned, config.prior_sigma2, config.prior_kernel)

    def root_window_centre(self, observation: Observation, steerings, reference) -> tuple[int, int] | None:
        """The tree constraint's centre: the previous tick's executed action (paper), or the
        ego's measured acceleration and steering (reference code; lane bins: its offset)."""
        if self.config.root_centre == "previous":
            return self.previous_action
        ego = observation.ego
        if reference is not None and len(reference):
            r2c = observation.vehicle.rear_axle_to_center
            rx, ry = ego.x - r2c * np.cos(ego.heading), ego.y - r2c * np.sin(ego.heading)
            value = float(lateral_offset(reference, nearest_ref_global(reference, rx, ry), rx, ry))
        else:
            value = float(ego.steering)
        return accel_index(float(ego.acceleration)), int(np.argmin(np.abs(np.asarray(steerings) - value)))

    def speed_cap(self, observation: Observation, world: WorldModel) -> float:
        """speed_cap=reference: progress saturates at min(13.4, agents' top speed (clipped to 6..10) + 1)
        m/s (the lane limit applies anyway); none: no cap."""
        if self.config.speed_cap == "none":
            return math.inf
        agents = observation.agents
        moving = agents.speed[:, -1][agents.valid[:, -1]] if agents.num_agents else np.zeros(0)
        top = float(np.clip(moving.max() if moving.size else 0.0, 6.0, 10.0))
        return min(13.4, top + 1.0)

    def emergency_stop(self, tree: Tree, observation: Observation) -> Trajectory:
        """A stop at ``emergency_decel`` from the current state, reached at EMERGENCY_JERK rather
        than the tree's comfort ramp, holding the hardest-brake child's lateral target: what a
        driver does when every choice in the comfort grid (at most -3 m/s^2) runs into something.
        A collision is a zero in nuPlan's score, a comfort failure costs a fraction of it."""
        fp, ip = (value.copy() for value in tree.params)
        fp[F_JERK_LIMIT] = EMERGENCY_JERK
        ip[I_RAMP_STEPS] = 0
        if tree.chosen.size:  # a lateral offset (lane bins) or a steering angle
            hold = float(tree.steerings[tree.action[int(tree.chosen[0])] % NUM_STEER])
        else:
            hold = float(tree.state[0, ST_OFFSET]) if tree.lane_offsets else 0.0
        poses, controls = extend_path(fp, ip, tree.state[0], -self.config.emergency_decel, hold, PLAN_STEPS,
                                      tree.reference if tree.lane_offsets else np.zeros((0, 4)))
        return self._as_trajectory(observation, poses, controls)

    def tracked_choice(self, tree: Tree, observation: Observation, world: WorldModel
                       ) -> tuple[np.ndarray | None, Trajectory | None]:
        """A path whose plan, as nuPlan's LQR tracker would drive it from the measured state,
        stays on the road and clear of the world's agents for TRACKED_STEPS, when the chosen one's
        does not, and the plan to execute (None, plan: keep the chosen path; None, None: nothing
        was built). The tree integrates its own tracking law, not the
        devkit's (a 0.2 s actuator lag, a speed-only longitudinal loop of gain 10/11), so a plan a
        few centimetres inside a turn's kerb, or braking at the last moment behind a stopping lead,
        can be driven 0.3-0.5 m over the kerb or into the lead. Candidates (``tracked_check`` of
        them, the chosen path first): in turn, the best root child of the next harder braking bin
        and the next best one at the chosen acceleration, each with its best continuation and
        only if that ends in no collision or off-road; the first clean one is taken."""
        config = self.config
        kids = tree.children(0)
        if not (config.backup == "best" and config.select == "q"):
            kids = kids[tree.visits[kids] > 0]
        if kids.size < 2:
            return None, None
        first = int(tree.chosen[0])
        chosen_bin = int(tree.action[first]) // NUM_STEER
        by_value = kids[np.argsort(-tree.q[kids], kind="stable")]
        bins = tree.action[by_value] // NUM_STEER
        # alternatives of two kinds, taken in turn: harder braking (the best child of each lower
        # acceleration bin, nearest first) and other lateral targets at the chosen acceleration
        lower = sorted(set(bins[bins < chosen_bin].tolist()), reverse=True)
        brake = [int(by_value[bins == b][0]) for b in lower]
        same = [int(k) for k in by_value[bins == chosen_bin] if int(k) != first]
        ordered = []
        for i in range(max(len(brake), len(same))):
            ordered += brake[i:i + 1] + same[i:i + 1]
        candidates = [np.asarray(tree.chosen, dtype=np.int64)]
        bad = (CAUSE_COLLISION, CAUSE_COLLISION_STATIC, CAUSE_OFFROAD)
        for kid in ordered:
            if len(candidates) >= config.tracked_check:
                break
            path = np.concatenate([[kid], tree.extract(config.select, config.backup, start=kid)])
            if not np.isin(tree.cause[path], bad).any():
                candidates.append(path.astype(np.int64))
        if len(candidates) < 2:
            return None, None
        plans = [self.trajectory(tree, observation, path) for path in candidates]
        if self.compensate:  # checked as handed over: the references the tracker will be given
            plans = self.compensated(observation, *plans, speed=self.compensate_speed)
        clean = self._clean(observation, world, *plans, steps=TRACKED_STEPS, tracked=True)
        if clean[0] or not clean.any():
            return None, plans[0]
        best = int(np.argmax(clean))
        return candidates[best], plans[best]

    @staticmethod
    def as_tracked(observation: Observation, plan: Trajectory) -> Trajectory:
        """``plan`` as nuPlan's LQR tracker drives it from the measured state (tracked_output):
        the tracker then follows a reference it can follow, as PDM-Closed's output is."""
        vehicle = observation.vehicle
        reference = np.stack([plan.x, plan.y, plan.heading], axis=-1)[None]
        states = simulate_compiled(ego_to_rear_axle_state(observation.ego, vehicle),
                                   centre_poses_to_rear_axle(reference, vehicle), vehicle.wheelbase)[0]
        x, y, heading = rear_axle_poses_to_centre(states, vehicle).T
        return Trajectory(time=plan.time.copy(), x=x, y=y, heading=plan_heading(heading),
                          speed=np.maximum(states[:, 3], 0.0), acceleration=states[:, 4],
                          steering=states[:, 5])

    @staticmethod
    def compensated(observation: Observation, *plans: Trajectory, speed: bool = False) -> list[Trajectory]:
        """Each plan's poses moved so that nuPlan's LQR tracker, driving them from the measured
        state, drives the plan (tracked_output=compensated): the devkit's lateral LQR weighs only
        the error 1 s ahead, so it cuts a tight turn it enters and unwinds its steering late at the
        exit. A few fixed-point passes (each pose moved across the path by the driven path's
        lateral error there and turned by its heading error, COMPENSATE_MAX_M / _RAD at most)
        lead it onto the plan. The tracker is deterministic and the planner knows it, as
        PDM-Closed does. The plans are driven together, one batch per pass. ``speed``: the first
        second re-timed first (``retimed_for_speed_loop``)."""
        vehicle = observation.vehicle
        state0 = ego_to_rear_axle_state(observation.ego, vehicle)
        desired = centre_poses_to_rear_axle(
            np.stack([np.stack([p.x, p.y, p.heading], axis=-1) for p in plans]), vehicle)  # (B, P, 3)
        if speed:
            next_accel = np.array([float(p.acceleration[1]) if p.acceleration is not None
                                   and len(p.acceleration) > 1 else 0.0 for p in plans])
            desired = retimed_for_speed_loop(desired, float(state0[StateIndex.SPEED]),
                                             float(state0[StateIndex.ACCELERATION]), next_accel)
        reference = desired.copy()
        normal = np.stack([-np.sin(desired[:, 1:, 2]), np.cos(desired[:, 1:, 2])], axis=-1)
        for _ in range(COMPENSATE_PASSES):
            driven = simulate_compiled(state0, reference, vehicle.wheelbase)
            # only across the path: moved along it, the poses would change the speed profile
            # the speed-only longitudinal loop follows, and every correction would be a jerk
            lateral = np.einsum("bij,bij->bi", desired[:, 1:, :2] - driven[:, 1:, :2], normal)
            reference[:, 1:, :2] += lateral[..., None] * normal
            reference[:, 1:, 2] += wrap_angle(desired[:, 1:, 2] - driven[:, 1:, 2])
            offset = reference[:, 1:, :2] - desired[:, 1:, :2]
            size = np.hypot(offset[..., 0], offset[..., 1])
            scale = np.minimum(1.0, COMPENSATE_MAX_M / np.maximum(size, 1e-9))
            reference[:, 1:, :2] = desired[:, 1:, :2] + offset * scale[..., None]
            reference[:, 1:, 2] = desired[:, 1:, 2] + np.clip(
                wrap_angle(reference[:, 1:, 2] - desired[:, 1:, 2]), -COMPENSATE_MAX_RAD, COMPENSATE_MAX_RAD)
        x, y, heading = np.moveaxis(rear_axle_poses_to_centre(reference, vehicle), -1, 0)
        heading = plan_heading(heading)
        return [Trajectory(time=p.time.copy(), x=x[k], y=y[k], heading=heading[k], speed=p.speed,
                           acceleration=p.acceleration, steering=p.steering) for k, p in enumerate(plans)]

    def trajectory(self, tree: Tree, observation: Observation, path: np.ndarray | None = None) -> Trajectory:
        """The chosen path's own integrated steps (as the tree simulated them), continued with its
        last action to 8 s (from the root with a = 0 and no steering, or the route centreline, when
        nothing was chosen). ``path``: these nodes instead of ``tree.chosen``."""
        chosen = [int(n) for n in (tree.chosen if path is None else path)][: PLAN_STEPS // STEPS_PER_DECISION]
        poses = [tree.poses[n] for n in chosen]
        controls = [tree.controls[n] for n in chosen]
        remaining = PLAN_STEPS - STEPS_PER_DECISION * len(chosen)
        if remaining > 0:
            last = chosen[-1] if chosen else 0
            if chosen:
                accel = float(ACCELERATIONS[tree.action[last] // NUM_STEER])
                steer = float(tree.steerings[tree.action[last] % NUM_STEER])
            else:
                accel, steer = 0.0, 0.0
            fp, ip = tree.params
            tail_poses, tail_controls = extend_path(fp, ip, tree.state[last], accel, steer, remaining,
                                                    tree.reference if tree.lane_offsets else np.zeros((0, 4)))
            poses.append(tail_poses)
            controls.append(tail_controls)
        poses, controls = np.concatenate(poses, axis=0), np.concatenate(controls, axis=0)
        return self._as_trajectory(observation, poses, controls)

    @staticmethod
    def _as_trajectory(observation: Observation, poses: np.ndarray, controls: np.ndarray) -> Trajectory:
        """The plan from the current pose through ``poses`` (box centres, PLAN_STEPS rows)."""
        ego = observation.ego
        heading = np.concatenate([[ego.heading], poses[:, 2]])
        return Trajectory(
            time=DT * np.arange(PLAN_STEPS + 1),
            x=np.concatenate([[ego.x], poses[:, 0]]),
            y=np.concatenate([[ego.y], poses[:, 1]]),
            heading=plan_heading(heading),
            speed=np.concatenate([[max(0.0, ego.speed)], controls[:, 0]]),
            acceleration=np.concatenate([controls[:1, 1], controls[:, 1]]),
            steering=np.concatenate([controls[:1, 2], controls[:, 2]]),
        )


def retimed_for_speed_loop(poses: np.ndarray, speed: float, accel: float, next_accel: np.ndarray,
                           lqr: LQRParameters | None = None, bicycle: BicycleParameters | None = None
                           ) -> np.ndarray:
    """Rear-axle poses (B, P, 3), one per 0.1 s, moved along their own path so that nuPlan's LQR
    speed loop, driving them now, makes the ego's acceleration the plan's ``next_accel`` (B,) at
    the next tick. The loop's one-step command is k (v_ref - v), v_ref the speed fitted to the
    poses ``tracking_horizon`` ahead: the mean acceleration of the next second, not the next
    tick's, and the actuator lag lets a third of the command's change through per tick. A plan
    that ramps its acceleration (the tree's jerk limit) came out of the tracker at about twice
    the ramp; here the first second's speeds are set to the command the lag needs, then faded
    back to the plan's over the next second."""
    lqr, bicycle = lqr or LQRParameters(), bicycle or BicycleParameters()
    dt, horizon = lqr.discretization_time, lqr.tracking_horizon
    span = horizon * dt
    gain = span * lqr.q_longitudinal / (span * span * lqr.q_longitudinal + lqr.r_longitudinal)
    lag = dt / (dt + bicycle.accel_time_constant)
    command = np.clip(accel + (next_accel - accel) / lag, *RETIME_COMMAND_BOUNDS)  # (B,)
    batch, count = poses.shape[:2]
    steps = np.arange(count - 1)
    plan_speed = np.hypot(*np.moveaxis(np.diff(poses[:, :, :2], axis=1), -1, 0)) / dt  # (B, P-1)
    ramp = speed + (command / gain)[:, None] * dt * np.minimum(steps, horizon)[None]
    fade = np.clip(1.0 - (steps - horizon) / horizon, 0.0, 1.0)[None]  # 1 over the first second, then to 0
    at_horizon = plan_speed[:, min(horizon, count - 2)][:, None]
    offset = np.where(steps[None] <= horizon, ramp - plan_speed, (ramp[:, -1:] - at_horizon) * fade)
    new_speed = np.maximum(plan_speed + offset, 0.0)
    along = np.concatenate([np.zeros((batch, 1)), np.cumsum(plan_speed * dt, axis=1)], axis=1)
    wanted = np.concatenate([np.zeros((batch, 1)), np.cumsum(new_speed * dt, axis=1)], axis=1)
    out = np.empty_like(poses)
    for b in range(batch):
        # strictly increasing arc length (a stopped plan repeats its pose), then straight on past the end
        s = along[b] + 1e-9 * np.arange(count)
        beyond = np.maximum(wanted[b] - s[-1], 0.0)
        heading = np.unwrap(poses[b, :, 2])
        out[b, :, 0] = np.interp(wanted[b], s, poses[b, :, 0]) + beyond * np.cos(heading[-1])
        out[b, :, 1] = np.interp(wanted[b], s, poses[b, :, 1]) + beyond * np.sin(heading[-1])
        out[b, :, 2] = np.interp(wanted[b], s, heading)
    return out


def plan_heading(heading: np.ndarray) -> np.ndarray:
    """Headings of a returned plan, in (-pi, pi]."""
    return np.pi - np.mod(np.pi - heading, 2 * np.pi)


def tree_depths(tree: Tree) -> dict[str, float]:
    """Search depth of one tick, in decisions (1 s each): of the chosen path, of the deepest
    node, and whether the chosen path reaches the 8 s horizon (or ends in a known failure)."""
    chosen_depth = int(tree.depth[tree.chosen[-1]]) if tree.chosen.size else 0
    return {"chosen_depth": chosen_depth, "max_depth": int(tree.depth.max()) if tree.num_nodes else 0}


def executed_action(planner: MbappePlanner) -> tuple[float, float] | None:
    """(acceleration, steering) of the last tick's first chosen decision, or None."""
    if planner.previous_action is None:
        return None
    steering = planner.previous_steerings[planner.previous_action[1]]
    return float(ACCELERATIONS[planner.previous_action[0]]), float(steering)


__all__ = ["MbappePlanner", "default_predictor_name", "executed_action", "steer_index"]
