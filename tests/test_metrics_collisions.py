"""no_ego_at_fault_collisions and time_to_collision_within_bound on hand-made histories.

Ego 5 m x 2 m on the straight net's lane (y = -1.6) unless said otherwise; boxes touch when their
centres are 5 m apart in line (both 5 m long)."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics_support import EGO_LENGTH, EGO_WIDTH, agent_rows, agents_table, ego_table

from mbappe.map import RoadMap
from mbappe.types import AgentKind
from reports.metrics import evaluate_arrays

FRAMES = np.arange(31)


def run(net, ego, agents, route=("E0",)):
    return evaluate_arrays(ego, ego, agents, RoadMap.load(net), route, EGO_LENGTH, EGO_WIDTH)


def test_rear_ended_ego_is_not_at_fault(straight_net):
    # Ego 5 m/s from x=50; a car 10 m/s from x=40: centre gap 10 - 0.5 f, contact at f=10 from behind.
    ego = ego_table(50.0 + 0.5 * FRAMES, -1.6, speed=5.0)
    agents = agent_rows("rear", FRAMES, 40.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    row = run(straight_net, ego, agents)
    assert row["n_collisions"] == 1.0 and row["n_at_fault_collisions"] == 0.0
    assert row["no_ego_at_fault_collisions"] == 1.0 and row["cr"] == 0.0
    assert row["collision_class"] == ""
    assert np.isnan(row["nc_first_failure_s"])


def test_front_hit_is_at_fault_with_its_energy(straight_net):
    # Ego 10 m/s from x=50, lead 4 m/s from x=60: gap 10 - 0.6 f, first overlap at f=9 (4.6 m < 5 m).
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    agents = agent_rows("lead", FRAMES, 60.0 + 0.4 * FRAMES, -1.6, speed=4.0)
    row = run(straight_net, ego, agents)
    assert row["collision_class"] == "active_front"
    assert row["no_ego_at_fault_collisions"] == 0.0 and row["cr"] == 1.0
    assert row["nc_first_failure_s"] == pytest.approx(0.9)
    # dv = 0.5 * sqrt(10^2 + 4^2 - 2*10*4*cos 0) = 0.5 * 6
    assert row["collision_energy"] == pytest.approx(3.0)
    assert row["score"] == 0.0
    # TTC is 0 at the at-fault collision frame.
    assert row["time_to_collision_within_bound"] == 0.0 and row["min_ttc_s"] == 0.0


def _side_swipe(two_lane_net, ego_y, agent_y0):
    # Both at 10 m/s; the agent's centre 1 m behind the ego's so the ego's front edge is clear;
    # the agent drifts 0.2 m per frame towards the ego (heading kept east).
    ego = ego_table(50.0 + 1.0 * FRAMES, ego_y, speed=10.0)
    agents = agent_rows("side", FRAMES, 49.0 + 1.0 * FRAMES, agent_y0 + 0.2 * FRAMES, speed=10.0)
    return run(two_lane_net, ego, agents)


def test_lateral_hit_in_own_lane_is_not_at_fault(two_lane_net):
    # Ego centred in E0_1 (y=-1.6, corners at y -2.6 / -0.6); agent from y=-4.8: overlap at f=7.
    row = _side_swipe(two_lane_net, -1.6, -4.8)
    assert row["n_collisions"] == 1.0
    assert row["no_ego_at_fault_collisions"] == 1.0 and row["collision_class"] == ""


def test_lateral_hit_while_straddling_lanes_is_at_fault(two_lane_net):
    # Ego on the lane line y=-3.2 (corners in E0_0 and E0_1); agent from y=-7.1: the boxes' gap
    # is 0.1 m at f=9, overlap at f=10.
    row = _side_swipe(two_lane_net, -3.2, -7.1)
    assert row["collision_class"] == "active_lateral"
    assert row["no_ego_at_fault_collisions"] == 0.0
    assert row["nc_first_failure_s"] == pytest.approx(1.0)


def test_static_object_hit_scores_one_half(straight_net):
    # A 0.5 m cone at x=70: the ego's front (52.5 + f) passes its rear (69.75) at f=18.
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    agents = agent_rows("cone", FRAMES, 70.0, -1.6, kind=int(AgentKind.STATIC), length=0.5, width=0.5)
    row = run(straight_net, ego, agents)
    assert row["collision_class"] == "stopped_track"
    assert row["no_ego_at_fault_collisions"] == 0.5
    assert row["nc_first_failure_s"] == pytest.approx(1.8)
    # The object counts once although the ego stays on it for several frames.
    assert row["n_collisions"] == 1.0
    expected = 0.5 * (5 * row["ego_progress_along_expert_route"] + 5 * row["time_to_collision_within_bound"]
                      + 4 * row["speed_limit_compliance"] + 2 * row["ego_is_comfortable"]) / 16
    assert row["score"] == pytest.approx(expected)


def test_two_static_objects_score_zero(straight_net):
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    agents = agents_table(
        agent_rows("cone1", FRAMES, 60.0, -1.6, kind=int(AgentKind.STATIC), length=0.5, width=0.5),
        agent_rows("cone2", FRAMES, 70.0, -1.6, kind=int(AgentKind.STATIC), length=0.5, width=0.5))
    assert run(straight_net, ego, agents)["no_ego_at_fault_collisions"] == 0.0


def test_two_vehicle_front_hits_score_zero_and_one_vehicle_too(straight_net):
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    first = agent_rows("lead1", FRAMES, 60.0 + 0.4 * FRAMES, -1.6, speed=4.0)
    second = agent_rows("lead2", FRAMES, 75.0 + 0.2 * FRAMES, -1.6, speed=2.0)
    row = run(straight_net, ego, agents_table(first, second))
    assert row["n_at_fault_collisions"] == 2.0 and row["no_ego_at_fault_collisions"] == 0.0


def test_hit_pedestrian_scores_zero(straight_net):
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    # Walking north at 1 m/s at x=64.5: at f=12 the ego's front edge (x=64.5) meets it at y=-2.8.
    walker = agent_rows("ped", FRAMES, 64.5, -4.0 + 0.1 * FRAMES, heading=np.pi / 2, speed=1.0,
                        kind=int(AgentKind.PEDESTRIAN), length=0.5, width=0.5)
    row = run(straight_net, ego, walker)
    assert row["n_at_fault_collisions"] == 1.0 and row["no_ego_at_fault_collisions"] == 0.0
    assert row["collision_class"] == "active_front" and row["nc_first_failure_s"] == pytest.approx(1.2)


def test_stopped_ego_is_not_at_fault(straight_net):
    ego = ego_table(np.full(FRAMES.shape, 50.0), -1.6, speed=0.0)
    agents = agent_rows("rear", FRAMES, 40.0 + 0.5 * FRAMES, -1.6, speed=5.0)
    row = run(straight_net, ego, agents)
    assert row["n_collisions"] == 1.0 and row["no_ego_at_fault_collisions"] == 1.0


# --- TTC ------------------------------------------------------------------------------------------
def _ttc_row(straight_net, front_gap):
    """Ego at 10 m/s; a stopped car seen at frame 10 only, its rear `front_gap` m ahead of the ego's front."""
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    ego_front = 50.0 + 10.0 + 2.5
    agents = agent_rows("flash", [10], ego_front + front_gap + 2.5, -1.6, speed=0.0)
    return run(straight_net, ego, agents)


