"""Selection and backup: the simulations themselves. Each one walks down from the root (the
greedy descent by prior first, when greedy_first is on, then PUCT), expands the leaf it reaches
(``expand.expand``) and backs the return up the path with the chosen rule: the paper's mean
(as MuZero), the max over visited children, or backup=best (the best value among all evaluated
children, with fully explored branches marked done so the search stops when everything is known).

The helpers called at every tree level or simulation (``_select``, ``_backup``, ``_children_done``,
``expand.allowed_actions``) are inlined (``inline="always"``): a compiled call passes a structure
flattened, the 15 arrays of ``Nodes`` as ~100 scalars, which cost the paper's configuration ~4 %
of its search time as plain calls. Hot loops read a structure's arrays into locals first, as a
member read inside a loop is not hoisted (``geometry.centreline`` was 14 % slower without it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mbappe.mcts.kernel.expand import expand
from mbappe.mcts.kernel.geometry import centreline, map_views, nearest_ref_global, off_drivable, raster_bits
from mbappe.mcts.kernel.layout import (
    BACKUP_BEST,
    BACKUP_MAX,
    BACKUP_MEAN,
    F_CPUCT,
    F_DRIVABLE_MARGIN,
    F_HALF_LENGTH,
    F_HALF_WIDTH,
    F_REAR_TO_CENTER,
    F_ROOT_ACCEL,
    F_ROOT_OFFSET,
    F_ROOT_STEER,
    F_WRONG_WAY,
    I_BACKUP,
    I_DRIVABLE_CORNERS,
    I_GREEDY_FIRST,
    I_MAX_DEPTH,
    NUM_STATE,
    NUM_TERMS,
    ST_ACCEL,
    ST_OFFSET,
    ST_REF,
    ST_STEER,
)


@njit(cache=True)
def _root_flags(fp, ip, root_state, raster, lanes):
    """Is the root already off-road / off-route? Then those conditions do not end branches."""
    hl = fp[F_HALF_LENGTH]
    hw = fp[F_HALF_WIDTH]
    r2c = fp[F_REAR_TO_CENTER]
    root_flags = np.zeros(3, dtype=np.bool_)  # off the road, off the route, against a road lane
    yaw = root_state[2]
    cx = root_state[0] + r2c * math.cos(yaw)
    cy = root_state[1] + r2c * math.sin(yaw)
    root_flags[0] = off_drivable(
        raster,
        cx,
        cy,
        yaw,
        max(0.0, hl - fp[F_DRIVABLE_MARGIN]),
        max(0.0, hw - fp[F_DRIVABLE_MARGIN]),
        ip[I_DRIVABLE_CORNERS] != 0,
    )
    if (raster_bits(raster, cx, cy) & 2) == 0:
        root_flags[1] = True
    if fp[F_WRONG_WAY] > 0.0:
        # already against a lane (an overtake under way): the check would fail every branch, and
        # the centreline term leads the way back
        root_flags[2] = centreline(lanes, cx, cy, yaw)[3] > 0.0
    return root_flags


@njit(cache=True)
def _init_root(fp, root_state, ref, nodes):
    """Node 0: the ego now, with the ramps' starting values and its reference-path index."""
    state = nodes.state
    for j in range(NUM_STATE):
        state[0, j] = 0.0
    for j in range(4):
        state[0, j] = root_state[j]
    state[0, ST_ACCEL] = fp[F_ROOT_ACCEL]
    state[0, ST_STEER] = fp[F_ROOT_STEER]
    state[0, ST_OFFSET] = fp[F_ROOT_OFFSET]
    state[0, ST_REF] = max(0, nearest_ref_global(ref, root_state[0], root_state[1]))
    nodes.parent[0] = -1
    nodes.depth[0] = 0
    nodes.action[0] = -1
    nodes.first_child[0] = -1
    nodes.num_children[0] = 0
    nodes.visits[0] = 0
    nodes.q[0] = 0.0
    nodes.prior[0] = 1.0
    nodes.reward[0] = 0.0
    nodes.cause[0] = 0
    nodes.done[0] = 0
    for j in range(NUM_TERMS):
        nodes.terms[0, j] = 0.0


@njit(cache=True, inline="always")
def _select(nodes, node, greedy, c_puct, backup):
    """The child of ``node`` a simulation goes down to: the highest prior (greedy descent), else
    the highest PUCT score; -1 when (backup=best) every child is done."""
    prior, visits, q, done = nodes.prior, nodes.visits, nodes.q, nodes.done
    start = nodes.first_child[node]
    stop = start + nodes.num_children[node]
    best = -1
    if greedy:
        best_score = -1.0
        for ch in range(start, stop):
            if prior[ch] > best_score:
                best_score = prior[ch]
                best = ch
    else:
        total_visits = 0
        for ch in range(start, stop):
            total_visits += visits[ch]
        # sqrt(sum N) is 0 before the first visit: then the prior alone orders the children
        root_term = c_puct * math.sqrt(max(total_visits, 1))
        best_score = -1e300
        for ch in range(start, stop):
            if backup == BACKUP_BEST and done[ch] != 0:
                continue  # fully known (a failure, the horizon, or explored to the end)
            score = q[ch] + root_term * prior[ch] / (1.0 + visits[ch])
            if score > best_score:
                best_score = score
                best = ch
    return best


