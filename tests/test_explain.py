"""mbappe.explain: the tree JSON holds what the tree holds; the pictures are written."""

from __future__ import annotations

import json

import numpy as np

from mbappe.explain import tree_to_dict, write_explanation
from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.mcts.scenes import AgentSpec
from mbappe.planners.mbappe_planner import MbappePlanner


def planned(straight_net):
    road_map = RoadMap.load(straight_net)
    planner = MbappePlanner(predictor="constant_velocity", simulations=64)
    planner.initialize(scenes.context(road_map, ("E0",)))
    planner.plan(
        scenes.observation(
            road_map, (20.0, -1.6, 0.0, 10.0), ("E0",), [AgentSpec("car", 35.0, -1.6, 0.0, 0.0)]
        )
    )
    return planner


def test_tree_json_matches_the_tree(straight_net):
    planner = planned(straight_net)
    tree = planner.last_tree
    data = tree_to_dict(tree)
    assert data["num_nodes"] == tree.num_nodes == len(data["nodes"])
    assert data["simulations"] == 64 and data["nodes"][0]["N"] == 64
    node = data["nodes"][int(tree.chosen[0])]
    assert node["chosen"] and node["time"] == 1.0 and node["parent"] == 0
    assert node["Q"] == round(float(tree.q[tree.chosen[0]]), 6)
    assert set(node["terms"]) == {"progress", "collision", "route", "drivable", "centreline"}
    assert node["action"]["acceleration"] == tree.acceleration(int(tree.chosen[0]))
    # the stopped car 15 m ahead makes some branches end in a collision within 1 s
    # (backup=best evaluates every child at expansion and never walks into a known failure)
    causes = {n["terminal"] for n in data["nodes"]}
    assert "collision" in causes
    visited = tree_to_dict(tree, visited_only=True)
    assert len(visited["nodes"]) == int((tree.visits > 0).sum())


def test_write_explanation_files(straight_net, tmp_path):
    planner = planned(straight_net)
    paths = write_explanation(planner, tmp_path, stem="t0")
    data = json.loads(paths["json"].read_text())
    assert data["meta"]["tick"] == 0 and data["meta"]["predictor"] == "constant_velocity"
    for key in ("birdseye", "decision_tree"):
        png = paths[key].read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert np.isfinite([n["Q"] for n in data["nodes"]]).all()


def test_explain_says_why_a_tree_is_small():
    """A one-simulation tree (every root child collides) was shown without a word of why."""
    from types import SimpleNamespace

    from mbappe.mcts.search import CAUSE_COLLISION, CAUSE_OFFROAD
    from runner.cli.explain import tree_summary

    causes = np.array([0, CAUSE_COLLISION, CAUSE_COLLISION, CAUSE_OFFROAD], dtype=np.int8)
    small = SimpleNamespace(parent=np.array([-1, 0, 0, 0]), first_child=np.array([1, -1, -1, -1]),
                            num_children=np.array([3, 0, 0, 0]), cause=causes, simulations=1,
                            chosen=np.array([1]))
    line = tree_summary(small)
    assert line.startswith("tree: 4 nodes, 1 simulations") and "2 collision, 1 offroad" in line
    leaf = SimpleNamespace(parent=np.array([-1]), first_child=np.array([-1]), num_children=np.array([0]),
                           cause=np.array([CAUSE_COLLISION], dtype=np.int8),
                           simulations=0, chosen=np.array([]))
    assert "never expanded" in tree_summary(leaf) and "collision" in tree_summary(leaf)
    grown = SimpleNamespace(parent=np.zeros(10), first_child=np.array([1] + [-1] * 9),
                            num_children=np.array([3] + [0] * 9), cause=np.zeros(10, np.int8), simulations=9,
                            chosen=np.array([1, 4]))
    assert "small because" not in tree_summary(grown)


def test_explain_says_when_the_chosen_decision_fails_although_another_does_not():
    """Worked by hand: the root's children are 1 (off the road at once, Q -1.7) and 2 (live:
    reward -0.7 with a -1 TTC penalty, its one child 3 collides, reward -4.4). backup=best makes
    child 2 worth -0.7 - 4.4 = -5.1, below the road exit, and the tree took the exit: the
    summary's second line says so, with what child 2's path pays."""
    from functools import partial
    from types import SimpleNamespace

    from mbappe.explain.export import chosen_failure
    from mbappe.mcts.search import CAUSE_COLLISION, CAUSE_OFFROAD
    from mbappe.mcts.tree import Tree
    from runner.cli.explain import tree_summary

    terms = np.zeros((4, 5))
    terms[2, 1], terms[3, 1] = -1.0, -5.0
    tree = SimpleNamespace(parent=np.array([-1, 0, 0, 2]), first_child=np.array([1, -1, 3, -1]),
                           num_children=np.array([2, 0, 1, 0]),
                           cause=np.array([0, CAUSE_OFFROAD, 0, CAUSE_COLLISION], dtype=np.int8),
                           q=np.array([0.0, -1.7, -5.1, -4.4]), reward=np.array([0.0, -1.7, -0.7, -4.4]),
                           terms=terms, simulations=2, chosen=np.array([1]))
    tree.children = partial(Tree.children, tree)  # the Tree method, on these arrays
    line = chosen_failure(tree)
    assert line.startswith("chosen: a first decision that ends in offroad (Q -1.70) over 1 that do not fail")
    assert ("best Q -5.10: -5.10 over its 2 searched decisions, -6.00 of it for collisions and being close "
            "(headway / TTC), 0.00 from the tail value") in line
    assert tree_summary(tree).splitlines()[1] == line
    tree.chosen = np.array([2, 3])  # the live child chosen: nothing to say
    assert chosen_failure(tree) is None and "\n" not in tree_summary(tree)
