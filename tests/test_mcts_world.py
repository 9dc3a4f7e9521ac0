"""The per-tick world model: raster bits, lanes behind a red signal, agents at 81 times."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.mcts.scenes import AgentSpec
from mbappe.mcts.world import build_world
from mbappe.predictors.base import Prediction
from mbappe.predictors.constant_velocity import ConstantVelocityPredictor
from mbappe.types import AgentKind, AgentsHistory

ROUTE = ("west_in", "east_out")


def world_of(obs, margins=False):
    prediction = ConstantVelocityPredictor().predict(obs, 80)
    return build_world(obs, prediction, obs.route_edges, 0.5, 8.0, margins)


def bits(world, x, y):
    ix = int(np.floor((x - world.raster_x0) / world.res))
    iy = int(np.floor((y - world.raster_y0) / world.res))
    return int(world.raster[iy, ix])


@pytest.fixture(scope="module")
def junction(junction_net):
    return RoadMap.load(junction_net)


def test_route_and_drivable_bits(junction):
    """On west_in_1 (y = -1.6): drivable and route. The opposite lane west_out_1 (y = +1.6):
    drivable, not route. The sidewalk (y = -4.2): neither. Through the junction straight on
    (:C_10_0, y = -1.6) and east_out_1: route."""
    world = world_of(scenes.observation(junction, (-40.0, -1.6, 0.0, 8.0), ROUTE))
    assert bits(world, -40.0, -1.6) == 3
    assert bits(world, -40.0, 1.6) == 1
    assert bits(world, -40.0, -4.4) == 0
    assert bits(world, 0.0, -1.6) == 3 and bits(world, 30.0, -1.6) == 3
    assert bits(world, -1.6, 30.0) == 1  # north_in_1: drivable, not on this route
    assert world.blocked_lanes == ()


def test_lanes_behind_a_red_signal_become_walls(junction):
    """Red for west_in_1's links: its three junction lanes (:C_9_0 right, :C_10_0 straight,
    :C_11_0 left) lose both bits; the approach lane keeps them. Green for the others only."""
    red = scenes.tls_lights(junction, "C", {"west_in_1": "r"})
    world = world_of(scenes.observation(junction, (-40.0, -1.6, 0.0, 8.0), ROUTE, lights=red))
    assert set(world.blocked_lanes) == {":C_9_0", ":C_10_0", ":C_11_0"}
    assert bits(world, -3.0, -1.6) == 0 and bits(world, 3.0, -1.6) == 0
    assert bits(world, -20.0, -1.6) == 3
    # a red light for another approach does not touch the ego's route
    other = scenes.tls_lights(junction, "C", {"north_in_1": "r"})
    world = world_of(scenes.observation(junction, (-40.0, -1.6, 0.0, 8.0), ROUTE, lights=other))
    assert world.blocked_lanes == () and bits(world, 0.0, -1.6) == 3


def test_an_ego_already_past_the_stop_line_is_not_walled_in(junction):
    red = scenes.tls_lights(junction, "C", "r")
    world = world_of(scenes.observation(junction, (-6.0, -1.6, 0.0, 8.0), ROUTE, lights=red))
    assert ":C_10_0" not in world.blocked_lanes


def test_agents_at_81_times_kinds_and_margins(junction):
    agents = [
        AgentSpec("car", -20.0, -1.6, 0.0, 5.0),
        AgentSpec("cone", -30.0, 1.6, 0.3, 2.0, kind=AgentKind.STATIC),
        AgentSpec("ped", -5.2, -4.0, np.pi / 2, 1.2, kind=AgentKind.PEDESTRIAN),
        AgentSpec("far", 95.0, 95.0, 0.0, 0.0),
    ]
    obs = scenes.observation(junction, (-40.0, -1.6, 0.0, 2.0), ROUTE, agents)
    world = world_of(obs)
    assert list(world.agent_ids) == ["car", "cone", "ped"]  # 'far' is out of reach
    assert world.agent_x.shape == (3, 81)
    assert world.agent_x[0, 0] == pytest.approx(-20.0) and world.agent_x[0, 80] == pytest.approx(20.0)
    assert np.all(world.agent_x[1] == -30.0)  # static objects never move
    assert world.agent_y[2, 10] == pytest.approx(-4.0 + 1.2)
    assert list(world.agent_static) == [0, 1, 0]
    assert world.agent_half_length[0] == pytest.approx(4.5 / 2)
    margins = world_of(obs, margins=True)
    assert margins.agent_half_length[0] == pytest.approx((4.5 + 0.7) / 2)
    assert margins.agent_half_width[0] == pytest.approx((1.8 + 0.3) / 2)
    assert margins.agent_half_length[2] == pytest.approx((0.5 + 0.5) / 2)
    assert margins.agent_half_width[1] == pytest.approx((1.8 + 0.2) / 2)


def test_the_junction_the_route_crosses_is_route_unless_held_by_a_red_light(junction):
    """Straight through C (west_in -> east_out): the junction corner at (-5, -5) is off the
    straight internal lane :C_10_0 (y in [-3.2, 0]) but inside C's shape: route with
    route_junctions, drivable only without; under a red light the junction is held back."""
    obs = scenes.observation(junction, (-40.0, -1.6, 0.0, 8.0), ROUTE)
    prediction = ConstantVelocityPredictor().predict(obs, 80)
    with_junction = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, route_junctions=True)
    lanes_only = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, route_junctions=False)
    assert bits(with_junction, -5.5, -5.0) == 3 and bits(lanes_only, -5.5, -5.0) == 1
    assert bits(with_junction, -1.6, 30.0) == 1  # the north arm stays off the route
    red = scenes.observation(
        junction, (-40.0, -1.6, 0.0, 8.0), ROUTE, lights=scenes.tls_lights(junction, "C", "r")
    )
    held = build_world(red, prediction, ROUTE, 0.5, 8.0, False, route_junctions=True)
    assert bits(held, -5.5, -5.0) == 1 and bits(held, 0.0, -1.6) == 0


def test_centreline_prefers_the_route_connector(junction):
    """Route west_in -> south_out (a right turn at C). Coasting straight into the junction at
    8 m/s from the stop line follows the straight connector :C_10_0 (y = -1.6): measured against
    any lane it is on a centreline (term ~0); measured against the route's right-turn connector
    :C_9_0 it drifts away from it (clearly negative)."""
    from mbappe.planners.mbappe_planner import MbappePlanner

    route = ("west_in", "south_out")
    terms = {}
    for mode in ("route", "all"):
        planner = MbappePlanner(
            predictor="constant_velocity", constraints="none", simulations=1, centreline=mode, preset="paper"
        )
        planner.initialize(scenes.context(junction, route))
        planner.plan(scenes.observation(junction, (-9.0, -1.6, 0.0, 8.0), route))
        tree = planner.last_tree
        kids = tree.children(0)
        coast = int(kids[tree.action[kids] == 6 * 13 + 6][0])
        terms[mode] = tree.terms[coast, 4]
    assert terms["all"] > -0.05
    assert terms["route"] < terms["all"] - 0.2


def test_brake_growth_stretches_a_braking_lead_back_to_its_stop(junction):
    """A lead at 6 m/s braking at 4 m/s^2 (its last 0.2 s of speeds) stops 4.5 m on. The
    constant-velocity forecast puts it 6 m on at 1 s; with brake_growth its box keeps the
    forecast's front and reaches back to where holding the deceleration leaves it (4 m on at
    1 s: 6 - 0.5 * 4 * 1^2), by at most BRAKING_STRETCH_MAX (10 m: at 8 s the forecast is 48 m
    on). A car easing off at 1 m/s^2 and one at constant speed are untouched."""
    specs = [AgentSpec("lead", -20.0, -1.6, 0.0, 6.0), AgentSpec("steady", -30.0, 1.6, np.pi, 5.0),
             AgentSpec("easing", 10.0, 1.6, np.pi, 6.0)]
    agents = scenes.agents_history(specs)
    speed = agents.speed.copy()
    speed[0, -3:] = [6.8, 6.4, 6.0]
    speed[2, -3:] = [6.2, 6.1, 6.0]
    agents = AgentsHistory(agents.ids, agents.kind, agents.length, agents.width, agents.x, agents.y,
                           agents.heading, speed, agents.valid)
    obs = scenes.observation(junction, (-40.0, -1.6, 0.0, 8.0), ROUTE, agents)
    prediction = ConstantVelocityPredictor().predict(obs, 80)
    plain = build_world(obs, prediction, ROUTE, 0.5, 8.0, False)
    grown = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, brake_growth=True)
    assert list(grown.agent_ids) == ["lead", "steady", "easing"]
    hl = 4.5 / 2
    for world in (plain, grown):
        assert world.agent_x[0, 10] + world.agent_half_length_t[0, 10] == pytest.approx(-20.0 + 6.0 + hl)
    assert plain.agent_x[0, 10] - plain.agent_half_length_t[0, 10] == pytest.approx(-20.0 + 6.0 - hl)
    assert grown.agent_x[0, 10] - grown.agent_half_length_t[0, 10] == pytest.approx(-20.0 + 4.0 - hl)
    assert grown.agent_x[0, 80] - grown.agent_half_length_t[0, 80] == pytest.approx(-20.0 + 48.0 - 10.0 - hl)
    for other in (1, 2):
        np.testing.assert_allclose(grown.agent_x[other], plain.agent_x[other])
        np.testing.assert_allclose(grown.agent_half_length_t[other], plain.agent_half_length_t[other])


def test_hedge_keeps_a_car_angling_into_the_lane_where_its_heading_takes_it(junction):
    """A car in the next lane (y = +1.6, 8 m/s) already angled 10 deg towards the ego's lane,
    whose forecast keeps it in its own lane: with hedge_horizon = 2 s it gets a second box on its
    constant-velocity future for 2 s (16 m on at 10 deg: y = 1.6 - 16 sin 10 deg = -1.18 at 2 s,
    inside the ego's lane) that rejoins the forecast after 2 s. A car whose forecast is
    its constant-velocity future gets no second box; hedge_horizon = 0 adds none."""
    angle = np.radians(-10.0)
    specs = [AgentSpec("merging", -30.0, 1.6, angle, 8.0), AgentSpec("steady", -25.0, -1.6, 0.0, 8.0)]
    obs = scenes.observation(junction, (-40.0, -1.6, 0.0, 8.0), ROUTE, scenes.agents_history(specs))
    t = 0.1 * np.arange(1, 81)
    x = np.stack([-30.0 + 8.0 * t, -25.0 + 8.0 * t])
    y = np.stack([np.full(80, 1.6), np.full(80, -1.6)])
    prediction = Prediction(x=x, y=y, heading=np.zeros((2, 80)), speed=np.full((2, 80), 8.0))
    plain = build_world(obs, prediction, ROUTE, 0.5, 8.0, False)
    hedged = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, hedge_horizon=2.0)
    assert list(plain.agent_ids) == ["merging", "steady"]
    assert list(hedged.agent_ids) == ["merging", "steady", "merging"]
    np.testing.assert_allclose(hedged.agent_y[:2], plain.agent_y)
    assert hedged.agent_y[2, 20] == pytest.approx(1.6 + 16.0 * np.sin(angle))
    assert hedged.agent_x[2, 20] == pytest.approx(-30.0 + 16.0 * np.cos(angle))
    assert hedged.agent_cos[2, 20] == pytest.approx(np.cos(angle))
    assert hedged.agent_y[2, 21] == pytest.approx(1.6)  # the forecast again after 2 s


def test_hedge_stopped_follows_where_a_stopped_car_went_not_its_speed(junction):
    """Three cars whose speed reads 0: "shifting", which SUMO moved 0.25 m sideways over the
    last 0.5 s (a lane change at a standstill), "drifting", which stands still while its forecast
    creeps it 1 m forward in 2 s, and "parked", still and forecast still. With hedge_stopped
    (and the 2 s hedge horizon) the first gets a second box that goes on sideways at 0.5 m/s
    (1 m at 2 s), the second one held where it stands; the parked car and every car without
    hedge_stopped get none."""
    specs = [AgentSpec("shifting", -20.0, 1.6, 0.0, 0.0), AgentSpec("drifting", -30.0, -1.6, 0.0, 0.0),
             AgentSpec("parked", -12.0, -1.6, 0.0, 0.0)]
    agents = scenes.agents_history(specs)
    y = agents.y.copy()
    y[0, -6:] = np.linspace(1.35, 1.6, 6)
    agents = AgentsHistory(agents.ids, agents.kind, agents.length, agents.width, agents.x, y,
                           agents.heading, agents.speed, agents.valid)
    obs = scenes.observation(junction, (-40.0, -1.6, 0.0, 0.0), ROUTE, agents)
    t = 0.1 * np.arange(1, 81)
    prediction = Prediction(x=np.stack([np.full(80, -20.0), -30.0 + 0.5 * t, np.full(80, -12.0)]),
                            y=np.stack([np.full(80, 1.6), np.full(80, -1.6), np.full(80, -1.6)]),
                            heading=np.zeros((3, 80)), speed=np.zeros((3, 80)))
    plain = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, hedge_horizon=2.0)
    assert list(plain.agent_ids) == ["shifting", "drifting", "parked"]
    hedged = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, hedge_horizon=2.0, hedge_stopped=True)
    assert list(hedged.agent_ids) == ["shifting", "drifting", "parked", "shifting", "drifting"]
    assert hedged.num_forecast_agents == 3 and plain.num_forecast_agents == 3  # the copies come after
    np.testing.assert_allclose(hedged.agent_y[:3], plain.agent_y)
    assert hedged.agent_y[3, 20] == pytest.approx(1.6 + 1.0)  # on sideways at 0.5 m/s
    assert hedged.agent_x[3, 20] == pytest.approx(-20.0)
    assert hedged.agent_x[4, 20] == pytest.approx(-30.0)  # held where it stands
    assert hedged.agent_x[4, 21] == pytest.approx(-30.0 + 0.5 * 2.1)  # the forecast again after 2 s


def test_hedge_turn_leaves_a_car_on_a_bend_unhedged(junction):
    """An oncoming car on a bend (radius 20 m at 5 m/s: turning 0.25 rad/s over its whole
    history), forecast along the bend. Its straight line leaves the bend by about v^2 t^2 / 2R =
    2.5 m in 2 s (into the next lane): hedged. With ``hedge_turn`` its turn rate explains the
    forecast (the arc it drives is the bend): no copy. A car angling off a straight lane (heading
    0.2 rad off its forecast, not turning) is hedged either way, on the same straight line."""
    radius, speed, centre = 20.0, 5.0, (-20.0, 21.6)
    rate = speed / radius

    def bend(times):  # clockwise about the centre, at the bottom of the circle (heading west) at t = 0
        phase = -0.5 * np.pi - rate * times
        return (centre[0] + radius * np.cos(phase), centre[1] + radius * np.sin(phase), np.pi - rate * times)

    specs = [AgentSpec("bend", -20.0, 1.6, np.pi, speed), AgentSpec("angling", -30.0, -4.8, 0.2, speed)]
    agents = scenes.agents_history(specs)
    x, y, h = agents.x.copy(), agents.y.copy(), agents.heading.copy()
    x[0], y[0], h[0] = bend(0.1 * np.arange(1 - x.shape[1], 1))
    agents = AgentsHistory(agents.ids, agents.kind, agents.length, agents.width, x, y, h, agents.speed,
                           agents.valid)
    obs = scenes.observation(junction, (-60.0, -1.6, 0.0, 0.0), ROUTE, agents)
    t = 0.1 * np.arange(1, 81)
    bx, by, bh = bend(t)
    prediction = Prediction(x=np.stack([bx, -30.0 + speed * t]), y=np.stack([by, np.full(80, -4.8)]),
                            heading=np.stack([bh, np.zeros(80)]), speed=np.full((2, 80), speed))
    straight = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, hedge_horizon=2.0)
    assert list(straight.agent_ids) == ["bend", "angling", "bend", "angling"]
    turning = build_world(obs, prediction, ROUTE, 0.5, 8.0, False, hedge_horizon=2.0, hedge_turn=True)
    assert list(turning.agent_ids) == ["bend", "angling", "angling"]
    off = np.hypot(straight.agent_x[2, 20] - bx[19], straight.agent_y[2, 20] - by[19])
    assert off == pytest.approx(2.5, abs=0.15)  # the chord's distance from the arc at 2 s
    np.testing.assert_allclose(turning.agent_x[2], straight.agent_x[3])
    np.testing.assert_allclose(turning.agent_y[2], straight.agent_y[3])


def test_slivers_between_route_lane_polygons_stay_route(junction_net, tmp_path, monkeypatch):
    """Lane polygons drawn one by one need not meet: on the imported cities (internal lanes
    redrawn smooth) slivers of a few decimetres were left between neighbours and at joints, and a
    branch through one was off its route, so the tree braked in the middle of a green left turn.
    Here every lane polygon is shrunk by 0.5 m (gaps up to 1 m where the junction lane meets the
    roads) and the junction is not route as a whole (the default's ``route_junctions=false``):
    along the route's lane, straight through the junction, every cell is still route."""
    import shutil

    import shapely

    net = tmp_path / "junction.net.xml"
    shutil.copy(junction_net, net)
    road_map = RoadMap.load(str(net))
    whole = RoadMap.lane_polygon
    monkeypatch.setattr(RoadMap, "lane_polygon",
                        lambda self, lane_id: shapely.buffer(whole(self, lane_id), -0.5))
    obs = scenes.observation(road_map, (-40.0, -1.6, 0.0, 8.0), ROUTE)
    prediction = ConstantVelocityPredictor().predict(obs, 80)
    world = build_world(obs, prediction, obs.route_edges, 0.5, 8.0, False, route_junctions=False)
    xs = np.arange(-45.0, 45.0, 0.25)
    off_route = [x for x in xs if bits(world, x, -1.6) != 3]
    assert off_route == []


def test_a_follower_driving_through_the_ego_is_left_out(junction):
    """In a non-reactive replay the logged traffic behind a slower ego drives through it. A car
    overlapping the ego now, going its way at 3 m/s while the ego crawls, is left out with
    ``ignore_followers`` (every branch met it: the tree was doomed and the ego stopped for good);
    a car overlapping it at the ego's own speed, or standing, is kept."""
    ego = (-30.0, -1.6, 0.0, 0.2)

    def kept(speed):
        obs = scenes.observation(junction, ego, ROUTE, [AgentSpec("car", -31.0, -1.6, 0.0, speed)])
        prediction = ConstantVelocityPredictor().predict(obs, 80)
        world = build_world(obs, prediction, obs.route_edges, 0.5, 8.0, False, ignore_followers=True)
        return len(world.agent_ids) == 1

    assert not kept(3.0)
    assert kept(0.2) and kept(0.0)


def test_brake_decel_sets_which_leads_count_as_braking(junction):
    """A lead easing off at 1 m/s^2 (the Wildau leads the learned forecast rolled on too far) is
    not braking at the default threshold (1.5 m/s^2) and is with ``brake_decel`` 0.7: its box
    is then stretched back to where holding 1 m/s^2 stops it."""
    from mbappe.mcts.world import braking_shortfall

    lead = scenes.observation(junction, (-40.0, -1.6, 0.0, 5.0), ROUTE,
                              [AgentSpec("car", -28.0, -1.6, 0.0, 3.0)])
    agents = lead.agents
    agents.speed[:, -3:] = np.array([3.2, 3.1, 3.0])  # -1 m/s^2 over the last 0.2 s
    prediction = ConstantVelocityPredictor().predict(lead, 80)
    ax = np.concatenate([agents.x[:, -1:], prediction.x], axis=1)
    ay = np.concatenate([agents.y[:, -1:], prediction.y], axis=1)
    ah = np.concatenate([agents.heading[:, -1:], prediction.heading], axis=1)
    kind = agents.kind.astype(np.int8)
    assert np.all(braking_shortfall(agents, ax, ay, ah, kind) == 0.0)
    eased = braking_shortfall(agents, ax, ay, ah, kind, brake_decel=0.7)
    # at 8 s: the forecast is 24 m on, holding -1 m/s^2 stops after 4.5 m: the stretch is capped
    assert eased[0, -1] == pytest.approx(10.0)
    assert eased[0, 10] == pytest.approx(3.0 - (3.0 - 0.5), abs=1e-6)  # 1 s: 3.0 m against 2.5 m


def test_a_car_behind_the_ego_on_its_turning_path_is_a_follower():
    """The ego's path turns right through 90 degrees on a 6 m radius, the ego (rear axle) at its
    end heading -90 degrees. A car on the path 7.8 m of arc back, heading along it, is over 2 m to
    the side of the ego's own heading, so only the path finds it a follower; a car as far back but
    crossing the path, one beside the path 3 m off it, and one ahead of the ego are not."""
    from mbappe.mcts.world import followers_on_path

    angle = np.linspace(np.pi / 2, 0.0, 60)  # the arc from (0, 6) to (6, 0) round (0, 0), clockwise
    path = np.stack([6.0 * np.cos(angle), 6.0 * np.sin(angle), angle - np.pi / 2], axis=1)
    back = path[10]  # 7.8 m of arc (75 degrees of the turn) before the ego's rear axle
    x = np.array([back[0], back[0], back[0] + 3.0 * np.cos(back[2] + np.pi / 2), 6.0])
    y = np.array([back[1], back[1], back[1] + 3.0 * np.sin(back[2] + np.pi / 2), -6.0])
    heading = np.array([back[2], back[2] + np.pi / 2, back[2], -np.pi / 2])
    found = followers_on_path(path, x, y, heading, np.full(4, 4.5), 4.6, 1.5)
    assert found.tolist() == [True, False, False, False]
    ego_heading = path[-1, 2]
    lat = -(x[0] - path[-1, 0]) * np.sin(ego_heading) + (y[0] - path[-1, 1]) * np.cos(ego_heading)
    assert abs(lat) > 2.0  # the heading-based test alone would keep it
