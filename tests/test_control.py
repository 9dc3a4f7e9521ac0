"""Controllers: kinematic bicycle with actuator lag, nuPlan's LQR tracker, perfect tracking."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.control import (
    LateralOnlyLQR,
    LQRController,
    PerfectTracking,
    StateIndex,
    ego_to_rear_axle_state,
    fit_speed_and_curvature,
    lqr_commands,
    make_controller,
    propagate_bicycle,
    rear_axle_state_to_ego,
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


# --- closed-loop tracking of hand-worked references (LQRController + bicycle, one tick at a time) ---

def _track(vehicle, rear_axle_path, initial_state, ticks, horizon=80, controller=None):
    """Track a reference given as rear_axle_path(t) -> (x, y, heading, speed) of the rear axle;
    each tick the plan is that path from the current time, as box-centre poses. Returns the
    rear-axle states (ticks, 7) and the reference rear-axle poses (ticks, 3) at the same times."""
    controller = controller or LQRController(vehicle)
    ego = initial_state
    states, references = [], []
    plan_times = 0.1 * np.arange(horizon + 1)
    for tick in range(ticks):
        x, y, heading, speed = rear_axle_path(0.1 * tick + plan_times)
        centre_x = x + vehicle.rear_axle_to_center * np.cos(heading)
        centre_y = y + vehicle.rear_axle_to_center * np.sin(heading)
        ego = controller.step(ego, Trajectory(plan_times, centre_x, centre_y, heading, speed))
        states.append(ego_to_rear_axle_state(ego, vehicle))
        references.append(np.array(rear_axle_path(np.array([0.1 * (tick + 1)]))[:3])[:, 0])
    return np.array(states), np.array(references)


def test_straight_constant_speed_plan_is_tracked_exactly():
    # On the reference with its speed: fitted speed 10, curvature 0, every error 0 -> zero commands.
    vehicle = VehicleParameters.from_box(5.0, 1.8)

    def path(t):
        return 10.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 10.0)

    start = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0]), 0.0, vehicle)
    states, refs = _track(vehicle, path, start, 100)
    assert np.abs(states[:, :2] - refs[:, :2]).max() < 1e-5
    assert np.abs(states[:, StateIndex.SPEED] - 10.0).max() < 1e-5


def test_circle_of_radius_15m_at_5mps_is_tracked_within_0_3m():
    # Rear axle on a circle (R = 15 m, 5 m/s, ccw) starting on it with the steady steering
    # atan(L / R). Forward Euler moves along the start-of-step heading, so the bicycle's own
    # circle lags the exact arc by about half a step (v dt / 2 = 0.25 m) along the track; the
    # lateral (radial) error must settle near 0. A sign error in the lateral dynamics, the
    # curvature feed-forward or the reference indexing makes it spiral off by metres.
    vehicle = VehicleParameters.from_box(5.0, 2.0)  # wheelbase 3.0 m, rear axle 1.4 m behind
    radius, speed = 15.0, 5.0

    def path(t):
        angle = speed / radius * t
        return radius * np.sin(angle), radius * (1 - np.cos(angle)), angle, np.full_like(t, speed)

    steering = np.arctan(vehicle.wheelbase / radius)
    start = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, speed, 0.0, steering, speed / radius]), 0.0,
                                   vehicle)
    states, refs = _track(vehicle, path, start, 200)
    error = np.hypot(*(states[:, :2] - refs[:, :2]).T)
    radial = np.hypot(states[:, 0], states[:, 1] - radius) - radius
    assert error.max() < 0.3
    assert abs(radial[-20:]).max() < 0.02
    assert np.abs(states[:, StateIndex.SPEED] - speed).max() < 0.01
    assert abs(states[-1, StateIndex.STEERING] - steering) < 0.005


def test_constant_braking_is_tracked_with_the_devkit_speed_lag():
    # nuPlan's longitudinal LQR has no position term: accel = k (v_ref(t + N dt) - v) with
    # k = Q N dt / (Q (N dt)^2 + R) = 10 / 11. Under constant braking a0 the steady state
    # (accel = a0) leaves the ego faster than the reference's displacement speed over the
    # coming tick by a0 (1/k - N dt) ... = 0.1 |a0|: +0.2 m/s at a0 = -2 m/s^2, so the ego
    # overshoots by 0.2 m per second of braking. (This, not a bug, is why a SUMO expert that
    # brakes at 3-4 m/s^2 to a stop ends 1-2 m past its stop when LQR-tracked.)
    vehicle = VehicleParameters.from_box(5.0, 1.8)
    v0, a0 = 15.0, -2.0

    def path(t):
        return v0 * t + 0.5 * a0 * t ** 2, np.zeros_like(t), np.zeros_like(t), v0 + a0 * t

    start = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, v0 + 0.5 * a0 * 0.1, a0, 0.0, 0.0]), 0.0,
                                   vehicle)
    states, refs = _track(vehicle, path, start, 40)
    time = 0.1 * np.arange(1, 41)
    displacement_speed = v0 + a0 * (time + 0.05)
    lag = states[:, StateIndex.SPEED] - displacement_speed
    assert lag[-1] == pytest.approx(0.2, abs=0.005)
    assert states[-1, StateIndex.ACCELERATION] == pytest.approx(a0, abs=0.01)
    overshoot = states[:, 0] - refs[:, 0]
    assert 0.5 < overshoot[-1] < 0.8  # about 0.2 m/s over ~3.5 s once settled


def _devkit_lqr(state, poses, wheelbase, dt=0.1, horizon=10):
    """The devkit's LQRTracker arithmetic for one state, written out step by step."""
    speed_fit, curvature_fit = _devkit_fit(poses)
    times = dt * np.arange(len(poses) - 1)
    reference_speed = np.interp(horizon * dt, times, speed_fit)
    curvature = np.interp(dt * np.arange(horizon), times, curvature_fit)
    ref = poses[0]
    dx, dy = state[0] - ref[0], state[1] - ref[1]
    lateral = -dx * np.sin(ref[2]) + dy * np.cos(ref[2])
    heading_error = (state[2] - ref[2] + np.pi) % (2 * np.pi) - np.pi
    if reference_speed <= 0.2 and state[3] <= 0.2:
        return -0.5 * (state[3] - reference_speed), 0.0
    gain_b = horizon * dt
    accel = -gain_b * 10.0 * (state[3] - reference_speed) / (gain_b * 10.0 * gain_b + 1.0)
    a_mat, b_vec, g_vec = np.eye(3), np.zeros(3), np.zeros(3)
    for k in range(horizon):
        velocity = state[3] + dt * accel * k
        step = np.eye(3)
        step[0, 1] = velocity * dt
        step[1, 2] = velocity * dt / wheelbase
        a_mat = step @ a_mat
        b_vec = step @ b_vec + np.array([0.0, 0.0, dt])
        g_vec = step @ g_vec + np.array([0.0, -velocity * curvature[k] * dt, 0.0])
    error = a_mat @ np.array([lateral, heading_error, state[5]]) + g_vec
    error[1:] = (error[1:] + np.pi) % (2 * np.pi) - np.pi
    q = np.diag([1.0, 10.0, 0.0])
    return accel, -(b_vec @ q @ error) / (b_vec @ q @ b_vec + 1.0)


