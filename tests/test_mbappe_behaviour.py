"""MBAPPE on hand-made scenes over the fixture nets: what it does, checked against the geometry."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.mcts.scenes import AgentSpec
from mbappe.mcts.search import CAUSE_NAMES
from mbappe.planners.mbappe_planner import MbappePlanner, executed_action
from mbappe.types import AgentKind

EGO_LENGTH, EGO_WIDTH = 5.0, 1.8


def planner_for(road_map, route, controller="perfect", **options):
    planner = MbappePlanner(**{"predictor": "constant_velocity", **options})
    planner.initialize(scenes.context(road_map, route, controller=controller))
    return planner


def box_corners(x, y, heading, length=EGO_LENGTH, width=EGO_WIDTH):
    """(T, 4, 2) corners of boxes along a trajectory."""
    c, s = np.cos(heading), np.sin(heading)
    out = []
    for lon, lat in ((0.5, 0.5), (0.5, -0.5), (-0.5, -0.5), (-0.5, 0.5)):
        out.append(
            np.stack([x + lon * length * c - lat * width * s, y + lon * length * s + lat * width * c], -1)
        )
    return np.stack(out, axis=1)


def test_brakes_for_a_stopped_car_and_stays_on_the_road(straight_net):
    """Ego at x=20 (lane E0_0, y=-1.6) at 10 m/s, a stopped car centred at x=60 (rear at 57.75).
    Keeping 10 m/s would hit it after ~3.3 s; swerving left/right leaves the 3.2 m wide road.
    Closed loop 6 s: the ego must slow below 3 m/s, its front must stay behind 57.75 m and every
    corner of every executed pose must be drivable."""
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(
        road_map, (20.0, -1.6, 0.0, 10.0), ("E0",), [AgentSpec("car", 60.0, -1.6, 0.0, 0.0, length=4.5)]
    )
    observations, plans = scenes.closed_loop(planner, obs, ticks=60)
    xs = np.array([o.ego.x for o in observations])
    speeds = np.array([o.ego.speed for o in observations])
    heads = np.array([o.ego.heading for o in observations])
    ys = np.array([o.ego.y for o in observations])
    assert np.all(xs + EGO_LENGTH / 2 < 57.75)
    assert speeds[-1] < 3.0
    assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))


def test_stops_for_a_pedestrian_on_the_crossing(junction_net):
    """A pedestrian stands on the west crossing (:C_c3_0, x in [-7.2, -3.2]) at (-5.2, -1.6), in
    the ego's lane. The ego approaches from the west at 8 m/s, 30 m before the crossing: its front
    must never reach the pedestrian's box (x = -5.45) and after 10 s it must be (nearly) stopped."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")
    planner = planner_for(road_map, route)
    obs = scenes.observation(
        road_map,
        (-38.0, -1.6, 0.0, 8.0),
        route,
        [AgentSpec("ped", -5.2, -1.6, np.pi / 2, 0.0, kind=AgentKind.PEDESTRIAN)],
    )
    observations, _ = scenes.closed_loop(planner, obs, ticks=100)
    xs = np.array([o.ego.x for o in observations])
    assert np.all(xs + EGO_LENGTH / 2 < -5.45)
    assert observations[-1].ego.speed < 0.5


