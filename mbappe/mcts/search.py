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
    F_MAX_ACCEL,  # m/s^2, accelerations above are masked
    F_TRACK_OMEGA,  # rad/s, natural frequency of the lateral tracking law (steering=lane)
    F_TRACK_ZETA,  # damping of the lateral tracking law
    F_TRACK_LAT_ACCEL,  # m/s^2, the tracking law's curvature is capped at this lateral acceleration
    F_TRACK_SPEED_FLOOR,  # m/s, speed used in the tracking gains below it
    F_STEER_RATE,  # rad/s, steering rate limit (0: none)
    F_MAX_STEER,  # rad, |delta| cap of the tracking law
    F_ROOT_ACCEL,  # m/s^2, the ego's acceleration now (start of the ramps)
    F_ROOT_STEER,  # rad, the ego's steering now
    F_ROOT_OFFSET,  # m, the ego's lateral offset from the reference path now
    F_SPEED_PENALTY,  # reward per unit of relative excess over the speed limit
    F_TAIL_WEIGHT,  # backup=best: weight of the progress extrapolated over the rest of the horizon
    F_SPEED_CAP,  # m/s, cap on the progress normaliser (inf: the lane's limit alone)
    F_JERK_LIMIT,  # m/s^3, the acceleration moves towards the action's at this rate (0: no limit)
    F_YAW_ACCEL_LIMIT,  # rad/s^2, caps the steering rate at this yaw acceleration (0: no cap)
    F_HEADWAY_TIME,  # s, the gap kept ahead: the ego box stretched forward by min gap + v x this
    F_HEADWAY_MIN_GAP,  # m, its minimum
    F_HEADWAY_PENALTY,  # reward of a segment that enters the gap (0: not checked)
    F_TTC_PENALTY,  # reward of a segment whose straight projection hits an agent within 0.9 s
    F_TAIL_TURN_SPEED,  # 1: the tail also meets the path's curves too sharp for the speed
    F_STOPPED_EGO_SPEED,  # m/s: an agent meeting the ego at or below this speed is not its fault (<0: off)
    F_REAR_OK,  # 1: an agent running into the ego from behind is not its fault
    F_TRACK_LAT_ACCEL_HIGH,  # m/s^2, the tracking law's lateral-acceleration cap from 16 m/s up
    F_LATERAL_GROWTH,  # m/s^2: the ego's half width against moving agents grows by 0.5 g t^2 (capped)
    F_ROAD_LAT_ACCEL,  # m/s^2, the cap where the path is on a road's own lanes, not a junction (0: off)
) = range(47)
NUM_F = 47
LATERAL_GROWTH_MAX = 0.8  # m: the lateral_growth hedge never exceeds a quarter of a lane
# The tracking law's lateral-acceleration cap rises linearly from F_TRACK_LAT_ACCEL at this speed
# to F_TRACK_LAT_ACCEL_HIGH at that one (a human's budget in a junction turn, more on open roads).
LAT_BUDGET_LOW_SPEED, LAT_BUDGET_HIGH_SPEED = 8.0, 16.0
# Column of the reference path (after x, y, heading, curvature): 1 where it crosses a junction.
REF_JUNCTION = 4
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
    I_BACKUP,  # BACKUP_MEAN (paper), BACKUP_MAX, BACKUP_BEST
    I_STEER_MODE,  # STEER_ANGLE: the grid is steering angles; STEER_LANE: lateral offsets (m)
    I_RAMP_STEPS,  # 0: actions held (paper); k: ramp from the parent's value to the child's in k steps
    I_RECOVER_DEPTH,  # 0: old rule; d: an off-route / off-road root must be back by decision d
) = range(20)
NUM_I = 20

BACKUP_MEAN, BACKUP_MAX, BACKUP_BEST = 0, 1, 2
STEER_ANGLE, STEER_LANE = 0, 1

