"""The tree mechanics, checked with values worked out by hand on the straight fixture road
(edge E0, one lane, centreline y = -1.6, 13.89 m/s, x from 0 to 300)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mbappe.errors import MbappeError
from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.mcts.actions import ACCELERATIONS, STEERINGS, rollout
from mbappe.mcts.prior import continuous_index, kernel, prior_tables
from mbappe.mcts.scenes import AgentSpec
from mbappe.mcts.search import CAUSE_COLLISION, CAUSE_COLLISION_STATIC, CAUSE_HORIZON, CAUSE_OFFROAD
from mbappe.planners.mbappe_planner import MbappePlanner
from mbappe.planning import make_planner
from mbappe.types import AgentKind

A0, S0 = 6, 6  # grid bins of a = 0 and delta = 0


def plan(road_map, ego, agents=None, **options):
    """The paper's mechanics (preset=paper), unless a test says otherwise."""
    options.setdefault("preset", "paper")
    planner = MbappePlanner(predictor="constant_velocity", **options)
    planner.initialize(scenes.context(road_map, ("E0",)))
    trajectory = planner.plan(scenes.observation(road_map, ego, ("E0",), agents))
    return planner, trajectory


def root_child(tree, accel_bin, steer_bin):
    kids = tree.children(0)
    match = kids[tree.action[kids] == accel_bin * 13 + steer_bin]
    assert match.size == 1
    return int(match[0])


@pytest.fixture(scope="module")
def road(straight_net):
    return RoadMap.load(straight_net)


def test_action_grid_and_bicycle_model():
    assert ACCELERATIONS[0] == -3 and ACCELERATIONS[-1] == 3 and np.allclose(np.diff(ACCELERATIONS), 0.5)
    assert np.allclose(np.diff(STEERINGS), np.pi / 24) and STEERINGS[-1] == pytest.approx(np.pi / 4)
    # a = 1 m/s^2 from 10 m/s, straight: v = 10.1, 10.2, ...; x += v dt (updated speed first)
    out = rollout(0.0, 0.0, 0.0, 10.0, np.ones(10), np.zeros(10), 3.0)
    assert out[-1, 3] == pytest.approx(11.0)
    assert out[-1, 0] == pytest.approx(sum(0.1 * (10 + 0.1 * k) for k in range(1, 11)))
    # steering: yaw rate = v tan(delta) / L
    out = rollout(0.0, 0.0, 0.0, 5.0, np.zeros(10), np.full(10, np.pi / 24), 3.0)
    assert out[-1, 2] == pytest.approx(10 * 0.1 * 5.0 * np.tan(np.pi / 24) / 3.0)
    # never below 0 m/s
    assert rollout(0, 0, 0, 0.5, np.full(10, -3.0), np.zeros(10), 3.0)[-1, 3] == 0.0


def test_prior_is_an_almost_uniform_gaussian_centred_on_its_action():
    p = kernel(continuous_index(0.0, 0.0))
    assert p.sum() == pytest.approx(1.0)
    assert np.argmax(p) == A0 * 13 + S0
    # sigma^2 = 100: the corner bin (6, 6) grid steps away is exp(-72/200) of the centre
    assert p[0] / p.max() == pytest.approx(np.exp(-72 / 200))
    early, late = prior_tables("both", continuous_index(0, 0), continuous_index(2.0, 0.0), 100.0, "gaussian")
    assert np.argmax(early) in (A0 * 13 + S0, (A0 + 2) * 13 + S0)  # between the two centres
    assert early[(A0 + 2) * 13 + S0] > late[(A0 + 2) * 13 + S0] * 1.5
    uniform, _ = prior_tables("none", continuous_index(0, 0), None, 100.0, "gaussian")
    assert np.allclose(uniform, 1 / 169)