def test_stops_at_a_red_light(junction_net):
    """All links of light C red. The ego comes from the west at 8 m/s, 33 m before the stop line
    (x = -7.2, where west_in_1 ends): within 12 s it stops with its front behind the line (0.3 m of raster
    tolerance). With the light green the same scene drives through the junction."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")
    red = scenes.tls_lights(road_map, "C", "r")
    planner = planner_for(road_map, route)
    obs = scenes.observation(road_map, (-40.0, -1.6, 0.0, 8.0), route, lights=red)
    observations, _ = scenes.closed_loop(planner, obs, ticks=120)
    xs = np.array([o.ego.x for o in observations])
    assert np.all(xs + EGO_LENGTH / 2 < -7.2 + 0.3)
    assert observations[-1].ego.speed < 0.5
    assert ":C_10_0" in planner.last_world.blocked_lanes

    green = scenes.tls_lights(road_map, "C", "G")
    planner = planner_for(road_map, route)
    obs = scenes.observation(road_map, (-40.0, -1.6, 0.0, 8.0), route, lights=green)
    observations, _ = scenes.closed_loop(planner, obs, ticks=60)
    assert observations[-1].ego.x > 0.0
    assert planner.last_world.blocked_lanes == ()


def test_follows_the_curve_without_leaving_the_road(curve_net):
    """The left bend of the curve fixture (approach -> arc -> exit, one 3.2 m lane). The ego enters
    at 6 m/s from x=-20 and drives 20 s: every corner of every executed pose stays drivable, it
    has turned by more than 45 deg, and its centre ends within 1 m of the lane centre."""
    road_map = RoadMap.load(curve_net)
    route = ("approach", "arc", "exit")
    planner = planner_for(road_map, route)
    obs = scenes.observation(road_map, (-20.0, -1.6, 0.0, 6.0), route)
    observations, _ = scenes.closed_loop(planner, obs, ticks=200)
    xs = np.array([o.ego.x for o in observations])
    ys = np.array([o.ego.y for o in observations])
    heads = np.array([o.ego.heading for o in observations])
    assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))
    assert heads[-1] > np.radians(45)
    last = observations[-1].ego
    assert road_map.project(np.array([[last.x, last.y]])).distance[0] < 1.0


def test_tree_constraint_bounds_the_executed_action_between_ticks(straight_net):
    """With constraints=tree every root child lies within +-3 accel bins (1.5 m/s^2) and +-1 steer
    bin (pi/24) of the action executed at the previous tick, so the executed actions change by at
    most that much from tick to tick. The scene (a stopped car 35 m ahead at 12 m/s) needs hard
    braking, which the unconstrained tree reaches in one jump."""
    road_map = RoadMap.load(straight_net)

    def run(constraints):
        planner = planner_for(road_map, ("E0",), constraints=constraints, preset="paper")
        obs = scenes.observation(
            road_map, (20.0, -1.6, 0.0, 12.0), ("E0",), [AgentSpec("car", 55.0, -1.6, 0.0, 0.0)]
        )
        executed = []
        for _ in range(25):
            previous = planner.previous_action
            _, plans = scenes.closed_loop(planner, obs, ticks=1)
            tree = planner.last_tree
            if previous is not None and constraints == "tree":
                kids = tree.children(0)
                assert np.all(np.abs(tree.action[kids] // 13 - previous[0]) <= 3)
                assert np.all(np.abs(tree.action[kids] % 13 - previous[1]) <= 1)
            executed.append(planner.previous_action)
            plan = plans[0]
            obs = scenes.observation(
                road_map,
                (float(plan.x[1]), float(plan.y[1]), float(plan.heading[1]), float(plan.speed[1])),
                ("E0",),
                scenes.step_agents(obs.agents),
                tick=obs.tick + 1,
            )
        return np.array(executed)

    constrained = np.abs(np.diff(run("tree"), axis=0))
    assert constrained[:, 0].max() <= 3 and constrained[:, 1].max() <= 1
    free = np.abs(np.diff(np.vstack([[6, 6], run("none")]), axis=0))
    assert free[:, 0].max() > 3  # from coasting (bin 6) to hard braking at once


def test_terminal_causes_are_named():
    assert CAUSE_NAMES[1] == "collision" and CAUSE_NAMES[3] == "offroad" and CAUSE_NAMES[4] == "offroute"


@pytest.mark.parametrize("constraints", ["none", "node"])
def test_other_constraint_settings_plan_valid_trajectories(straight_net, constraints):
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",), constraints=constraints, simulations=64)
    trajectory = planner.plan(scenes.observation(road_map, (20.0, -1.6, 0.0, 10.0), ("E0",)))
    trajectory.validate()
    assert len(trajectory) == 81 and trajectory.time[-1] == pytest.approx(8.0)


def _curve_loop(road_map, route, start, ticks, **options):
    """Perfect-tracking closed loop that also records the executed steering angle of each tick."""
    planner = planner_for(road_map, route, **options)
    observations = [scenes.observation(road_map, start, route)]
    steering = []
    for _ in range(ticks):
        _, plans = scenes.closed_loop(planner, observations[-1], ticks=1)
        steering.append(executed_action(planner)[1])
        plan = plans[0]
        pose = (float(plan.x[1]), float(plan.y[1]), float(plan.heading[1]), float(plan.speed[1]))
        observations.append(scenes.observation(road_map, pose, route, tick=observations[-1].tick + 1))
    return planner, observations, np.array(steering)


def test_curvature_steering_grid_follows_the_curve_at_speed(curve_net):
    """steering_grid=curvature on the curve fixture (lane centre radius 51.6 m): the ego starts
    10 deg into the arc, tangent to the lane, at 14 m/s and drives 3 s. The tick's grid
    (kappa_max = 4 / 14^2, outer bins 3.5 deg with the scenes' L = 3 m) holds the curve with
    small steering angles: every corner stays drivable, it keeps its speed (> 13.5 m/s), and
    every executed angle is non-zero and finer than the uniform grid's first bin (7.5 deg).
    For the record, uniform on the same scene also stays on the road here (at 14 m/s 7.5 deg is
    just under the 10 m/s^2 mask) but only by alternating 0 and 7.5 deg (bang-bang), and from
    15 m/s it must first brake below ~14.4 m/s before any steering bin is unmasked."""
    road_map = RoadMap.load(curve_net)
    route = ("approach", "arc", "exit")
    angle, radius = np.radians(-80.0), 51.6
    start = (radius * np.cos(angle), 50.0 + radius * np.sin(angle), angle + np.pi / 2, 14.0)
    planner, observations, steering = _curve_loop(road_map, route, start, 30, steering_grid="curvature",
                                                  preset="paper")
    grid = planner.last_tree.steerings
    assert grid[6] == 0.0 and np.all(np.diff(grid) > 0)
    last = observations[-2]  # the observation the last tree was planned from
    kappa_max = 4.0 / last.ego.speed**2
    assert grid[-1] == pytest.approx(np.arctan(last.vehicle.wheelbase * kappa_max), rel=1e-9)
    xs = np.array([o.ego.x for o in observations])
    ys = np.array([o.ego.y for o in observations])
    heads = np.array([o.ego.heading for o in observations])
    assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))
    assert min(o.ego.speed for o in observations) > 13.5
    assert np.all(steering > 0) and np.all(steering < np.radians(7.5) - 1e-9)
    assert heads[-1] - heads[0] > np.radians(35)

    _, _, uniform = _curve_loop(road_map, route, start, 30, preset="paper")
    assert set(np.round(np.degrees(uniform), 6)) <= {0.0, 7.5}  # the paper's grid: bang-bang


def test_steering_angles_grids():
    from mbappe.mcts.actions import STEERINGS, steering_angles

    assert steering_angles("uniform", 15.0, 2.76) is STEERINGS
    slow = steering_angles("curvature", 0.5, 2.76, 2.0, 3.0)  # below the floor: v = 3 m/s
    assert slow[-1] == pytest.approx(np.arctan(2.76 * 2.0 / 9.0))
    crawl = steering_angles("curvature", 0.0, 2.76, 100.0, 0.1)  # capped at tan(pi/4) / L
    assert crawl[-1] == pytest.approx(np.pi / 4) and crawl[0] == pytest.approx(-np.pi / 4)
    fast = steering_angles("curvature", 15.0, 2.76)
    assert 15.0**2 * np.tan(fast[-1]) / 2.76 == pytest.approx(4.0)
    assert np.allclose(fast, -fast[::-1]) and fast[6] == 0.0


# --- the default configuration (lane-relative steering, ramps, best-value backup) -------------


def test_takes_a_tight_right_turn_without_leaving_the_road(junction_net):
    """Route west_in -> south_out: the right-turn connector of the fixture's junction has a
    radius of about 5 m (netconvert's corner). The ego comes at 8 m/s from 30 m before the stop
    line, the light green: it slows for the corner and takes it with every corner of its box on
    the drivable area, ending on south_out heading south, near the lane centre."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "south_out")
    planner = planner_for(road_map, route)
    green = scenes.tls_lights(road_map, "C", "G")
    obs = scenes.observation(road_map, (-37.0, -1.6, 0.0, 8.0), route, lights=green)
    observations, _ = scenes.closed_loop(planner, obs, ticks=110)
    xs, ys, heads = (np.array([getattr(o.ego, k) for o in observations]) for k in ("x", "y", "heading"))
    assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))
    last = observations[-1].ego
    assert last.y < -15.0 and abs(np.angle(np.exp(1j * (last.heading + np.pi / 2)))) < 0.15
    assert road_map.project(np.array([[last.x, last.y]])).distance[0] < 0.5
    speeds = np.array([o.ego.speed for o in observations])
    lateral = speeds[1:] * np.abs(np.diff(np.unwrap(heads))) / 0.1  # v x yaw rate
    assert lateral.max() < 4.89  # nuPlan's comfort bound on lateral acceleration


def test_under_the_lqr_tracker_the_compensated_plan_keeps_the_tight_right_turn_on_the_road(junction_net):
    """The same 5 m right turn, driven by nuPlan's LQR tracker instead of perfect tracking. Handed
    the tree's plan as drawn, the devkit's LQR (its lateral loop weighs only the error 1 s ahead)
    cuts the corner and leaves the turn 1.4 m over the kerb; with tracked_output=compensated the
    poses it is handed are moved so that it drives the plan, and every corner of the box stays on
    the drivable area, the ego ending on south_out near the lane centre."""
    from mbappe.control import LQRController

    road_map = RoadMap.load(junction_net)
    route = ("west_in", "south_out")
    green = scenes.tls_lights(road_map, "C", "G")
    outside, ends = {}, {}
    for mode in ("off", "compensated"):
        planner = planner_for(road_map, route, controller="lqr", tracked_output=mode)
        obs = scenes.observation(road_map, (-37.0, -1.6, 0.0, 8.0), route, lights=green)
        observations, _ = scenes.closed_loop(planner, obs, ticks=110, controller=LQRController(obs.vehicle))
        xs, ys, heads = (np.array([getattr(o.ego, k) for o in observations]) for k in ("x", "y", "heading"))
        outside[mode] = float(road_map.distance_outside(box_corners(xs, ys, heads)).max())
        ends[mode] = observations[-1].ego
    assert outside["off"] > 0.3  # nuPlan's tolerance: a drivable-area failure
    assert outside["compensated"] < 0.05
    last = ends["compensated"]
    assert last.y < -15.0 and abs(np.angle(np.exp(1j * (last.heading + np.pi / 2)))) < 0.15
    assert road_map.project(np.array([[last.x, last.y]])).distance[0] < 0.7


