"""MBAPPE's ``tracked_output``: the plan handed to nuPlan's LQR tracker. ``compensated`` moves the
plan's poses so that the tracker, driving them, drives the plan: through a tight right turn
(a 5 m radius, as the real cities' junctions have) the ego stays on the planned path where the
plan handed over as drawn is cut and overshot by the devkit's LQR."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from test_control import _track

from mbappe.control import LQRController, rear_axle_state_to_ego
from mbappe.planners.mbappe_planner import MbappePlanner
from mbappe.types import Trajectory, VehicleParameters

RADIUS, SPEED, STRAIGHT, RAMP = 5.0, 3.0, 6.0, 2.0


def _path_table():
    """A straight 6 m east, a right turn whose curvature ramps to 1 / 5 m over 2 m, holds and ramps
    back (90 degrees in all, as the real cities' junction lanes turn), then straight south."""
    ds = 0.01
    s = np.arange(0.0, 60.0, ds)
    hold = 0.5 * np.pi * RADIUS - RAMP  # the ramps turn as much as RAMP m of the full curvature
    u = s - STRAIGHT
    kappa = np.clip(np.minimum(u, hold + 2 * RAMP - u) / RAMP, 0.0, 1.0) / RADIUS
    heading = -np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    x = np.concatenate([[0.0], np.cumsum(ds * np.cos(0.5 * (heading[1:] + heading[:-1])))])
    y = np.concatenate([[0.0], np.cumsum(ds * np.sin(0.5 * (heading[1:] + heading[:-1])))])
    return s, x, y, heading


PATH = _path_table()


def rear_axle_path(s):
    table_s, x, y, heading = PATH
    return np.interp(s, table_s, x), np.interp(s, table_s, y), np.interp(s, table_s, heading)


def distance_to_path(x, y):
    _, px, py, _ = PATH
    return np.min(np.hypot(px[None] - np.asarray(x)[:, None], py[None] - np.asarray(y)[:, None]), axis=1)


class CompensatingLQR(LQRController):
    """The LQR tracker handed each plan compensated, as MBAPPE hands it over."""

    def step(self, ego, trajectory):
        observation = SimpleNamespace(ego=ego, vehicle=self.vehicle)
        return super().step(ego, MbappePlanner.compensated(observation, trajectory)[0])


def drive(output: str, ticks: int = 90) -> np.ndarray:
    """Closed loop (test_control's ``_track``): each tick the plan is the path ahead from where
    the ego should be by now (3 m/s), handed to the LQR as drawn or compensated. Returns the
    rear-axle states."""
    vehicle = VehicleParameters.from_box(4.6, 1.9)
    controller = (CompensatingLQR if output == "compensated" else LQRController)(vehicle)
    ego = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, SPEED, 0.0, 0.0, 0.0]), 0.0, vehicle)

    def path(t):
        x, y, heading = rear_axle_path(SPEED * t)
        return x, y, heading, np.full_like(t, SPEED)

    states, _ = _track(vehicle, path, ego, ticks, controller=controller)
    return states


def test_compensated_plan_keeps_the_lqr_on_a_tight_turn_it_cuts_as_drawn():
    drawn, compensated = drive("off"), drive("compensated")
    drawn_error = distance_to_path(drawn[:, 0], drawn[:, 1])
    compensated_error = distance_to_path(compensated[:, 0], compensated[:, 1])
    assert drawn_error.max() > 0.3  # the devkit's LQR leaves a 5 m turn by more than nuPlan's tolerance
    assert compensated_error.max() < 0.6 * drawn_error.max()  # measured: 0.34 m against 0.65 m
    assert compensated_error.max() < 0.4
    # and 9 s on it drives down the exit, where the drawn plan's drive is still turning into it
    assert abs(drawn[-1, 2] + 0.5 * np.pi) > 0.05
    assert compensated[-1, 2] == pytest.approx(-0.5 * np.pi, abs=0.02)


