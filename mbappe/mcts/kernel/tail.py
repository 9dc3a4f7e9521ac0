"""The tail value (backup=best): what the rest of the horizon is worth after a child, before the
child is expanded. Without it a shallow branch that stops early and a deep one that keeps going
would be compared on different lengths of road; with it every evaluated child carries an estimate
of its whole horizon, from a coarse look-ahead along the reference path (agents, road ends,
curves too sharp for the speed).
"""

from __future__ import annotations

import math

from numba import njit

from mbappe.mcts.kernel.geometry import collision, crossing_speed, raster_bits
from mbappe.mcts.kernel.layout import (
    F_COLLISION_PENALTY,
    F_DT,
    F_HALF_LENGTH,
    F_HALF_WIDTH,
    F_JERK_LIMIT,
    F_OFFROAD_PENALTY,
    F_REAR_OK,
    F_REAR_TO_CENTER,
    F_SPEED_CAP,
    F_STATIC_PENALTY,
    F_TAIL_CONTACT,
    F_TAIL_CROSSING,
    F_TAIL_TURN_SPEED,
    F_TAIL_WEIGHT,
    F_TRACK_LAT_ACCEL,
    I_MAX_DEPTH,
    I_STEER_MODE,
    I_STEPS,
    ST_ACCEL,
    ST_OFFSET,
    ST_REF,
    ST_V,
    ST_X,
    ST_Y,
    ST_YAW,
    STEER_LANE,
)
from mbappe.mcts.kernel.motion import lat_budget


@njit(cache=True)
def tail_value(fp, ip, end, child_depth, speed_limit, ref, agents, raster, check_road):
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
    contact = -1.0  # tail_contact: the travel at which an agent or a wall is first met (-1: none)
    hit_penalty = 0.0
    wait = 0.0  # s lost waiting for crossing cars to pass (tail_crossing)
    waited_for = -1  # the last of them (met again at the next steps while it crosses)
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
                        if v * v * kappa > 1.1 * lat_budget(fp, v, ref, idx):
                            v_ok = math.sqrt(fp[F_TRACK_LAT_ACCEL] / kappa)
                            for _ in range(4):  # the speed at which the curve fits the budget
                                v_ok = math.sqrt(lat_budget(fp, v_ok, ref, idx) / kappa)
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
            if ti < agents.x.shape[0]:
                hit, agent = collision(cx, cy, heading, ti, hl, hw, ego_radius, agents, fp[F_REAR_OK] > 0.0)
                if hit == 1 and fp[F_TAIL_CROSSING] > 0.0 and wait < remaining:
                    # a car crossing the path drives out of it: the ego can let it pass (unless it
                    # is at the ego's nose already, which the segment's own test sees); the time
                    # it takes to clear the ego's box is lost, the look-ahead goes on behind it
                    if agent == waited_for:
                        continue
                    speed = crossing_speed(ti, agent, heading, dt, agents)
                    if speed > 1.0 and travel > v * 0.5:
                        wait += (2.0 * agents.half_length[ti, agent] + 2.0 * hw + 2.0) / speed
                        waited_for = agent
                        continue
                if hit != 0:
                    blocked = travel
                    hit_penalty = fp[F_COLLISION_PENALTY] if hit == 1 else fp[F_STATIC_PENALTY]
                    if fp[F_TAIL_CONTACT] > 0.0:
                        contact = _contact_travel(fp, ip, end, ref, agents, raster, False, lane, hint, offset,
                                                  ref_ds, v, k, base_ti, hl, hw, ego_radius)
                    break
            # the box's front edge, where a road end or a red-light wall is met first
            bits = raster_bits(raster, cx + hl * math.cos(heading), cy + hl * math.sin(heading))
            if check_road and (bits & 1) == 0:
                blocked = travel
                hit_penalty = fp[F_OFFROAD_PENALTY]
                if fp[F_TAIL_CONTACT] > 0.0:
                    contact = _contact_travel(fp, ip, end, ref, agents, raster, True, lane, hint, offset,
                                              ref_ds, v, k, base_ti, hl, hw, ego_radius)
                break
    if blocked < 0.0:
        return fp[F_TAIL_WEIGHT] * (max(remaining - wait, 0.0) / seg_time) * min(1.0, v * seg_time / norm)
    if contact >= 0.0:
        # doomed only if a 3 m/s^2 stop (reached at the jerk limit from the child's last applied
        # acceleration) cannot end before the ego first touches it; short of
        # that, the progress that fits 2 m before it (a slow ego behind a lead is not doomed)
        if _stop_distance(v, end[ST_ACCEL], fp[F_JERK_LIMIT]) > contact:
            return hit_penalty
        room = max(contact - 2.0, 0.0)
        return fp[F_TAIL_WEIGHT] * min(room / norm, (remaining / seg_time) * min(1.0, v * seg_time / norm))
    # the obstacle lies up to 0.5 s of travel before where it was found: can the ego still stop
    # 2 m short of it at 3 m/s^2? If not the branch is doomed; if so, the progress that fits
    if v * v / (2.0 * 3.0) > blocked - 0.5 * v - 2.0:
        return hit_penalty
    room = max(blocked - 2.0, 0.0)
    return fp[F_TAIL_WEIGHT] * min(room / norm, (remaining / seg_time) * min(1.0, v * seg_time / norm))