def test_follows_a_gentle_highway_curve_at_25_m_s(tmp_path):
    """A 400 m radius left curve on a 100 km/h road. From 25 m/s on the approach the ego keeps
    its speed through the curve (paper grid: every 7.5 deg bin is masked above 14.4 m/s, so it
    drives straight off) and stays on the lane: every corner drivable, within 0.5 m of the lane
    centre at the end, heading turned with the road."""
    from sumo_scenarios.testnets import curve

    net = curve(tmp_path, radius=400.0, lead_length=100.0, speed=27.78, name="highway_curve")
    road_map = RoadMap.load(net)
    route = ("approach", "arc", "exit")
    planner = planner_for(road_map, route)
    obs = scenes.observation(road_map, (-60.0, -1.6, 0.0, 25.0), route)
    observations, _ = scenes.closed_loop(planner, obs, ticks=150)
    xs, ys, heads = (np.array([getattr(o.ego, k) for o in observations]) for k in ("x", "y", "heading"))
    assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))
    assert min(o.ego.speed for o in observations) > 23.0
    assert heads[-1] > np.radians(10)
    last = observations[-1].ego
    assert road_map.project(np.array([[last.x, last.y]])).distance[0] < 0.5


def test_keeps_to_the_limit_without_the_top_accelerations(straight_net):
    """A free straight road limited to 13.89 m/s, the ego starting at 4 m/s: it speeds up with at
    most 2 m/s^2 (the comfort bound is 2.4; the grid's +2.5 and +3 are masked) and never goes
    over the limit."""
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 4.0), ("E0",))
    observations, plans = scenes.closed_loop(planner, obs, ticks=120)
    speeds = np.array([o.ego.speed for o in observations])
    assert speeds.max() <= 13.89 + 0.05
    assert speeds[-1] > 12.5
    executed = np.array([p.acceleration[1] for p in plans])
    assert executed.max() <= 2.0 + 1e-9