def test_compensated_plan_on_a_straight_road_is_the_plan():
    vehicle = VehicleParameters.from_box(4.6, 1.9)
    ego = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0]), 0.0, vehicle)
    times = 0.1 * np.arange(81)
    plan = Trajectory(times, vehicle.rear_axle_to_center + 10.0 * times, np.zeros(81), np.zeros(81),
                      np.full(81, 10.0))
    out = MbappePlanner.compensated(SimpleNamespace(ego=ego, vehicle=vehicle), plan)[0]
    assert np.abs(out.x - plan.x).max() < 1e-6 and np.abs(out.y).max() < 1e-9


def test_compensation_is_for_the_lqr_only_a_perfect_tracker_gets_the_plan_as_drawn(junction_net):
    """The run's controller is in the planner's context: under `perfect` the compensated option
    hands over exactly the plan of tracked_output=off; under the LQR it moves the poses (in the
    right turn's first seconds)."""
    from mbappe.map.roadmap import RoadMap
    from mbappe.mcts import scenes

    road_map = RoadMap.load(junction_net)
    route = ("west_in", "south_out")
    green = scenes.tls_lights(road_map, "C", "G")
    obs = scenes.observation(road_map, (-12.0, -1.6, 0.0, 5.0), route, lights=green)
    plans = {}
    for mode, controller in (("off", "perfect"), ("compensated", "perfect"), ("compensated", "lqr")):
        planner = MbappePlanner(predictor="constant_velocity", tracked_output=mode)
        planner.initialize(scenes.context(road_map, route, controller=controller))
        plans[mode, controller] = planner.plan(obs)
    drawn, perfect = plans["off", "perfect"], plans["compensated", "perfect"]
    lqr = plans["compensated", "lqr"]
    assert np.array_equal(drawn.x, perfect.x) and np.array_equal(drawn.y, perfect.y)
    assert np.hypot(lqr.x - drawn.x, lqr.y - drawn.y).max() > 0.05


def test_plans_compensated_together_are_each_as_compensated_alone():
    vehicle = VehicleParameters.from_box(4.6, 1.9)
    ego = rear_axle_state_to_ego(np.array([0.0, 0.0, 0.0, SPEED, 0.0, 0.0, 0.0]), 0.0, vehicle)
    times = 0.1 * np.arange(81)
    plans = []
    for speed in (2.0, 3.0, 4.0):
        x, y, heading = rear_axle_path(speed * times)
        plans.append(Trajectory(times, x, y, heading, np.full(81, speed)))
    observation = SimpleNamespace(ego=ego, vehicle=vehicle)
    together = MbappePlanner.compensated(observation, *plans)
    for plan, batched in zip(plans, together, strict=True):
        alone = MbappePlanner.compensated(observation, plan)[0]
        assert np.array_equal(alone.x, batched.x) and np.array_equal(alone.heading, batched.heading)


def _ramping_plan(ego, target, jerk: float = 3.0) -> Trajectory:
    """A straight plan from the measured state whose acceleration moves towards ``target(t)`` at
    ``jerk`` (the tree's jerk limit), as MBAPPE's plans do."""
    accel, speed, x = [ego.acceleration], [ego.speed], [ego.x]
    for k in range(80):
        step = float(np.clip(target(ego.time + 0.1 * k) - accel[-1], -0.1 * jerk, 0.1 * jerk))
        accel.append(accel[-1] + step)
        x.append(x[-1] + 0.1 * speed[-1])
        speed.append(max(0.0, speed[-1] + 0.1 * accel[-1]))
    accel[0] = accel[1]
    return Trajectory(0.1 * np.arange(81), np.array(x), np.full(81, ego.y), np.zeros(81), np.array(speed),
                      acceleration=np.array(accel), steering=np.zeros(81))