def test_rewards_of_root_children_by_hand(road):
    """Ego centred on the lane at x=50, 10 m/s. Child (a=0, delta=0): 10 m in 1 s over a 13.89 m/s
    limit -> progress 0.72, on the centreline, no penalty. Child (a=+3): v 10.3 .. 13.0, it moves
    sum(0.1 (10 + 0.3k)) = 11.65 m -> 0.839."""
    planner, _ = plan(road, (50.0, -1.6, 0.0, 10.0), constraints="none")
    tree = planner.last_tree
    coast = root_child(tree, A0, S0)
    assert tree.terms[coast, 0] == pytest.approx(10.0 / 13.89, abs=1e-6)
    assert np.allclose(tree.terms[coast, 1:4], 0.0)
    assert tree.terms[coast, 4] == pytest.approx(0.0, abs=1e-6)
    assert tree.reward[coast] == pytest.approx(tree.terms[coast].sum())
    full = root_child(tree, 12, S0)
    assert tree.terms[full, 0] == pytest.approx(
        sum(0.1 * (10 + 0.3 * k) for k in range(1, 11)) / 13.89, abs=1e-6
    )
    # root children hold their speed and heading at the segment end
    assert tree.state[coast, 3] == pytest.approx(10.0) and tree.poses[coast, -1, 0] == pytest.approx(60.0)


def test_collision_penalties_and_causes(road):
    """A stopped car / a static object 9 m ahead (box centre at x = 59): coasting at 10 m/s
    touches it inside the first second (front at 60 + 2.5 > 59 - 2.25)."""
    car = [AgentSpec("car", 59.0, -1.6, 0.0, 0.0, kind=AgentKind.VEHICLE)]
    planner, _ = plan(road, (50.0, -1.6, 0.0, 10.0), car, constraints="none")
    coast = root_child(planner.last_tree, A0, S0)
    assert planner.last_tree.terms[coast, 1] == -5.0
    assert planner.last_tree.cause[coast] == CAUSE_COLLISION
    cone = [AgentSpec("cone", 59.0, -1.6, 0.0, 0.0, kind=AgentKind.STATIC)]
    planner, _ = plan(road, (50.0, -1.6, 0.0, 10.0), cone, constraints="none")
    coast = root_child(planner.last_tree, A0, S0)
    assert planner.last_tree.terms[coast, 1] == -2.0
    assert planner.last_tree.cause[coast] == CAUSE_COLLISION_STATIC
    # a pedestrian beside the road (y = +6) is never hit going straight
    ped = [AgentSpec("ped", 59.0, 6.0, 0.0, 0.0, kind=AgentKind.PEDESTRIAN)]
    planner, _ = plan(road, (50.0, -1.6, 0.0, 10.0), ped, constraints="none")
    assert planner.last_tree.terms[root_child(planner.last_tree, A0, S0), 1] == 0.0


def test_off_road_and_centreline_terms(road):
    """Steering hard left (+pi/4) at 5 m/s leaves the 3.2 m road: -1, terminal. Steering one bin
    left drifts off the centreline: the centreline term is negative."""
    planner, _ = plan(road, (50.0, -1.6, 0.0, 5.0), constraints="none")
    tree = planner.last_tree
    left = root_child(tree, A0, 12)
    assert tree.terms[left, 3] == -1.0 and tree.cause[left] == CAUSE_OFFROAD
    one_bin = root_child(tree, A0, S0 + 1)
    assert tree.terms[one_bin, 4] < -0.01


