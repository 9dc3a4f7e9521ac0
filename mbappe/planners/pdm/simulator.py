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

import numpy as np

from mbappe.control import LQRParameters, StateIndex, fit_speed_and_curvature, propagate_bicycle
from mbappe.types import wrap_angle


def _after(values: np.ndarray) -> np.ndarray:
    """sum_{k > j} values[..., k] for every j."""
    total = np.cumsum(values[..., ::-1], axis=-1)[..., ::-1]
    return total - values


DEFAULT_LQR = LQRParameters()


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