# Columns of the node ``state``: rear axle x, y, heading, speed at the segment's end, the mean
# acceleration achieved over it, then what the next segment continues from: the last applied
# acceleration and steering, the lateral-offset target, and the reference-path index hint.
(ST_X, ST_Y, ST_YAW, ST_V, ST_ACHIEVED, ST_ACCEL, ST_STEER, ST_OFFSET, ST_REF) = range(9)
NUM_STATE = 9
# Columns of the per-step ``controls``: speed, applied acceleration, steering angle, and (lane
# mode) the lateral-offset target of the step (where the next tick's ramp continues from).
NUM_CONTROLS = 4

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
def _lat_budget(fp, v, ref, j):
    """The tracking law's lateral-acceleration cap at speed v, at row j of the reference path:
    F_ROAD_LAT_ACCEL on a road's own lanes when set (and the path says where junctions are),
    else (and in junctions) from F_TRACK_LAT_ACCEL at low speed to F_TRACK_LAT_ACCEL_HIGH."""
    if fp[F_ROAD_LAT_ACCEL] > 0.0 and ref.shape[1] > REF_JUNCTION and 0 <= j < ref.shape[0] \
            and ref[j, REF_JUNCTION] < 0.5:
        return fp[F_ROAD_LAT_ACCEL]
    low = fp[F_TRACK_LAT_ACCEL]
    high = fp[F_TRACK_LAT_ACCEL_HIGH]
    if high <= low:
        return low
    f = (v - LAT_BUDGET_LOW_SPEED) / (LAT_BUDGET_HIGH_SPEED - LAT_BUDGET_LOW_SPEED)
    return low + min(1.0, max(0.0, f)) * (high - low)


@njit(cache=True)
def _collides(cx, cy, ch, ti, hl, hw, ego_radius, ag_x, ag_y, ag_c, ag_s, ag_hl, ag_hw, ag_rad, ag_static,
              rear_ok=False, grow=0.0):
    """Ego box (centre cx, cy, heading ch) against every agent at future time index ``ti``:
    circle broad phase, then the separating-axis test on the 4 box axes.
    Returns 0 none, CAUSE_COLLISION (vehicle / VRU) or CAUSE_COLLISION_STATIC; a moving agent wins.
    ``rear_ok``: a moving agent whose centre is behind the ego's, in line with it, does not count
    (it runs into the ego from behind: not the ego's fault in nuPlan, and in a non-reactive log
    replay the agents that followed the expert drive through an ego that is ahead of it).
    ``grow``: metres added to the ego's half width against moving agents only."""
    result = 0
    ec = math.cos(ch)
    es = math.sin(ch)
    for a in range(ag_x.shape[0]):
        dx = ag_x[a, ti] - cx
        dy = ag_y[a, ti] - cy
        moving = ag_static[a] == 0
        r = ego_radius + ag_rad[a, ti] + (grow if moving else 0.0)
        if dx * dx + dy * dy > r * r:
            continue
        ehw = hw + grow if moving else hw
        if rear_ok and moving and dx * ec + dy * es < 0.0 and abs(-dx * es + dy * ec) < hw:
            continue
        ac = ag_c[a, ti]
        asn = ag_s[a, ti]
        ahl = ag_hl[a, ti]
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
            ego_extent = hl * abs(ec * ux + es * uy) + ehw * abs(-es * ux + ec * uy)
            ag_extent = ahl * abs(ac * ux + asn * uy) + ahw * abs(-asn * ux + ac * uy)
            if dist > ego_extent + ag_extent:
                separated = True
                break
        if not separated:
            if moving:
                return 1  # CAUSE_COLLISION: the worst, stop looking
            result = 2
    return result


@njit(cache=True)
def _nearest_ref(ref, x, y, hint):
    """Index of the reference-path point nearest (x, y), searched around ``hint`` (the path is
    sampled every ~0.5 m and the car moves at most a few metres per step); -1 when no path."""
    n = ref.shape[0]
    if n == 0:
        return -1
    lo = max(0, hint - 6)
    hi = min(n - 1, hint + 24)
    return _nearest_between(ref, x, y, lo, hi)


@njit(cache=True)
def _nearest_between(ref, x, y, lo, hi):
    """Index of the path point nearest (x, y) among rows lo..hi (-1 when the range is empty)."""
    best = -1
    best_d2 = 1e300
    for j in range(lo, hi + 1):
        dx = x - ref[j, 0]
        dy = y - ref[j, 1]
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2 = d2
            best = j
    return best


@njit(cache=True)
def nearest_ref_global(ref, x, y):
    """Index of the reference-path point nearest (x, y) over the whole path (once per tick)."""
    return _nearest_between(ref, x, y, 0, ref.shape[0] - 1)


