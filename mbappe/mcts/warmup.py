"""Load the compiled search once, on a tiny synthetic world.

numba's ``cache=True`` keeps the machine code on disk, but every new process still pays 1 to 2 s
to load and link it at the first call. A batch run starts one process per scenario from a
forkserver: warming the forkserver once (``runner.worker_warmup``) lets every worker inherit the
loaded code instead of paying for it 280 times. It goes through ``grow_tree`` so that it follows
whatever the search's signature is.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mbappe.mcts.config import MctsConfig
from mbappe.mcts.prior import prior_tables
from mbappe.mcts.search import _centreline
from mbappe.mcts.tree import grow_tree
from mbappe.types import VehicleParameters


def _tiny_world() -> SimpleNamespace:
    """A 40 m straight lane (one centreline segment, one grid cell) and one static box."""
    seg = np.array([[0.0, 0.0, 40.0, 0.0, 1600.0, 0.0, 10.0]])
    index = SimpleNamespace(seg=seg, cell_start=np.array([0, 1], np.int64),
                            cell_items=np.array([0], np.int64), grid_x0=-10.0, grid_y0=-10.0,
                            grid_nx=1, grid_ny=1)
    steps = 81
    return SimpleNamespace(
        raster=np.full((20, 100), 3, np.uint8), raster_x0=-10.0, raster_y0=-5.0, res=0.5,
        agent_x=np.full((1, steps), 30.0), agent_y=np.zeros((1, steps)), agent_cos=np.ones((1, steps)),
        agent_sin=np.zeros((1, steps)), agent_half_length=np.array([2.0]),
        agent_half_length_t=np.full((1, steps), 2.0), agent_half_width=np.array([1.0]),
        agent_radius=np.full((1, steps), 2.3), agent_static=np.array([1], np.int8), default_speed_limit=10.0,
        seg_route=np.ones(1, np.uint8), map_index=index)


def warm_up() -> None:
    """Run a few simulations of the default configuration, so numba loads the compiled search."""
    config = MctsConfig(simulations=4)
    early, late = prior_tables(config.prior, (6.0, 6.0), None, config.prior_sigma2, config.prior_kernel)
    world = _tiny_world()
    grow_tree(world, VehicleParameters(), (0.0, 0.0, 0.0), 5.0, config, early, late, None)
    index = world.map_index
    _centreline(1.0, 0.0, 0.0, index.seg, world.seg_route, index.cell_start, index.cell_items,  # lane speeds
                index.grid_x0, index.grid_y0, 4.0, index.grid_nx, index.grid_ny, 4.0)
