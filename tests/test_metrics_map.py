"""drivable_area_compliance, driving_direction_compliance, ego_progress_along_expert_route,
ego_is_making_progress and speed_limit_compliance on the straight and junction fixture nets.

Straight net: lane E0_0 centred on y = -1.6, road y in [-3.2, 0], 13.89 m/s; ego 5 m x 2 m."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics_support import EGO_LENGTH, EGO_WIDTH, ego_table

from mbappe.map import RoadMap
from reports.metrics import evaluate_arrays

FRAMES = np.arange(31)


def run(net, ego, expert=None, route=("E0",), agents=None):
    expert = ego if expert is None else expert
    return evaluate_arrays(ego, expert, agents, RoadMap.load(net), route, EGO_LENGTH, EGO_WIDTH)


# --- DAC ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("outside", "score"), [(0.2, 1.0), (0.4, 0.0)])
def test_drivable_area_corner_tolerance(straight_net, outside, score):
    # Left corners at y = centre + 1: `outside` m beyond the road edge y = 0, from frame 10 to 20.
    y = np.full(FRAMES.shape, -1.6)
    y[10:21] = outside - 1.0
    row = run(straight_net, ego_table(50.0 + 1.0 * FRAMES, y, speed=10.0))
    assert row["drivable_area_compliance"] == score
    assert row["max_da_violation_m"] == pytest.approx(outside, abs=1e-6)
    assert row["da_fail"] == 1.0 - score
    if score == 0.0:
        assert row["dac_first_failure_s"] == pytest.approx(1.0)
        assert row["score"] == 0.0


# --- DDC ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("backward", "score"), [(1.9, 1.0), (2.1, 0.5), (6.1, 0.0)])
def test_driving_direction_backward_within_one_second(straight_net, backward, score):
    # Standing at x=100, then reversing `backward` m over 5 frames (0.5 s), then standing again.
    x = np.full(FRAMES.shape, 100.0)
    x[10:15] = 100.0 - backward * np.arange(1, 6) / 5
    x[15:] = 100.0 - backward
    row = run(straight_net, ego_table(x, -1.6))
    assert row["max_backward_m"] == pytest.approx(backward)
    assert row["driving_direction_compliance"] == score


def test_driving_direction_slow_reverse_spread_over_seconds_passes(straight_net):
    # 3 m backwards over 3 s: at most 1 m in any 1 s window.
    x = 100.0 - 0.1 * FRAMES
    row = run(straight_net, ego_table(x, -1.6))
    assert row["max_backward_m"] == pytest.approx(1.0)
    assert row["driving_direction_compliance"] == 1.0


# --- EP / EMP -------------------------------------------------------------------------------------
def test_progress_ratio_along_expert_route(straight_net):
    expert = ego_table(10.0 + 2.0 * FRAMES, -1.6)  # 60 m
    ego = ego_table(10.0 + 1.0 * FRAMES, -1.6)  # 30 m
    row = run(straight_net, ego, expert)
    assert row["expert_progress_m"] == pytest.approx(60.0)
    assert row["ego_progress_m"] == pytest.approx(30.0)
    assert row["ego_progress_along_expert_route"] == pytest.approx(0.5)
    assert row["ep_ratio"] == pytest.approx(0.5) and row["ego_is_making_progress"] == 1.0


def test_progress_two_metre_floor(straight_net):
    # Expert 1.5 m, ego 0.5 m: both below the 2 m floor -> ratio 2 / 2 = 1.
    expert = ego_table(10.0 + 0.05 * FRAMES, -1.6)
    ego = ego_table(10.0 + 0.5 / 30 * FRAMES, -1.6)
    assert run(straight_net, ego, expert)["ego_progress_along_expert_route"] == pytest.approx(1.0)
    # Expert 100 m, ego standing still: max(0, 2) / 100.
    expert = ego_table(10.0 + 100.0 / 30 * FRAMES, -1.6)
    still = ego_table(np.full(FRAMES.shape, 10.0), -1.6, speed=0.0)
    row = run(straight_net, still, expert)
    assert row["ego_progress_along_expert_route"] == pytest.approx(0.02)
    assert row["ego_is_making_progress"] == 0.0 and row["score"] == 0.0
    # Ego 2.5 m backwards: below -2 m -> 0.
    back = ego_table(50.0 - 2.5 / 30 * FRAMES, -1.6)
    assert run(straight_net, back, expert)["ego_progress_along_expert_route"] == 0.0


@pytest.mark.parametrize(("ego_metres", "emp"), [(19.0, 0.0), (20.0, 1.0)])
def test_making_progress_threshold(straight_net, ego_metres, emp):
    expert = ego_table(10.0 + 100.0 / 30 * FRAMES, -1.6)
    ego = ego_table(10.0 + ego_metres / 30 * FRAMES, -1.6)
    row = run(straight_net, ego, expert)
    assert row["ep_ratio"] == pytest.approx(ego_metres / 100.0)
    assert row["ego_is_making_progress"] == emp


def test_progress_without_route_is_one(straight_net):
    expert = ego_table(10.0 + 2.0 * FRAMES, -1.6)
    ego = ego_table(np.full(FRAMES.shape, 10.0), -1.6, speed=0.0)
    assert run(straight_net, ego, expert, route=())["ego_progress_along_expert_route"] == 1.0


def test_progress_through_a_junction_turn(junction_net):
    # Expert turns left from west_in to north_out; an ego that goes straight on makes little
    # progress along the expert's route after the junction.
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "north_out")
    line = road_map.route_centerline(route, np.array([-60.0, -1.6]))
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    pick = np.searchsorted(s, np.linspace(0.0, min(s[-1], 100.0), 31))
    expert = ego_table(line[pick, 0], line[pick, 1], speed=10.0)
    straight = ego_table(np.linspace(-60.0, 40.0, 31), -1.6, speed=10.0)
    row = evaluate_arrays(straight, expert, None, road_map, route, EGO_LENGTH, EGO_WIDTH)
    assert row["expert_progress_m"] == pytest.approx(s[pick[-1]] - s[pick[0]], abs=0.5)
    assert row["ep_ratio"] < 0.8


# --- SLC ------------------------------------------------------------------------------------------
def test_overspeed_integral_and_score(straight_net):
    # 151 frames (15 s); 10 frames at 13.89 + 2 m/s: integral 10 * 2 * 0.1 = 2 m.
    frames = np.arange(151)
    speed = np.full(frames.shape, 10.0)
    speed[50:60] = 15.89
    row = run(straight_net, ego_table(10.0 + 1.0 * frames, -1.6, speed=speed))
    assert row["overspeed_integral"] == pytest.approx(2.0)
    assert row["max_overspeed_mps"] == pytest.approx(2.0)
    assert row["speed_limit_compliance"] == pytest.approx(1.0 - 2.0 / (2.23 * 15.0))
    assert row["slc_first_failure_s"] == pytest.approx(5.0)


def test_speed_at_the_limit_complies(straight_net):
    row = run(straight_net, ego_table(10.0 + 1.389 * FRAMES, -1.6, speed=13.89))
    assert row["speed_limit_compliance"] == 1.0 and row["overspeed_integral"] == 0.0


def test_off_lane_frames_count_no_overspeed(straight_net):
    # Entirely off the road (y = 20): no lane, so no speed limit (DAC fails instead).
    row = run(straight_net, ego_table(10.0 + 3.0 * FRAMES, 20.0, speed=30.0))
    assert row["speed_limit_compliance"] == 1.0
    assert row["drivable_area_compliance"] == 0.0


# --- whole histories through a junction ----------------------------------------------------------
def _along_route(road_map, route, start, speed, frames=151, smoothing_m=0.0):
    """Drive the route centreline at constant speed; ``smoothing_m`` averages the 0.5 m samples
    over that length first (cutting the polyline's corners, as a driver would)."""
    line = road_map.route_centerline(route, np.asarray(start, dtype=float))
    half = int(round(smoothing_m / 0.5)) // 2
    if half:
        kernel = np.ones(2 * half + 1) / (2 * half + 1)
        line = np.stack([np.convolve(np.pad(line[:, i], half, mode="edge"), kernel, "valid") for i in (0, 1)],
                        axis=1)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    travelled = speed * 0.1 * np.arange(frames)
    x, y = np.interp(travelled, s, line[:, 0]), np.interp(travelled, s, line[:, 1])
    heading = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    return ego_table(x, y, heading=heading, speed=speed)


def test_careful_left_turn_through_the_junction_scores_one(junction_net):
    # 5 m/s from 40 m before the junction, west_in -> north_out, on the route centreline smoothed
    # over 10 m: lanes, internal lanes and the junction shape are drivable and connected, and
    # the turn stays comfortable (yaw rate about 0.7 rad/s, v * yaw rate about 3.4 m/s^2).
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "north_out")
    ego = _along_route(road_map, route, (-40.0, -1.6), 5.0, smoothing_m=10.0)
    row = evaluate_arrays(ego, ego, None, road_map, route, 4.5, 1.8)
    assert row["score"] == pytest.approx(1.0), row
    assert row["max_da_violation_m"] == 0.0 and row["max_backward_m"] == 0.0