@njit(cache=True)
def lateral_offset(ref, j, x, y):
    """Signed distance (left positive) of (x, y) from the reference path at its point ``j``."""
    return -(x - ref[j, 0]) * math.sin(ref[j, 2]) + (y - ref[j, 1]) * math.cos(ref[j, 2])


@njit(cache=True)
def _integrate(fp, ip, start, a_target, steer_value, steps, ref, out_poses, out_controls, end):
    """Integrate one decision: ``steps`` steps of the kinematic bicycle from the node ``start``
    (a state row, see ST_*). The acceleration is ``a_target`` (ramped from the start's last
    acceleration over I_RAMP_STEPS steps when > 0). Steering: STEER_ANGLE, ``steer_value`` is the
    angle (ramped the same way); STEER_LANE, it is a lateral-offset target in metres from the
    reference path ``ref`` (x, y, heading, curvature per row), ramped over the whole decision from
    the start's target, and the angle comes from a path-tracking law: curvature feed-forward plus
    heading and offset feedback, tuned as a second-order lateral response (natural frequency
    F_TRACK_OMEGA, damping F_TRACK_ZETA), capped at F_TRACK_LAT_ACCEL of lateral acceleration and
    at F_STEER_RATE. Writes box-centre poses (steps, 3), controls (steps, 3) and ``end``."""
    dt = fp[F_DT]
    wheelbase = fp[F_WHEELBASE]
    r2c = fp[F_REAR_TO_CENTER]
    ramp = ip[I_RAMP_STEPS]
    lane = ip[I_STEER_MODE] == STEER_LANE and ref.shape[0] > 0
    x = start[ST_X]
    y = start[ST_Y]
    yaw = start[ST_YAW]
    v = start[ST_V]
    v0 = v
    a_start = start[ST_ACCEL]
    d_start = start[ST_STEER]
    l_start = start[ST_OFFSET]
    hint = int(start[ST_REF])
    delta = d_start
    a_applied = a_target
    steer_rate = fp[F_STEER_RATE]
    ref_ds = 0.5
    if ref.shape[0] > 1:
        ref_ds = max(1e-3, math.hypot(ref[1, 0] - ref[0, 0], ref[1, 1] - ref[0, 1]))
    jerk = fp[F_JERK_LIMIT] * dt
    a = a_start
    for step in range(steps):
        if ramp > 0:
            w = min(1.0, (step + 1.0) / ramp)
        else:
            w = 1.0
        if jerk > 0.0:
            a = a + min(max(a_target - a, -jerk), jerk)  # jerk-limited, from the last applied value
            if a < 0.0:
                # a smooth stop: the deceleration fades out as the speed does (sqrt(2 j v)), so the
                # acceleration does not jump from braking to 0 when the car comes to rest
                a = max(a, -math.sqrt(2.0 * fp[F_JERK_LIMIT] * max(v, 0.0)))
        elif ramp > 0:
            a = a_start + (a_target - a_start) * w
        else:
            a = a_target
        if lane:
            j = _nearest_ref(ref, x, y, hint)
            hint = j
            e = lateral_offset(ref, j, x, y)
            # path heading and curvature averaged over the next metres travelled in ~1 s (4 m at
            # least): a road drawn as a coarse polyline (chords of 20 m on a highway arc) has its
            # curvature at the vertices only; the heading column is unwrapped, so the mean
            # curvature over a window is its heading change over the window's length
            half = max(1, int(max(4.0, v) / (2.0 * ref_ds)))
            lo = max(0, j - half)
            hi = min(ref.shape[0] - 1, j + half)
            if hi > lo:
                kappa_ff = (ref[hi, 2] - ref[lo, 2]) / ((hi - lo) * ref_ds)
                path_heading = 0.5 * (ref[hi, 2] + ref[lo, 2])
            else:
                kappa_ff = ref[j, 3]
                path_heading = ref[j, 2]
            dpsi = _wrap(yaw - path_heading)
            target = l_start + (steer_value - l_start) * min(1.0, (step + 1.0) / steps)
            out_controls[step, 3] = target
            veff = max(v, fp[F_TRACK_SPEED_FLOOR])
            omega = fp[F_TRACK_OMEGA]
            k_offset = omega * omega / (veff * veff)
            k_heading = 2.0 * fp[F_TRACK_ZETA] * omega / veff
            kappa = kappa_ff - k_heading * math.sin(dpsi) - k_offset * (e - target)
            kappa_max = math.tan(fp[F_MAX_STEER]) / wheelbase
            if v > 0.1:
                kappa_max = min(kappa_max, _lat_budget(fp, v, ref, j) / (v * v))
            kappa = min(max(kappa, -kappa_max), kappa_max)
            new_delta = math.atan(wheelbase * kappa)
            rate = steer_rate
            if fp[F_YAW_ACCEL_LIMIT] > 0.0:
                # yaw acceleration ~ v d(tan delta)/dt / L: cap the steering rate at speed
                yaw_rate_cap = fp[F_YAW_ACCEL_LIMIT] * wheelbase / max(v, 1.0)
                rate = yaw_rate_cap if rate <= 0.0 else min(rate, yaw_rate_cap)
            if rate > 0.0:
                new_delta = min(max(new_delta, delta - rate * dt), delta + rate * dt)
            delta = new_delta
        else:
            out_controls[step, 3] = 0.0
            delta = d_start + (steer_value - d_start) * w if ramp > 0 else steer_value
        v_new = max(0.0, v + a * dt)
        a_applied = (v_new - v) / dt
        if v_new <= 0.0 and a < 0.0:
            a = a_applied  # stopped: braking harder achieves nothing (and must not be ramped out of)
        v = v_new
        yaw = yaw + v * math.tan(delta) / wheelbase * dt
        x = x + v * math.cos(yaw) * dt
        y = y + v * math.sin(yaw) * dt
        out_poses[step, 0] = x + r2c * math.cos(yaw)
        out_poses[step, 1] = y + r2c * math.sin(yaw)
        out_poses[step, 2] = yaw
        out_controls[step, 0] = v
        out_controls[step, 1] = a_applied
        out_controls[step, 2] = delta
    end[ST_X] = x
    end[ST_Y] = y
    end[ST_YAW] = yaw
    end[ST_V] = v
    end[ST_ACHIEVED] = (v - v0) / (steps * dt)
    end[ST_ACCEL] = a_applied
    end[ST_STEER] = delta
    end[ST_OFFSET] = steer_value if lane else 0.0
    end[ST_REF] = hint


