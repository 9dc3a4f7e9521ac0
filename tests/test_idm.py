"""IDM planner: the rollout, and closed-loop stops behind a stopped lead and at a red light."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.map.roadmap import RoadMap
from mbappe.planners.idm import IDMPlanner, idm_rollout, project_on_path
from mbappe.types import AgentKind
from runner.loop.closed_loop import RunConfig, run_scenario
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171
IDM = dict(min_gap=1.0, headway=1.5, accel_max=1.0, decel_max=3.0, exponent=4.0)


def test_rollout_free_road_accelerates_at_most_accel_max_towards_the_target():
    distance, speed = idm_rollout(5.0, np.inf, 0.0, 10.0, 80, 0.1, **IDM)
    # first step: a = 1.0 * (1 - (5/10)^4) = 0.9375
    assert speed[1] == pytest.approx(5.0 + 0.09375)
    assert np.all(np.diff(speed) <= 0.1 + 1e-12) and speed[-1] < 10.0
    assert distance[1] == pytest.approx(0.1 * (5.0 + 5.09375) / 2)


def test_rollout_brakes_at_most_decel_max_for_a_close_stopped_leader():
    _, speed = idm_rollout(10.0, 10.0, 0.0, 13.89, 80, 0.1, **IDM)
    assert speed[1] == pytest.approx(10.0 - 0.3)  # desired gap 1 + 15 + 16.7 >> 10 m: clipped at -3
    assert speed[-1] == 0.0


def test_projection_on_a_polyline():
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    s_path = np.array([0.0, 10.0, 20.0])
    s, lateral = project_on_path(path, s_path, np.array([[5.0, 1.0], [11.0, 5.0]]))
    assert s == pytest.approx([5.0, 15.0])
    assert lateral == pytest.approx([1.0, -1.0])  # left of the first leg, right of the second


@pytest.mark.parametrize(("controller", "final_gap"), [("perfect", (0.9, 1.3)), ("lqr", (0.3, 1.3))])
def test_idm_stops_behind_a_stopped_lead(straight_net, tmp_path, controller, final_gap):
    ego = track_from_speeds("ego", (50.0, -1.6), 0.0, np.full(STEPS, 10.0))
    lead = track_from_speeds("lead", (150.0, -1.6), 0.0, np.zeros(STEPS), kind=int(AgentKind.VEHICLE))
    scenario = write_scenario(tmp_path, straight_net, [ego, lead], "ego", ["E0"])
    history = run_scenario(scenario, IDMPlanner(), RunConfig(controller=controller))
    gap = (150.0 - 2.5) - (history.ego["x"] + 2.5)  # lead rear minus ego front
    assert history.ego["speed"].iloc[-1] < 0.05
    assert gap.min() > 0.3  # never touches the lead
    # IDM settles at its 1 m minimum gap; the LQR tracker (speed 1 s ahead) lags and creeps closer
    assert final_gap[0] < gap.iloc[-1] < final_gap[1]


@pytest.mark.parametrize(("state", "stops"), [("r", True), ("G", False)])
def test_idm_stops_at_a_red_light_and_passes_a_green_one(junction_net, tmp_path, state, stops):
    road_map = RoadMap.load(junction_net)
    stop_x = float(road_map.lanes["west_in_1"].shape[-1][0])  # -7.2: the stop line
    lane_y = float(road_map.lanes["west_in_1"].shape[-1][1])
    ego = track_from_speeds("ego", (-80.0, lane_y), 0.0, np.full(STEPS, 10.0))
    links = len(road_map.tls_links("C"))
    scenario = write_scenario(tmp_path, junction_net, [ego], "ego", ["west_in", "east_out"],
                              lights={"C": [state * links] * STEPS})
    history = run_scenario(scenario, IDMPlanner(), RunConfig(controller="lqr"))
    front = history.ego["x"] + 2.5
    if stops:
        assert history.ego["speed"].iloc[-1] < 0.05
        assert front.max() <= stop_x + 0.1
        assert front.iloc[-1] > stop_x - 3.0
    else:
        assert front.iloc[-1] > 20.0  # through the junction