def test_off_the_route_the_plan_returns_to_it(junction_net):
    """The ego starts 2.6 m left of its lane, in the oncoming lane of west_in (off the route),
    heading east at 6 m/s: the first plan already ends back on the route's lane, and in closed
    loop the ego is back within 0.5 m of the lane centre within 6 s, without leaving the road."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")
    planner = planner_for(road_map, route)
    obs = scenes.observation(road_map, (-60.0, 1.0, 0.0, 6.0), route)
    first = planner.plan(obs)
    assert abs(first.y[-1] + 1.6) < 0.5
    planner = planner_for(road_map, route)
    observations, _ = scenes.closed_loop(planner, obs, ticks=60)
    ys = np.array([o.ego.y for o in observations])
    assert abs(ys[-1] + 1.6) < 0.5
    xs = np.array([o.ego.x for o in observations])
    assert np.all(road_map.is_drivable(np.stack([xs, ys], axis=1)))


def test_a_time_budget_stops_the_search_early(straight_net):
    """time_budget_ms: the search stops between chunks of simulations once the budget is spent,
    and the plan is still a valid 8 s trajectory."""
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",), simulations=200_000, time_budget_ms=5.0)
    trajectory = planner.plan(scenes.observation(road_map, (20.0, -1.6, 0.0, 10.0), ("E0",)))
    trajectory.validate()
    assert 0 < planner.last_tree.simulations < 200_000


def test_waits_in_a_queue_when_the_lead_seems_to_roll_back(junction_net):
    """The ego stands 1.5 m behind a stopped car on west_in (one lane east, y=-1.6; the oncoming
    lane west_out is free). The car creeps back at 0.4 m/s, as a learned forecast of a stopped car
    often has it. A stopped ego is not at fault (as in nuPlan), so waiting costs nothing; it must
    stay still and in its lane for 3 s. (Before that rule every branch was penalised, waiting as
    much as moving, and the ego drove into the car or out of its lane to escape the queue.)"""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")
    planner = planner_for(road_map, route)
    lead_rear = -38.0 + EGO_LENGTH / 2 + 1.5
    obs = scenes.observation(road_map, (-38.0, -1.6, 0.0, 0.0), route,
                             [AgentSpec("lead", lead_rear + 2.25, -1.6, 0.0, -0.4, length=4.5)])
    observations, _ = scenes.closed_loop(planner, obs, ticks=30)
    xs = np.array([o.ego.x for o in observations])
    ys = np.array([o.ego.y for o in observations])
    assert np.all(np.abs(ys + 1.6) < 0.1)
    assert np.all(xs < -38.0 + 0.3)


def test_drives_off_when_an_agent_runs_into_it_from_behind(straight_net):
    """Non-reactive replay: a cyclist that followed the expert rides inside the ego's rear half
    (in line, 0.5 m/s). The road ahead is free. The cyclist hitting the ego from behind is not the
    ego's fault (nuPlan's active-rear class), so the ego must still drive off, not freeze."""
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 0.0), ("E0",),
                             [AgentSpec("bike", 18.0, -1.6, 0.0, 0.5, kind=AgentKind.BICYCLE, length=1.8,
                                        width=0.6)])
    observations, _ = scenes.closed_loop(planner, obs, ticks=30)
    assert observations[-1].ego.speed > 1.5
    assert observations[-1].ego.x > 22.0


def test_brakes_hard_when_the_tree_window_allows_only_collisions(straight_net):
    """The tree constraint centres the root on last tick's action (+2 m/s^2 here), so the root
    sees only 0.5..2 m/s^2 while a stopped car is 26 m ahead at 15 m/s: every branch collides.
    The planner then searches again with the whole grid and brakes at once."""
    from mbappe.mcts.actions import accel_index

    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 15.0), ("E0",),
                             [AgentSpec("car", 20.0 + 2.5 + 26.0 + 2.25, -1.6, 0.0, 0.0, length=4.5)],
                             acceleration=2.0)
    planner.previous_action = (accel_index(2.0), 6)
    planner.plan(obs)
    assert planner.last_timing["widened"]
    first = int(planner.last_tree.chosen[0])
    assert planner.last_tree.action[first] // 13 < accel_index(-2.0) + 1  # brakes at -2 m/s^2 or harder

    stuck = planner_for(road_map, ("E0",), widen_when_doomed=False)
    stuck.previous_action = (accel_index(2.0), 6)
    stuck.plan(obs)
    assert stuck.last_tree.action[int(stuck.last_tree.chosen[0])] // 13 >= accel_index(0.5)


def test_a_pedestrian_walking_beside_on_the_sidewalk_does_not_stop_the_ego(junction_net, monkeypatch):
    """A pedestrian walks east on the sidewalk (y=-3.9, off the road) level with the ego (lane
    y=-1.6, 5 m/s). Its 2 m safety margin already reaches the ego's box: a margin that touches the
    ego now is dropped (the true box is 1.4 m away), so the ego drives on. Without that rule every
    branch collides at once and the planner brakes to a stop."""
    import mbappe.mcts.world as world

    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")

    def run(**options):
        planner = planner_for(road_map, route, **options)
        obs = scenes.observation(road_map, (-38.0, -1.6, 0.0, 5.0), route,
                                 [AgentSpec("ped", -37.0, -3.9, 0.0, 1.4, kind=AgentKind.PEDESTRIAN)])
        observations, _ = scenes.closed_loop(planner, obs, ticks=20)
        return observations[-1].ego.speed, planner.last_timing["emergency_brake"]

    speed, braking = run()
    assert speed > 5.0 and not braking
    monkeypatch.setattr(world, "boxes_overlap", lambda ego, agents: np.zeros(len(agents), dtype=bool))
    speed, _ = run()
    assert speed == 0.0  # the doomed tree stops (the default's emergency stop, 6 m/s^2)
    speed, braking = run(emergency_decel=0.0)
    assert 0.0 < speed < 3.0 and braking  # without it, the grid's hardest brake, still braking


def test_emergency_stop_brakes_harder_than_the_grid_when_every_branch_collides(straight_net):
    """A stopped car 12 m ahead of an ego at 15 m/s: no branch of the grid (at most -3 m/s^2)
    stops in time, even with the whole grid at the root. With emergency_decel=6 the plan is a
    stop at 6 m/s^2 (the default), reached within 0.5 s; with 0, the hardest bin of the grid."""
    road_map = RoadMap.load(straight_net)
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 15.0), ("E0",),
                             [AgentSpec("car", 20.0 + 2.5 + 12.0 + 2.25, -1.6, 0.0, 0.0, length=4.5)])
    hard = planner_for(road_map, ("E0",), emergency_decel=6.0)
    plan = hard.plan(obs)
    assert hard.last_timing["emergency_brake"]
    assert plan.acceleration[5] == pytest.approx(-6.0) and plan.acceleration.min() >= -6.0 - 1e-9
    assert np.all(np.diff(plan.speed) <= 1e-9) and plan.speed[-1] == 0.0
    grid = planner_for(road_map, ("E0",), emergency_decel=0.0)
    plan = grid.plan(obs)
    assert grid.last_timing["emergency_brake"] and plan.acceleration.min() >= -3.0 - 1e-9


def test_tracked_check_takes_another_root_choice_when_the_tracked_plan_hits_something(straight_net):
    """tracked_check: the plans of the best root choices are driven through nuPlan's LQR tracker
    (from the measured state, 3 s) and checked against the road and the world's agents. On an
    empty straight road the chosen plan passes and is kept (None). A small static box put where
    just into the chosen plan's tracked front bumper at 2 s (and nowhere in the tree's own search)
    makes the check take another root choice: a slower one, whose tracked rollout is behind it."""
    from dataclasses import replace as replace_fields

    from mbappe.control import centre_poses_to_rear_axle, ego_to_rear_axle_state
    from mbappe.planners.pdm.simulator import simulate

    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",), tracked_check=6)
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 10.0), ("E0",))
    planner.plan(obs)
    tree, world = planner.last_tree, planner.last_world
    kept, plan = planner.tracked_choice(tree, obs, world)
    assert kept is None and plan is not None

    def tracked(path):
        plan = planner.trajectory(tree, obs, path)
        poses = np.stack([plan.x, plan.y, plan.heading], axis=-1)[None, :41]
        vehicle = obs.vehicle
        states = simulate(ego_to_rear_axle_state(obs.ego, vehicle), centre_poses_to_rear_axle(poses, vehicle),
                          vehicle.wheelbase)[0]
        heading = states[:, 2]
        return states[:, 0] + vehicle.rear_axle_to_center * np.cos(heading), states[:, 1], heading

    x, y, _ = tracked(tree.chosen)
    steps = world.agent_x.shape[1]
    box = dict(agent_ids=np.array(["cone"]), agent_kind=np.array([int(AgentKind.STATIC)], dtype=np.int8),
               agent_x=np.full((1, steps), 1e4), agent_y=np.full((1, steps), 1e4),
               agent_cos=np.ones((1, steps)), agent_sin=np.zeros((1, steps)),
               agent_half_length=np.array([0.25]), agent_half_length_t=np.full((1, steps), 0.25),
               agent_half_width=np.array([0.25]), agent_radius=np.full((1, steps), 0.36),
               agent_static=np.ones(1, dtype=np.int8))
    cone = x[20] + 0.5 * EGO_LENGTH + 0.2  # 0.05 m into the tracked front bumper at 2 s
    box["agent_x"][0, 20], box["agent_y"][0, 20] = cone, y[20]
    blocked = replace_fields(world, **box)
    other, _ = planner.tracked_choice(tree, obs, blocked)
    assert other is not None and int(other[0]) != int(tree.chosen[0])
    ox, _, _ = tracked(other)
    assert ox[20] + 0.5 * EGO_LENGTH < cone - 0.25  # slower: its tracked front is behind the cone


def test_road_lat_accel_holds_a_tight_open_road_curve_at_speed_and_junction_rows_keep_the_low_cap(tmp_path):
    """A 25 m radius left curve between junctions (lane centre 26.6 m, 50 km/h road), entered at
    10 m/s. With road_lat_accel=4 the tracking law may use 4 m/s^2 on the road's own lanes: the ego
    takes the curve at over 9 m/s (3.0-3.8 m/s^2, as SUMO's drivers do) with every corner on the
    road. With the speed-scheduled cap alone (about 1.7 m/s^2 at 9 m/s, meant for junction turns)
    it must first slow to about 7 m/s, which under nuPlan's LQR lag is where the curvy maps'
    egos went wide. The reference path marks junction rows so the low cap stays there."""
    from mbappe.mcts.reference import ReferencePath
    from sumo_scenarios.testnets import curve

    net = curve(tmp_path, radius=25.0, lead_length=60.0, speed=13.89, name="tight_curve")
    road_map = RoadMap.load(net)
    route = ("approach", "arc", "exit")
    speeds = {}
    for road in (4.0, 0.0):
        planner = planner_for(road_map, route, road_lat_accel=road)
        obs = scenes.observation(road_map, (-30.0, -1.6, 0.0, 10.0), route)
        observations, _ = scenes.closed_loop(planner, obs, ticks=80)
        xs, ys, heads = (np.array([getattr(o.ego, k) for o in observations]) for k in ("x", "y", "heading"))
        assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))
        on_arc = (heads > np.radians(15)) & (heads < np.radians(75))
        assert on_arc.any()
        speeds[road] = min(o.ego.speed for o, arc in zip(observations, on_arc, strict=True) if arc)
    assert speeds[4.0] > 9.0
    assert speeds[0.0] < 8.0
    reference = ReferencePath(road_map, route)
    table = reference.window(-30.0, -1.6, 0.0, ahead=200.0)
    lanes = road_map.lanes_at(table[:, :2])
    internal = np.array([any(lane.startswith(":") for lane in found) for found in lanes])
    assert internal.any() and (~internal).any()
    assert np.array_equal(table[:, 4] > 0.5, internal)


def _close_paid_twice(tree) -> int:
    """Nodes that pay the headway / TTC penalty (a non-terminal negative collision term) below an
    ancestor that already paid it."""
    count = 0
    for node in range(1, len(tree.parent)):
        if tree.cause[node] != 0 or tree.terms[node, 1] >= 0.0:
            continue
        ancestor = int(tree.parent[node])
        while ancestor > 0:
            if tree.cause[ancestor] == 0 and tree.terms[ancestor, 1] < 0.0:
                count += 1
                break
            ancestor = int(tree.parent[ancestor])
    return count


def test_a_branch_pays_for_being_close_once(straight_net):
    """nuPlan scores time-to-collision once per scenario. Summed over a branch's segments, the
    tree's headway / TTC penalty made a hard stop behind a braking lead (close for three
    segments) worth less than leaving the road (a single failure): on Wildau the ego drove onto
    the verge and into the lead. With ``close_once`` a branch pays it on its first
    close segment only; without it (the default: on the real split it lost 2 points, see
    docs/mbappe.md), the branches of the same tree pay it again and again."""
    road_map = RoadMap.load(straight_net)
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 7.0), ("E0",),
                             [AgentSpec("car", 20.0 + 2.25 + 8.0 + 2.25, -1.6, 0.0, 4.0, length=4.5)])
    once = planner_for(road_map, ("E0",), close_once=True)
    once.plan(obs)
    assert (once.last_tree.terms[1:, 1] < 0).any()  # the tree does see the lead as close
    assert _close_paid_twice(once.last_tree) == 0
    summed = planner_for(road_map, ("E0",), close_once=False)
    summed.plan(obs)
    assert _close_paid_twice(summed.last_tree) > 0


def _boxes_meet(observations, agent_row: int, length: float = 4.5, width: float = 1.8) -> bool:
    """Whether the ego's box ever overlaps the box of agent ``agent_row`` along the drive."""
    from mbappe.geometry import boxes_overlap

    ego = np.array([[o.ego.x, o.ego.y, o.ego.heading] for o in observations])
    agent = np.array([[o.agents.x[agent_row, -1], o.agents.y[agent_row, -1], o.agents.heading[agent_row, -1]]
                      for o in observations])
    ego_boxes = box_corners(ego[:, 0], ego[:, 1], ego[:, 2])
    agent_boxes = box_corners(agent[:, 0], agent[:, 1], agent[:, 2], length, width)
    return bool(np.any(boxes_overlap(ego_boxes, agent_boxes)))