@njit(cache=True)
def _contact_travel(fp, ip, end, ref, agents, raster, wall, lane, hint, offset, ref_ds, v, k, base_ti, hl,
                    hw, ego_radius):
    """tail_contact: the travel (m) at which the look-ahead's ego first touches an agent (``wall``
    False; agents read at their forecast time for each sub-step) or its front edge first leaves
    the road or meets a red-light wall (``wall`` True), found at 0.1 s steps between look-ahead
    steps k - 1 and k (0.5 s apart; step 0 is the child's end, which its segment found clear)."""
    last_free = v * 0.5 * (k - 1)
    for j in range(1, 6):
        travel = v * 0.5 * (k - 1) + v * 0.1 * j
        if lane:
            idx = min(ref.shape[0] - 1, hint + int(travel / ref_ds))
            heading = ref[idx, 2]
            rx = ref[idx, 0] - offset * math.sin(heading)
            ry = ref[idx, 1] + offset * math.cos(heading)
        else:
            heading = end[ST_YAW]
            rx = end[ST_X] + travel * math.cos(heading)
            ry = end[ST_Y] + travel * math.sin(heading)
        cx = rx + fp[F_REAR_TO_CENTER] * math.cos(heading)
        cy = ry + fp[F_REAR_TO_CENTER] * math.sin(heading)
        if wall:
            met = (raster_bits(raster, cx + hl * math.cos(heading), cy + hl * math.sin(heading)) & 1) == 0
        else:
            ti = min(base_ti + 5 * (k - 1) + j, agents.x.shape[0] - 1)
            met = collision(cx, cy, heading, ti, hl, hw, ego_radius, agents, fp[F_REAR_OK] > 0.0)[0] != 0
        if met:
            return last_free
        last_free = travel
    return last_free


@njit(cache=True)
def _stop_distance(v, accel, jerk):
    """m to a standstill at 3 m/s^2 from speed v and applied acceleration accel, the deceleration
    reached at ``jerk`` m/s^3 (0: at once)."""
    a = min(accel, 0.0)
    travel = 0.0
    if jerk > 0.0 and a > -3.0:
        t = (a + 3.0) / jerk
        v_end = v + a * t - 0.5 * jerk * t * t
        if v_end <= 0.0:  # stops during the ramp: bisect the time it does
            lo, hi = 0.0, t
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                if v + a * mid - 0.5 * jerk * mid * mid > 0.0:
                    lo = mid
                else:
                    hi = mid
            return v * lo + 0.5 * a * lo * lo - jerk * lo * lo * lo / 6.0
        travel = v * t + 0.5 * a * t * t - jerk * t * t * t / 6.0
        v = v_end
    return travel + v * v / 6.0
