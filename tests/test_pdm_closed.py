"""PDM-Closed (mbappe.planners.pdm_closed) on hand-made scenes over the fixture nets: the
centreline, the proposals, the scorer and the emergency brake, checked against the geometry.
Closed loops use ``mbappe.mcts.scenes.closed_loop`` (perfect tracking, constant-velocity agents)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

from mbappe.control import LQRParameters, fit_speed_and_curvature, lqr_commands
from mbappe.errors import MbappeError
from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.mcts.scenes import AgentSpec
from mbappe.planners.pdm.scorer import _savgol
from mbappe.planners.pdm.simulator import lqr_step
from mbappe.planners.pdm_closed import PDMClosedPlanner
from mbappe.planning import make_planner
from mbappe.types import AgentKind

EGO_LENGTH = 5.0


def planner_for(road_map, route, **options) -> PDMClosedPlanner:
    planner = PDMClosedPlanner(**options)
    planner.initialize(scenes.context(road_map, route))
    return planner


def drive(road_map, route, ego, agents=None, lights=None, ticks=60, **options):
    planner = planner_for(road_map, route, **options)
    obs = scenes.observation(road_map, ego, route, agents, lights=lights)
    observations, plans = scenes.closed_loop(planner, obs, ticks=ticks)
    xs = np.array([o.ego.x for o in observations])
    ys = np.array([o.ego.y for o in observations])
    speeds = np.array([o.ego.speed for o in observations])
    return planner, xs, ys, speeds, plans


def test_centreline_follows_a_right_turn_on_the_route(junction_net):
    """Route west_in -> south_out through junction C: Dijkstra takes west_in_1, the right-turn
    internal lanes :C_9_0, :C_18_0 and south_out_1; the path turns from east (0) to south
    (-pi/2), the offset paths lie 1 m to its left and right, and the first plan turns right."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "south_out")
    planner = planner_for(road_map, route)
    obs = scenes.observation(road_map, (-30.0, -1.6, 0.0, 6.0), route)
    trajectory = planner.plan(obs)
    assert planner.last["centerline_lanes"] == ["west_in_1", ":C_9_0", ":C_18_0", "south_out_1"]
    assert planner.last["centerline_found"]
    centre, left, right = planner._paths
    assert centre.heading[0] == pytest.approx(0.0, abs=1e-6)
    assert centre.heading[-1] == pytest.approx(-np.pi / 2, abs=1e-3)
    assert centre.xy[-1] == pytest.approx([-1.6, -100.0], abs=1e-6)
    assert np.all(np.abs(centre.xy[:, 1]) <= 100.0) and centre.xy[:, 0].max() < 0.0  # never east of C
    # -1 m is to the right of the centreline (south on the approach), +1 m to the left.
    assert left.xy[0, 1] == pytest.approx(-2.6) and right.xy[0, 1] == pytest.approx(-0.6)
    # The lanes of the route are on the drivable map; the ego's plan heads down south_out.
    assert trajectory.heading[-1] < -1.0 and trajectory.y[-1] < -8.0
    assert np.all(road_map.is_drivable(np.stack([trajectory.x, trajectory.y], axis=1)))


def test_stops_behind_a_stopped_car(straight_net):
    """Ego at 10 m/s at x=20 (lane E0_0, y=-1.6), a stopped car centred at x=60 (rear at 57.75).
    It stops within 8 s, its front behind the car's rear, and the car never enters its box."""
    road_map = RoadMap.load(straight_net)
    car = AgentSpec("car", 60.0, -1.6, 0.0, 0.0, length=4.5)
    _, xs, ys, speeds, _ = drive(road_map, ("E0",), (20.0, -1.6, 0.0, 10.0), [car], ticks=80)
    assert np.all(xs + EGO_LENGTH / 2 < 57.75)
    assert speeds[-1] < 0.6
    assert xs[-1] + EGO_LENGTH / 2 > 57.75 - 3.0  # stopped close (IDM min gap 1 m), not far back
    assert np.all(np.abs(ys + 1.6) < 1e-6)  # the single lane leaves no room beside the car


