"""Simulation of the proposals (tuplan_garage ``simulation/pdm_simulator.py``, ``batch_lqr.py``):
from the true ego state, every proposal is tracked by nuPlan's LQR and integrated by the
kinematic bicycle with actuator lag, 0.1 s steps, all proposals at once.

The tracker is the project's (``mbappe.control``: the same LQR numbers, ``fit_speed_and_curvature``
and ``propagate_bicycle``). As in PDM's BatchLQRTracker the speed and curvature profiles are fitted
once per proposal over the whole proposal; at step k the reference speed is the profile at
min(k + 10, N - 1) and the curvature the profile over k .. k + 9 (padded with its last value).
The command law is ``mbappe.control.lqr_commands``' with the 10-step composition of the lateral
dynamics written out in closed form (tests/test_pdm_closed.py checks both give the same commands)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mbappe.control import (
    BicycleParameters,
    LQRParameters,
    StateIndex,
    fit_speed_and_curvature,
    propagate_bicycle,
)
from mbappe.types import wrap_angle


def _after(values: np.ndarray) -> np.ndarray:
    """sum_{k > j} values[..., k] for every j."""
    total = np.cumsum(values[..., ::-1], axis=-1)[..., ::-1]
    return total - values


DEFAULT_LQR = LQRParameters()
DEFAULT_BICYCLE = BicycleParameters()


def lqr_step(states: np.ndarray, ref_pose: np.ndarray, reference_speed: np.ndarray, curvature: np.ndarray,
             wheelbase: float, params: LQRParameters = DEFAULT_LQR) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration and steering-rate commands (B,) of the LQR tracker for rear-axle states (B, 7),
    the reference pose now (B, 3), the reference speed 1 s ahead (B,) and the curvature profile
    over the horizon (B, N)."""
    dt, horizon = params.discretization_time, params.tracking_horizon
    dx = states[:, StateIndex.X] - ref_pose[:, 0]
    dy = states[:, StateIndex.Y] - ref_pose[:, 1]
    sin, cos = np.sin(ref_pose[:, 2]), np.cos(ref_pose[:, 2])
    x0 = -dx * sin + dy * cos
    x1 = wrap_angle(states[:, StateIndex.HEADING] - ref_pose[:, 2])
    x2 = states[:, StateIndex.STEERING]
    speed = states[:, StateIndex.SPEED]
    b_long = horizon * dt
    accel = -(b_long * params.q_longitudinal * (speed - reference_speed)) / (
        b_long * params.q_longitudinal * b_long + params.r_longitudinal)
    steps = np.arange(horizon)
    velocity = speed[:, None] + dt * accel[:, None] * steps[None]  # (B, N)
    a = velocity * dt  # A_j[0, 1]
    b = velocity * dt / wheelbase  # A_j[1, 2]
    c = -velocity * curvature * dt  # affine term on the heading error
    a_after = _after(a)
    # Product A_{N-1} ... A_0 = I + sum(a) E01 + sum(b) E12 + sum_{j > i} a_j b_i E02.
    a01, a12 = a.sum(-1), b.sum(-1)
    a02 = np.sum(a * (np.cumsum(b, axis=-1) - b), axis=-1)
    # Input response (input enters the steering state each step) and affine response.
    b2 = horizon * dt
    b1 = dt * np.sum(b * steps, axis=-1)
    b0 = dt * np.sum(steps * b * a_after, axis=-1)
    g1 = c.sum(-1)
    g0 = np.sum(c * a_after, axis=-1)
    e0 = x0 + a01 * x1 + a02 * x2 + g0
    e1 = wrap_angle(x1 + a12 * x2 + g1)
    e2 = wrap_angle(x2)
    q0, q1, q2 = params.q_lateral
    steering_rate = -(q0 * b0 * e0 + q1 * b1 * e1 + q2 * b2 * e2) / (
        q0 * b0 * b0 + q1 * b1 * b1 + q2 * b2 * b2 + params.r_lateral)
    stopping = (reference_speed <= params.stopping_velocity) & (speed <= params.stopping_velocity)
    accel = np.where(stopping, -params.stopping_proportional_gain * (speed - reference_speed), accel)
    steering_rate = np.where(stopping, 0.0, steering_rate)
    return accel, steering_rate


def simulate(initial_state: np.ndarray, reference_poses: np.ndarray, wheelbase: float,
             params: LQRParameters = DEFAULT_LQR) -> np.ndarray:
    """States (B, T, 7) of the ego tracking each of B rear-axle reference pose sequences (B, T, 3)
    from ``initial_state`` (7,), T - 1 steps of ``params.discretization_time``."""
    batch, count = reference_poses.shape[:2]
    horizon = params.tracking_horizon
    speed_profile, curvature_profile = fit_speed_and_curvature(reference_poses, params)  # (B, T - 1)
    last = speed_profile.shape[1] - 1
    padded_curvature = np.concatenate(
        [curvature_profile, np.repeat(curvature_profile[:, -1:], horizon, axis=1)], axis=1)
    states = np.empty((batch, count, 7))
    states[:, 0] = initial_state
    for k in range(count - 1):
        reference_speed = speed_profile[:, min(k + horizon, last)]
        accel, steering_rate = lqr_step(states[:, k], reference_poses[:, k], reference_speed,
                                        padded_curvature[:, k:k + horizon], wheelbase, params)
        states[:, k + 1] = propagate_bicycle(states[:, k], accel, steering_rate, wheelbase,
                                             params.discretization_time)
    return states


