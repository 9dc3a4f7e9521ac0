"""Load the compiled search once, on a tiny synthetic world.

numba's ``cache=True`` keeps the machine code on disk, but every new process still pays 1 to 2 s
to load and link it at the first call. A batch run starts one process per scenario from a
forkserver: warming the forkserver once (``runner.batch.warmup``) lets every worker inherit the
loaded code instead of paying for it 280 times. It goes through ``grow_tree`` so that it follows
whatever the search's signature is.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mbappe.mcts.config import MctsConfig
from mbappe.mcts.prior import prior_tables
from mbappe.mcts.reference import path_table
from mbappe.mcts.search import extend_path
from mbappe.mcts.tree import grow_tree
from mbappe.mcts.world import MapIndex, WorldModel
from mbappe.planners.pdm.simulator import simulate_compiled
from mbappe.types import VehicleParameters


def _tiny_world() -> WorldModel:
    """A 40 m straight lane (one centreline segment, one grid cell) and one static box."""
    seg = np.array([[0.0, 0.0, 40.0, 0.0, 1600.0, 0.0, 10.0]])
    index = SimpleNamespace(seg=seg, cell_start=np.array([0, 1], np.int64),
                            cell_items=np.array([0], np.int64), grid_x0=-10.0, grid_y0=-10.0,
                            grid_nx=1, grid_ny=1)
    steps = 81
    return WorldModel(
        raster=np.full((20, 100), 3, np.uint8), raster_x0=-10.0, raster_y0=-5.0, res=0.5,
        agent_ids=np.array(["box"]), agent_kind=np.zeros(1, np.int8),
        agent_x=np.full((1, steps), 30.0), agent_y=np.zeros((1, steps)), agent_cos=np.ones((1, steps)),
        agent_sin=np.zeros((1, steps)), agent_half_length=np.array([2.0]),
        agent_half_length_t=np.full((1, steps), 2.0), agent_half_width=np.array([1.0]),
        agent_radius=np.full((1, steps), 2.3), agent_static=np.array([1], np.int8), blocked_lanes=(),
        default_speed_limit=10.0, seg_route=np.ones(1, np.uint8), map_index=index)


def warm_up() -> None:
    """Run a few simulations of the default configuration (lane-relative steering along a straight
    reference path) and of the paper's, and extend a path, so numba loads every compiled entry
    point a plan calls (the search, the tail extension, the offset look-ups)."""
    world = _tiny_world()
    reference = path_table(np.column_stack([np.arange(0.0, 40.0, 0.5), np.zeros(80)]))
    default = MctsConfig.from_options(simulations=4)
    frozen = world.raster.copy()
    frozen.setflags(write=False)  # the world's raster is read-only on ticks without red-light walls
    writable = world.raster
    for config, raster in ((default, writable), (default, frozen), (MctsConfig(simulations=4), writable)):
        world.raster = raster
        early, late = prior_tables(config.prior, (6.0, 6.0), None, config.prior_sigma2, config.prior_kernel)
        lane = config.steering_grid == "lane"
        tree = grow_tree(world, VehicleParameters(), (0.0, 0.0, 0.0), 5.0, config, early, late, None,
                         reference=reference if lane else None)
        fp, ip = tree.params
        extend_path(fp, ip, tree.state[0], 0.0, 0.0, 3, reference if lane else np.zeros((0, 4)))
    # the tracked check's compiled LQR rollout (tracked_check)
    poses = np.column_stack([np.arange(0.0, 4.1, 0.1) * 5.0, np.zeros(41), np.zeros(41)])[None]
    simulate_compiled(np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0]), poses, 2.8, 3)
    MapIndex.nearest_lane_speed(world.map_index, 1.0, 0.0, 0.0)  # the lane speeds' centreline look-up