def test_physical_masks(road):
    """At rest no braking action below -0.5 m/s^2 (v + a * 1 s >= -0.5); at 13 m/s steering is
    masked where v^2 tan(delta) / L >= 10 m/s^2 (L = 3 m: |delta| <= 7.5 deg stays)."""
    planner, _ = plan(road, (50.0, -1.6, 0.0, 0.0), constraints="none")
    tree = planner.last_tree
    accel_bins = set((tree.action[tree.children(0)] // 13).tolist())
    assert min(accel_bins) == A0 - 1 and len(accel_bins) == 8
    planner, _ = plan(road, (50.0, -1.6, 0.0, 13.0), constraints="none", simulations=1)
    tree = planner.last_tree
    kids = tree.children(0)
    v_max = np.maximum(13.0, np.maximum(0, 13.0 + ACCELERATIONS[tree.action[kids] // 13]))
    lateral = v_max**2 * np.abs(np.tan(STEERINGS[tree.action[kids] % 13])) / 3.0
    assert np.all(lateral < 10.0)
    assert set((tree.action[kids] % 13).tolist()) >= {S0 - 1, S0, S0 + 1}


def test_node_constraint_window(road):
    """Children of a non-root node lie within +-3 accel bins of the acceleration the parent
    achieved and +-1 steering bin of its steering."""
    planner, _ = plan(road, (50.0, -1.6, 0.0, 8.0), constraints="node")
    tree = planner.last_tree
    expanded = np.flatnonzero((tree.first_child >= 0) & (np.arange(tree.num_nodes) > 0))
    assert expanded.size > 3
    for node in expanded:
        kids = tree.children(node)
        centre = int(np.rint((tree.state[node, 4] + 3.0) / 0.5))
        assert np.all(np.abs(tree.action[kids] // 13 - centre) <= 3)
        assert np.all(np.abs(tree.action[kids] % 13 - tree.action[node] % 13) <= 1)


def test_backup_keeps_q_the_mean_return(road):
    """gamma = 1 mean backup: for every node, N Q = N r + sum over children of N_c Q_c
    (a simulation through the node stops there or continues into one child), and the root's
    N is the number of simulations."""
    planner, _ = plan(road, (50.0, -1.6, 0.0, 8.0), [AgentSpec("car", 90.0, -1.6, 0.0, 0.0)])
    tree = planner.last_tree
    assert tree.visits[0] == 256 and tree.visits[tree.children(0)].sum() == 256
    for node in np.flatnonzero(tree.visits > 0)[1:]:
        kids = tree.children(node)
        below = float(np.sum(tree.visits[kids] * tree.q[kids])) if kids.size else 0.0
        assert tree.visits[node] * tree.q[node] == pytest.approx(
            tree.visits[node] * tree.reward[node] + below, abs=1e-6
        )


def test_first_visit_follows_the_prior(road):
    """With Q = 0 everywhere, the first simulation takes the highest-prior root child: (0, 0) for
    the crafted prior; with the reference centre (+1 m/s^2 below the speed cap) it is a = +1."""
    planner, _ = plan(road, (50.0, -1.6, 0.0, 8.0), constraints="none", simulations=1, prior="crafted")
    tree = planner.last_tree
    assert np.flatnonzero(tree.visits[1:] > 0)[0] + 1 == root_child(tree, A0, S0)
    planner, _ = plan(
        road,
        (50.0, -1.6, 0.0, 8.0),
        constraints="none",
        simulations=1,
        prior="crafted",
        crafted_centre="reference",
    )
    tree = planner.last_tree
    assert np.flatnonzero(tree.visits[1:] > 0)[0] + 1 == root_child(tree, A0 + 2, S0)


def test_extraction_by_q_and_by_visits(road):
    planner, _ = plan(road, (50.0, -1.6, 0.0, 8.0), [AgentSpec("car", 100.0, -1.6, 0.0, 0.0)])
    tree = planner.last_tree
    first = int(tree.chosen[0])
    kids = tree.children(0)
    kids = kids[tree.visits[kids] > 0]
    assert tree.q[first] == tree.q[kids].max()
    by_visits = tree.extract("visits")
    assert tree.visits[by_visits[0]] == tree.visits[kids].max()


def test_greedy_first_descent_stops_early_on_a_free_road(road):
    """Reference option: on an empty road the argmax-prior descent reaches 8 s without failure,
    so the search stops after 8 simulations (one per level)."""
    planner, trajectory = plan(road, (50.0, -1.6, 0.0, 8.0), greedy_first=True)
    tree = planner.last_tree
    assert tree.simulations == 8
    assert len(tree.chosen) == 8 and tree.cause[tree.chosen[-1]] == CAUSE_HORIZON
    assert trajectory.x[-1] > 50.0 + 8.0 * 7.0


def test_same_seed_same_tree(road):
    agents = [
        AgentSpec("car", 80.0, -1.6, 0.0, 3.0),
        AgentSpec("ped", 70.0, 1.0, -np.pi / 2, 1.0, kind=AgentKind.PEDESTRIAN),
    ]
    a, ta = plan(road, (50.0, -1.6, 0.0, 8.0), agents, seed=3)
    b, tb = plan(road, (50.0, -1.6, 0.0, 8.0), agents, seed=3)
    for name in ("parent", "action", "visits", "q", "prior", "reward", "cause", "chosen"):
        assert np.array_equal(getattr(a.last_tree, name), getattr(b.last_tree, name)), name
    assert np.array_equal(ta.x, tb.x)



@pytest.mark.parametrize("preset", ["paper", "default"])
def test_reused_node_arrays_give_the_tree_of_fresh_ones(road, preset):
    """The search reuses the last search's node arrays (tree._allocate): a tree grown on arrays
    another, different search has just filled equals the tree grown on new arrays."""
    from mbappe.mcts import tree as tree_module

    agents = [AgentSpec("car", 80.0, -1.6, 0.0, 3.0),
              AgentSpec("ped", 70.0, 1.0, -np.pi / 2, 1.0, kind=AgentKind.PEDESTRIAN)]
    other = [AgentSpec("cone", 58.0, -1.6, 0.0, 0.0, kind=AgentKind.STATIC)]
    tree_module._BUFFERS.__dict__.pop("nodes", None)
    fresh, fresh_plan = plan(road, (50.0, -1.6, 0.0, 8.0), agents, preset=preset)
    plan(road, (40.0, -1.0, 0.1, 12.0), other, preset=preset)  # leaves its own values behind
    assert getattr(tree_module._BUFFERS, "nodes", None) is not None
    reused, reused_plan = plan(road, (50.0, -1.6, 0.0, 8.0), agents, preset=preset)
    for name in ("parent", "action", "visits", "q", "prior", "reward", "terms", "cause", "done", "poses",
                 "chosen"):
        assert np.array_equal(getattr(fresh.last_tree, name), getattr(reused.last_tree, name)), name
    assert np.array_equal(fresh_plan.x, reused_plan.x)


def test_trajectory_is_81_poses_over_8_s(road):
    _, trajectory = plan(road, (50.0, -1.6, 0.0, 8.0))
    trajectory.validate()
    assert len(trajectory) == 81 and trajectory.time[0] == 0.0 and trajectory.time[-1] == pytest.approx(8.0)
    assert trajectory.x[0] == pytest.approx(50.0) and trajectory.speed[0] == pytest.approx(8.0)


def test_options_reach_the_planner_and_bad_ones_are_user_errors():
    planner = make_planner(
        "mbappe",
        {
            "prior": "none",
            "constraints": "tree",
            "select": "visits",
            "simulations": 64,
            "c_puct": 1.5,
            "predictor": "constant_velocity",
        },
    )
    assert planner.config.prior == "none" and planner.config.simulations == 64
    assert planner.config.c_puct == 1.5 and planner.config.select == "visits"
    with pytest.raises(MbappeError, match="prior"):
        make_planner("mbappe", {"prior": "magic"})
    with pytest.raises(MbappeError, match="unknown option"):
        make_planner("mbappe", {"simulatons": 10})


def test_an_explicit_predictor_that_cannot_start_is_a_user_error(road):
    planner = MbappePlanner(predictor="learned", predictor_checkpoint="/nonexistent/learned.pt")
    with pytest.raises(MbappeError, match="nonexistent"):
        planner.initialize(scenes.context(road, ("E0",)))


def test_the_word_none_reaches_string_options():
    from mbappe.planning import parse_options

    planner = make_planner("mbappe", parse_options(["prior=none", "constraints=none", "terminal=collision"]))
    assert planner.config.prior == "none" and planner.config.constraints == "none"
    assert not planner.config.node_constraint and not planner.config.tree_constraint
    assert planner.config.terminal_names == ("collision",)


def test_drivable_check_centre_corners_and_margin(road):
    """The ego 1.2 m left of the lane centre (y = -0.4; road edge at y = 0, car 1.8 m wide): its
    left corners stick out 0.5 m (one raster cell). Coasting straight: on the road for the centre
    check, off it for the corner check (-1), on it again when corners may stick out 0.6 m."""
    coast = A0 * 13 + S0
    for options, expected in (
        ({"drivable_check": "centre"}, 0.0),
        ({"drivable_check": "corners"}, -1.0),
        ({"drivable_check": "corners", "drivable_margin": 0.6}, 0.0),
    ):
        planner, _ = plan(road, (50.0, -0.4, 0.0, 8.0), constraints="none", simulations=1, **options)
        tree = planner.last_tree
        assert tree.terms[root_child(tree, coast // 13, coast % 13), 3] == expected, options


def test_lateral_growth_widens_the_ego_against_moving_agents_only():
    """Ego box 4.5 x 1.8 at the origin heading +x; a car and a parked car 2.4 m to its left
    (centre to centre, 0.6 m of clear gap). No overlap as they are; with the ego's half width
    grown by 0.8 m (lateral_growth's cap) the moving car overlaps, the parked one never does."""
    from mbappe.mcts import search as S
    from mbappe.mcts.kernel.geometry import collides

    T = 3
    ag_hl = np.full((2, T), 2.25)
    agents = S.agents_from_rows(
        x=np.zeros((2, T)),
        y=np.full((2, T), 2.4),
        cos=np.ones((2, T)),
        sin=np.zeros((2, T)),
        half_length=ag_hl,
        half_width=np.full(2, 0.9),
        radius=np.hypot(ag_hl, 0.9),
        static=np.array([0, 1], dtype=np.int8),
    )
    parked = agents._replace(static=np.array([1, 1], dtype=np.int8))
    args = (0.0, 0.0, 0.0, 1, 2.25, 0.9, float(np.hypot(2.25, 0.9)))
    assert collides(*args, agents, False, 0.0) == 0
    assert collides(*args, agents, False, S.LATERAL_GROWTH_MAX) == S.CAUSE_COLLISION
    assert collides(*args, parked, False, S.LATERAL_GROWTH_MAX) == 0



def _bending_neighbour(T: int = 12):
    """A car in the lane to the ego's right (2.6 m centre to centre) at 3 m/s whose forecast bends
    towards the ego's line after 0.2 s (a turn with its lane, a forecast's wiggle), reaching 1.2 m
    from it 0.9 s later."""
    from mbappe.mcts import search as S

    i = np.arange(T)
    x = 0.9 + 0.3 * (i - 2)
    y = np.where(i <= 2, -2.6, -2.6 + 1.4 * (i - 2) / 9)
    heading = np.where(i <= 2, 0.0, math.atan2(1.4 / 9, 0.3))
    ag_hl = np.full((1, T), 2.25)
    return S.agents_from_rows(
        x=x[None], y=y[None], cos=np.cos(heading)[None], sin=np.sin(heading)[None],
        half_length=ag_hl, half_width=np.full(1, 0.9), radius=np.hypot(ag_hl, 0.9),
        static=np.zeros(1, dtype=np.int8),
    )


def test_ttc_projection_extends_the_agents_straight_as_the_metric_does():
    """nuPlan's TTC projects the ego and the agents straight at their speeds. The tree's test met
    the agents' forecast poses instead: the ego (at the origin, heading +x, 4 m/s) projected
    0.9 s ahead met the forecast of a neighbour bending towards it, which neither the metric nor
    the cars' lanes say will happen (in a double left turn the neighbour's forecast turns with its
    lane, the ego's straight line does not: the ego braked for it until the logged traffic behind
    drove through it)."""
    from mbappe.mcts.kernel.geometry import collides, collides_projected

    agents = _bending_neighbour()
    hl, hw = 2.25, 0.9
    radius = float(np.hypot(hl, hw))
    ti, ego = 2, (3.6, 0.0, 0.0)
    assert collides(*ego, ti + 9, hl, hw, radius, agents) == 1  # the forecast's pose 0.9 s on
    assert collides_projected(*ego, ti, 0.9, 0.1, hl, hw, radius, agents) == 0  # straight: 2.6 m off
    # a car ahead in the ego's own line, 6 m off at 1 m/s, is met by an ego at 8 m/s within 0.9 s
    ahead = agents._replace(x=(6.0 + 0.1 * np.arange(12))[:, None], y=np.zeros((12, 1)),  # (T, A)
                            cos=np.ones((12, 1)), sin=np.zeros((12, 1)))
    assert collides_projected(8.0 * 0.9, 0.0, 0.0, ti, 0.9, 0.1, hl, hw, radius, ahead) == 1
    # ... a parked object is the collision test's business, not the TTC's
    parked = ahead._replace(static=np.ones(1, dtype=np.int8))
    assert collides_projected(8.0 * 0.9, 0.0, 0.0, ti, 0.9, 0.1, hl, hw, radius, parked) == 0
