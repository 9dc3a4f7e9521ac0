"""One tick's tree: run the compiled search, keep the tree, extract the chosen path.

``grow_tree`` is the Python side of ``search.run_search``: it packs the options and the world
model into flat arrays, allocates the node arrays and returns a ``Tree`` (truncated copies, so
the planner can keep its last tree for explanations).
"""

from __future__ import annotations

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
    state: np.ndarray  # (M, 5) rear x, rear y, heading, speed, achieved acceleration at the node's end
    poses: np.ndarray  # (M, 10, 3) box centre x, y, heading at the segment's 10 steps
    root_center: np.ndarray  # (3,) box centre x, y, heading of the ego at the root
    simulations: int
    chosen: np.ndarray  # node ids of the extracted path (root excluded)
    steerings: np.ndarray = field(default_factory=lambda: STEERINGS)  # (13,) rad, the tick's steering grid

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

    def extract(self, select: str) -> np.ndarray:
        """The chosen path: from the root, the visited child of max Q (select='q', the paper) or
        of most visits (select='visits', ties by Q), down to a node without visited children."""
        path = []
        node = 0
        while True:
            kids = self.children(node)
            if kids.size == 0:
                break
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


def _allocate(max_nodes: int):
    return dict(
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
        state=np.empty((max_nodes, 5), np.float64),
        poses=np.empty((max_nodes, STEPS_PER_DECISION, 3), np.float64),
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
) -> Tree:
    """Run ``config.simulations`` simulations from the ego (box centre pose, speed).
    ``root_action``: (accel bin, steer bin) executed at the previous tick, for the tree constraint.
    ``steerings``: the tick's 13 steering angles (None: the paper's uniform ``STEERINGS``)."""
    steerings = STEERINGS if steerings is None else np.ascontiguousarray(steerings, dtype=np.float64)
    x, y, heading = ego_center
    rear_x = x - vehicle.rear_axle_to_center * np.cos(heading)
    rear_y = y - vehicle.rear_axle_to_center * np.sin(heading)
    index = world.map_index
    fp, ip = pack_parameters(world, vehicle, config, root_action)
    max_nodes = 1 + config.simulations * NUM_ACTIONS
    arrays = _allocate(max_nodes)
    root_state = np.array([rear_x, rear_y, heading, max(0.0, float(speed)), 0.0])
    n_nodes, sims = S.run_search(
        fp,
        ip,
        root_state,
        ACCELERATIONS,
        steerings,
        np.ascontiguousarray(prior_early, dtype=np.float64),
        np.ascontiguousarray(prior_late, dtype=np.float64),
        world.agent_x,
        world.agent_y,
        world.agent_cos,
        world.agent_sin,
        world.agent_half_length.astype(np.float64),
        world.agent_half_width.astype(np.float64),
        world.agent_radius.astype(np.float64),
        world.agent_static,
        world.raster,
        index.seg,
        world.seg_route,
        index.cell_start,
        index.cell_items,
        arrays["parent"],
        arrays["depth"],
        arrays["action"],
        arrays["first_child"],
        arrays["num_children"],
        arrays["visits"],
        arrays["q"],
        arrays["prior"],
        arrays["reward"],
        arrays["terms"],
        arrays["cause"],
        arrays["state"],
        arrays["poses"],
    )
    kept = {name: value[:n_nodes].copy() for name, value in arrays.items()}
    tree = Tree(
        **kept,
        root_center=np.array([x, y, heading]),
        simulations=int(sims),
        chosen=np.zeros(0, dtype=np.int64),
        steerings=steerings,
    )
    tree.chosen = tree.extract(config.select)
    return tree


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
    ip[S.I_BACKUP_MAX] = int(config.backup == "max")
    return fp, ip