def test_passes_a_stalled_car_by_the_free_lane_and_waits_behind_it_when_that_lane_is_full(two_lane_net):
    """The perturbed split's `stalled` scene on the two-lane road (E0_0 at y=-4.8, E0_1 at y=-1.6,
    both the route's): the ego at 8 m/s in the right lane, a car stopped in that lane 50 m ahead.
    Left lane clear: the default planner changes lane and drives wholly past it, never touching
    it, every corner on the road. Left lane full (a queue of cars
    at 8 m/s, 4 m apart, from 100 m behind the ego to 85 m ahead): no gap to take, so it stops behind
    the stalled car and touches nothing (before 11 s)."""
    road_map = RoadMap.load(two_lane_net)
    stalled = AgentSpec("stalled", 70.0, -4.8, 0.0, 0.0, length=4.5)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -4.8, 0.0, 8.0), ("E0",), [stalled])
    observations, _ = scenes.closed_loop(planner, obs, ticks=110)
    xs = np.array([o.ego.x for o in observations])
    ys = np.array([o.ego.y for o in observations])
    heads = np.array([o.ego.heading for o in observations])
    assert xs[-1] - EGO_LENGTH / 2 > 70.0 + 2.25  # wholly past the stalled car
    assert np.min(ys[np.abs(xs - 70.0) < 5.0]) > -4.8 + 1.8  # beside it in the other lane
    assert not _boxes_meet(observations, 0)
    assert np.all(road_map.is_drivable(box_corners(xs, ys, heads).reshape(-1, 2)))

    # the queue spans x = -80..105 at the start and covers the stalled car's side for 17 s
    queue = [AgentSpec(f"q{k}", -80.0 + 8.5 * k, -1.6, 0.0, 8.0, length=4.5) for k in range(22)]
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -4.8, 0.0, 8.0), ("E0",), [stalled, *queue])
    observations, _ = scenes.closed_loop(planner, obs, ticks=110)
    xs = np.array([o.ego.x for o in observations])
    ys = np.array([o.ego.y for o in observations])
    assert np.all(xs + EGO_LENGTH / 2 < 70.0 - 2.25)  # behind the stalled car throughout
    assert observations[-1].ego.speed < 0.5
    assert np.all(ys < -4.8 + 1.0)  # kept to its lane
    assert not any(_boxes_meet(observations, row) for row in range(1 + len(queue)))


def test_yields_to_a_jaywalker_that_steps_out_unforecast(straight_net):
    """A pedestrian no forecast had (it is in no observation until it steps out) appears on the
    left kerb (lane E0_0 spans y -3.2..0) 22 m ahead of the ego's front, which drives at 11 m/s
    with +1.5 m/s^2, and walks across at 1.4 m/s. The same planner object runs on (its last action
    centres the tree's window, as in a run). Under the comfort ramp (jerk 3 m/s^3) no brake in the
    grid stops in time, and the widened tree's best branch swerves off the road to the right, where
    the pedestrian is walking (it met it there 4 s later). With ``stop_over_failure`` the planner
    checks the emergency stop (6 m/s^2) against the world model, finds it clean and brakes at once;
    from there the tree lets the pedestrian cross and passes behind it: the boxes never meet, every
    corner stays within nuPlan's 0.3 m of the road, and the ego is below 7 m/s when its front
    reaches the pedestrian's line."""
    from mbappe.geometry import boxes_overlap

    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",), stop_over_failure=True)
    before, _ = scenes.closed_loop(planner, scenes.observation(road_map, (20.0, -1.6, 0.0, 10.0), ("E0",)),
                                   ticks=10)
    last = before[-1]
    # the tick after the last one driven: the ego where that plan put it, the pedestrian stepping out
    plan = planner.plan(last)
    ego = (float(plan.x[1]), float(plan.y[1]), float(plan.heading[1]), float(plan.speed[1]))
    ped_x = ego[0] + EGO_LENGTH / 2 + 22.0
    walker = AgentSpec("jaywalker", ped_x, 0.3, -np.pi / 2, 1.4, kind=AgentKind.PEDESTRIAN,
                       length=0.5, width=0.5)
    seen = scenes.observation(road_map, ego, ("E0",), [walker], tick=last.tick + 1,
                              acceleration=float(plan.acceleration[1]), steering=float(plan.steering[1]))
    after, _ = scenes.closed_loop(planner, seen, ticks=50)
    xs, ys, heads, speeds = (np.array([getattr(o.ego, k) for o in after])
                             for k in ("x", "y", "heading", "speed"))
    ego_boxes = box_corners(xs, ys, heads)
    ped = np.array([[o.agents.x[0, -1], o.agents.y[0, -1], o.agents.heading[0, -1]] for o in after])
    ped_boxes = box_corners(ped[:, 0], ped[:, 1], ped[:, 2], 0.5, 0.5)
    assert not np.any(boxes_overlap(ego_boxes, ped_boxes))
    assert np.all(road_map.distance_outside(ego_boxes) <= 0.3)
    reached = np.flatnonzero(xs + EGO_LENGTH / 2 >= ped_x - 0.25)
    assert reached.size and speeds[reached[0]] < 7.0


def _close_nodes(tree) -> int:
    """Nodes paying the headway / TTC penalty (a non-terminal negative collision term)."""
    return int(np.sum((tree.cause[1:] == 0) & (tree.terms[1:, 1] < 0.0)))


