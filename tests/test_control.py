"""Controllers: kinematic bicycle with actuator lag, nuPlan's LQR tracker, perfect tracking."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.control import (
    LQRController,
    PerfectTracking,
    StateIndex,
    fit_speed_and_curvature,
    lqr_commands,
    make_controller,
    propagate_bicycle,
)
from mbappe.errors import MbappeError
from mbappe.types import EgoState, Trajectory, VehicleParameters

WHEELBASE = 3.0


def _state(x=0.0, y=0.0, heading=0.0, speed=10.0, accel=0.0, steering=0.0):
    return np.array([[x, y, heading, speed, accel, steering, 0.0]])


def _straight_poses(speed=10.0, count=81, y=0.0):
    t = 0.1 * np.arange(count)
    return np.stack([speed * t, np.full(count, y), np.zeros(count)], axis=1)


def test_bicycle_lag_and_euler_step():
    out = propagate_bicycle(_state(), np.array([3.0]), np.array([1.0]), WHEELBASE)[0]
    # accel lag: 0 + 0.1 / (0.1 + 0.2) * 3 = 1.0; speed 10 + 0.1 * 1.0
    assert out[StateIndex.ACCELERATION] == pytest.approx(1.0)
    assert out[StateIndex.SPEED] == pytest.approx(10.1)
    # position integrates the old speed along the old heading
    assert out[StateIndex.X] == pytest.approx(1.0)
    assert out[StateIndex.Y] == pytest.approx(0.0)
    # steering lag: ideal 0.1 rad, 0.1 / (0.1 + 0.05) of it = 0.0667
    assert out[StateIndex.STEERING] == pytest.approx(0.1 * 0.1 / 0.15)
    assert out[StateIndex.HEADING] == pytest.approx(0.0)  # old steering was 0
    assert out[StateIndex.YAW_RATE] == pytest.approx(10.1 * np.tan(0.1 / 1.5) / WHEELBASE)


def test_bicycle_clips_steering_and_speed():
    out = propagate_bicycle(_state(speed=0.05, steering=1.0), np.array([-5.0]), np.array([50.0]),
                            WHEELBASE)[0]
    assert out[StateIndex.STEERING] == pytest.approx(np.pi / 3)
    assert out[StateIndex.SPEED] == 0.0


def test_fit_recovers_speed_and_curvature_of_a_circle():
    radius, speed = 30.0, 8.0
    angle = speed * 0.1 * np.arange(81) / radius
    poses = np.stack([radius * np.sin(angle), radius - radius * np.cos(angle), angle], axis=1)
    fitted_speed, curvature = fit_speed_and_curvature(poses)
    # chord length vs arc: 2 R sin(d/2R) ~ d within 1e-4
    assert np.allclose(fitted_speed, speed, rtol=1e-3)
    assert np.allclose(curvature, 1.0 / radius, rtol=1e-2)


def test_longitudinal_lqr_one_step_gain():
    accel, steering_rate = lqr_commands(_state(speed=8.0), _straight_poses(10.0)[None], WHEELBASE)
    # -(B Q (v - v_ref)) / (B Q B + R) with B = 1 s, Q = 10, R = 1: 20 / 11
    assert accel[0] == pytest.approx(20.0 / 11.0, rel=1e-3)
    assert steering_rate[0] == pytest.approx(0.0, abs=1e-6)


def test_stopping_controller_below_threshold():
    static = np.zeros((81, 3))
    accel, steering_rate = lqr_commands(_state(speed=0.1), static[None], WHEELBASE)
    assert accel[0] == pytest.approx(-0.5 * 0.1)
    assert steering_rate[0] == 0.0


def test_lateral_lqr_steers_back_towards_the_reference():
    _, rate_left = lqr_commands(_state(y=0.5), _straight_poses()[None], WHEELBASE)
    _, rate_right = lqr_commands(_state(y=-0.5), _straight_poses()[None], WHEELBASE)
    assert rate_left[0] < 0.0 < rate_right[0]
    assert rate_left[0] == pytest.approx(-rate_right[0])


def _trajectory(x0, speed=10.0, count=81, y=0.0):
    t = 0.1 * np.arange(count)
    return Trajectory(t, x0 + speed * t, np.full(count, y), np.zeros(count), np.full(count, speed))


def test_lqr_controller_converges_to_a_straight_reference():
    vehicle = VehicleParameters.from_box(5.0, 1.8)
    controller = make_controller("lqr", vehicle)
    assert isinstance(controller, LQRController)
    ego = EgoState(0.0, 0.0, 1.0, 0.0, 8.0)
    for _ in range(100):
        ego = controller.step(ego, _trajectory(ego.x))  # the plan restarts at the ego, on y = 0
    assert abs(ego.y) < 0.15
    assert abs(ego.heading) < 0.05
    assert ego.speed == pytest.approx(10.0, abs=0.05)
    assert ego.time == pytest.approx(10.0)


def test_perfect_tracking_takes_the_pose_one_tick_ahead():
    vehicle = VehicleParameters.from_box(5.0, 1.8)
    controller = PerfectTracking(vehicle)
    traj = Trajectory(np.array([0.0, 0.1, 0.2]), np.array([0.0, 1.0, 2.1]), np.array([0.0, 0.2, 0.4]),
                      np.array([0.0, 0.05, 0.1]), np.array([10.0, 11.0, 12.0]))
    ego = controller.step(EgoState(2.0, 0.0, 0.0, 0.0, 10.0), traj)
    assert (ego.x, ego.y, ego.heading, ego.speed) == pytest.approx((1.0, 0.2, 0.05, 11.0))
    assert ego.acceleration == pytest.approx(10.0)
    assert ego.yaw_rate == pytest.approx(0.5)
    assert ego.time == pytest.approx(2.1)


def test_unknown_controller_is_a_user_error():
    with pytest.raises(MbappeError, match="unknown controller"):
        make_controller("pid", VehicleParameters())


def _devkit_fit(poses, dt=0.1, jerk_penalty=1e-4, curvature_rate_penalty=1e-2):
    """The devkit's least-squares fits written out literally (explicit design matrices, pinv)."""
    xy = np.diff(poses[:, :2], axis=0)
    dh = np.diff(poses[:, 2])
    dh = (dh + np.pi) % (2 * np.pi) - np.pi
    m = len(xy)
    design = np.zeros((2 * m, m))
    for k, h in enumerate(poses[:-1, 2]):
        design[2 * k:2 * k + 2, 0] = [np.cos(h) * dt, np.sin(h) * dt]
        if k > 0:
            design[2 * k:2 * k + 2, 1:1 + k] = np.array([[np.cos(h) * dt ** 2], [np.sin(h) * dt ** 2]])
    band = -np.eye(m - 1)[:-1]
    for i in range(len(band)):
        band[i, i + 1] = 1.0
    reg = np.block([np.zeros((len(band), 1)), band])
    x = np.linalg.pinv(design.T @ design + jerk_penalty * reg.T @ reg) @ design.T @ xy.flatten()
    speed = x[0] + np.insert(np.cumsum(x[1:] * dt), 0, 0.0)
    design_c = np.tri(m)
    design_c[:, 0] = speed * dt
    for k in range(1, m):
        design_c[k, 1:] *= speed[k] * dt ** 2
    q = curvature_rate_penalty * np.eye(m)
    q[0, 0] = 1e-10
    xc = np.linalg.pinv(design_c.T @ design_c + q) @ design_c.T @ dh
    return speed, xc[0] + np.insert(np.cumsum(xc[1:] * dt), 0, 0.0)


def test_closed_form_fit_matches_the_devkit_construction():
    rng = np.random.default_rng(3)
    heading = np.cumsum(rng.normal(0.0, 0.03, 41))
    step = 0.1 * np.clip(6.0 + np.cumsum(rng.normal(0.0, 0.3, 41)), 0.5, None)
    poses = np.stack([np.cumsum(step * np.cos(heading)), np.cumsum(step * np.sin(heading)), heading], axis=1)
    speed, curvature = fit_speed_and_curvature(poses)
    ref_speed, ref_curvature = _devkit_fit(poses)
    assert np.allclose(speed[0], ref_speed, atol=1e-6)
    assert np.allclose(curvature[0], ref_curvature, atol=1e-6)
