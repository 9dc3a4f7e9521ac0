"""The learned-only planner (--planner learned): the learned predictor's ego future as the plan."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.errors import MbappeError
from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.mcts.scenes import AgentSpec
from mbappe.planning import make_planner, preflight_planner


def test_returns_a_finite_8_s_trajectory_starting_at_the_ego(straight_net):
    road_map = RoadMap.load(straight_net)
    planner = make_planner("learned", {})
    preflight_planner(planner)  # loads the shipped checkpoint
    planner.initialize(scenes.context(road_map, ("E0",)))
    obs = scenes.observation(road_map, (20.0, -1.6, 0.0, 10.0), ("E0",),
                             [AgentSpec("car", 60.0, -1.6, 0.0, 8.0)])
    trajectory = planner.plan(obs)
    trajectory.validate()
    assert len(trajectory) == 81
    assert trajectory.time[-1] == pytest.approx(8.0)
    start = (trajectory.x[0], trajectory.y[0], trajectory.heading[0], trajectory.speed[0])
    assert start == (20.0, -1.6, 0.0, 10.0)
    for field in (trajectory.x, trajectory.y, trajectory.heading, trajectory.speed, trajectory.acceleration):
        assert np.all(np.isfinite(field))
    assert np.all(trajectory.speed >= 0.0)
    # the model's future continues from the ego: the first step is a plausible 0.1 s move
    assert np.hypot(trajectory.x[1] - 20.0, trajectory.y[1] + 1.6) < 3.0
    assert trajectory.x[-1] > trajectory.x[0]  # it drives forward along the road


def test_a_bad_checkpoint_fails_in_preflight(tmp_path):
    planner = make_planner("learned", {"checkpoint": str(tmp_path / "missing.pt")})
    with pytest.raises(MbappeError, match="checkpoint missing"):
        preflight_planner(planner)
    with pytest.raises(MbappeError, match="learned"):
        make_planner("learned", {"no_such_option": 1})