@pytest.mark.parametrize(("state", "stops"), [("r", True), ("G", False)])
def test_stops_at_a_red_light_and_passes_a_green_one(junction_net, state, stops):
    """All links of light C in one state; the ego comes from the west at 8 m/s, 33 m before the
    stop line (x = -7.2). Red: the connector :C_10_0 is an obstacle, the ego stops behind the
    line. Green: it drives through the junction."""
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "east_out")
    lights = scenes.tls_lights(road_map, "C", state)
    _, xs, _, speeds, _ = drive(road_map, route, (-40.0, -1.6, 0.0, 8.0), lights=lights, ticks=90)
    if stops:
        assert np.all(xs + EGO_LENGTH / 2 < -7.2)
        assert xs[-1] + EGO_LENGTH / 2 > -7.2 - 3.0
        assert speeds[-1] < 0.6
    else:
        assert xs[-1] > 10.0


def test_a_partly_blocked_lane_is_passed_by_the_offset_proposal(two_lane_net, straight_net):
    """A parked van sticks 0.2 m into the ego's lane from the right kerb. On the two-lane road the
    +1 m proposal (index 10..14) clears it and stays on the road: PDM takes it and drives past
    without touching the van. On the one-lane road every offset proposal leaves the road
    (drivable area 0), so PDM stops behind the van."""
    def van(y):
        return AgentSpec("van", 60.0, y, 0.0, 0.0, kind=AgentKind.STATIC, length=5.0, width=1.9)

    two_lane = RoadMap.load(two_lane_net)
    # right lane E0_0 at y=-4.8, kerb at y=-6.4; the van spans y in [-7.45, -5.55] (corridor edge -5.7)
    planner, xs, ys, speeds, _ = drive(two_lane, ("E0",), (20.0, -4.8, 0.0, 8.0), [van(-6.5)], ticks=70)
    assert xs[-1] > 60.0 + 2.5 + EGO_LENGTH / 2  # past the van
    beside = np.abs(xs - 60.0) < 2.5 + EGO_LENGTH / 2
    assert np.any(beside) and np.all(ys[beside] > -4.8 + 0.5)  # on the +1 m path when beside it
    assert np.all(ys[beside] - 0.9 > -5.55)  # the ego's right side stays clear of the van's left

    one_lane = RoadMap.load(straight_net)
    # lane E0_0 at y=-1.6, kerbs at 0 and -3.2; the van spans [-4.3, -2.4] (corridor edge -2.5)
    planner, xs, ys, speeds, _ = drive(one_lane, ("E0",), (20.0, -1.6, 0.0, 8.0), [van(-3.35)], ticks=80)
    assert np.all(xs + EGO_LENGTH / 2 < 60.0 - 2.5)
    assert speeds[-1] < 0.6
    planner = planner_for(one_lane, ("E0",))
    planner.plan(scenes.observation(one_lane, (20.0, -1.6, 0.0, 8.0), ("E0",), [van(-3.35)]))
    result = planner.last["result"]
    assert planner.last["best"] < 5  # a centreline proposal
    assert np.all(result.drivable_area[[9, 14]] == 0.0)  # the fastest offset proposals leave the road


def test_emergency_brake_below_5_mps_with_a_collision_inside_2_s(straight_net):
    """A stopped car 0.5 m ahead of the ego's front: every proposal hits it within 2 s (at-fault,
    stopped track). At 3 m/s (<= 5 m/s) PDM returns the brake trajectory: straight ahead at the
    correcting speed 1.1 (v + clip(-10 v, -4.05, 2.4)) with zero speeds. At 8 m/s it does not
    brake (the best proposal is returned)."""
    road_map = RoadMap.load(straight_net)
    car = AgentSpec("car", 20.0 + 2.5 + 0.5 + 2.25, -1.6, 0.0, 0.0, length=4.5)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 3.0), ("E0",), [car])
    trajectory = planner.plan(obs)
    result, best = planner.last["result"], planner.last["best"]
    assert planner.last["braking"]
    assert result.time_to_at_fault_collision(best) <= 2.0
    assert np.all(result.no_collision == 0.0)
    correcting = 1.1 * (3.0 - 4.05)
    assert trajectory.x == pytest.approx(20.0 + correcting * trajectory.time)
    assert np.all(trajectory.y == -1.6) and np.all(trajectory.speed == 0.0)
    assert trajectory.time[-1] == pytest.approx(8.0)

    fast = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",), [car])
    planner = planner_for(road_map, ("E0",))
    trajectory = planner.plan(fast)
    assert planner.last["result"].time_to_at_fault_collision(planner.last["best"]) <= 2.0
    assert not planner.last["braking"]
    assert trajectory.speed[1] > 0.0
    # The brake can be switched off.
    planner = planner_for(road_map, ("E0",), emergency_brake=False)
    planner.plan(obs)
    assert not planner.last["braking"]


