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