def drive_speed(target, speed_loop: bool, ticks: int = 150, accel0: float = -2.84, start_jerk: float = 0.0):
    """Closed loop through the LQR on a straight road, the plan re-issued every tick from the
    measured state and handed over compensated, with or without its first second re-timed;
    ``start_jerk``: the plans' jerk limit over the first 1.5 s (else 3). Returns the ego's
    (lagged) accelerations and its comfort signals."""
    from mbappe.types import EgoState
    from reports.metrics.comfort import comfort_signals
    from reports.metrics.tracks import EgoTrack

    vehicle = VehicleParameters.from_box(5.0, 1.8)
    controller = LQRController(vehicle)
    ego = EgoState(0.0, 0.0, 0.0, 0.0, 7.8, accel0)
    accel, speed, x = [ego.acceleration], [ego.speed], [ego.x]
    for tick in range(ticks):
        plan = _ramping_plan(ego, target, jerk=start_jerk if start_jerk and tick < 15 else 3.0)
        observation = SimpleNamespace(ego=ego, vehicle=vehicle)
        handed = MbappePlanner.compensated(observation, plan, speed=speed_loop)[0]
        ego = controller.step(ego, handed)
        accel.append(ego.acceleration)
        speed.append(ego.speed)
        x.append(ego.x)
    n = len(accel)
    track = EgoTrack(np.arange(n), 0.1 * np.arange(n), np.array(x), np.zeros(n), np.zeros(n), np.array(speed),
                     np.array(accel), 5.0, 1.8, 0.1)
    return np.array(accel), comfort_signals(track)


def test_the_speed_loop_retimed_follows_the_plans_acceleration_ramp():
    # Coming in braking at -2.84 m/s^2, the plan eases off to 0 at 3 m/s^3 (0.3 per tick). The
    # devkit's speed loop commands the next second's mean acceleration and its lag passes a third
    # of the change per tick: as drawn the ego's acceleration rose ~0.58 in the first tick.
    drawn, _ = drive_speed(lambda t: 0.0, speed_loop=False)
    retimed, _ = drive_speed(lambda t: 0.0, speed_loop=True)
    assert drawn[1] - drawn[0] > 0.5
    assert retimed[1] - retimed[0] == pytest.approx(0.3, abs=0.05)
    assert np.abs(np.diff(retimed[:9]) - 0.3).max() < 0.06  # it holds the plan's ramp


@pytest.mark.parametrize("accel0, target", [(-2.84, 0.0), (-2.84, 1.0), (0.0, -3.0)])
def test_a_scenarios_first_seconds_pass_the_comfort_metrics_jerk_bound(accel0, target):
    # nuPlan's jerk filter fits a history's first 1.4 s with one polynomial: a change of
    # acceleration begun there reads steeper than it is. Coming in at accel0 and going to target
    # at the tree's 3 m/s^3, as drawn the tracker's response fails the 4.13 m/s^3 bound (measured
    # 5.1, 6.3, 4.7); eased at 1.5 m/s^3 and re-timed for the speed loop it stays well inside.
    _, drawn = drive_speed(lambda t: target, speed_loop=False, accel0=accel0)
    _, eased = drive_speed(lambda t: target, speed_loop=True, accel0=accel0, start_jerk=1.5)
    assert np.abs(drawn.lon_jerk[:15]).max() > 4.13
    assert np.abs(eased.lon_jerk[:15]).max() < 2.5


def test_start_jerk_limit_holds_over_a_scenarios_first_seconds_only(straight_net):
    # Coming in braking at -2.84 m/s^2 on an empty road: the tree eases off at start_jerk_limit
    # (0.15 per tick) through the scenario's first 1.5 s, where nuPlan's jerk filter fits one
    # polynomial, then at jerk_limit (0.3 per tick).
    from mbappe.map.roadmap import RoadMap
    from mbappe.mcts import scenes
    from mbappe.planners.mbappe_planner import START_JERK_S

    road_map = RoadMap.load(straight_net)
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",), acceleration=-2.84)
    rises = {}
    for start in (0.0, 1.5):
        planner = MbappePlanner(predictor="constant_velocity", start_jerk_limit=start)
        planner.initialize(scenes.context(road_map, ("E0",)))
        observations, _ = scenes.closed_loop(planner, obs, ticks=25)
        rises[start] = np.diff([o.ego.acceleration for o in observations])
    first = int(START_JERK_S / 0.1)
    assert rises[0.0][:3].max() == pytest.approx(0.3, abs=1e-6)  # the default's jerk limit
    assert np.abs(rises[1.5][:first]).max() <= 0.15 + 1e-6
    assert rises[1.5][:first].min() > 0.1  # easing off all along, at the start limit
    assert np.abs(rises[1.5][first:]).max() > 0.2  # past the start: the full jerk limit again