def test_fifteen_proposals_simulated_and_scored(straight_net):
    """3 paths x 5 target speeds, simulated 4 s (41 states) from the true ego state; on a free
    road the fastest centreline proposal wins (index 4: 1.0 x the 13.89 m/s limit)."""
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",))
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 10.0), ("E0",))
    trajectory = planner.plan(obs)
    states = planner.last["states"]
    assert states.shape == (15, 41, 7)
    assert np.allclose(states[:, 0, 0], 20.0 - obs.vehicle.rear_axle_to_center)
    assert planner.last["best"] == 4
    assert planner.last["speed_limit"] == pytest.approx(13.89)
    assert len(trajectory) == 81 and trajectory.time[-1] == pytest.approx(8.0)
    trajectory.validate()
    assert np.all(np.diff(trajectory.x) > 0) and trajectory.speed.max() <= 13.89 + 1e-6


def test_lqr_step_gives_the_project_trackers_commands():
    """The closed-form LQR step equals mbappe.control.lqr_commands on the same reference."""
    rng = np.random.default_rng(0)
    t = 0.1 * np.arange(41)
    poses = np.zeros((6, 41, 3))
    poses[:, :, 0] = rng.uniform(4, 12, (6, 1)) * t
    poses[:, :, 1] = rng.uniform(-0.4, 0.4, (6, 1)) * t ** 2
    poses[:, :, 2] = np.arctan2(np.gradient(poses[:, :, 1], axis=1), np.gradient(poses[:, :, 0], axis=1))
    states = np.zeros((6, 7))
    states[:, 1], states[:, 2], states[:, 3] = rng.uniform(-0.5, 0.5, 6), rng.uniform(-0.1, 0.1, 6), 8.0
    states[:, 5] = rng.uniform(-0.05, 0.05, 6)
    accel, steering_rate = lqr_commands(states, poses, 3.0)
    speed, curvature = fit_speed_and_curvature(poses, LQRParameters())
    accel2, steering_rate2 = lqr_step(states, poses[:, 0], speed[:, 10], curvature[:, :10], 3.0)
    assert accel2 == pytest.approx(accel, abs=1e-12)
    assert steering_rate2 == pytest.approx(steering_rate, abs=1e-12)


def test_savgol_matrices_match_scipy():
    x = np.random.default_rng(1).normal(size=(4, 41))
    for window, order, deriv in ((41, 2, 0), (8, 2, 0), (41, 2, 1), (5, 3, 2)):
        expected = savgol_filter(x, window, order, deriv=deriv, delta=0.1, axis=-1)
        assert _savgol(x, window, order, deriv, 0.1) == pytest.approx(expected, abs=1e-9)


def test_options_are_checked_when_the_planner_is_made():
    assert make_planner("pdm_closed", {"recompute_centerline": True, "lane_change": True})
    with pytest.raises(MbappeError, match="pdm_closed"):
        make_planner("pdm_closed", {"no_such_option": 1})
    with pytest.raises(MbappeError, match="recompute_centerline must be true or false"):
        make_planner("pdm_closed", {"recompute_centerline": "maybe"})


