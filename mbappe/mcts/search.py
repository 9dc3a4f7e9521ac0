"""The tree search itself, compiled with numba (``cache=True``).

Why numba and not numpy: one tick is 256 simulations, each a short walk down the tree and at most
one expansion that evaluates ~21 children x 10 poses (169 x 10 without the node constraint)
against the drivable raster, the centreline grid and every agent at the matching time. In numpy
each expansion is ~40 small array calls; at ~5 us of call overhead each, 256 expansions alone
cost ~50 ms, above the 30 ms budget before any arithmetic. Compiled, the whole search is one call
with no per-node Python overhead (measured in docs/mbappe.md).

Layout: a flat tree of preallocated arrays (struct of arrays). Node 0 is the root; the children
of a node are contiguous (``first_child`` .. ``first_child + num_children``). The edge into a node
is stored on the node: its action, prior P, visits N, mean return Q, reward r and its parts.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Reward parts (columns of ``terms``).
TERM_PROGRESS, TERM_COLLISION, TERM_ROUTE, TERM_DRIVABLE, TERM_CENTRELINE = 0, 1, 2, 3, 4
TERM_NAMES = ("progress", "collision", "route", "drivable", "centreline")
NUM_TERMS = 5

# Terminal causes (``cause``); 0 = the node may be expanded.
CAUSE_NONE, CAUSE_COLLISION, CAUSE_COLLISION_STATIC, CAUSE_OFFROAD, CAUSE_OFFROUTE, CAUSE_HORIZON = range(6)
CAUSE_NAMES = ("", "collision", "collision_static", "offroad", "offroute", "horizon")

# Bits of ``terminal_mask``: which failures end a branch (the paper: "exploration stops").
TERMINAL_COLLISION, TERMINAL_OFFROAD, TERMINAL_OFFROUTE = 1, 2, 4

# Bits of the world raster.
RASTER_DRIVABLE, RASTER_ROUTE = 1, 2

# Indices into the float parameter vector.
(
    F_CPUCT,
    F_WHEELBASE,
    F_REAR_TO_CENTER,
    F_HALF_LENGTH,
    F_HALF_WIDTH,
    F_LAT_ACCEL_LIMIT,
    F_LEARNED_PRIOR_TIME,
    F_DEFAULT_SPEED_LIMIT,
    F_RASTER_X0,
    F_RASTER_Y0,
    F_RASTER_RES,
    F_GRID_X0,
    F_GRID_Y0,
    F_GRID_CELL,
    F_CENTRE_MAX_DIST,
    F_BRAKE_SLACK,
    F_DT,
    F_COLLISION_PENALTY,
    F_STATIC_PENALTY,
    F_OFFROUTE_PENALTY,
    F_OFFROAD_PENALTY,
    F_DRIVABLE_MARGIN,
) = range(22)
NUM_F = 22
# Indices into the int parameter vector.
(
    I_SIMULATIONS,
    I_MAX_DEPTH,
    I_NODE_CONSTRAINT,
    I_NODE_ACCEL_BINS,
    I_NODE_STEER_BINS,
    I_ROOT_CONSTRAINT,
    I_ROOT_ACCEL_CENTER,
    I_ROOT_STEER_CENTER,
    I_ROOT_ACCEL_BINS,
    I_ROOT_STEER_BINS,
    I_GREEDY_FIRST,
    I_TERMINAL_MASK,
    I_GRID_NX,
    I_GRID_NY,
    I_STEPS,
    I_DRIVABLE_CORNERS,
    I_BACKUP_MAX,
) = range(17)
NUM_I = 17

NUM_ACCEL = 13
NUM_STEER = 13


@njit(cache=True)
def _wrap(angle):
    return math.pi - ((math.pi - angle) % (2.0 * math.pi))


@njit(cache=True)
def _raster_bits(raster, x, y, x0, y0, res):
    ix = int(math.floor((x - x0) / res))
    iy = int(math.floor((y - y0) / res))
    if ix < 0 or iy < 0 or iy >= raster.shape[0] or ix >= raster.shape[1]:
        return 0
    return raster[iy, ix]


@njit(cache=True)
def _off_drivable(raster, cx, cy, yaw, hl, hw, corners, x0, y0, res):
    """Whether the box (centre, heading, half sizes) leaves the drivable bit: its centre only, or
    any of its 4 corners (``corners``; the caller shrinks the box by the allowed margin)."""
    if not corners:
        return (_raster_bits(raster, cx, cy, x0, y0, res) & 1) == 0
    c = math.cos(yaw)
    s = math.sin(yaw)
    for corner in range(4):
        lon = hl if corner < 2 else -hl
        lat = hw if corner % 2 == 0 else -hw
        if (_raster_bits(raster, cx + lon * c - lat * s, cy + lon * s + lat * c, x0, y0, res) & 1) == 0:
            return True
    return False


@njit(cache=True)
def _centreline(x, y, heading, seg, seg_route, cell_start, cell_items, gx0, gy0, cell, gnx, gny, max_dist):
    """Distance to the nearest centreline segment whose direction is within 90 deg of ``heading``,
    |sin| of the heading difference and that lane's speed limit (-1 when none within reach).
    Segments of the route (``seg_route`` 1) win when one is within reach, so that inside a
    junction the ego is measured against the route's connector, not the straightest one.
    ``seg`` columns: x0, y0, dx, dy, length^2, heading, speed limit."""
    ix = int(math.floor((x - gx0) / cell))
    iy = int(math.floor((y - gy0) / cell))
    best_d2 = max_dist * max_dist
    best_sin = 0.0
    best_speed = -1.0
    route_d2 = max_dist * max_dist
    route_sin = 0.0
    route_speed = -1.0
    if ix < 0 or iy < 0 or ix >= gnx or iy >= gny:
        return max_dist, best_sin, best_speed
    c = iy * gnx + ix
    for j in range(cell_start[c], cell_start[c + 1]):
        s = cell_items[j]
        diff = _wrap(heading - seg[s, 5])
        if abs(diff) > 0.5 * math.pi:
            continue
        px = x - seg[s, 0]
        py = y - seg[s, 1]
        t = (px * seg[s, 2] + py * seg[s, 3]) / seg[s, 4]
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        ex = px - t * seg[s, 2]
        ey = py - t * seg[s, 3]
        d2 = ex * ex + ey * ey
        if d2 < best_d2:
            best_d2 = d2
            best_sin = abs(math.sin(diff))
            best_speed = seg[s, 6]
        if seg_route[s] != 0 and d2 < route_d2:
            route_d2 = d2
            route_sin = abs(math.sin(diff))
            route_speed = seg[s, 6]
    if route_speed > 0.0:
        return math.sqrt(route_d2), route_sin, route_speed
    return math.sqrt(best_d2), best_sin, best_speed


@njit(cache=True)
def _collides(cx, cy, ch, ti, hl, hw, ego_radius, ag_x, ag_y, ag_c, ag_s, ag_hl, ag_hw, ag_rad, ag_static):
    """Ego box (centre cx, cy, heading ch) against every agent at future time index ``ti``:
    circle broad phase, then the separating-axis test on the 4 box axes.
    Returns 0 none, CAUSE_COLLISION (vehicle / VRU) or CAUSE_COLLISION_STATIC; a moving agent wins."""
    result = 0
    ec = math.cos(ch)
    es = math.sin(ch)
    for a in range(ag_x.shape[0]):
        dx = ag_x[a, ti] - cx
        dy = ag_y[a, ti] - cy
        r = ego_radius + ag_rad[a]
        if dx * dx + dy * dy > r * r:
            continue
        ac = ag_c[a, ti]
        asn = ag_s[a, ti]
        ahl = ag_hl[a]
        ahw = ag_hw[a]
        separated = False
        # axes: ego (ec, es), (-es, ec); agent (ac, asn), (-asn, ac)
        for k in range(4):
            if k == 0:
                ux, uy = ec, es
            elif k == 1:
                ux, uy = -es, ec
            elif k == 2:
                ux, uy = ac, asn
            else:
                ux, uy = -asn, ac
            dist = abs(dx * ux + dy * uy)
            ego_extent = hl * abs(ec * ux + es * uy) + hw * abs(-es * ux + ec * uy)
            ag_extent = ahl * abs(ac * ux + asn * uy) + ahw * abs(-asn * ux + ac * uy)
            if dist > ego_extent + ag_extent:
                separated = True
                break
        if not separated:
            if ag_static[a] == 0:
                return 1  # CAUSE_COLLISION: the worst, stop looking
            result = 2
    return result


@njit(cache=True)
def _expand(
    node,
    fp,
    ip,
    accels,
    steers,
    prior_early,
    prior_late,
    n_nodes,
    parent,
    depth,
    action,
    first_child,
    num_children,
    prior,
    reward,
    terms,
    cause,
    state,
    poses,
    root_flags,
    ag_x,
    ag_y,
    ag_c,
    ag_s,
    ag_hl,
    ag_hw,
    ag_rad,
    ag_static,
    raster,
    seg,
    seg_route,
    cell_start,
    cell_items,
):
    """Create and evaluate every allowed child of ``node``. Returns the new node count."""
    dt = fp[F_DT]
    steps = ip[I_STEPS]
    seg_time = steps * dt
    wheelbase = fp[F_WHEELBASE]
    v0 = state[node, 3]
    # --- allowed actions: continuity window, then physical masks --------------------------------
    use_window = False
    ca = 0
    cs = 0
    wa = 0
    ws = 0
    if node == 0:
        if ip[I_ROOT_CONSTRAINT] != 0:
            use_window = True
            ca = ip[I_ROOT_ACCEL_CENTER]
            cs = ip[I_ROOT_STEER_CENTER]
            wa = ip[I_ROOT_ACCEL_BINS]
            ws = ip[I_ROOT_STEER_BINS]
    elif ip[I_NODE_CONSTRAINT] != 0:
        use_window = True
        # centre on the acceleration the parent segment achieved (a stop clamps a braking action)
        ca = int(round((state[node, 4] - accels[0]) / (accels[1] - accels[0])))
        ca = min(max(ca, 0), NUM_ACCEL - 1)
        cs = action[node] % NUM_STEER
        wa = ip[I_NODE_ACCEL_BINS]
        ws = ip[I_NODE_STEER_BINS]
    allowed = np.zeros(NUM_ACCEL * NUM_STEER, dtype=np.bool_)
    count = 0
    for relax in range(2):
        for ia in range(NUM_ACCEL):
            if use_window and abs(ia - ca) > wa:
                continue
            a = accels[ia]
            if relax == 0 and a < 0.0 and v0 + a * seg_time < -fp[F_BRAKE_SLACK]:
                continue  # no braking below 0 m/s
            v_end = max(0.0, v0 + a * seg_time)
            v_max = max(v0, v_end)
            for js in range(NUM_STEER):
                if use_window and abs(js - cs) > ws:
                    continue
                if (
                    relax == 0
                    and v_max * v_max * abs(math.tan(steers[js])) / wheelbase >= fp[F_LAT_ACCEL_LIMIT]
                ):
                    continue  # lateral acceleration mask
                allowed[ia * NUM_STEER + js] = True
                count += 1
        if count > 0:
            break
    child_depth = depth[node] + 1
    if child_depth * seg_time <= fp[F_LEARNED_PRIOR_TIME] + 1e-9:
        base_prior = prior_early
    else:
        base_prior = prior_late
    total = 0.0
    for k in range(NUM_ACCEL * NUM_STEER):
        if allowed[k]:
            total += base_prior[k]
    uniform = total <= 0.0
    # --- create and evaluate the children ---------------------------------------------------------
    hl = fp[F_HALF_LENGTH]
    hw = fp[F_HALF_WIDTH]
    ego_radius = math.sqrt(hl * hl + hw * hw)
    r2c = fp[F_REAR_TO_CENTER]
    rx0 = fp[F_RASTER_X0]
    ry0 = fp[F_RASTER_Y0]
    rres = fp[F_RASTER_RES]
    terminal_mask = ip[I_TERMINAL_MASK]
    corners_mode = ip[I_DRIVABLE_CORNERS] != 0
    dhl = max(0.0, hl - fp[F_DRIVABLE_MARGIN])
    dhw = max(0.0, hw - fp[F_DRIVABLE_MARGIN])
    start_heading = state[node, 2]
    start_cx = state[node, 0] + r2c * math.cos(start_heading)
    start_cy = state[node, 1] + r2c * math.sin(start_heading)
    first = n_nodes
    first_child[node] = first
    for k in range(NUM_ACCEL * NUM_STEER):
        if not allowed[k]:
            continue
        c = n_nodes
        n_nodes += 1
        a = accels[k // NUM_STEER]
        tan_steer = math.tan(steers[k % NUM_STEER])
        parent[c] = node
        depth[c] = child_depth
        action[c] = k
        prior[c] = 1.0 / count if uniform else base_prior[k] / total
        x = state[node, 0]
        y = state[node, 1]
        yaw = state[node, 2]
        v = v0
        hit = 0
        off_road = False
        off_route = False
        sum_sin = 0.0
        sum_dist = 0.0
        speed_limit = -1.0
        cx = start_cx
        cy = start_cy
        for step in range(steps):
            v = max(0.0, v + a * dt)
            yaw = yaw + v * tan_steer / wheelbase * dt
            x = x + v * math.cos(yaw) * dt
            y = y + v * math.sin(yaw) * dt
            cosh = math.cos(yaw)
            sinh = math.sin(yaw)
            cx = x + r2c * cosh
            cy = y + r2c * sinh
            poses[c, step, 0] = cx
            poses[c, step, 1] = cy
            poses[c, step, 2] = yaw
            ti = (child_depth - 1) * steps + step + 1  # agents' future time index (0 = now)
            if hit == 0 and ti < ag_x.shape[1]:
                hit = _collides(
                    cx,
                    cy,
                    yaw,
                    ti,
                    hl,
                    hw,
                    ego_radius,
                    ag_x,
                    ag_y,
                    ag_c,
                    ag_s,
                    ag_hl,
                    ag_hw,
                    ag_rad,
                    ag_static,
                )
            if not off_road:
                off_road = _off_drivable(raster, cx, cy, yaw, dhl, dhw, corners_mode, rx0, ry0, rres)
            if not off_route and (_raster_bits(raster, cx, cy, rx0, ry0, rres) & 2) == 0:
                off_route = True
            d, s_abs, lane_speed = _centreline(
                cx,
                cy,
                yaw,
                seg,
                seg_route,
                cell_start,
                cell_items,
                fp[F_GRID_X0],
                fp[F_GRID_Y0],
                fp[F_GRID_CELL],
                ip[I_GRID_NX],
                ip[I_GRID_NY],
                fp[F_CENTRE_MAX_DIST],
            )
            sum_sin += s_abs
            sum_dist += d
            if lane_speed > 0.0:
                speed_limit = lane_speed
        if speed_limit <= 0.0:
            speed_limit = fp[F_DEFAULT_SPEED_LIMIT]
        moved = math.sqrt((cx - start_cx) ** 2 + (cy - start_cy) ** 2)
        progress = min(1.0, max(0.0, moved / (speed_limit * seg_time)))
        collision_term = 0.0
        if hit == 1:
            collision_term = fp[F_COLLISION_PENALTY]
        elif hit == 2:
            collision_term = fp[F_STATIC_PENALTY]
        route_term = fp[F_OFFROUTE_PENALTY] if off_route else 0.0
        drivable_term = fp[F_OFFROAD_PENALTY] if off_road else 0.0
        centre_term = -0.5 * sum_sin / steps - 0.5 * sum_dist / steps
        terms[c, 0] = progress
        terms[c, 1] = collision_term
        terms[c, 2] = route_term
        terms[c, 3] = drivable_term
        terms[c, 4] = centre_term
        reward[c] = progress + collision_term + route_term + drivable_term + centre_term
        state[c, 0] = x
        state[c, 1] = y
        state[c, 2] = yaw
        state[c, 3] = v
        state[c, 4] = (v - v0) / seg_time
        # A failure ends the branch unless the root was already in that condition (e.g. an ego
        # that starts off its route must still be able to plan).
        kind = 0
        if hit != 0 and (terminal_mask & 1) != 0:
            kind = hit
        elif off_road and (terminal_mask & 2) != 0 and not root_flags[0]:
            kind = 3
        elif off_route and (terminal_mask & 4) != 0 and not root_flags[1]:
            kind = 4
        elif child_depth >= ip[I_MAX_DEPTH]:
            kind = 5
        cause[c] = kind
        first_child[c] = -1
        num_children[c] = 0
    num_children[node] = n_nodes - first
    return n_nodes


@njit(cache=True)
def run_search(
    fp,
    ip,
    root_state,
    accels,
    steers,
    prior_early,
    prior_late,
    ag_x,
    ag_y,
    ag_c,
    ag_s,
    ag_hl,
    ag_hw,
    ag_rad,
    ag_static,
    raster,
    seg,
    seg_route,
    cell_start,
    cell_items,
    parent,
    depth,
    action,
    first_child,
    num_children,
    visits,
    q,
    prior,
    reward,
    terms,
    cause,
    state,
    poses,
):
    """Run the simulations. Fills the node arrays; returns (number of nodes, simulations run)."""
    hl = fp[F_HALF_LENGTH]
    hw = fp[F_HALF_WIDTH]
    r2c = fp[F_REAR_TO_CENTER]
    # root node
    for j in range(5):
        state[0, j] = root_state[j]
    parent[0] = -1
    depth[0] = 0
    action[0] = -1
    first_child[0] = -1
    num_children[0] = 0
    visits[0] = 0
    q[0] = 0.0
    prior[0] = 1.0
    reward[0] = 0.0
    cause[0] = 0
    for j in range(NUM_TERMS):
        terms[0, j] = 0.0
    # Is the root already off-road / off-route? Then those conditions do not end branches.
    root_flags = np.zeros(2, dtype=np.bool_)
    yaw = root_state[2]
    cx = root_state[0] + r2c * math.cos(yaw)
    cy = root_state[1] + r2c * math.sin(yaw)
    root_flags[0] = _off_drivable(
        raster,
        cx,
        cy,
        yaw,
        max(0.0, hl - fp[F_DRIVABLE_MARGIN]),
        max(0.0, hw - fp[F_DRIVABLE_MARGIN]),
        ip[I_DRIVABLE_CORNERS] != 0,
        fp[F_RASTER_X0],
        fp[F_RASTER_Y0],
        fp[F_RASTER_RES],
    )
    if (_raster_bits(raster, cx, cy, fp[F_RASTER_X0], fp[F_RASTER_Y0], fp[F_RASTER_RES]) & 2) == 0:
        root_flags[1] = True

    n_nodes = 1
    c_puct = fp[F_CPUCT]
    max_depth = ip[I_MAX_DEPTH]
    greedy = ip[I_GREEDY_FIRST] != 0
    path = np.empty(max_depth + 1, dtype=np.int64)
    sims = 0
    for _sim in range(ip[I_SIMULATIONS]):
        sims += 1
        node = 0
        length = 0
        while True:
            if first_child[node] < 0:
                n_nodes = _expand(
                    node,
                    fp,
                    ip,
                    accels,
                    steers,
                    prior_early,
                    prior_late,
                    n_nodes,
                    parent,
                    depth,
                    action,
                    first_child,
                    num_children,
                    prior,
                    reward,
                    terms,
                    cause,
                    state,
                    poses,
                    root_flags,
                    ag_x,
                    ag_y,
                    ag_c,
                    ag_s,
                    ag_hl,
                    ag_hw,
                    ag_rad,
                    ag_static,
                    raster,
                    seg,
                    seg_route,
                    cell_start,
                    cell_items,
                )
            start = first_child[node]
            stop = start + num_children[node]
            best = start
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
                    score = q[ch] + root_term * prior[ch] / (1.0 + visits[ch])
                    if score > best_score:
                        best_score = score
                        best = ch
            path[length] = best
            length += 1
            if visits[best] == 0 or cause[best] != 0:
                break
            node = best
        if ip[I_BACKUP_MAX] == 0:
            # backup (paper, as MuZero): G^k = sum of the rewards from edge k to the leaf (gamma = 1),
            # Q <- (N Q + G) / (N + 1), N <- N + 1
            ret = 0.0
            for k in range(length - 1, -1, -1):
                nd = path[k]
                ret += reward[nd]
                q[nd] = (visits[nd] * q[nd] + ret) / (visits[nd] + 1)
                visits[nd] += 1
        else:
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
        visits[0] += 1
        if greedy:
            leaf = path[length - 1]
            if cause[leaf] == 5:
                break  # the greedy descent reached the horizon without failure: stop early
            if cause[leaf] != 0:
                greedy = False
    return n_nodes, sims


@njit(cache=True)
def replay_checks(
    poses,
    depth,
    n_nodes,
    fp,
    ip,
    ag_x,
    ag_y,
    ag_c,
    ag_s,
    ag_hl,
    ag_hw,
    ag_rad,
    ag_static,
    raster,
    seg,
    seg_route,
    cell_start,
    cell_items,
    which,
):
    """Profiling aid (``mbappe bench planner``): redo one kind of check on every stored pose of a
    finished tree: ``which`` 0 = collisions, 1 = raster lookups (4 corners + centre),
    2 = centreline queries. Returns a checksum so the work is not optimised away."""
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
                if ti < ag_x.shape[1]:
                    total += _collides(
                        cx,
                        cy,
                        yaw,
                        ti,
                        hl,
                        hw,
                        ego_radius,
                        ag_x,
                        ag_y,
                        ag_c,
                        ag_s,
                        ag_hl,
                        ag_hw,
                        ag_rad,
                        ag_static,
                    )
            elif which == 1:
                cosh = math.cos(yaw)
                sinh = math.sin(yaw)
                for corner in range(4):
                    lon = hl if corner < 2 else -hl
                    lat = hw if corner % 2 == 0 else -hw
                    total += _raster_bits(
                        raster,
                        cx + lon * cosh - lat * sinh,
                        cy + lon * sinh + lat * cosh,
                        fp[F_RASTER_X0],
                        fp[F_RASTER_Y0],
                        fp[F_RASTER_RES],
                    )
                total += _raster_bits(raster, cx, cy, fp[F_RASTER_X0], fp[F_RASTER_Y0], fp[F_RASTER_RES])
            else:
                d, s_abs, sp = _centreline(
                    cx,
                    cy,
                    yaw,
                    seg,
                    seg_route,
                    cell_start,
                    cell_items,
                    fp[F_GRID_X0],
                    fp[F_GRID_Y0],
                    fp[F_GRID_CELL],
                    ip[I_GRID_NX],
                    ip[I_GRID_NY],
                    fp[F_CENTRE_MAX_DIST],
                )
                total += d + s_abs + sp
    return total