@njit(cache=True)
def extend_path(fp, ip, start, a_target, steer_value, steps, ref):
    """Continue a state with one action for ``steps`` steps (the tail of the output trajectory
    past the chosen path). Returns (poses (steps, 3), controls (steps, 3))."""
    poses = np.empty((steps, 3))
    controls = np.empty((steps, NUM_CONTROLS))
    end = np.empty(NUM_STATE)
    _integrate(fp, ip, start, a_target, steer_value, steps, ref, poses, controls, end)
    return poses, controls


@njit(cache=True)
def _tail_value(fp, ip, end, child_depth, speed_limit, ref, ag_x, ag_y, ag_c, ag_s, ag_hl, ag_hw, ag_rad,
                ag_static, raster, check_road):
    """backup=best: the value of the rest of the horizon after a child, before it is expanded.
    A coarse look-ahead (every 0.5 s) keeps the child's speed along the reference path (its
    lateral offset kept; straight ahead without a path) and finds the first agent or wall in the
    way. Free: the progress rate carried to the horizon. Blocked: the progress that fits before
    the obstacle (a 2 m gap), or, when the obstacle is closer than a 3 m/s^2 stop, the penalty
    of hitting it (the branch is doomed whatever comes next)."""
    dt = fp[F_DT]
    seg_time = ip[I_STEPS] * dt
    remaining = (ip[I_MAX_DEPTH] - child_depth) * seg_time
    if remaining <= 0.0:
        return 0.0
    v = end[ST_V]
    norm = min(speed_limit, fp[F_SPEED_CAP]) * seg_time
    hl = fp[F_HALF_LENGTH]
    hw = fp[F_HALF_WIDTH]
    r2c = fp[F_REAR_TO_CENTER]
    ego_radius = math.sqrt(hl * hl + hw * hw)
    lane = ip[I_STEER_MODE] == STEER_LANE and ref.shape[0] > 0
    hint = int(end[ST_REF])
    offset = end[ST_OFFSET]
    ref_ds = 0.5
    if lane and ref.shape[0] > 1:
        ref_ds = math.hypot(ref[1, 0] - ref[0, 0], ref[1, 1] - ref[0, 1])
    blocked = -1.0
    hit_penalty = 0.0
    n = int(remaining / 0.5 + 1e-9)
    base_ti = child_depth * ip[I_STEPS]
    if v > 0.05:
        for k in range(1, n + 1):
            travel = v * 0.5 * k
            if lane:
                idx = min(ref.shape[0] - 1, hint + int(travel / ref_ds))
                heading = ref[idx, 2]
                rx = ref[idx, 0] - offset * math.sin(heading)
                ry = ref[idx, 1] + offset * math.cos(heading)
                if fp[F_TAIL_TURN_SPEED] > 0.0:
                    # a curve the tracking law cannot hold at this speed (its lateral-acceleration
                    # cap) is met like a wall: the ego must slow down before it, or go wide
                    half = max(1, int(max(4.0, v) / (2.0 * ref_ds)))
                    lo = max(0, idx - half)
                    hi = min(ref.shape[0] - 1, idx + half)
                    if hi > lo:
                        kappa = abs(ref[hi, 2] - ref[lo, 2]) / ((hi - lo) * ref_ds)
                        if v * v * kappa > 1.1 * _lat_budget(fp, v, ref, idx):
                            v_ok = math.sqrt(fp[F_TRACK_LAT_ACCEL] / kappa)
                            for _ in range(4):  # the speed at which the curve fits the budget
                                v_ok = math.sqrt(_lat_budget(fp, v_ok, ref, idx) / kappa)
                            if (v * v - v_ok * v_ok) / (2.0 * max(travel - 0.5 * v, 0.1)) > 3.0:
                                return fp[F_OFFROAD_PENALTY]  # too fast to slow down for it in time
                            # it can slow down: progress at the curve's speed from here on
                            rate = min(1.0, v_ok * seg_time / norm)
                            return fp[F_TAIL_WEIGHT] * (remaining / seg_time) * rate
            else:
                heading = end[ST_YAW]
                rx = end[ST_X] + travel * math.cos(heading)
                ry = end[ST_Y] + travel * math.sin(heading)
            cx = rx + r2c * math.cos(heading)
            cy = ry + r2c * math.sin(heading)
            ti = base_ti + 5 * k
            if ti < ag_x.shape[1]:
                hit = _collides(cx, cy, heading, ti, hl, hw, ego_radius, ag_x, ag_y, ag_c, ag_s, ag_hl, ag_hw,
                                ag_rad, ag_static, fp[F_REAR_OK] > 0.0)
                if hit != 0:
                    blocked = travel
                    hit_penalty = fp[F_COLLISION_PENALTY] if hit == 1 else fp[F_STATIC_PENALTY]
                    break
            # the box's front edge, where a road end or a red-light wall is met first
            bits = _raster_bits(raster, cx + hl * math.cos(heading), cy + hl * math.sin(heading),
                                fp[F_RASTER_X0], fp[F_RASTER_Y0], fp[F_RASTER_RES])
            if check_road and (bits & 1) == 0:
                blocked = travel
                hit_penalty = fp[F_OFFROAD_PENALTY]
                break
    if blocked < 0.0:
        return fp[F_TAIL_WEIGHT] * (remaining / seg_time) * min(1.0, v * seg_time / norm)
    # the obstacle lies up to 0.5 s of travel before where it was found: can the ego still stop
    # 2 m short of it at 3 m/s^2? If not the branch is doomed; if so, the progress that fits
    if v * v / (2.0 * 3.0) > blocked - 0.5 * v - 2.0:
        return hit_penalty
    room = max(blocked - 2.0, 0.0)
    return fp[F_TAIL_WEIGHT] * min(room / norm, (remaining / seg_time) * min(1.0, v * seg_time / norm))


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
    controls,
    q,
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
    ref,
):
    """Create and evaluate every allowed child of ``node``. Returns the new node count."""
    dt = fp[F_DT]
    steps = ip[I_STEPS]
    seg_time = steps * dt
    wheelbase = fp[F_WHEELBASE]
    v0 = state[node, ST_V]
    lane_mode = ip[I_STEER_MODE] == STEER_LANE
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
        # centre on the acceleration the parent segment achieved (a stop clamps a braking action);
        # with ramps, on the acceleration it ended with
        achieved = state[node, ST_ACCEL] if ip[I_RAMP_STEPS] > 0 else state[node, ST_ACHIEVED]
        ca = int(round((achieved - accels[0]) / (accels[1] - accels[0])))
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
    recover_depth = ip[I_RECOVER_DEPTH]
    headway_check = fp[F_HEADWAY_PENALTY] != 0.0
    # the tail looks for the road's end at the box front: unless the front is already off the
    # road (a corner off the road at the root, e.g. after a tracking error, must not disable it)
    front_heading = state[0, ST_YAW]
    front_on_road = (_raster_bits(raster, state[0, ST_X] + (r2c + hl) * math.cos(front_heading),
                                  state[0, ST_Y] + (r2c + hl) * math.sin(front_heading),
                                  rx0, ry0, rres) & 1) != 0
    ttc_check = fp[F_TTC_PENALTY] != 0.0
    rear_ok = fp[F_REAR_OK] > 0.0
    dhl = max(0.0, hl - fp[F_DRIVABLE_MARGIN])
    dhw = max(0.0, hw - fp[F_DRIVABLE_MARGIN])
    start_heading = state[node, ST_YAW]
    start_cx = state[node, ST_X] + r2c * math.cos(start_heading)
    start_cy = state[node, ST_Y] + r2c * math.sin(start_heading)
    first = n_nodes
    first_child[node] = first
    for k in range(NUM_ACCEL * NUM_STEER):
        if not allowed[k]:
            continue
        c = n_nodes
        n_nodes += 1
        a = accels[k // NUM_STEER]
        parent[c] = node
        depth[c] = child_depth
        action[c] = k
        prior[c] = 1.0 / count if uniform else base_prior[k] / total
        _integrate(fp, ip, state[node], a, steers[k % NUM_STEER], steps, ref, poses[c], controls[c], state[c])
        hit = 0
        close = False
        off_road = False
        off_route = False
        sum_sin = 0.0
        sum_dist = 0.0
        speed_limit = -1.0
        v_top = 0.0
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
            if hit == 0 and ego_moving and ti < ag_x.shape[1]:
                t_ahead = ti * dt
                grow = min(0.5 * fp[F_LATERAL_GROWTH] * t_ahead * t_ahead, LATERAL_GROWTH_MAX)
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
                    rear_ok,
                    grow,
                )
            if headway_check and ego_moving and not close and hit == 0 and ti < ag_x.shape[1]:
                # the gap kept ahead: the ego box stretched forward by min gap + v x headway time
                gap = fp[F_HEADWAY_MIN_GAP] + controls[c, step, 0] * fp[F_HEADWAY_TIME]
                ghl = hl + 0.5 * gap
                close = _collides(
                    cx + 0.5 * gap * math.cos(yaw),
                    cy + 0.5 * gap * math.sin(yaw),
                    yaw,
                    ti,
                    ghl,
                    hw,
                    math.sqrt(ghl * ghl + hw * hw),
                    ag_x,
                    ag_y,
                    ag_c,
                    ag_s,
                    ag_hl,
                    ag_hw,
                    ag_rad,
                    ag_static,
                    rear_ok,
                ) == 1
            if ttc_check and not close and hit == 0 and step % 5 == 4:
                # nuPlan's time-to-collision: the ego projected straight along its heading at its
                # speed, against the agents' forecasts, at 0.3, 0.6 and 0.9 s (bound 0.95 s)
                vs = controls[c, step, 0]
                for k in range(1, 4):
                    tk = ti + 3 * k
                    if tk >= ag_x.shape[1] or vs < 0.1:
                        break
                    travel = vs * 0.3 * k
                    if _collides(cx + travel * math.cos(yaw), cy + travel * math.sin(yaw), yaw, tk, hl, hw,
                                 ego_radius, ag_x, ag_y, ag_c, ag_s, ag_hl, ag_hw, ag_rad, ag_static,
                                 rear_ok) == 1:
                        close = True
                        break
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
        if recover_depth > 0:
            # Recovery rule: when the root is already off the route (or the road), a segment is
            # judged by where it ends, so the way back is rewarded as soon as it gets there.
            yaw_end = poses[c, steps - 1, 2]
            if root_flags[0]:
                off_road = _off_drivable(raster, cx, cy, yaw_end, dhl, dhw, corners_mode, rx0, ry0, rres)
            if root_flags[1]:
                off_route = (_raster_bits(raster, cx, cy, rx0, ry0, rres) & 2) == 0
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
        if close and hit == 0:
            # too close to a moving agent ahead, or on course to meet one within 0.9 s (not terminal)
            collision_term = min(fp[F_HEADWAY_PENALTY], fp[F_TTC_PENALTY])
        terms[c, 0] = progress
        terms[c, 1] = collision_term
        terms[c, 2] = route_term
        terms[c, 3] = drivable_term
        terms[c, 4] = centre_term
        reward[c] = progress + collision_term + route_term + drivable_term + centre_term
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
        cause[c] = kind
        first_child[c] = -1
        num_children[c] = 0
        if ip[I_BACKUP] == BACKUP_BEST:
            # the child's value before any visit: its own segment plus its progress rate carried
            # to the horizon (a failure or the horizon ends it), so shallow and deep branches compare
            q[c] = reward[c]
            if kind == 0:
                q[c] += _tail_value(fp, ip, state[c], child_depth, speed_limit, ref, ag_x, ag_y, ag_c, ag_s,
                                    ag_hl, ag_hw, ag_rad, ag_static, raster, front_on_road)
    num_children[node] = n_nodes - first
    return n_nodes


