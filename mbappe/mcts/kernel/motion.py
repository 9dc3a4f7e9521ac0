"""Segment integration and the tracking law: one decision (1 s, ten 0.1 s steps) of the kinematic
bicycle from a node's state, with the acceleration ramped or jerk-limited from the last applied
value and the steering either held / ramped (steering_grid=angle) or produced by a path-tracking
law towards a lateral offset from the reference path (steering_grid=lane). Every child of an
expansion is one ``integrate`` call; ``extend_path`` continues the chosen path to the output
trajectory's horizon with the same equations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mbappe.mcts.kernel.geometry import lateral_offset, nearest_ref, wrap
from mbappe.mcts.kernel.layout import (
    F_DT,
    F_JERK_LIMIT,
    F_JERK_RISE,
    F_MAX_STEER,
    F_REAR_TO_CENTER,
    F_ROAD_LAT_ACCEL,
    F_STEER_RATE,
    F_TRACK_LAT_ACCEL,
    F_TRACK_LAT_ACCEL_HIGH,
    F_TRACK_OMEGA,
    F_TRACK_SPEED_FLOOR,
    F_TRACK_ZETA,
    F_WHEELBASE,
    F_YAW_ACCEL_LIMIT,
    I_RAMP_STEPS,
    I_STEER_MODE,
    LAT_BUDGET_HIGH_SPEED,
    LAT_BUDGET_LOW_SPEED,
    NUM_CONTROLS,
    NUM_STATE,
    REF_JUNCTION,
    ST_ACCEL,
    ST_ACHIEVED,
    ST_OFFSET,
    ST_REF,
    ST_STEER,
    ST_V,
    ST_X,
    ST_Y,
    ST_YAW,
    STEER_LANE,
)


@njit(cache=True)
def lat_budget(fp, v, ref, j):
    """The tracking law's lateral-acceleration cap at speed v, at row j of the reference path:
    F_ROAD_LAT_ACCEL on a road's own lanes when set (and the path says where junctions are),
    else (and in junctions) from F_TRACK_LAT_ACCEL at low speed to F_TRACK_LAT_ACCEL_HIGH."""
    if (
        fp[F_ROAD_LAT_ACCEL] > 0.0
        and ref.shape[1] > REF_JUNCTION
        and 0 <= j < ref.shape[0]
        and ref[j, REF_JUNCTION] < 0.5
    ):
        return fp[F_ROAD_LAT_ACCEL]
    low = fp[F_TRACK_LAT_ACCEL]
    high = fp[F_TRACK_LAT_ACCEL_HIGH]
    if high <= low:
        return low
    f = (v - LAT_BUDGET_LOW_SPEED) / (LAT_BUDGET_HIGH_SPEED - LAT_BUDGET_LOW_SPEED)
    return low + min(1.0, max(0.0, f)) * (high - low)


@njit(cache=True)
def integrate(fp, ip, start, a_target, steer_value, steps, ref, out_poses, out_controls, end):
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
    rise = fp[F_JERK_RISE] * dt if fp[F_JERK_RISE] > 0.0 else jerk
    kappa_steer_max = math.tan(fp[F_MAX_STEER]) / wheelbase  # the steering limit as a curvature
    a = a_start
    for step in range(steps):
        if ramp > 0:
            w = min(1.0, (step + 1.0) / ramp)
        else:
            w = 1.0
        if jerk > 0.0:
            a = a + min(max(a_target - a, -jerk), rise)  # jerk-limited, from the last applied value
            if a < 0.0:
                # a smooth stop: the deceleration fades out as the speed does (sqrt(2 j v)), so the
                # acceleration does not jump from braking to 0 when the car comes to rest
                a = max(a, -math.sqrt(2.0 * fp[F_JERK_LIMIT] * max(v, 0.0)))
        elif ramp > 0:
            a = a_start + (a_target - a_start) * w
        else:
            a = a_target
        if lane:
            j = nearest_ref(ref, x, y, hint)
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
            dpsi = wrap(yaw - path_heading)
            target = l_start + (steer_value - l_start) * min(1.0, (step + 1.0) / steps)
            out_controls[step, 3] = target
            veff = max(v, fp[F_TRACK_SPEED_FLOOR])
            omega = fp[F_TRACK_OMEGA]
            k_offset = omega * omega / (veff * veff)
            k_heading = 2.0 * fp[F_TRACK_ZETA] * omega / veff
            kappa = kappa_ff - k_heading * math.sin(dpsi) - k_offset * (e - target)
            kappa_max = kappa_steer_max
            if v > 0.1:
                kappa_max = min(kappa_max, lat_budget(fp, v, ref, j) / (v * v))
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
    integrate(fp, ip, start, a_target, steer_value, steps, ref, poses, controls, end)
    return poses, controls