def test_batched_lqr_commands_match_the_devkit_arithmetic():
    rng = np.random.default_rng(7)
    for _ in range(20):
        t = 0.1 * np.arange(81)
        speed = np.maximum(rng.uniform(0.0, 15.0) + rng.uniform(-3.0, 2.0) * t, 0.0)
        curvature = rng.uniform(-0.1, 0.1) + rng.uniform(-0.02, 0.02) * t
        heading = rng.uniform(-3, 3) + np.concatenate([[0.0], np.cumsum(speed * curvature * 0.1)[:-1]])
        x = np.concatenate([[0.0], np.cumsum(speed * np.cos(heading) * 0.1)[:-1]])
        y = np.concatenate([[0.0], np.cumsum(speed * np.sin(heading) * 0.1)[:-1]])
        poses = np.stack([x, y, (heading + np.pi) % (2 * np.pi) - np.pi], axis=1)
        state = np.array([rng.normal(0, 0.5), rng.normal(0, 0.5), heading[0] + rng.normal(0, 0.1),
                          max(speed[0] + rng.normal(0, 0.5), 0.0), 0.0, rng.normal(0, 0.1), 0.0])
        accel, steering_rate = lqr_commands(state[None], poses[None], WHEELBASE)
        ref_accel, ref_steering_rate = _devkit_lqr(state, poses, WHEELBASE)
        assert accel[0] == pytest.approx(ref_accel, abs=1e-8)
        assert steering_rate[0] == pytest.approx(ref_steering_rate, abs=1e-8)


