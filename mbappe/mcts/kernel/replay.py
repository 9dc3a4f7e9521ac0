"""A profiling aid (``mbappe bench planner``): redo one kind of the expansion's checks on every
stored pose of a finished tree, to tell how a tick's search time splits between collisions,
raster look-ups and centreline queries.
"""

from __future__ import annotations

import math

from numba import njit

from mbappe.mcts.kernel.geometry import centreline, collides, map_views, raster_bits
from mbappe.mcts.kernel.layout import F_HALF_LENGTH, F_HALF_WIDTH, I_STEPS


@njit(cache=True)
def replay_checks(poses, depth, n_nodes, fp, ip, agents, world, which):
    """Redo one kind of check on every stored pose of a finished tree (``poses``, ``depth``: the
    tree's, ``agents``/``world``: ``layout.Agents``/``MapArrays``): ``which`` 0 = collisions,
    1 = raster lookups (4 corners + centre), 2 = centreline queries. Returns a checksum so the
    work is not optimised away."""
    raster, lanes = map_views(fp, ip, world)
    hl = fp[F_HALF_LENGTH]
    hw = fp[F_HALF_WIDTH]
    ego_radius = math.sqrt(hl * hl + hw * hw)
    steps = ip[I_STEPS]
    total = 0.0
    for c in range(1, n_nodes):
        for step in range(steps):
            cx = poses[c, step, 0]
            cy = poses[c, step, 1]
            yaw = poses[c, step, 2]
            if which == 0:
                ti = (depth[c] - 1) * steps + step + 1
                if ti < agents.x.shape[0]:
                    total += collides(cx, cy, yaw, ti, hl, hw, ego_radius, agents)
            elif which == 1:
                cosh = math.cos(yaw)
                sinh = math.sin(yaw)
                for corner in range(4):
                    lon = hl if corner < 2 else -hl
                    lat = hw if corner % 2 == 0 else -hw
                    total += raster_bits(raster, cx + lon * cosh - lat * sinh, cy + lon * sinh + lat * cosh)
                total += raster_bits(raster, cx, cy)
            else:
                d, s_abs, sp, against = centreline(lanes, cx, cy, yaw)
                total += d + s_abs + sp + against
    return total