def test_unsmoothed_sumo_polyline_turn_is_not_comfortable(junction_net):
    # The raw centreline turns in steps at the internal lane's vertices: even at 2 m/s the
    # heading derivative spikes past 0.95 rad/s (what SUMO's logged headings do on turns).
    road_map = RoadMap.load(junction_net)
    route = ("west_in", "north_out")
    ego = _along_route(road_map, route, (-12.0, -1.6), 2.0)
    row = evaluate_arrays(ego, ego, None, road_map, route, 4.5, 1.8)
    assert row["ego_is_comfortable"] == 0.0 and "yaw_rate" in row["comfort_failing_signals"]
    assert row["score"] == pytest.approx(14.0 / 16.0)


def test_wrong_way_driving_fails_direction_compliance(junction_net):
    # Along east_out's lane (it heads east) but driving west at 5 m/s: 5 m backwards per second.
    road_map = RoadMap.load(junction_net)
    lane = road_map.edges["east_out"][-1]
    shape = road_map.lanes[lane].shape
    x = np.linspace(shape[-1, 0] - 10.0, shape[-1, 0] - 25.0, 31)
    ego = ego_table(x, shape[0, 1], heading=np.pi, speed=5.0)
    row = evaluate_arrays(ego, ego, None, road_map, (), 4.5, 1.8)
    assert row["max_backward_m"] == pytest.approx(5.0, abs=1e-6)
    assert row["driving_direction_compliance"] == 0.5