@njit(cache=True)
def _best_child_value(q, first_child, num_children, nd):
    best = -1e300
    for ch in range(first_child[nd], first_child[nd] + num_children[nd]):
        if q[ch] > best:
            best = q[ch]
    return best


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
    ref,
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
    controls,
    done,
    run_state,
    max_simulations,
):
    """Run simulations until ``max_simulations`` in all (the search can be resumed: a time
    budget runs it in chunks). ``run_state`` (int64, 4): nodes, simulations run, greedy descent
    still active, search finished (every branch explored or the greedy descent reached 8 s);
    all 0 on the first call. Fills the node arrays."""
    hl = fp[F_HALF_LENGTH]
    hw = fp[F_HALF_WIDTH]
    r2c = fp[F_REAR_TO_CENTER]
    backup = ip[I_BACKUP]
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
    n_nodes = run_state[0]
    if n_nodes == 0:
        # root node
        for j in range(NUM_STATE):
            state[0, j] = 0.0
        for j in range(4):
            state[0, j] = root_state[j]
        state[0, ST_ACCEL] = fp[F_ROOT_ACCEL]
        state[0, ST_STEER] = fp[F_ROOT_STEER]
        state[0, ST_OFFSET] = fp[F_ROOT_OFFSET]
        state[0, ST_REF] = max(0, nearest_ref_global(ref, root_state[0], root_state[1]))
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
        done[0] = 0
        for j in range(NUM_TERMS):
            terms[0, j] = 0.0
        n_nodes = 1
        run_state[2] = ip[I_GREEDY_FIRST]
    c_puct = fp[F_CPUCT]
    max_depth = ip[I_MAX_DEPTH]
    greedy = run_state[2] != 0
    path = np.empty(max_depth + 1, dtype=np.int64)
    sims = run_state[1]
    while sims < max_simulations and run_state[3] == 0:
        sims += 1
        node = 0
        length = 0
        while True:
            if first_child[node] < 0:
                before = n_nodes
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
                    controls,
                    q,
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
                    ref,
                )
                for ch in range(before, n_nodes):
                    visits[ch] = 0
                    done[ch] = 1 if cause[ch] != 0 else 0
                    if backup != BACKUP_BEST:
                        q[ch] = 0.0
            start = first_child[node]
            stop = start + num_children[node]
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
            if best < 0:
                break  # (backup=best) every child is fully known: the node is done
            path[length] = best
            length += 1
            if visits[best] == 0 or cause[best] != 0:
                break
            node = best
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
                    all_done = True
                    for ch in range(first_child[nd], first_child[nd] + num_children[nd]):
                        if done[ch] == 0:
                            all_done = False
                            break
                    if all_done:
                        done[nd] = 1
            if first_child[0] >= 0:
                all_done = True
                for ch in range(first_child[0], first_child[0] + num_children[0]):
                    if done[ch] == 0:
                        all_done = False
                        break
                if all_done:
                    done[0] = 1
            if done[0] != 0:
                run_state[3] = 1
        visits[0] += 1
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