def test_recompute_and_lane_change_options(two_lane_net):
    """With lane_change the Dijkstra graph has lane-change edges: from the left lane of a two-lane
    road whose lanes both lead on, the path stays in lane (a change costs 50 m). With
    recompute_centerline the path follows the ego: rebuilt every tick."""
    road_map = RoadMap.load(two_lane_net)
    planner = planner_for(road_map, ("E0",), lane_change=True, recompute_centerline=True)
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 8.0), ("E0",))
    planner.plan(obs)
    first = planner._paths[0]
    assert planner.last["centerline_lanes"] == ["E0_1"]
    planner.plan(obs)
    assert planner._paths[0] is not first


def test_simulated_output_starts_at_the_ego_and_tracks_the_path(straight_net):
    """output=simulated returns the LQR-tracked proposal: it starts at the ego (0.4 m right of the
    lane centre here), not on the path, and converges to the path."""
    road_map = RoadMap.load(straight_net)
    planner = planner_for(road_map, ("E0",), output="simulated")
    trajectory = planner.plan(scenes.observation(road_map, (20.0, -2.0, 0.0, 8.0), ("E0",)))
    assert (trajectory.x[0], trajectory.y[0]) == pytest.approx((20.0, -2.0))
    assert abs(trajectory.y[-1] + 1.6) < 0.1
    assert len(trajectory) == 81 and np.all(np.isfinite(trajectory.steering))
    with pytest.raises(MbappeError, match="output must be"):
        make_planner("pdm_closed", {"output": "poses"})


def test_compiled_proposal_unroll_matches_the_numpy_loop(junction_net, monkeypatch):
    """The IDM proposals' compiled unroll (what plan() runs) gives the numpy loop's progress,
    speed and leader of every proposal bit for bit, with a slower car ahead and a red light:
    both leader kinds, the free road, and the chosen proposal's extension to 8 s."""
    import copy

    from mbappe.planners.pdm import proposals

    compiled, checked = proposals.ProposalGenerator.unroll, []

    def both(self, rows, first, last):
        reference = copy.deepcopy(self)
        reference.unroll_numpy(rows, first, last)
        compiled(self, rows, first, last)
        for name in ("progress", "speed", "lead"):
            assert np.array_equal(getattr(self, name), getattr(reference, name), equal_nan=True), name
        checked.append((len(rows), first, last))

    monkeypatch.setattr(proposals.ProposalGenerator, "unroll", both)
    road_map = RoadMap.load(junction_net)
    car = AgentSpec("car", -20.0, -1.6, 0.0, 4.0, length=4.5)
    drive(road_map, ("west_in", "east_out"), (-45.0, -1.6, 0.0, 8.0), [car],
          lights=scenes.tls_lights(road_map, "C", "r"), ticks=40)
    assert (15, 1, 40) in checked and (1, 41, 80) in checked and len(checked) >= 40


def test_compiled_rollout_matches_the_numpy_simulation():
    # simulate_compiled (MBAPPE's tracked_check) is simulate's loop in numba: same states to
    # rounding, on curved references at several speeds, from a state off the reference, and in
    # the stop controller's regime; `steps` cuts it short without changing the first states.
    from mbappe.planners.pdm.simulator import simulate, simulate_compiled

    rng = np.random.default_rng(0)
    t = 0.1 * np.arange(41)
    poses = np.zeros((4, 41, 3))
    for b in range(4):
        speed, curvature = rng.uniform(2.0, 15.0), rng.uniform(-0.1, 0.1)
        heading = curvature * speed * t
        poses[b, 1:, 0] = np.cumsum(0.1 * speed * np.cos(heading[:-1]))
        poses[b, 1:, 1] = np.cumsum(0.1 * speed * np.sin(heading[:-1]))
        poses[b, :, 2] = heading
    start = np.array([0.3, -0.2, 0.05, 8.0, 0.5, 0.02, 0.0])
    full = simulate(start, poses, 2.8)
    assert np.abs(simulate_compiled(start, poses, 2.8) - full).max() < 1e-9
    assert np.abs(simulate_compiled(start, poses, 2.8, steps=30) - full[:, :31]).max() < 1e-9
    standing = np.repeat(poses[:1, :1], 41, axis=1)
    slow = start.copy()
    slow[3] = 0.1
    assert np.abs(simulate_compiled(slow, standing, 2.8) - simulate(slow, standing, 2.8)).max() < 1e-12