def test_the_headway_gap_is_kept_to_cars_going_the_egos_way_only(junction_net, straight_net):
    """A right turn (west_in -> south_out) past a car waiting at the south arm's stop line, in the
    lane beside south_out, facing the other way. The headway box, stretched along the ego's
    heading, sweeps over that car in the turn: without ``headway_same_way`` branches pay the
    close penalty for it; with it none do, and the ego turns. A lead going the ego's way is still
    kept at a distance."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "south_out")
    waiting = AgentSpec("waiting", 1.6, -7.2 - 3.5, np.pi / 2, 0.0, length=4.5)
    obs = scenes.observation(road_map, (-20.0, -1.6, 0.0, 5.0), route, [waiting])
    swept = planner_for(road_map, route, headway_same_way=False, ttc_penalty=0.0)
    swept.plan(obs)
    assert _close_nodes(swept.last_tree) > 0
    same_way = planner_for(road_map, route, headway_same_way=True, ttc_penalty=0.0)
    same_way.plan(obs)
    assert _close_nodes(same_way.last_tree) == 0
    straight = RoadMap.load(straight_net)
    lead = scenes.observation(straight, (20.0, -1.6, 0.0, 7.0), ("E0",),
                              [AgentSpec("car", 20.0 + 2.25 + 8.0 + 2.25, -1.6, 0.0, 4.0, length=4.5)])
    follower = planner_for(straight, ("E0",), headway_same_way=True)
    follower.plan(lead)
    assert _close_nodes(follower.last_tree) > 0


def test_the_tail_lets_a_crossing_car_pass_instead_of_calling_the_branch_doomed(junction_net):
    """The ego drives east at 6 m/s towards junction C (26 m away); a car crosses it northwards
    at 8 m/s, there when the ego would be at its speed. The tail's constant-speed look-ahead meets
    the car: as a wall it dooms every unexpanded child that cannot stop 2 m short of the meeting
    point; with ``tail_crossing`` the car is waited for (it drives out of the path) and none is
    doomed by it. The closed loop with it still never touches the car."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")
    crossing = AgentSpec("crossing", 1.6, -33.0, np.pi / 2, 8.0, length=4.5)
    obs = scenes.observation(road_map, (-26.0, -1.6, 0.0, 6.0), route, [crossing])

    def doomed(tree):  # unexpanded children valued at a collision by the tail alone
        return int(np.sum((tree.visits[1:] == 0) & (tree.cause[1:] == 0) & (tree.q[1:] < -3.0)))

    wall = planner_for(road_map, route, tail_crossing=False)
    wall.plan(obs)
    waits = planner_for(road_map, route, tail_crossing=True)
    waits.plan(obs)
    assert doomed(wall.last_tree) > 0 and doomed(waits.last_tree) < doomed(wall.last_tree)
    planner = planner_for(road_map, route, tail_crossing=True)
    observations, _ = scenes.closed_loop(planner, obs, ticks=80)
    assert not _boxes_meet(observations, 0)
    assert observations[-1].ego.x > 5.0  # through the junction once the car has passed


def test_a_failed_branch_forfeits_the_rest_of_its_horizon(straight_net):
    """A lead at 2 m/s 5 m ahead of an ego at 5.4 m/s on a one-lane road (the Wildau starts that
    ended in the lead under LQR). Every on-road branch is close to the lead in several segments
    and pays the close penalty each time (-2.5), while leaving the road is one failure (-1.75):
    the default's plan drives off the road past the lead. With ``terminal_forfeit`` a failed child
    also loses its remaining decisions at the close penalty's rate, and the plan brakes behind the
    lead in its lane."""
    road_map = RoadMap.load(straight_net)
    lead_x = 20.0 + 2.5 + 5.0 + 2.25
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 5.4), ("E0",),
                             [AgentSpec("lead", lead_x, -1.6, 0.0, 2.0, length=4.5)])
    default = planner_for(road_map, ("E0",))
    default.plan(obs)
    assert CAUSE_NAMES[default.last_tree.cause[default.last_tree.chosen[0]]] == "offroad"
    # the whole horizon forfeited, or (forfeit_decisions=1) one decision's worth: either way the
    # failure is worth less than braking behind the lead, in the lane (the box inside the 3.2 m
    # lane; the bounded forfeit's plan drifts up to 0.45 m within it)
    # (the headway gap as it was when the scene was measured: with a 1 m gap the close penalties
    # it sums are fewer and the full forfeit's plan leans 0.9 m towards the road's edge)
    for options, drift in (({"terminal_forfeit": True}, 0.3),
                           ({"terminal_forfeit": True, "forfeit_decisions": 1}, 0.6)):
        forfeit = planner_for(road_map, ("E0",), headway_min_gap=2.0, **options)
        plan = forfeit.plan(obs)
        assert forfeit.last_tree.cause[forfeit.last_tree.chosen[0]] == 0, options
        assert np.abs(plan.y + 1.6).max() < drift
        lead_rear = lead_x - 2.25 + 2.0 * plan.time  # the lead's rear at constant speed
        assert np.all(plan.x + EGO_LENGTH / 2 < lead_rear)


def test_wrong_way_m_keeps_the_ego_out_of_the_oncoming_lane_at_speed(two_way_net):
    """A car stalled in the ego's lane (E0_0, y=-1.6) of a road with one lane each way. With
    leaving the route not terminal, nothing but the lane's direction keeps the tree out of the
    oncoming lane: as before it overtakes there at 12-13 m/s with its centre 0.7 m over the line,
    which nuPlan's driving-direction compliance scores 0 (13 m of backward progress in 1 s). With
    wrong_way_m=2 (a segment of 1 s travelling more than 2 m against a road lane fails) it stops
    behind the car: compliant, and it touches nothing."""
    from reports.metrics import assign_lanes
    from reports.metrics.map_metrics import driving_direction_compliance
    from reports.metrics.tracks import EgoTrack

    road_map = RoadMap.load(two_way_net)
    stalled = AgentSpec("stalled", 70.0, -1.6, 0.0, 0.0, length=4.5)
    results = {}
    for wrong_way in (0.0, 2.0):
        planner = planner_for(road_map, ("E0",), wrong_way_m=wrong_way, terminal="collision,offroad")
        obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",), [stalled])
        observations, _ = scenes.closed_loop(planner, obs, ticks=120)
        xs, ys, heads, speeds = (np.array([getattr(o.ego, k) for o in observations])
                                 for k in ("x", "y", "heading", "speed"))
        n = len(xs)
        track = EgoTrack(np.arange(n), 0.1 * np.arange(n), xs, ys, heads, speeds, np.zeros(n), EGO_LENGTH,
                         EGO_WIDTH, 0.1)
        results[wrong_way] = (driving_direction_compliance(road_map, track, assign_lanes(road_map, track)),
                              xs, observations)
    before, _, _ = results[0.0]
    after, xs, observations = results[2.0]
    assert before.score == 0.0 and before.max_backward_m > 6.0
    assert after.score == 1.0
    assert np.all(xs + EGO_LENGTH / 2 < 70.0 - 2.25) and observations[-1].ego.speed < 0.5
    assert not _boxes_meet(observations, 0)


def test_tail_contact_does_not_doom_a_brake_that_ends_slow_behind_a_stopped_car(straight_net):
    """An ego at 4 m/s 7 m behind a stopped car on a one-lane road (test14's
    arterial_a.s4-veh169-4751 under LQR, a bus stopping ahead). The tail dooms every child that
    cannot stop 2 m short of where its 0.5 s look-ahead first meets the car, so the braking
    children that end at 1-2 m/s behind it are worth a collision and the default's choice leaves
    the road. With ``tail_contact`` the contact is found to 0.1 s and a child is doomed only if a
    3 m/s^2 stop, reached at the jerk limit, cannot end before it: the plan brakes in its lane and
    the closed loop stops short of the car."""
    road_map = RoadMap.load(straight_net)
    car_x = 20.0 + 2.25 + 7.0 + 2.25
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 4.0), ("E0",),
                             [AgentSpec("stopped", car_x, -1.6, 0.0, 0.0, length=4.5)])
    default = planner_for(road_map, ("E0",))
    default.plan(obs)
    assert CAUSE_NAMES[default.last_tree.cause[default.last_tree.chosen[0]]] == "offroad"
    contact = planner_for(road_map, ("E0",), tail_contact=True)
    plan = contact.plan(obs)
    assert contact.last_tree.cause[contact.last_tree.chosen[0]] == 0
    assert np.abs(plan.y + 1.6).max() < 0.3
    planner = planner_for(road_map, ("E0",), tail_contact=True)
    observations, _ = scenes.closed_loop(planner, obs, ticks=60)
    assert not _boxes_meet(observations, 0)
    assert observations[-1].ego.speed < 0.5 and abs(observations[-1].ego.y + 1.6) < 0.5