@njit(cache=True)
def _wrap(angle: float) -> float:
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


@njit(cache=True)
def _rollout(initial_state, reference_poses, speed_profile, padded_curvature, wheelbase, steps, dt, horizon,
             q_long, r_long, q0, q1, q2, r_lat, stop_speed, stop_gain, accel_lag, steer_lag, max_steer):
    """``simulate``'s loop, compiled: one batch element at a time, scalar arithmetic."""
    batch = reference_poses.shape[0]
    last = speed_profile.shape[1] - 1
    out = np.empty((batch, steps + 1, 7))
    a = np.empty(horizon)
    b = np.empty(horizon)
    c = np.empty(horizon)
    b_long = horizon * dt
    for n in range(batch):
        x, y, heading, speed = initial_state[0], initial_state[1], initial_state[2], initial_state[3]
        accel_now, steering = initial_state[4], initial_state[5]
        out[n, 0] = initial_state
        for k in range(steps):
            ref_x, ref_y, ref_h = reference_poses[n, k, 0], reference_poses[n, k, 1], reference_poses[n, k, 2]
            reference_speed = speed_profile[n, min(k + horizon, last)]
            dx, dy = x - ref_x, y - ref_y
            sin, cos = math.sin(ref_h), math.cos(ref_h)
            x0 = -dx * sin + dy * cos
            x1 = _wrap(heading - ref_h)
            x2 = steering
            accel = -(b_long * q_long * (speed - reference_speed)) / (b_long * q_long * b_long + r_long)
            for j in range(horizon):
                velocity = speed + dt * accel * j
                a[j] = velocity * dt
                b[j] = velocity * dt / wheelbase
                c[j] = -velocity * padded_curvature[n, k + j] * dt
            a01 = a12 = a02 = b1 = b0 = g1 = g0 = 0.0
            b_before = 0.0
            a_after = 0.0
            for j in range(horizon):
                a01 += a[j]
                a12 += b[j]
                a02 += a[j] * b_before
                b_before += b[j]
                g1 += c[j]
                b1 += dt * b[j] * j
            for j in range(horizon - 1, -1, -1):  # sums over k > j
                b0 += dt * j * b[j] * a_after
                g0 += c[j] * a_after
                a_after += a[j]
            b2 = horizon * dt
            e0 = x0 + a01 * x1 + a02 * x2 + g0
            e1 = _wrap(x1 + a12 * x2 + g1)
            e2 = _wrap(x2)
            steering_rate = -(q0 * b0 * e0 + q1 * b1 * e1 + q2 * b2 * e2) / (
                q0 * b0 * b0 + q1 * b1 * b1 + q2 * b2 * b2 + r_lat)
            if reference_speed <= stop_speed and speed <= stop_speed:
                accel = -stop_gain * (speed - reference_speed)
                steering_rate = 0.0
            # nuPlan's kinematic bicycle with actuator lag, one forward-Euler step
            lagged_accel = accel_now + dt / (dt + accel_lag) * (accel - accel_now)
            ideal_steering = steering + dt * steering_rate
            lagged_steering = steering + dt / (dt + steer_lag) * (ideal_steering - steering)
            rate = (lagged_steering - steering) / dt
            yaw_now = speed * math.tan(steering) / wheelbase
            x = x + dt * speed * math.cos(heading)
            y = y + dt * speed * math.sin(heading)
            heading = _wrap(heading + dt * yaw_now)
            speed = max(speed + dt * lagged_accel, 0.0)
            steering = min(max(steering + dt * rate, -max_steer), max_steer)
            accel_now = lagged_accel
            yaw_rate = speed * math.tan(steering) / wheelbase
            out[n, k + 1, 0], out[n, k + 1, 1], out[n, k + 1, 2] = x, y, heading
            out[n, k + 1, 3], out[n, k + 1, 4], out[n, k + 1, 5], out[n, k + 1, 6] = (
                speed, accel_now, steering, yaw_rate)
    return out


def simulate_compiled(initial_state: np.ndarray, reference_poses: np.ndarray, wheelbase: float,
                      steps: int | None = None, params: LQRParameters = DEFAULT_LQR,
                      bicycle: BicycleParameters = DEFAULT_BICYCLE) -> np.ndarray:
    """``simulate`` (same profiles, same arithmetic up to rounding) with the step loop compiled,
    and only ``steps`` steps (default all): (B, steps + 1, 7). MBAPPE's ``tracked_check`` runs it
    every tick, where the numpy loop's per-step overhead cost more than the search's collisions."""
    batch, count = reference_poses.shape[:2]
    steps = count - 1 if steps is None else min(int(steps), count - 1)
    horizon = params.tracking_horizon
    speed_profile, curvature_profile = fit_speed_and_curvature(reference_poses, params)
    padded_curvature = np.concatenate(
        [curvature_profile, np.repeat(curvature_profile[:, -1:], horizon, axis=1)], axis=1)
    q0, q1, q2 = params.q_lateral
    return _rollout(np.asarray(initial_state, dtype=float),
                    np.ascontiguousarray(reference_poses, dtype=float), np.ascontiguousarray(speed_profile),
                    np.ascontiguousarray(padded_curvature), float(wheelbase),
                    steps, params.discretization_time, horizon, params.q_longitudinal, params.r_longitudinal,
                    q0, q1, q2, params.r_lateral, params.stopping_velocity, params.stopping_proportional_gain,
                    bicycle.accel_time_constant, bicycle.steering_time_constant, bicycle.max_steering)
