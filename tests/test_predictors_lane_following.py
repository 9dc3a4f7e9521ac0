"""Lane following on a hand-made map (Lane records only) and on the curve fixture net."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from test_predictors import observation_with

from mbappe.map.roadmap import Lane
from mbappe.predictors.base import make_predictor
from mbappe.types import AgentKind


def _lane(lane_id, shape, successors=(), internal=False, crossing=False):
    shape = np.asarray(shape, dtype=float)
    length = float(np.sum(np.linalg.norm(np.diff(shape, axis=0), axis=1)))
    return Lane(id=lane_id, edge_id=lane_id.rsplit("_", 1)[0], index=0, shape=shape, width=3.2,
                speed_limit=13.89, length=length, is_internal=internal, allows_car=not crossing,
                is_crossing=crossing, is_sidewalk=False, successors=tuple(successors), predecessors=())


def curve_map():
    """A_0: (0,0) -> (100,0) east; then two successors: C_0, a quarter circle of radius 50 to the
    left (centre (100, 50)) ending at (150, 50) heading north, followed by N_0 north; and
    S_0 straight on east (100,0) -> (300,0), listed first but C_0 is the only successor of B_0."""
    arc = [(100 + 50 * math.sin(a), 50 - 50 * math.cos(a)) for a in np.linspace(0, math.pi / 2, 200)]
    lanes = [
        _lane("A_0", [(0, 0), (100, 0)], successors=["C_0"]),
        _lane("C_0", arc, successors=["N_0"]),
        _lane("N_0", [(150, 50), (150, 300)]),
        _lane("B_0", [(0, -20), (100, -20)], successors=[":J_0_0", ":J_1_0"]),
        _lane(":J_0_0", [(100, -20), (110, -10), (110, 0)], internal=True),  # left turn
        _lane(":J_1_0", [(100, -20), (120, -20)], internal=True, successors=["E_0"]),  # straight
        _lane("E_0", [(120, -20), (400, -20)]),
    ]
    return SimpleNamespace(lanes={lane.id: lane for lane in lanes})


def test_lane_following_follows_the_curve_and_fades_the_offset():
    obs = observation_with([dict(id="car", x=90.0, y=0.5, heading=0.0, speed=10.0)], road_map=curve_map())
    pred = make_predictor("lane_following").predict(obs, num_steps=80)
    # 80 m travelled: 10 m to the end of A_0, then 70 m into the arc: angle 70 / 50 = 1.4 rad.
    angle = 1.4
    assert pred.x[0, -1] == pytest.approx(100 + 50 * math.sin(angle), abs=0.05)
    assert pred.y[0, -1] == pytest.approx(50 - 50 * math.cos(angle), abs=0.05)
    assert pred.heading[0, -1] == pytest.approx(angle, abs=0.02)
    assert np.allclose(pred.speed, 10.0)
    # After 1 s: x = 100 on A_0, the 0.5 m offset has faded to 0.5 * exp(-0.5).
    assert pred.x[0, 9] == pytest.approx(100.0, abs=0.05)
    assert pred.y[0, 9] == pytest.approx(0.5 * math.exp(-0.5), abs=0.01)


def test_lane_following_prefers_the_straight_successor():
    obs = observation_with([dict(id="car", x=95.0, y=-20.0, heading=0.0, speed=10.0)], road_map=curve_map())
    pred = make_predictor("lane_following").predict(obs, num_steps=30)
    assert pred.x[0, -1] == pytest.approx(125.0, abs=0.05)
    assert pred.y[0, -1] == pytest.approx(-20.0, abs=0.05)


def test_lane_following_keeps_pedestrians_and_wrong_way_cars_at_constant_velocity():
    obs = observation_with([
        dict(id="ped", kind=AgentKind.PEDESTRIAN, x=50.0, y=0.0, heading=math.pi / 2, speed=1.5),
        dict(id="wrong_way", x=50.0, y=0.0, heading=math.pi, speed=10.0),
        dict(id="parked", kind=AgentKind.STATIC, x=60.0, y=0.0, heading=0.0, speed=0.0),
    ], road_map=curve_map())
    pred = make_predictor("lane_following").predict(obs, num_steps=80)
    assert pred.x[0, -1] == pytest.approx(50.0) and pred.y[0, -1] == pytest.approx(12.0)
    assert pred.x[1, -1] == pytest.approx(50.0 - 80.0) and pred.y[1, -1] == pytest.approx(0.0, abs=1e-9)
    assert pred.x[2, -1] == pytest.approx(60.0)


def test_lane_following_on_the_curve_net(curve_net):
    from mbappe.map import RoadMap

    road_map = RoadMap.load(curve_net)
    lane_id = next(lid for lid, lane in road_map.lanes.items()
                   if lane.allows_car and not lane.is_internal and len(lane.shape) > 0)
    shape = np.asarray(road_map.lanes[lane_id].shape, dtype=float)
    d = shape[1] - shape[0]
    obs = observation_with([dict(id="car", x=shape[0, 0], y=shape[0, 1], heading=math.atan2(d[1], d[0]),
                                 speed=10.0)], road_map=road_map)
    pred = make_predictor("lane_following").predict(obs, num_steps=80)
    # Every predicted point lies on a car lane centreline (within 0.3 m): it did not leave the road.
    lanes = [np.asarray(lane.shape, dtype=float) for lane in road_map.lanes.values() if lane.allows_car]
    points = np.stack([pred.x[0], pred.y[0]], axis=1)
    nearest = np.full(len(points), np.inf)
    for shape in lanes:
        a, b = shape[:-1], shape[1:]
        ab = b - a
        t = np.clip(np.einsum("pk,sk->ps", points, ab) - np.einsum("sk,sk->s", a, ab)[None, :], 0, None)
        t = np.clip(t / np.maximum(np.einsum("sk,sk->s", ab, ab), 1e-9)[None, :], 0, 1)
        proj = a[None] + t[..., None] * ab[None]
        nearest = np.minimum(nearest, np.linalg.norm(points[:, None] - proj, axis=2).min(axis=1))
    assert nearest.max() < 0.3