@njit(cache=True)
def _best_child_value(q, first_child, num_children, nd):
    best = -1e300
    for ch in range(first_child[nd], first_child[nd] + num_children[nd]):
        if q[ch] > best:
            best = q[ch]
    return best


@njit(cache=True, inline="always")
def _children_done(nodes, nd):
    done = nodes.done
    for ch in range(nodes.first_child[nd], nodes.first_child[nd] + nodes.num_children[nd]):
        if done[ch] == 0:
            return False
    return True


@njit(cache=True, inline="always")
def _backup(nodes, path, length, backup, run_state):
    """Back the simulation's return up ``path[:length]`` (root excluded) with rule ``backup``."""
    visits = nodes.visits
    q = nodes.q
    reward = nodes.reward
    first_child = nodes.first_child
    num_children = nodes.num_children
    done = nodes.done
    if backup == BACKUP_MEAN:
        # backup (paper, as MuZero): G^k = sum of the rewards from edge k to the leaf (gamma = 1),
        # Q <- (N Q + G) / (N + 1), N <- N + 1
        ret = 0.0
        for k in range(length - 1, -1, -1):
            nd = path[k]
            ret += reward[nd]
            q[nd] = (visits[nd] * q[nd] + ret) / (visits[nd] + 1)
            visits[nd] += 1
    elif backup == BACKUP_MAX:
        # option backup=max: the world model is deterministic, so an edge is worth its reward
        # plus the best of its visited children (not the mean of everything explored below)
        for k in range(length - 1, -1, -1):
            nd = path[k]
            visits[nd] += 1
            best_child = 0.0
            if first_child[nd] >= 0:
                found = False
                for ch in range(first_child[nd], first_child[nd] + num_children[nd]):
                    if visits[ch] > 0 and (not found or q[ch] > best_child):
                        best_child = q[ch]
                        found = True
            q[nd] = reward[nd] + best_child
    else:
        # backup=best: an edge is worth its reward plus the best value among all its children
        # (visited or only evaluated); a node whose children are all done is done
        if length == 0:
            done[0] = 1
        for k in range(length - 1, -1, -1):
            nd = path[k]
            visits[nd] += 1
            if first_child[nd] >= 0:
                if num_children[nd] > 0:
                    q[nd] = reward[nd] + _best_child_value(q, first_child, num_children, nd)
                if _children_done(nodes, nd):
                    done[nd] = 1
        if first_child[0] >= 0 and _children_done(nodes, 0):
            done[0] = 1
        if done[0] != 0:
            run_state[3] = 1
    visits[0] += 1


@njit(cache=True)
def run_search(fp, ip, root_state, grid, agents, world, ref, nodes, run_state, max_simulations):
    """Run simulations until ``max_simulations`` in all (the search can be resumed: a time
    budget runs it in chunks). ``grid``: the action grid and priors (``layout.ActionGrid``);
    ``agents``, ``world``: the tick's ``layout.Agents`` and ``layout.MapArrays``; ``ref``: the
    reference path (P, 4 or 5); ``nodes``: the preallocated ``layout.Nodes``, filled here.
    ``run_state`` (int64, 4): nodes, simulations run, greedy descent still active, search finished
    (every branch explored or the greedy descent reached 8 s); all 0 on the first call."""
    raster, lanes = map_views(fp, ip, world)
    backup = ip[I_BACKUP]
    root_flags = _root_flags(fp, ip, root_state, raster, lanes)
    n_nodes = run_state[0]
    if n_nodes == 0:
        _init_root(fp, root_state, ref, nodes)
        n_nodes = 1
        run_state[2] = ip[I_GREEDY_FIRST]
    c_puct = fp[F_CPUCT]
    max_depth = ip[I_MAX_DEPTH]
    greedy = run_state[2] != 0
    path = np.empty(max_depth + 1, dtype=np.int64)
    first_child, visits, q, cause, done = nodes.first_child, nodes.visits, nodes.q, nodes.cause, nodes.done
    sims = run_state[1]
    while sims < max_simulations and run_state[3] == 0:
        sims += 1
        node = 0
        length = 0
        while True:
            if first_child[node] < 0:
                before = n_nodes
                n_nodes = expand(node, n_nodes, fp, ip, grid, nodes, root_flags, agents, raster, lanes, ref)
                for ch in range(before, n_nodes):
                    visits[ch] = 0
                    done[ch] = 1 if cause[ch] != 0 else 0
                    if backup != BACKUP_BEST:
                        q[ch] = 0.0
            best = _select(nodes, node, greedy, c_puct, backup)
            if best < 0:
                break  # (backup=best) every child is fully known: the node is done
            path[length] = best
            length += 1
            if visits[best] == 0 or cause[best] != 0:
                break
            node = best
        _backup(nodes, path, length, backup, run_state)
        if greedy and length > 0:
            leaf = path[length - 1]
            if cause[leaf] == 5:
                run_state[3] = 1  # the greedy descent reached the horizon without failure: stop early
            elif cause[leaf] != 0:
                greedy = False
    run_state[0] = n_nodes
    run_state[1] = sims
    run_state[2] = 1 if greedy else 0
    return n_nodes, sims
