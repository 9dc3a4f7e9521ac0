"""One tick's tree: run the compiled search, keep the tree, extract the chosen path.

``grow_tree`` is the Python side of ``search.run_search``: it packs the options into the parameter
vectors and the world model into the grouped arrays (``search.Agents``, ``MapArrays``,
``ActionGrid``), allocates the node arrays (``search.Nodes``) and returns a ``Tree`` (truncated
copies, so the planner can keep its last tree for explanations).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from mbappe.mcts import search as S
from mbappe.mcts.actions import ACCELERATIONS, NUM_ACTIONS, NUM_STEER, STEERINGS, STEPS_PER_DECISION
from mbappe.mcts.config import MctsConfig
from mbappe.mcts.world import CENTRE_MAX_DIST, GRID_CELL, WorldModel
from mbappe.types import DT, VehicleParameters

PENALTY_COLLISION = -5.0
PENALTY_STATIC = -2.0
PENALTY_OFFROUTE = -0.5
PENALTY_OFFROAD = -1.0
BRAKE_SLACK = 0.5  # m/s: a braking action may overshoot 0 m/s by one bin over the decision


@dataclass
class Tree:
    """Struct-of-arrays tree; node 0 is the root, the edge into a node is stored on the node."""

    parent: np.ndarray  # (M,) int32, -1 for the root
    depth: np.ndarray  # (M,) int32, decision level (0 = root); node time = depth * 1 s
    action: np.ndarray  # (M,) int32, accel_index * 13 + steer_index (-1 for the root)
    first_child: np.ndarray  # (M,) int32, -1 when not expanded
    num_children: np.ndarray  # (M,) int32
    visits: np.ndarray  # (M,) int32, N
    q: np.ndarray  # (M,) float64, Q (mean return from this edge to the leaves)
    prior: np.ndarray  # (M,) float64, P
    reward: np.ndarray  # (M,) float64, r of the edge's 1 s segment
    terms: np.ndarray  # (M, 5) progress, collision, route, drivable, centreline
    cause: np.ndarray  # (M,) int8, see search.CAUSE_NAMES
    state: np.ndarray  # (M, 9) search.ST_*: rear x, rear y, heading, speed, achieved acceleration ...
    poses: np.ndarray  # (M, 10, 3) box centre x, y, heading at the segment's 10 steps
    controls: np.ndarray  # (M, 10, 4) speed, applied acceleration, steering angle, offset target
    done: np.ndarray  # (M,) int8, backup=best: the node's value is final (nothing left to explore)
    root_center: np.ndarray  # (3,) box centre x, y, heading of the ego at the root
    simulations: int
    chosen: np.ndarray  # node ids of the extracted path (root excluded)
    steerings: np.ndarray = field(default_factory=lambda: STEERINGS)  # (13,) rad, the tick's steering grid
    lane_offsets: bool = False  # steering_grid=lane: ``steerings`` holds lateral offsets (m), not angles
    # (P, 5) x, y, heading, curvature, junction flag (reference.ReferencePath; 4 columns: no flag)
    reference: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    search_ms: float = 0.0  # time spent in the compiled search
    params: tuple = ()  # (fp, ip) the search ran with (the output trajectory's tail reuses them)

    @property
    def num_nodes(self) -> int:
        return int(self.parent.shape[0])

    def children(self, node: int) -> np.ndarray:
        start = int(self.first_child[node])
        return np.arange(start, start + int(self.num_children[node])) if start >= 0 else np.zeros(0, int)

    def acceleration(self, node: int) -> float:
        return float(ACCELERATIONS[self.action[node] // NUM_STEER])

    def steering(self, node: int) -> float:
        return float(self.steerings[self.action[node] % NUM_STEER])

    def extract(self, select: str, backup: str = "mean", start: int = 0) -> np.ndarray:
        """The chosen path: from the root, the visited child of max Q (select='q', the paper) or
        of most visits (select='visits', ties by Q), down to a node without visited children.
        With backup=best every evaluated child carries a value (its segment and an estimate of
        the rest), so select='q' follows the best value down to the frontier, visited or not.
        ``start``: the path below that node instead of the root (``start`` itself excluded)."""
        path = []
        node = int(start)
        while True:
            kids = self.children(node)
            if kids.size == 0:
                break
            if not (backup == "best" and select == "q"):
                kids = kids[self.visits[kids] > 0]
            if kids.size == 0:
                break
            if select == "q":
                node = int(kids[np.argmax(self.q[kids])])
            else:
                order = np.lexsort((-self.q[kids], -self.visits[kids]))
                node = int(kids[order[0]])
            path.append(node)
        return np.asarray(path, dtype=np.int64)


_BUFFERS = threading.local()  # the node arrays of this thread's last search, reused


def _allocate(max_nodes: int) -> S.Nodes:
    """The node arrays for up to ``max_nodes`` nodes (1 + 169 per simulation: ~30 MB at the default's
    256). They are reused from one tick to the next: allocated afresh, the pages a search touches
    are mapped and zeroed by the kernel during the search, about a tenth of its time. Nothing is
    cleared: the search writes every field of a node it creates before it reads it (a test grows
    a tree on arrays another search has filled and compares it with one grown on new arrays)."""
    cached = getattr(_BUFFERS, "nodes", None)
    if cached is not None and cached.parent.shape[0] == max_nodes:
        return cached
    _BUFFERS.nodes = _new_nodes(max_nodes)
    return _BUFFERS.nodes


def _new_nodes(max_nodes: int) -> S.Nodes:
    return S.Nodes(
        parent=np.empty(max_nodes, np.int32),
        depth=np.empty(max_nodes, np.int32),
        action=np.empty(max_nodes, np.int32),
        first_child=np.empty(max_nodes, np.int32),
        num_children=np.empty(max_nodes, np.int32),
        visits=np.zeros(max_nodes, np.int32),
        q=np.zeros(max_nodes, np.float64),
        prior=np.empty(max_nodes, np.float64),
        reward=np.empty(max_nodes, np.float64),
        terms=np.empty((max_nodes, S.NUM_TERMS), np.float64),
        cause=np.empty(max_nodes, np.int8),
        state=np.empty((max_nodes, S.NUM_STATE), np.float64),
        poses=np.empty((max_nodes, STEPS_PER_DECISION, 3), np.float64),
        controls=np.empty((max_nodes, STEPS_PER_DECISION, S.NUM_CONTROLS), np.float64),
        done=np.zeros(max_nodes, np.int8),
    )


def grow_tree(
    world: WorldModel,
    vehicle: VehicleParameters,
    ego_center: tuple[float, float, float],
    speed: float,
    config: MctsConfig,
    prior_early: np.ndarray,
    prior_late: np.ndarray,
    root_action: tuple[int, int] | None,
    steerings: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    root_controls: tuple[float, float] = (0.0, 0.0),
    speed_cap: float = math.inf,
    root_offset: float | None = None,
) -> Tree:
    """Run ``config.simulations`` simulations from the ego (box centre pose, speed), or fewer
    when ``config.time_budget_ms`` runs out (the search runs in chunks and stops between them).
    ``root_action``: (accel bin, steer bin) the tree constraint centres on (the previous tick's
    executed action, or the measured state). ``steerings``: the tick's 13 steering values (None:
    the paper's uniform ``STEERINGS``; with steering_grid=lane, lateral offsets in metres).
    ``reference``: (P, 5) x, y, heading, curvature, junction flag of the route centreline
    (steering_grid=lane; without the fifth column the speed-scheduled cap holds everywhere).
    ``root_controls``: the ego's acceleration and steering now (where the ramps start).
    ``speed_cap``: cap on the progress normaliser (speed_cap=reference).
    ``root_offset``: the lateral-offset target the ramps start from (the previous tick's plan at
    0.1 s; None: the ego's measured offset). Starting from the measured offset would forgive any
    drift at every tick, and the executed first step would never correct it."""
    steerings = STEERINGS if steerings is None else np.ascontiguousarray(steerings, dtype=np.float64)
    reference = np.zeros((0, 4)) if reference is None else np.ascontiguousarray(reference, dtype=np.float64)
    x, y, heading = ego_center
    rear_x = x - vehicle.rear_axle_to_center * np.cos(heading)
    rear_y = y - vehicle.rear_axle_to_center * np.sin(heading)
    fp, ip = pack_parameters(world, vehicle, config, root_action)
    fp[S.F_ROOT_ACCEL], fp[S.F_ROOT_STEER] = root_controls
    fp[S.F_SPEED_CAP] = speed_cap
    lane = config.steering_grid == "lane" and reference.shape[0] > 0
    if lane:
        fp[S.F_ROOT_OFFSET] = root_offset if root_offset is not None else S.lateral_offset(
            reference, S.nearest_ref_global(reference, rear_x, rear_y), rear_x, rear_y)
    max_nodes = 1 + config.simulations * NUM_ACTIONS
    nodes = _allocate(max_nodes)
    root_state = np.array([rear_x, rear_y, heading, max(0.0, float(speed)), 0.0])
    grid = S.ActionGrid(
        ACCELERATIONS,
        steerings,
        np.ascontiguousarray(prior_early, dtype=np.float64),
        np.ascontiguousarray(prior_late, dtype=np.float64),
    )
    args = (fp, ip, root_state, grid, world.kernel_agents(), world.kernel_map(), reference, nodes)
    run_state = np.zeros(4, dtype=np.int64)
    started = time.perf_counter()
    if config.time_budget_ms > 0:
        # anytime: chunks of simulations until the budget is spent (one chunk is ~1-2 ms)
        while run_state[1] < config.simulations and run_state[3] == 0:
            S.run_search(*args, run_state, min(config.simulations, int(run_state[1]) + BUDGET_CHUNK))
            if 1e3 * (time.perf_counter() - started) >= config.time_budget_ms:
                break
    else:
        S.run_search(*args, run_state, config.simulations)
    search_ms = 1e3 * (time.perf_counter() - started)
    n_nodes, sims = int(run_state[0]), int(run_state[1])
    kept = {name: value[:n_nodes].copy() for name, value in nodes._asdict().items()}
    tree = Tree(
        **kept,
        root_center=np.array([x, y, heading]),
        simulations=sims,
        chosen=np.zeros(0, dtype=np.int64),
        steerings=steerings,
        lane_offsets=lane,
        reference=reference,
        search_ms=search_ms,
        params=(fp, ip),
    )
    tree.chosen = tree.extract(config.select, config.backup)
    return tree


BUDGET_CHUNK = 16  # simulations between two looks at the clock (time_budget_ms)


def pack_parameters(
    world: WorldModel, vehicle: VehicleParameters, config: MctsConfig, root_action: tuple[int, int] | None
) -> tuple[np.ndarray, np.ndarray]:
    """The float and int parameter vectors of ``search.run_search`` (indices ``search.F_*``/``I_*``)."""
    index = world.map_index
    fp = np.zeros(S.NUM_F)

    fp[S.F_CPUCT] = config.c_puct
    fp[S.F_WHEELBASE] = vehicle.wheelbase
    fp[S.F_REAR_TO_CENTER] = vehicle.rear_axle_to_center
    fp[S.F_HALF_LENGTH] = vehicle.length / 2
    fp[S.F_HALF_WIDTH] = vehicle.width / 2
    fp[S.F_LAT_ACCEL_LIMIT] = config.lateral_accel_limit
    fp[S.F_LEARNED_PRIOR_TIME] = config.learned_prior_time
    fp[S.F_DEFAULT_SPEED_LIMIT] = world.default_speed_limit
    fp[S.F_RASTER_X0], fp[S.F_RASTER_Y0], fp[S.F_RASTER_RES] = world.raster_x0, world.raster_y0, world.res
    fp[S.F_GRID_X0], fp[S.F_GRID_Y0], fp[S.F_GRID_CELL] = index.grid_x0, index.grid_y0, GRID_CELL
    fp[S.F_CENTRE_MAX_DIST] = CENTRE_MAX_DIST
    fp[S.F_BRAKE_SLACK] = BRAKE_SLACK
    fp[S.F_DT] = DT
    fp[S.F_COLLISION_PENALTY] = PENALTY_COLLISION
    fp[S.F_STATIC_PENALTY] = PENALTY_STATIC
    fp[S.F_OFFROUTE_PENALTY] = PENALTY_OFFROUTE
    fp[S.F_OFFROAD_PENALTY] = PENALTY_OFFROAD
    fp[S.F_DRIVABLE_MARGIN] = config.drivable_margin
    ip = np.zeros(S.NUM_I, dtype=np.int64)
    ip[S.I_SIMULATIONS] = config.simulations
    ip[S.I_MAX_DEPTH] = config.max_depth
    ip[S.I_NODE_CONSTRAINT] = int(config.node_constraint)
    ip[S.I_NODE_ACCEL_BINS], ip[S.I_NODE_STEER_BINS] = config.node_bins
    if config.tree_constraint and root_action is not None:
        ip[S.I_ROOT_CONSTRAINT] = 1
        ip[S.I_ROOT_ACCEL_CENTER], ip[S.I_ROOT_STEER_CENTER] = root_action
        ip[S.I_ROOT_ACCEL_BINS], ip[S.I_ROOT_STEER_BINS] = config.root_bins
    ip[S.I_GREEDY_FIRST] = int(config.greedy_first)
    names = config.terminal_names
    ip[S.I_TERMINAL_MASK] = (
        (S.TERMINAL_COLLISION if "collision" in names else 0)
        | (S.TERMINAL_OFFROAD if "offroad" in names else 0)
        | (S.TERMINAL_OFFROUTE if "offroute" in names else 0)
    )
    ip[S.I_GRID_NX], ip[S.I_GRID_NY] = index.grid_nx, index.grid_ny
    ip[S.I_STEPS] = STEPS_PER_DECISION
    ip[S.I_DRIVABLE_CORNERS] = int(config.drivable_check == "corners")
    ip[S.I_BACKUP] = {"mean": S.BACKUP_MEAN, "max": S.BACKUP_MAX, "best": S.BACKUP_BEST}[config.backup]
    ip[S.I_STEER_MODE] = S.STEER_LANE if config.steering_grid == "lane" else S.STEER_ANGLE
    ip[S.I_RAMP_STEPS] = config.ramp_steps
    ip[S.I_RECOVER_DEPTH] = config.recover_depth
    forecasts = world.num_forecast_agents  # hedge copies follow the forecasts in the agent arrays
    ip[S.I_HEADWAY_AGENTS] = forecasts if config.hedge_close in ("ttc", "none") else -1
    ip[S.I_TTC_AGENTS] = forecasts if config.hedge_close == "none" else -1
    fp[S.F_MAX_ACCEL] = config.max_accel
    fp[S.F_TRACK_OMEGA] = config.track_omega
    fp[S.F_TRACK_ZETA] = config.track_zeta
    fp[S.F_TRACK_LAT_ACCEL] = config.track_lat_accel
    fp[S.F_TRACK_LAT_ACCEL_HIGH] = config.track_lat_accel_high or config.track_lat_accel
    fp[S.F_LATERAL_GROWTH] = config.lateral_growth
    fp[S.F_ROAD_LAT_ACCEL] = config.road_lat_accel
    fp[S.F_TRACK_SPEED_FLOOR] = config.track_speed_floor
    fp[S.F_STEER_RATE] = config.steer_rate_limit
    fp[S.F_MAX_STEER] = math.pi / 4
    fp[S.F_SPEED_PENALTY] = config.speed_penalty
    fp[S.F_TAIL_WEIGHT] = config.tail_weight
    fp[S.F_SPEED_CAP] = math.inf
    fp[S.F_JERK_LIMIT] = config.jerk_limit
    # the planner zeroes start_jerk_rise after the scenario's first START_JERK_S seconds
    fp[S.F_JERK_RISE] = config.start_jerk_rise
    fp[S.F_YAW_ACCEL_LIMIT] = config.yaw_accel_limit
    fp[S.F_WRONG_WAY] = config.wrong_way_m
    fp[S.F_HEADWAY_TIME] = config.headway_time
    fp[S.F_HEADWAY_MIN_GAP] = config.headway_min_gap
    fp[S.F_HEADWAY_PENALTY] = config.headway_penalty
    fp[S.F_HEADWAY_CLOSING] = config.headway_closing
    fp[S.F_TTC_PENALTY] = config.ttc_penalty
    fp[S.F_TTC_STRAIGHT] = float(config.ttc_agents == "straight")
    fp[S.F_CLOSE_ONCE] = float(config.close_once)
    fp[S.F_TAIL_TURN_SPEED] = float(config.tail_turn_speed)
    fp[S.F_TAIL_CROSSING] = float(config.tail_crossing)
    fp[S.F_TAIL_CONTACT] = float(config.tail_contact)
    fp[S.F_HEADWAY_SAME_WAY] = float(config.headway_same_way)
    fp[S.F_TERMINAL_FORFEIT] = float(config.terminal_forfeit)
    fp[S.F_FORFEIT_DECISIONS] = float(config.forfeit_decisions)
    fp[S.F_STOPPED_EGO_SPEED] = config.stopped_ego_speed
    fp[S.F_REAR_OK] = float(config.rear_collisions_ok)
    return fp, ip