def test_stop_distance_reaches_the_brake_at_the_jerk_limit():
    """tail_contact's stop: 3 m/s^2 reached at the jerk limit from the applied acceleration,
    worked out by hand (v = 4 m/s, a = 0, 3 m/s^3: 1 s of ramp covers 4 - 0.5 = 3.5 m and leaves
    2.5 m/s, then 2.5^2 / 6)."""
    from mbappe.mcts.kernel.tail import _stop_distance

    assert _stop_distance(4.0, 0.0, 3.0) == pytest.approx(3.5 + 2.5 ** 2 / 6.0)
    assert _stop_distance(4.0, -3.0, 3.0) == pytest.approx(16.0 / 6.0)
    assert _stop_distance(4.0, 1.0, 0.0) == pytest.approx(16.0 / 6.0)  # no limit: at once
    # a slow ego stops during the ramp: v t - j t^3 / 6 with v = j t^2 / 2 (a = 0)
    t = np.sqrt(2.0 * 0.5 / 3.0)
    assert _stop_distance(0.5, 0.0, 3.0) == pytest.approx(0.5 * t - 3.0 * t ** 3 / 6.0, rel=1e-6)


def test_a_bounded_forfeit_does_not_make_a_road_exit_read_as_doomed():
    """The doomed test (widen, then brake hardest) reads a best root child worth no more than a
    static collision (-2) as doomed. A bounded terminal_forfeit adds up to one close penalty
    (-1) to a failed child: a road exit near a car is then worth about -2.7 and must not read as
    doomed (on val14 it stopped the ego on an open curve, curvy_b.s1-veh85-5352), while a
    continuation that collides (-5 and less) still does."""
    from mbappe.mcts.search import CAUSE_OFFROAD

    class FakeTree:
        chosen = np.array([1])
        cause = np.array([0, CAUSE_OFFROAD])
        q = np.array([0.0, -2.7])

    bounded = MbappePlanner(predictor="constant_velocity", terminal_forfeit=True, forfeit_decisions=1)
    assert bounded.forfeit_bound == pytest.approx(-1.0)
    assert MbappePlanner(predictor="constant_velocity").forfeit_bound == 0.0
    assert MbappePlanner._doomed(FakeTree(), 0.0)
    assert not MbappePlanner._doomed(FakeTree(), bounded.forfeit_bound)
    FakeTree.q = np.array([0.0, -5.6])
    assert MbappePlanner._doomed(FakeTree(), bounded.forfeit_bound)


def test_start_jerk_rise_eases_off_a_brake_slowly_at_the_start_only(straight_net):
    """An ego at 8 m/s braking at -2 m/s^2 on a free road (test14's starts: the logged ego brakes,
    the plan eases off at the 3 m/s^2/s jerk limit and nuPlan's comfort filter reads more). With
    ``start_jerk_rise`` 1.5 the chosen segment's acceleration rises at 1.5 m/s^3 over the first
    START_JERK_S seconds, and at the jerk limit again after them."""
    from mbappe.planners.mbappe_planner import START_JERK_S

    road_map = RoadMap.load(straight_net)

    def rise_per_step(tick, **options):
        obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",), [], acceleration=-2.0,
                                 tick=tick)
        planner = planner_for(road_map, ("E0",), **options)
        planner.plan(obs)
        tree = planner.last_tree
        return float(np.diff(tree.controls[int(tree.chosen[0]), :, 1]).max())

    assert rise_per_step(0) == pytest.approx(0.3, abs=1e-6)  # 3 m/s^3
    assert rise_per_step(0, start_jerk_rise=1.5) == pytest.approx(0.15, abs=1e-6)
    late = int(round(START_JERK_S / 0.1)) + 1
    assert rise_per_step(late, start_jerk_rise=1.5) == pytest.approx(0.3, abs=1e-6)


def test_tail_contact_does_not_doom_a_crawl_towards_a_road_end(straight_net):
    """An ego at 0.5 m/s 5.5 m before its road's end (E0 ends at x = 300). The default tail meets
    the end within its first 0.5 s step and asks for a stop 2 m short of it, which no speed above
    0 allows: most unexpanded children are worth a road exit. With ``tail_contact`` the end is
    found to 0.1 s and a child is doomed only if it cannot stop before it: a third as many, and
    the plan still stops on the road."""
    road_map = RoadMap.load(straight_net)
    obs = scenes.observation(road_map, (292.0, -1.6, 0.0, 0.5), ("E0",), [])

    def doomed(tree):  # unexpanded children valued at a road exit or worse by the tail alone
        return int(np.sum((tree.visits[1:] == 0) & (tree.cause[1:] == 0) & (tree.q[1:] < -0.9)))

    default = planner_for(road_map, ("E0",))
    default.plan(obs)
    contact = planner_for(road_map, ("E0",), tail_contact=True)
    plan = contact.plan(obs)
    assert doomed(contact.last_tree) * 2 < doomed(default.last_tree)
    assert plan.x.max() + EGO_LENGTH / 2 <= 300.3


def _follow_crawling_bus(road_map, planner):
    """The ego standing 2.5 m behind a 12 m bus crawling at 0.6 m/s, 5 s in closed loop with
    ``planner`` (initialised on route E0): how far the ego moved, and its closest gap to where the
    bus really is."""
    bus_length, gap = 12.0, 2.5
    bus_x = 20.0 + EGO_LENGTH / 2 + gap + bus_length / 2
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 0.0), ("E0",),
                             [AgentSpec("bus", bus_x, -1.6, 0.0, 0.6, length=bus_length, width=2.5)])
    observations, _ = scenes.closed_loop(planner, obs, ticks=50)
    xs = np.array([o.ego.x for o in observations])
    bus_rear = bus_x - bus_length / 2 + 0.6 * 0.1 * np.arange(len(xs))
    return xs[-1] - xs[0], float(np.min(bus_rear - (xs + EGO_LENGTH / 2)))


def _moving_off_planner(road_map, **options):
    """MBAPPE whose forecast pulls the bus away (``MovingOffPredictor``), on route E0."""
    options = {"predictor": "test_mbappe_behaviour:MovingOffPredictor", **options}
    return planner_for(road_map, ("E0",), **options)


def test_follows_a_crawling_bus_instead_of_waiting_for_it_to_leave(straight_net):
    """Design item 13. The ego stands 2.5 m behind a bus that crawls away at 0.6 m/s (a queue
    moving off, a bus entering a roundabout). The headway box is the ego stretched forward by
    ``headway_min_gap`` + v x 1 s: at the old 2 m its constant part alone already reached the bus
    at a crawl, so every moving branch paid the close penalty and waiting paid nothing. At the
    default 1 m the ego creeps after the bus (over 5 s, about two thirds of the bus's 3 m) and
    still never closes the gap."""
    road_map = RoadMap.load(straight_net)
    moved, closest = _follow_crawling_bus(road_map, planner_for(road_map, ("E0",)))
    assert moved > 1.8 and closest > 2.0
    old_moved, _ = _follow_crawling_bus(road_map, planner_for(road_map, ("E0",), headway_min_gap=2.0))
    assert old_moved < moved - 0.6