def test_ttc_just_above_bound(straight_net):
    # 9.5 m at 10 m/s: not reached at 0.9 s (9 m), reached at 1.0 s.
    row = _ttc_row(straight_net, 9.5)
    assert row["min_ttc_s"] == pytest.approx(1.0)
    assert row["time_to_collision_within_bound"] == 1.0


def test_ttc_just_below_bound(straight_net):
    row = _ttc_row(straight_net, 8.5)  # reached at 0.9 s
    assert row["min_ttc_s"] == pytest.approx(0.9)
    assert row["time_to_collision_within_bound"] == 0.0
    assert row["ttc_first_failure_s"] == pytest.approx(1.0)


def test_ttc_ignores_objects_behind_and_beside_when_in_lane(straight_net, two_lane_net):
    ego = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    # A faster car 8 m behind: not a candidate (behind), contact never happens within the frame.
    behind = agent_rows("behind", [10], 60.0 - 8.0, -1.6, speed=20.0)
    assert run(straight_net, ego, behind)["min_ttc_s"] == pytest.approx(3.0)
    # A car in the next lane ahead-left at about 60 deg from the rear axle, cutting in at 45 deg.
    ego2 = ego_table(50.0 + 1.0 * FRAMES, -1.6, speed=10.0)
    beside = agent_rows("beside", [10], 62.0, -6.0, heading=np.pi / 4, speed=10.0)
    in_lane = run(two_lane_net, ego2, beside)
    assert in_lane["min_ttc_s"] == pytest.approx(3.0)
    # The same car while the ego straddles the lane line: now a candidate, and it cuts into the ego.
    straddling = run(two_lane_net, ego_table(50.0 + 1.0 * FRAMES, -3.2, speed=10.0),
                     agent_rows("beside", [10], 62.0, -7.6, heading=np.pi / 4, speed=10.0))
    assert straddling["min_ttc_s"] < 3.0


def test_lateral_hit_with_a_corner_off_the_road_is_at_fault(straight_net):
    # Ego with its left corners 0.2 m beyond the road edge (y = -0.8): not in a common lane.
    # A car 1 m behind at its left drifts in from y = 3.1 (gap 0.1 m at f=9, overlap at f=10).
    ego = ego_table(50.0 + 1.0 * FRAMES, -0.8, speed=10.0)
    agents = agent_rows("side", FRAMES, 49.0 + 1.0 * FRAMES, 3.1 - 0.2 * FRAMES, speed=10.0)
    row = run(straight_net, ego, agents)
    assert row["collision_class"] == "active_lateral" and row["no_ego_at_fault_collisions"] == 0.0
    # Inside the 0.3 m tolerance: the drivable area is still complied with.
    assert row["drivable_area_compliance"] == 1.0
