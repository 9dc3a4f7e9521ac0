"""Expansion and priors: the allowed actions of a node (the continuity windows and the physical
masks), the prior of each child (the learned / crafted tables, renormalised over what is
allowed), and the evaluation of every child: its segment integrated, checked pose by pose
(agents, headway and time-to-collision, drivable area, route, centreline), its reward parts, its
terminal cause and, with backup=best, its value before any visit (``tail.tail_value``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mbappe.mcts.kernel.geometry import (
    SAME_WAY_COS,
    centreline,
    closing_lead,
    collides,
    collides_projected,
    collision,
    off_drivable,
    raster_bits,
)
from mbappe.mcts.kernel.layout import (
    BACKUP_BEST,
    F_BRAKE_SLACK,
    F_CLOSE_ONCE,
    F_COLLISION_PENALTY,
    F_DEFAULT_SPEED_LIMIT,
    F_DRIVABLE_MARGIN,
    F_DT,
    F_FORFEIT_DECISIONS,
    F_HALF_LENGTH,
    F_HALF_WIDTH,
    F_HEADWAY_CLOSING,
    F_HEADWAY_MIN_GAP,
    F_HEADWAY_PENALTY,
    F_HEADWAY_SAME_WAY,
    F_HEADWAY_TIME,
    F_LAT_ACCEL_LIMIT,
    F_LATERAL_GROWTH,
    F_LEARNED_PRIOR_TIME,
    F_MAX_ACCEL,
    F_OFFROAD_PENALTY,
    F_OFFROUTE_PENALTY,
    F_REAR_OK,
    F_REAR_TO_CENTER,
    F_SPEED_CAP,
    F_SPEED_PENALTY,
    F_STATIC_PENALTY,
    F_STOPPED_EGO_SPEED,
    F_TERMINAL_FORFEIT,
    F_TTC_PENALTY,
    F_TTC_STRAIGHT,
    F_WHEELBASE,
    F_WRONG_WAY,
    I_BACKUP,
    I_DRIVABLE_CORNERS,
    I_HEADWAY_AGENTS,
    I_MAX_DEPTH,
    I_NODE_ACCEL_BINS,
    I_NODE_CONSTRAINT,
    I_NODE_STEER_BINS,
    I_RAMP_STEPS,
    I_RECOVER_DEPTH,
    I_ROOT_ACCEL_BINS,
    I_ROOT_ACCEL_CENTER,
    I_ROOT_CONSTRAINT,
    I_ROOT_STEER_BINS,
    I_ROOT_STEER_CENTER,
    I_STEER_MODE,
    I_STEPS,
    I_TERMINAL_MASK,
    I_TTC_AGENTS,
    LATERAL_GROWTH_MAX,
    NUM_ACCEL,
    NUM_STEER,
    ST_ACCEL,
    ST_ACHIEVED,
    ST_V,
    ST_X,
    ST_Y,
    ST_YAW,
    STEER_LANE,
)
from mbappe.mcts.kernel.motion import integrate
from mbappe.mcts.kernel.tail import tail_value


@njit(cache=True, inline="always")
def allowed_actions(node, fp, ip, grid, nodes):
    """The actions ``node`` may be expanded with, (169,) bool, and their count: inside the
    continuity window around the root's action (tree_constraint) or the parent's (node_constraint),
    then without the accelerations above max_accel, the braking below 0 m/s and (steering_grid=angle)
    the steering over the lateral-acceleration limit; when nothing is left, the window alone."""
    accels, steers = grid.accels, grid.steers
    dt = fp[F_DT]
    steps = ip[I_STEPS]
    seg_time = steps * dt
    wheelbase = fp[F_WHEELBASE]
    v0 = nodes.state[node, ST_V]
    lane_mode = ip[I_STEER_MODE] == STEER_LANE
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
        # centre on the acceleration the parent segment achieved (a stop clamps a braking action);
        # with ramps, on the acceleration it ended with
        achieved = nodes.state[node, ST_ACCEL] if ip[I_RAMP_STEPS] > 0 else nodes.state[node, ST_ACHIEVED]
        ca = int(round((achieved - accels[0]) / (accels[1] - accels[0])))
        ca = min(max(ca, 0), NUM_ACCEL - 1)
        cs = nodes.action[node] % NUM_STEER
        wa = ip[I_NODE_ACCEL_BINS]
        ws = ip[I_NODE_STEER_BINS]
    allowed = np.zeros(NUM_ACCEL * NUM_STEER, dtype=np.bool_)
    count = 0
    for relax in range(2):
        for ia in range(NUM_ACCEL):
            if use_window and abs(ia - ca) > wa:
                continue
            a = accels[ia]
            if relax == 0 and a > fp[F_MAX_ACCEL] + 1e-9:
                continue  # above the comfortable acceleration
            if relax == 0 and a < 0.0 and v0 + a * seg_time < -fp[F_BRAKE_SLACK]:
                continue  # no braking below 0 m/s
            v_end = max(0.0, v0 + a * seg_time)
            v_max = max(v0, v_end)
            for js in range(NUM_STEER):
                if use_window and abs(js - cs) > ws:
                    continue
                if (
                    relax == 0
                    and not lane_mode
                    and v_max * v_max * abs(math.tan(steers[js])) / wheelbase >= fp[F_LAT_ACCEL_LIMIT]
                ):
                    continue  # lateral acceleration mask (the tracking law caps it in lane mode)
                allowed[ia * NUM_STEER + js] = True
                count += 1
        if count > 0:
            break
    return allowed, count


@njit(cache=True)
def expand(node, n_nodes, fp, ip, grid, nodes, root_flags, agents, raster, lanes, ref):
    """Create and evaluate every allowed child of ``node``. Returns the new node count."""
    state, poses, controls = nodes.state, nodes.poses, nodes.controls
    accels, steers = grid.accels, grid.steers
    dt = fp[F_DT]
    steps = ip[I_STEPS]
    seg_time = steps * dt
    allowed, count = allowed_actions(node, fp, ip, grid, nodes)
    child_depth = nodes.depth[node] + 1
    if child_depth * seg_time <= fp[F_LEARNED_PRIOR_TIME] + 1e-9:
        base_prior = grid.prior_early
    else:
        base_prior = grid.prior_late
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
    terminal_mask = ip[I_TERMINAL_MASK]
    corners_mode = ip[I_DRIVABLE_CORNERS] != 0
    recover_depth = ip[I_RECOVER_DEPTH]
    headway_check = fp[F_HEADWAY_PENALTY] != 0.0
    # headway_same_way: the gap is kept behind cars going the ego's way, not to cars crossing or
    # waiting beside the path that the stretched box sweeps in a turn
    headway_cos = SAME_WAY_COS if fp[F_HEADWAY_SAME_WAY] > 0.0 else -2.0
    headway_closing = fp[F_HEADWAY_CLOSING]
    # the tail looks for the road's end at the box front: unless the front is already off the
    # road (a corner off the road at the root, e.g. after a tracking error, must not disable it)
    front_heading = state[0, ST_YAW]
    front_on_road = (
        raster_bits(
            raster,
            state[0, ST_X] + (r2c + hl) * math.cos(front_heading),
            state[0, ST_Y] + (r2c + hl) * math.sin(front_heading),
        )
        & 1
    ) != 0
    headway_agents = ip[I_HEADWAY_AGENTS]
    ttc_agents = ip[I_TTC_AGENTS]
    ttc_check = fp[F_TTC_PENALTY] != 0.0
    ttc_straight = fp[F_TTC_STRAIGHT] > 0.0
    # nuPlan scores TTC once per scenario: a branch that already paid for being close pays no more
    # (summed per segment, a hard stop behind a braking lead cost more than leaving the road)
    close_paid = False
    if fp[F_CLOSE_ONCE] > 0.0:
        ancestor = node
        while ancestor > 0:
            if nodes.cause[ancestor] == 0 and nodes.terms[ancestor, 1] < 0.0:
                close_paid = True
                break
            ancestor = nodes.parent[ancestor]
    rear_ok = fp[F_REAR_OK] > 0.0
    dhl = max(0.0, hl - fp[F_DRIVABLE_MARGIN])
    dhw = max(0.0, hw - fp[F_DRIVABLE_MARGIN])
    start_heading = state[node, ST_YAW]
    start_cx = state[node, ST_X] + r2c * math.cos(start_heading)
    start_cy = state[node, ST_Y] + r2c * math.sin(start_heading)
    first = n_nodes
    nodes.first_child[node] = first
    for k in range(NUM_ACCEL * NUM_STEER):
        if not allowed[k]:
            continue
        c = n_nodes
        n_nodes += 1
        a = accels[k // NUM_STEER]
        nodes.parent[c] = node
        nodes.depth[c] = child_depth
        nodes.action[c] = k
        nodes.prior[c] = 1.0 / count if uniform else base_prior[k] / total
        integrate(
            fp,
            ip,
            state[node],
            a,
            steers[k % NUM_STEER],
            steps,
            ref,
            poses[c],
            controls[c],
            state[c],
        )
        hit = 0
        close = False
        off_road = False
        off_route = False
        sum_sin = 0.0
        sum_dist = 0.0
        speed_limit = -1.0
        v_top = 0.0
        backward = 0.0  # m travelled against a road lane's direction (nuPlan's driving direction)
        cx = start_cx
        cy = start_cy
        for step in range(steps):
            cx = poses[c, step, 0]
            cy = poses[c, step, 1]
            yaw = poses[c, step, 2]
            v_top = max(v_top, controls[c, step, 0])
            ti = (child_depth - 1) * steps + step + 1  # agents' future time index (0 = now)
            # as nuPlan's at-fault rule: an agent that runs into a stopped ego is not its fault;
            # nor is a stopped ego too close to the car ahead (without this, a queue penalises
            # waiting as much as pulling out, and the ego leaves its lane to escape it)
            ego_moving = controls[c, step, 0] > fp[F_STOPPED_EGO_SPEED]
            if hit == 0 and ego_moving and ti < agents.x.shape[0]:
                t_ahead = ti * dt
                grow = min(0.5 * fp[F_LATERAL_GROWTH] * t_ahead * t_ahead, LATERAL_GROWTH_MAX)
                hit = collides(cx, cy, yaw, ti, hl, hw, ego_radius, agents, rear_ok, grow)
            if headway_check and ego_moving and not close and hit == 0 and ti < agents.x.shape[0]:
                # the gap kept ahead: the ego box stretched forward by min gap + v x headway time
                gap = fp[F_HEADWAY_MIN_GAP] + controls[c, step, 0] * fp[F_HEADWAY_TIME]
                ghl = hl + 0.5 * gap
                gx = cx + 0.5 * gap * math.cos(yaw)
                gy = cy + 0.5 * gap * math.sin(yaw)
                if headway_closing < 0.0:
                    close = (
                        collision(gx, gy, yaw, ti, ghl, hw, math.sqrt(ghl * ghl + hw * hw), agents, rear_ok,
                                  0.0, headway_cos, headway_agents)[0] == 1
                    )
                else:
                    close = closing_lead(gx, gy, yaw, ti, ghl, hw, math.sqrt(ghl * ghl + hw * hw), agents,
                                         rear_ok, headway_cos, headway_agents, controls[c, step, 0],
                                         headway_closing, dt)
            if ttc_check and not close and hit == 0 and step % 5 == 4:
                # nuPlan's time-to-collision: the ego projected straight along its heading at its
                # speed, against the agents' forecasts, at 0.3, 0.6 and 0.9 s (bound 0.95 s)
                vs = controls[c, step, 0]
                for k in range(1, 4):
                    tk = ti + 3 * k
                    if tk >= agents.x.shape[0] or vs < 0.1:
                        break
                    travel = vs * 0.3 * k
                    px = cx + travel * math.cos(yaw)
                    py = cy + travel * math.sin(yaw)
                    if ttc_straight:
                        met = collides_projected(px, py, yaw, ti, 0.3 * k, dt, hl, hw, ego_radius, agents,
                                                 rear_ok, ttc_agents)
                    else:
                        met = collides(px, py, yaw, tk, hl, hw, ego_radius, agents, rear_ok, 0.0, ttc_agents)
                    if met == 1:
                        close = True
                        break
            if not off_road:
                off_road = off_drivable(raster, cx, cy, yaw, dhl, dhw, corners_mode)
            if not off_route and (raster_bits(raster, cx, cy) & 2) == 0:
                off_route = True
            d, s_abs, lane_speed, against = centreline(lanes, cx, cy, yaw)
            backward += against * controls[c, step, 0] * dt
            sum_sin += s_abs
            sum_dist += d
            if lane_speed > 0.0:
                speed_limit = lane_speed
        if recover_depth > 0:
            # Recovery rule: when the root is already off the route (or the road), a segment is
            # judged by where it ends, so the way back is rewarded as soon as it gets there.
            yaw_end = poses[c, steps - 1, 2]
            if root_flags[0]:
                off_road = off_drivable(raster, cx, cy, yaw_end, dhl, dhw, corners_mode)
            if root_flags[1]:
                off_route = (raster_bits(raster, cx, cy) & 2) == 0
        if fp[F_WRONG_WAY] > 0.0 and not root_flags[2] and backward > fp[F_WRONG_WAY]:
            # a segment is 1 s: nuPlan's driving-direction metric halves a scenario's score for 2 m
            # of backward progress in 1 s and zeroes it for 6; here it fails as leaving the road does
            off_road = True
        if speed_limit <= 0.0:
            speed_limit = fp[F_DEFAULT_SPEED_LIMIT]
        moved = math.sqrt((cx - start_cx) ** 2 + (cy - start_cy) ** 2)
        progress = min(1.0, max(0.0, moved / (min(speed_limit, fp[F_SPEED_CAP]) * seg_time)))
        collision_term = 0.0
        if hit == 1:
            collision_term = fp[F_COLLISION_PENALTY]
        elif hit == 2:
            collision_term = fp[F_STATIC_PENALTY]
        route_term = fp[F_OFFROUTE_PENALTY] if off_route else 0.0
        drivable_term = fp[F_OFFROAD_PENALTY] if off_road else 0.0
        centre_term = -0.5 * sum_sin / steps - 0.5 * sum_dist / steps
        if fp[F_SPEED_PENALTY] > 0.0 and v_top > speed_limit:
            centre_term -= fp[F_SPEED_PENALTY] * (v_top - speed_limit) / speed_limit
        if close and hit == 0 and not close_paid:
            # too close to a moving agent ahead, or on course to meet one within 0.9 s (not terminal)
            collision_term = min(fp[F_HEADWAY_PENALTY], fp[F_TTC_PENALTY])
        nodes.terms[c, 0] = progress
        nodes.terms[c, 1] = collision_term
        nodes.terms[c, 2] = route_term
        nodes.terms[c, 3] = drivable_term
        nodes.terms[c, 4] = centre_term
        nodes.reward[c] = progress + collision_term + route_term + drivable_term + centre_term
        # A failure ends the branch unless the root was already in that condition (e.g. an ego
        # that starts off its route must still be able to plan); with the recovery rule, only
        # until decision ``recover_depth``.
        kind = 0
        late = recover_depth > 0 and child_depth >= recover_depth
        if hit != 0 and (terminal_mask & 1) != 0:
            kind = hit
        elif off_road and (terminal_mask & 2) != 0 and (not root_flags[0] or late):
            kind = 3
        elif off_route and (terminal_mask & 4) != 0 and (not root_flags[1] or late):
            kind = 4
        elif child_depth >= ip[I_MAX_DEPTH]:
            kind = 5
        nodes.cause[c] = kind
        nodes.first_child[c] = -1
        nodes.num_children[c] = 0
        if ip[I_BACKUP] == BACKUP_BEST:
            # the child's value before any visit: its own segment plus its progress rate carried
            # to the horizon (a failure or the horizon ends it), so shallow and deep branches compare
            nodes.q[c] = nodes.reward[c]
            if kind == 0:
                nodes.q[c] += tail_value(
                    fp, ip, state[c], child_depth, speed_limit, ref, agents, raster, front_on_road
                )
            elif kind <= 4 and fp[F_TERMINAL_FORFEIT] > 0.0:
                # terminal_forfeit: a failure ends the branch and forfeits the rest of the horizon
                # at the close penalty's rate, so leaving the road is never worth more than
                # staying close behind a car until the horizon (nuPlan zeroes a scenario for the
                # one, takes a share off for the other)
                lost = ip[I_MAX_DEPTH] - child_depth
                if fp[F_FORFEIT_DECISIONS] > 0.0:
                    lost = min(lost, fp[F_FORFEIT_DECISIONS])  # a bounded forfeit
                nodes.q[c] += lost * min(fp[F_HEADWAY_PENALTY], fp[F_TTC_PENALTY])
    nodes.num_children[node] = n_nodes - first
    return n_nodes