def _expert_table(speed: np.ndarray):
    import pandas as pd

    # Ballistic positions along x: the displacement over each tick is the mean of its two speeds.
    x = np.concatenate([[0.0], np.cumsum(0.05 * (speed[1:] + speed[:-1]))])
    return pd.DataFrame({"x": x, "y": 0.0, "heading": 0.0, "speed": speed,
                         "acceleration": np.gradient(speed, 0.1)})


def test_speed_only_tracking_floor_grows_a_tenth_of_a_metre_per_mps_of_speed_change():
    # mbappe bench tracker: the expert's speed profile alone through the LQR controller. A steady
    # drive is followed exactly. Pulling away at a steady acceleration leaves the ego behind for
    # good (no position term): 0.1 x dv from the gain k = 10/11 (a speed deficit of 0.1 a held
    # for dv / a seconds) plus a fixed part from the acceleration's two steps (actuator lag and
    # the 1 s look-ahead). So 0 -> 12 m/s ends exactly 0.1 x 6 = 0.6 m further behind than
    # 0 -> 6 m/s at the same 1.5 m/s^2, and at 1.0 m/s^2 the fixed part is smaller.
    from runner.bench.tracker import speed_only_tracking_error

    vehicle = VehicleParameters.from_box(4.6, 1.8)
    steady = speed_only_tracking_error(_expert_table(np.full(150, 10.0)), vehicle)
    assert steady.max() < 1e-6

    def final_offset(accel, top):
        errors = speed_only_tracking_error(_expert_table(np.minimum(accel * 0.1 * np.arange(200), top)),
                                           vehicle)
        assert errors[-30:].std() < 0.01  # settled, not drifting back
        return errors[-1]

    assert final_offset(1.5, 12.0) - final_offset(1.5, 6.0) == pytest.approx(0.6, abs=0.02)
    assert 0.6 < final_offset(1.0, 6.0) < final_offset(1.5, 6.0) < 1.2


def test_lateral_only_lqr_removes_the_along_track_floor_and_keeps_the_lqr_steering():
    # The diagnostic controller: the braking reference that leaves nuPlan's LQR 0.5-0.8 m past it
    # is followed exactly along the track, at the reference's speed ...
    vehicle = VehicleParameters.from_box(5.0, 1.8)
    v0, a0 = 15.0, -2.0

    def braking(t):
        return v0 * t + 0.5 * a0 * t ** 2, np.zeros_like(t), np.zeros_like(t), v0 + a0 * t

    start = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, v0, a0, 0.0, 0.0]), 0.0, vehicle)
    states, refs = _track(vehicle, braking, start, 40, controller=LateralOnlyLQR(vehicle))
    assert np.abs(states[:, 0] - refs[:, 0]).max() < 1e-6
    assert np.abs(states[:, StateIndex.SPEED] - (v0 + a0 * 0.1 * np.arange(1, 41))).max() < 1e-6
    # ... and a lateral offset is steered out by the LQR's own steering, not placed away
    offset = rear_axle_state_to_ego(np.array([0.0, 0.5, 0.0, 10.0, 0.0, 0.0, 0.0]), 0.0, vehicle)

    def straight(t):
        return 10.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 10.0)

    lqr_states, _ = _track(vehicle, straight, offset, 30)
    lateral_states, _ = _track(vehicle, straight, offset, 30, controller=LateralOnlyLQR(vehicle))
    assert np.allclose(lateral_states[:, 1], lqr_states[:, 1], atol=1e-3)  # same lateral response
    assert lateral_states[0, 1] > 0.4 and abs(lateral_states[-1, 1]) < 0.2  # steered back within 3 s
    assert make_controller("lqr_lateral", vehicle).name == "lqr_lateral"
