"""Controllers: turn a planned trajectory into the ego's next state (pure numpy).

Two controllers, both with ``step(ego, trajectory) -> EgoState`` (one 0.1 s tick):

- ``LQRController`` (the default): nuPlan's two-stage controller. The LQR tracker computes an
  acceleration and a steering-rate command, and the kinematic bicycle model with actuator lag
  integrates them (``propagate_bicycle``). Numbers as in nuPlan's devkit:
  longitudinal one-step LQR (Q=10, R=1) on the reference speed 1 s ahead; lateral one-step LQR on
  [lateral error, heading error, steering] (Q=[1, 10, 0], R=1) over a 10-step horizon of the
  linearised dynamics; below 0.2 m/s (reference and ego) a proportional stop controller (gain
  0.5). Reference speed and curvature are fitted to the planned poses by regularised least
  squares (jerk penalty 1e-4, curvature-rate penalty 1e-2). Bicycle: first-order lag on
  acceleration (0.2 s) and steering angle (0.05 s), forward Euler, steering clipped to +-pi/3.
- ``PerfectTracking``: the ego is put exactly on the planned pose 0.1 s ahead.

The bicycle model works on the rear axle; ``EgoState`` holds the box centre, the conversion uses
``VehicleParameters.rear_axle_to_center``. The batched functions (leading axis B) let a planner
(PDM-Closed) simulate many proposals through the same tracker and model as the closed loop.

One deviation from the devkit, documented in docs/runner.md: the integrated speed is clipped at 0
(the devkit lets it go slightly negative after a stop; our EgoState speed is >= 0). The devkit's
own tracking errors are kept on purpose (no longitudinal position term: 0.1 |a0| speed lag under
constant acceleration a0; steering increments scaled by the lag to 2/3): see docs/runner.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

import numpy as np

from mbappe.types import DT, EgoState, Trajectory, VehicleParameters, wrap_angle


class StateIndex(IntEnum):
    """Columns of a batched rear-axle state array (B, 7)."""

    X = 0  # rear axle
    Y = 1
    HEADING = 2
    SPEED = 3  # longitudinal speed of the rear axle
    ACCELERATION = 4  # the lagged (actual) longitudinal acceleration
    STEERING = 5  # actual front wheel angle
    YAW_RATE = 6


@dataclass(frozen=True)
class BicycleParameters:
    accel_time_constant: float = 0.2  # s
    steering_time_constant: float = 0.05  # s
    max_steering: float = np.pi / 3  # rad


@dataclass(frozen=True)
class LQRParameters:
    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    discretization_time: float = 0.1  # s
    tracking_horizon: int = 10  # steps
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    initial_curvature_penalty: float = 1e-10
    stopping_proportional_gain: float = 0.5
    stopping_velocity: float = 0.2  # m/s


# --- conversions between box centre and rear axle ----------------------------------------------

def ego_to_rear_axle_state(ego: EgoState, vehicle: VehicleParameters) -> np.ndarray:
    """(7,) rear-axle state (see ``StateIndex``) of an ego given at its box centre."""
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    return np.array([ego.x - vehicle.rear_axle_to_center * c, ego.y - vehicle.rear_axle_to_center * s,
                     ego.heading, ego.speed, ego.acceleration, ego.steering, ego.yaw_rate], dtype=float)


def rear_axle_state_to_ego(state: np.ndarray, time: float, vehicle: VehicleParameters) -> EgoState:
    heading = float(state[StateIndex.HEADING])
    return EgoState(
        time=float(time),
        x=float(state[StateIndex.X] + vehicle.rear_axle_to_center * np.cos(heading)),
        y=float(state[StateIndex.Y] + vehicle.rear_axle_to_center * np.sin(heading)),
        heading=heading, speed=float(state[StateIndex.SPEED]),
        acceleration=float(state[StateIndex.ACCELERATION]), steering=float(state[StateIndex.STEERING]),
        yaw_rate=float(state[StateIndex.YAW_RATE]))


def centre_poses_to_rear_axle(poses: np.ndarray, vehicle: VehicleParameters) -> np.ndarray:
    """(..., 3) x, y, heading of the box centre -> of the rear axle."""
    out = np.array(poses, dtype=float, copy=True)
    out[..., 0] -= vehicle.rear_axle_to_center * np.cos(out[..., 2])
    out[..., 1] -= vehicle.rear_axle_to_center * np.sin(out[..., 2])
    return out


def rear_axle_poses_to_centre(poses: np.ndarray, vehicle: VehicleParameters) -> np.ndarray:
    """(..., >=3) x, y, heading of the rear axle (a state's first columns) -> (..., 3) of the box
    centre: ``centre_poses_to_rear_axle`` undone."""
    out = np.array(poses[..., :3], dtype=float, copy=True)
    out[..., 0] += vehicle.rear_axle_to_center * np.cos(out[..., 2])
    out[..., 1] += vehicle.rear_axle_to_center * np.sin(out[..., 2])
    return out


# --- kinematic bicycle with actuator lag -------------------------------------------------------

def propagate_bicycle(states: np.ndarray, accel_command: np.ndarray, steering_rate_command: np.ndarray,
                      wheelbase: float, dt: float = DT,
                      params: BicycleParameters = BicycleParameters()) -> np.ndarray:
    """One forward-Euler step of nuPlan's KinematicBicycleModel, batched.

    states (B, 7) rear axle (``StateIndex``); commands (B,): ideal acceleration and steering rate.
    Returns (B, 7)."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    accel = states[:, StateIndex.ACCELERATION]
    steering = states[:, StateIndex.STEERING]
    speed = states[:, StateIndex.SPEED]
    heading = states[:, StateIndex.HEADING]
    # First-order lag (low-pass filter) on acceleration and steering angle.
    lagged_accel = accel + dt / (dt + params.accel_time_constant) * (np.asarray(accel_command) - accel)
    ideal_steering = steering + dt * np.asarray(steering_rate_command)
    lagged_steering = steering + dt / (dt + params.steering_time_constant) * (ideal_steering - steering)
    steering_rate = (lagged_steering - steering) / dt
    # Derivatives at the current state, then forward Euler.
    yaw_rate_now = speed * np.tan(steering) / wheelbase
    out = np.empty_like(states)
    out[:, StateIndex.X] = states[:, StateIndex.X] + dt * speed * np.cos(heading)
    out[:, StateIndex.Y] = states[:, StateIndex.Y] + dt * speed * np.sin(heading)
    out[:, StateIndex.HEADING] = wrap_angle(heading + dt * yaw_rate_now)
    out[:, StateIndex.SPEED] = np.maximum(speed + dt * lagged_accel, 0.0)
    out[:, StateIndex.STEERING] = np.clip(steering + dt * steering_rate, -params.max_steering,
                                          params.max_steering)
    out[:, StateIndex.ACCELERATION] = lagged_accel
    out[:, StateIndex.YAW_RATE] = out[:, StateIndex.SPEED] * np.tan(out[:, StateIndex.STEERING]) / wheelbase
    return out


# --- reference fitting (nuPlan's tracker_utils), batched ---------------------------------------

def resample_trajectory(trajectory: Trajectory, dt: float = DT) -> np.ndarray:
    """(T', 3) box-centre poses at 0, dt, 2 dt ... up to the trajectory's last time."""
    time = np.asarray(trajectory.time, dtype=float)
    times = np.arange(0.0, time[-1] + 1e-9, dt)
    heading = np.unwrap(np.asarray(trajectory.heading, dtype=float))
    return np.stack([np.interp(times, time, trajectory.x), np.interp(times, time, trajectory.y),
                     wrap_angle(np.interp(times, time, heading))], axis=1)


def _solve_normal_equations(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(B, n, n) x = (B, n). The regularised normal matrices are positive definite, so a direct
    solve gives the devkit's pinv solution faster; pinv remains the fallback."""
    try:
        return np.linalg.solve(normal, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.einsum("bij,bj->bi", np.linalg.pinv(normal), rhs)


@lru_cache(maxsize=16)
def _jerk_gram(num: int) -> np.ndarray:
    """R^T R of the devkit's jerk regulariser on [v0, a_0 .. a_{M-2}] (first column zero)."""
    jerk = np.zeros((max(num - 2, 0), num))
    idx = np.arange(max(num - 2, 0))
    jerk[idx, idx + 1] = -1.0
    jerk[idx, idx + 2] = 1.0
    return jerk.T @ jerk


def _gram_and_rhs(weight: np.ndarray, residual: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """U^T diag(weight) U and U^T residual for U = [1, dt * (k >= j)] (k rows, j >= 1 columns),
    the design shared by both least-squares fits, without a matrix product: with suffix sums
    S[m] = sum_{k >= m} weight_k, (U^T W U)_ij = dt^2 S[max(i, j)] for i, j >= 1."""
    batch, num = weight.shape
    suffix = np.concatenate([np.cumsum(weight[:, ::-1], axis=1)[:, ::-1], np.zeros((batch, 1))], axis=1)
    index = np.maximum.outer(np.arange(num), np.arange(num))
    gram = dt ** 2 * suffix[:, index]
    gram[:, 0, 1:] = dt * suffix[:, 1:num]
    gram[:, 1:, 0] = dt * suffix[:, 1:num]
    gram[:, 0, 0] = suffix[:, 0]
    rhs_suffix = np.cumsum(residual[:, ::-1], axis=1)[:, ::-1]
    rhs = np.empty((batch, num))
    rhs[:, 0] = rhs_suffix[:, 0]
    rhs[:, 1:] = dt * rhs_suffix[:, 1:]
    return gram, rhs


def fit_speed_and_curvature(poses: np.ndarray, params: LQRParameters = LQRParameters()
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Speed (B, M) and curvature (B, M) profiles fitted to poses (B, M+1, 3) sampled every
    ``discretization_time``, by the two regularised least-squares problems of nuPlan's tracker
    (``tracker_utils``): speed from the displacements with a jerk penalty, then curvature from the
    heading changes with a curvature-rate penalty. Same normal equations as the devkit, built in
    closed form (a BLAS product per tick is slow on a busy machine)."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 2:
        poses = poses[None]
    dt = params.discretization_time
    batch, num = poses.shape[0], poses.shape[1] - 1  # num = M displacements
    xy_disp = np.diff(poses[:, :, :2], axis=1)  # (B, M, 2)
    heading_disp = wrap_angle(np.diff(poses[:, :, 2], axis=1))  # (B, M)
    heading = poses[:, :-1, 2]  # (B, M)
    # Speed: unknowns [v0, a_0 .. a_{M-2}]; displacement_k = dt * (v0 + dt * sum_{j<k} a_j) * dir_k.
    # The x and y rows of step k are dt * (cos, sin) * u_k, so the Gram matrix is dt^2 U^T U.
    along = xy_disp[..., 0] * np.cos(heading) + xy_disp[..., 1] * np.sin(heading)
    gram, rhs = _gram_and_rhs(np.full((batch, num), dt ** 2), dt * along, dt)
    solution = _solve_normal_equations(gram + params.jerk_penalty * _jerk_gram(num)[None], rhs)
    speed = solution[:, :1] + dt * np.concatenate(
        [np.zeros((batch, 1)), np.cumsum(solution[:, 1:], axis=1)], axis=1)  # (B, M)
    # Curvature: unknowns [k0, kr_0 .. kr_{M-2}]; heading_disp_k = dt * v_k * (k0 + dt * sum_{j<k} kr_j).
    gram_c, rhs_c = _gram_and_rhs((speed * dt) ** 2, speed * dt * heading_disp, dt)
    reg = params.curvature_rate_penalty * np.ones(num)
    reg[0] = params.initial_curvature_penalty
    gram_c[:, np.arange(num), np.arange(num)] += reg
    solution_c = _solve_normal_equations(gram_c, rhs_c)
    curvature = solution_c[:, :1] + dt * np.concatenate(
        [np.zeros((batch, 1)), np.cumsum(solution_c[:, 1:], axis=1)], axis=1)
    return speed, curvature


# --- LQR tracker, batched ----------------------------------------------------------------------

def lqr_commands(states: np.ndarray, reference_poses: np.ndarray, wheelbase: float,
                 params: LQRParameters = LQRParameters()) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration and steering-rate commands (B,) of nuPlan's LQRTracker.

    states (B, 7) rear axle; reference_poses (B, P, 3) rear-axle poses of the plan sampled every
    ``discretization_time`` from the current time (P >= 3)."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    reference_poses = np.asarray(reference_poses, dtype=float)
    if reference_poses.ndim == 2:
        reference_poses = reference_poses[None]
    dt, horizon = params.discretization_time, params.tracking_horizon
    # Initial tracking error in the frame of the reference pose at the current time.
    ref0 = reference_poses[:, 0]
    dx = states[:, StateIndex.X] - ref0[:, 0]
    dy = states[:, StateIndex.Y] - ref0[:, 1]
    lateral_error = -dx * np.sin(ref0[:, 2]) + dy * np.cos(ref0[:, 2])
    heading_error = wrap_angle(states[:, StateIndex.HEADING] - ref0[:, 2])
    speed = states[:, StateIndex.SPEED]
    lateral_state = np.stack([lateral_error, heading_error, states[:, StateIndex.STEERING]], axis=1)

    speed_profile, curvature_profile = fit_speed_and_curvature(reference_poses, params)
    profile_times = dt * np.arange(speed_profile.shape[1])
    reference_speed = np.array([np.interp(horizon * dt, profile_times, v) for v in speed_profile])
    curvature = np.stack([np.interp(dt * np.arange(horizon), profile_times, k) for k in curvature_profile])

    # Longitudinal: speed_N = speed_0 + (N dt) accel, one-step LQR.
    b_long = horizon * dt
    accel = -(b_long * params.q_longitudinal * (speed - reference_speed)) / (
        b_long * params.q_longitudinal * b_long + params.r_longitudinal)

    # Lateral: compose the linear time-varying dynamics over the horizon with the speed profile
    # obtained by holding the acceleration command.
    velocity = speed[:, None] + dt * accel[:, None] * np.arange(horizon)[None]  # (B, N)
    batch = states.shape[0]
    a_total = np.broadcast_to(np.eye(3), (batch, 3, 3)).copy()
    b_total = np.zeros((batch, 3))
    g_total = np.zeros((batch, 3))
    for step in range(horizon):
        a_step = np.broadcast_to(np.eye(3), (batch, 3, 3)).copy()
        a_step[:, 0, 1] = velocity[:, step] * dt
        a_step[:, 1, 2] = velocity[:, step] * dt / wheelbase
        affine = np.zeros((batch, 3))
        affine[:, 1] = -velocity[:, step] * curvature[:, step] * dt
        a_total = np.einsum("bij,bjk->bik", a_step, a_total)
        b_total = np.einsum("bij,bj->bi", a_step, b_total)
        b_total[:, 2] += dt
        g_total = np.einsum("bij,bj->bi", a_step, g_total) + affine
    error_zero_input = np.einsum("bij,bj->bi", a_total, lateral_state) + g_total
    error_zero_input[:, 1:] = wrap_angle(error_zero_input[:, 1:])
    q_lat = np.asarray(params.q_lateral, dtype=float)
    steering_rate = -np.einsum("bi,bi->b", b_total * q_lat, error_zero_input) / (
        np.einsum("bi,bi->b", b_total * q_lat, b_total) + params.r_lateral)

    # Near standstill: proportional stop controller, no steering.
    stopping = (reference_speed <= params.stopping_velocity) & (speed <= params.stopping_velocity)
    accel = np.where(stopping, -params.stopping_proportional_gain * (speed - reference_speed), accel)
    steering_rate = np.where(stopping, 0.0, steering_rate)
    return accel, steering_rate


# --- the controllers the closed loop uses ------------------------------------------------------

def _extend_poses(poses: np.ndarray, min_count: int, speed: float, dt: float) -> np.ndarray:
    """Extrapolate a too-short reference at constant speed along its last heading."""
    if len(poses) >= min_count:
        return poses
    last = poses[-1]
    extra = np.arange(1, min_count - len(poses) + 1) * dt * speed
    tail = np.stack([last[0] + extra * np.cos(last[2]), last[1] + extra * np.sin(last[2]),
                     np.full_like(extra, last[2])], axis=1)
    return np.concatenate([poses, tail])


class LQRController:
    """nuPlan's two-stage controller: LQR tracker + kinematic bicycle with actuator lag."""

    name = "lqr"

    def __init__(self, vehicle: VehicleParameters, lqr: LQRParameters = LQRParameters(),
                 bicycle: BicycleParameters = BicycleParameters(), dt: float = DT):
        self.vehicle, self.lqr, self.bicycle, self.dt = vehicle, lqr, bicycle, dt

    def step(self, ego: EgoState, trajectory: Trajectory) -> EgoState:
        state = ego_to_rear_axle_state(ego, self.vehicle)
        poses = resample_trajectory(trajectory, self.lqr.discretization_time)
        poses = _extend_poses(poses, self.lqr.tracking_horizon + 2, float(trajectory.speed[-1]),
                              self.lqr.discretization_time)
        reference = centre_poses_to_rear_axle(poses, self.vehicle)
        accel, steering_rate = lqr_commands(state[None], reference[None], self.vehicle.wheelbase, self.lqr)
        new_state = propagate_bicycle(state[None], accel, steering_rate, self.vehicle.wheelbase, self.dt,
                                      self.bicycle)[0]
        return rear_axle_state_to_ego(new_state, ego.time + self.dt, self.vehicle)


def _plan_at(trajectory: Trajectory, t: float, speed_now: float) -> tuple[float, float, float, float, float]:
    """The plan's box-centre x, y, heading (unwrapped), speed (>= 0) and acceleration at ``t``
    (acceleration from the speeds when the plan has none)."""
    time = np.asarray(trajectory.time, dtype=float)
    heading = float(np.interp(t, time, np.unwrap(np.asarray(trajectory.heading, dtype=float))))
    speed = max(float(np.interp(t, time, trajectory.speed)), 0.0)
    if trajectory.acceleration is not None:
        accel = float(np.interp(t, time, trajectory.acceleration))
    else:
        accel = (speed - speed_now) / t
    return (float(np.interp(t, time, trajectory.x)), float(np.interp(t, time, trajectory.y)), heading,
            speed, accel)


class PerfectTracking:
    """The ego is placed exactly on the planned pose ``dt`` ahead (the public MBAPPE code's setting)."""

    name = "perfect"

    def __init__(self, vehicle: VehicleParameters, dt: float = DT):
        self.vehicle, self.dt = vehicle, dt

    def step(self, ego: EgoState, trajectory: Trajectory) -> EgoState:
        x, y, heading, speed, accel = _plan_at(trajectory, self.dt, ego.speed)
        yaw_rate = float(wrap_angle(heading - ego.heading)) / self.dt
        if trajectory.steering is not None:
            steering = float(np.interp(self.dt, trajectory.time, trajectory.steering))
        else:
            steering = float(np.arctan(self.vehicle.wheelbase * yaw_rate / speed)) if speed > 0.1 else 0.0
        return EgoState(time=ego.time + self.dt, x=x, y=y, heading=float(wrap_angle(heading)),
                        speed=speed, acceleration=accel, steering=steering, yaw_rate=yaw_rate)


class LateralOnlyLQR(LQRController):
    """A diagnostic, not a nuPlan setting: the devkit's lateral LQR and bicycle as ``lqr``, with the
    plan's along-track motion exact. Each step runs ``LQRController.step``, then moves the ego's
    rear axle along the plan's heading at ``dt`` to the plan's along-track position there, and gives
    it the plan's speed and acceleration; its lateral offset and heading stay the LQR's. The gap
    between ``lqr`` and this controller is what the speed-only longitudinal LQR costs, the lateral
    error that its along-track lag causes included (the lateral LQR regulates against the
    reference pose of the current time, which a lagging ego has not reached); the gap between this
    and ``perfect`` is the lateral tracker alone (docs/runner.md, "Controllers")."""

    name = "lqr_lateral"

    def step(self, ego: EgoState, trajectory: Trajectory) -> EgoState:
        moved = ego_to_rear_axle_state(super().step(ego, trajectory), self.vehicle)
        x, y, heading, speed, accel = _plan_at(trajectory, self.dt, ego.speed)
        target = centre_poses_to_rear_axle(np.array([[x, y, heading]]), self.vehicle)[0]
        along = np.array([np.cos(target[2]), np.sin(target[2])])
        offset = moved[[StateIndex.X, StateIndex.Y]] - target[:2]
        moved[[StateIndex.X, StateIndex.Y]] -= float(offset @ along) * along
        moved[StateIndex.SPEED] = speed
        moved[StateIndex.ACCELERATION] = accel
        moved[StateIndex.YAW_RATE] = speed * np.tan(moved[StateIndex.STEERING]) / self.vehicle.wheelbase
        return rear_axle_state_to_ego(moved, ego.time + self.dt, self.vehicle)


CONTROLLERS = {"lqr": LQRController, "perfect": PerfectTracking, "lqr_lateral": LateralOnlyLQR}


def make_controller(name: str, vehicle: VehicleParameters):
    from mbappe.errors import MbappeError

    if name not in CONTROLLERS:
        raise MbappeError(f"unknown controller '{name}' (choose from {', '.join(CONTROLLERS)})")
    return CONTROLLERS[name](vehicle)