class DriftingPredictor:
    """Constant velocity, except that stopped vehicles drift to their left at 0.5 m/s: the learned
    forecasts of parked and queued cars drift 0.3-1.8 m in 2 s (MBAPPE's stopped-car collisions
    on val14, test14, the real cities and the hard splits)."""

    name = "drifting"

    def __init__(self):
        from mbappe.predictors.constant_velocity import ConstantVelocityPredictor

        self._cv = ConstantVelocityPredictor()

    def initialize(self, context):
        self._cv.initialize(context)

    def predict(self, observation, num_steps=80):
        from mbappe.types import DT

        prediction = self._cv.predict(observation, num_steps)
        agents = observation.agents
        stopped = agents.speed[:, -1] < 0.2
        t = DT * np.arange(1, num_steps + 1)[None, :]
        heading = agents.heading[stopped, -1][:, None]
        prediction.x[stopped] -= 0.5 * np.sin(heading) * t
        prediction.y[stopped] += 0.5 * np.cos(heading) * t
        return prediction


def test_hedge_stopped_keeps_a_parked_car_where_it_stands_when_its_forecast_drifts_it_away(two_lane_net):
    """A car stopped across the lane line 40 m ahead (y=-3.0, 0.9 m into each lane), the ego at
    8 m/s in the left lane (E0_1, y=-1.6). The forecast drifts the stopped car to its left, into
    the ego's lane, so the tree goes round it on the right, through where the car really stands:
    without ``hedge_stopped`` the ego runs into it. With it, the car is also kept where it stands
    for the hedge horizon, and the ego passes it on the right clear of both, on the road."""
    from mbappe.geometry import boxes_overlap

    road_map = RoadMap.load(two_lane_net)
    parked = AgentSpec("parked", 60.0, -3.0, 0.0, 0.0, length=4.5)

    def drive(hedge_stopped):
        planner = MbappePlanner(predictor="test_mbappe_behaviour:DriftingPredictor",
                                hedge_stopped=hedge_stopped)
        planner.initialize(scenes.context(road_map, ("E0",), controller="perfect"))
        obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",), [parked])
        observations, _ = scenes.closed_loop(planner, obs, ticks=80)
        xs, ys, heads = (np.array([getattr(o.ego, k) for o in observations]) for k in ("x", "y", "heading"))
        ego = box_corners(xs, ys, heads)
        car = box_corners(np.full(len(xs), 60.0), np.full(len(xs), -3.0), np.zeros(len(xs)), 4.5, 1.8)
        return xs, ego, bool(np.any(boxes_overlap(ego, car)))

    _, _, met = drive(False)
    assert met
    xs, ego, met = drive(True)
    assert not met and xs[-1] - EGO_LENGTH / 2 > 60.0 + 2.25
    assert np.all(road_map.distance_outside(ego) <= 0.3)


class MovingOffPredictor:
    """Constant velocity, except that vehicles below 1 m/s are forecast to pull away at 1.5 m/s^2
    (a bus crawling into a roundabout forecast to enter it): the slow vehicle's hedge
    (``hedge_stopped``) then keeps it crawling where its last 0.5 s took it."""

    name = "moving_off"

    def __init__(self):
        from mbappe.predictors.constant_velocity import ConstantVelocityPredictor

        self._cv = ConstantVelocityPredictor()

    def initialize(self, context):
        self._cv.initialize(context)

    def predict(self, observation, num_steps=80):
        from mbappe.types import DT

        prediction = self._cv.predict(observation, num_steps)
        agents = observation.agents
        slow = agents.speed[:, -1] < 1.0
        t = DT * np.arange(1, num_steps + 1)[None, :]
        heading = agents.heading[slow, -1][:, None]
        prediction.x[slow] += 0.75 * t * t * np.cos(heading)
        prediction.y[slow] += 0.75 * t * t * np.sin(heading)
        prediction.speed[slow] += 1.5 * t
        return prediction


def test_the_headway_gap_is_kept_to_a_crawling_buss_forecast_not_to_its_hedge(straight_net):
    """Design item 15 (real: bologna_acosta Costa_70_646, a bus crawling into a roundabout). The
    ego stands 2.5 m behind a bus crawling at 0.6 m/s whose forecast pulls away; ``hedge_stopped``
    also keeps the bus crawling. With the hedge copy in the headway test (``hedge_close=all``)
    most moving branches are close to the crawling copy and the ego falls back (2 m in 5 s while
    the bus crawls 3 m; on the real scene it waited); with ``hedge_close=ttc`` the gap is kept to
    the forecast and the copy stays a collision test: the ego keeps up with the bus as it really
    goes (crawling), never nearer than 1.5 m."""
    road_map = RoadMap.load(straight_net)
    lagged, _ = _follow_crawling_bus(road_map, _moving_off_planner(road_map, hedge_close="all"))
    moved, closest = _follow_crawling_bus(road_map, _moving_off_planner(road_map, hedge_close="ttc"))
    assert lagged < 2.5 and moved > 2.8  # the bus crawls 3 m in the 5 s
    assert closest > 1.5


def test_the_headway_gap_counts_a_crawling_bus_only_when_the_ego_gains_on_it(straight_net):
    """``headway_closing`` (the same scene as the test above: a bus crawling at 0.6 m/s 2.5 m ahead,
    its forecast pulling away, its hedge copy crawling): with the hedge copy in the headway test as
    the default has it, the gap counts the copy only when the ego closes on it, so the ego crawls
    behind the bus as it really goes instead of falling back, and never nearer than 1.5 m."""
    road_map = RoadMap.load(straight_net)
    lagged, _ = _follow_crawling_bus(road_map, _moving_off_planner(road_map, headway_closing=-1.0))
    moved, closest = _follow_crawling_bus(road_map, _moving_off_planner(road_map, headway_closing=0.5))
    assert lagged < 2.5 and moved > 2.6  # the bus crawls 3 m in the 5 s
    assert closest > 1.5


def test_with_headway_closing_the_ego_still_stops_behind_a_stopped_car(straight_net):
    """``headway_closing`` lets the ego into the gap of a lead it does not gain on; a stopped car is
    one it gains on whenever it moves, so the ego coming at it at 8 m/s still brakes to a stop
    behind it and never touches it. It stops nearer than without the option (the gap's 2 m rather
    than 3: standing in the gap costs nothing, creeping into it costs the penalty either way)."""
    road_map = RoadMap.load(straight_net)
    car_x = 60.0

    def approach(headway_closing):
        planner = MbappePlanner(predictor="constant_velocity", headway_closing=headway_closing)
        planner.initialize(scenes.context(road_map, ("E0",), controller="perfect"))
        obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",),
                                 [AgentSpec("car", car_x, -1.6, 0.0, 0.0)])
        observations, _ = scenes.closed_loop(planner, obs, ticks=150)
        front = np.array([o.ego.x for o in observations]) + EGO_LENGTH / 2
        return float(car_x - 4.5 / 2 - front.max()), observations[-1].ego.speed  # AgentSpec: 4.5 m

    gap_off, speed_off = approach(-1.0)
    for margin in (0.0, 0.5):
        gap_on, speed_on = approach(margin)
        assert speed_off < 0.05 and speed_on < 0.2
        assert 1.0 < gap_on <= gap_off + 0.01
