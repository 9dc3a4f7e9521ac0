"""Constant velocity, oracle and the ego prior action: behaviour on hand-made inputs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from mbappe.errors import MbappeError
from mbappe.predictors.base import make_predictor
from mbappe.predictors.ego_prior import ego_prior_action
from mbappe.types import (
    AgentKind,
    AgentsHistory,
    EgoState,
    Observation,
    PlannerContext,
    TrafficLights,
    Trajectory,
    VehicleParameters,
)

H = 21


def observation_with(agents: list[dict], tick: int = 0, road_map=None, ego=(0.0, 0.0, 0.0, 0.0)):
    """An observation whose agents move at constant velocity along their heading over the
    2 s history; each dict: id, kind, x, y, heading, speed (current state)."""
    back = 0.1 * np.arange(-(H - 1), 1)  # (H,) times relative to now
    n = len(agents)

    def column(key):
        return np.array([a[key] for a in agents], dtype=float).reshape(n)

    x0, y0, h0, v0 = column("x"), column("y"), column("heading"), column("speed")
    hist = AgentsHistory(
        ids=np.array([a["id"] for a in agents], dtype=object).reshape(n),
        kind=np.array([a.get("kind", AgentKind.VEHICLE) for a in agents], dtype=np.int8).reshape(n),
        length=np.full(n, 4.5), width=np.full(n, 1.8),
        x=x0[:, None] + (v0 * np.cos(h0))[:, None] * back[None, :],
        y=y0[:, None] + (v0 * np.sin(h0))[:, None] * back[None, :],
        heading=np.repeat(h0[:, None], H, axis=1), speed=np.repeat(v0[:, None], H, axis=1),
        valid=np.ones((n, H), dtype=bool))
    ex, ey, eh, ev = ego
    ego_history = np.stack([ex + ev * math.cos(eh) * back, ey + ev * math.sin(eh) * back,
                            np.full(H, eh), np.full(H, ev)], axis=1)
    return Observation(tick=tick, time=0.1 * tick, ego=EgoState(0.1 * tick, ex, ey, eh, ev),
                       ego_history=ego_history, agents=hist, lights=TrafficLights.empty(),
                       route_edges=(), goal=np.zeros(3), road_map=road_map)


# --- ego prior action -------------------------------------------------------------------------

def _trajectory(speeds: np.ndarray, yaw_rates: np.ndarray) -> np.ndarray:
    """(T, 4) future from per-step speeds and yaw rates, integrated at 0.1 s from the origin."""
    heading = np.cumsum(yaw_rates * 0.1)
    x = np.cumsum(speeds * np.cos(heading) * 0.1)
    y = np.cumsum(speeds * np.sin(heading) * 0.1)
    return np.stack([x, y, heading, speeds], axis=1)


def test_ego_prior_straight_constant_speed_is_zero_action():
    future = _trajectory(np.full(80, 8.0), np.zeros(80))
    accel, steering = ego_prior_action(future, current_speed=8.0, wheelbase=3.0, dt=0.1)
    assert accel == pytest.approx(0.0, abs=1e-12)
    assert steering == pytest.approx(0.0, abs=1e-12)


def test_ego_prior_accelerating_one_metre_per_second_squared():
    speeds = 5.0 + 1.0 * 0.1 * np.arange(1, 81)  # v(t) = 5 + t
    accel, steering = ego_prior_action(_trajectory(speeds, np.zeros(80)), 5.0, 3.0, 0.1)
    assert accel == pytest.approx(1.0, abs=1e-9)
    assert steering == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("radius, sign", [(20.0, 1.0), (50.0, -1.0)])
def test_ego_prior_circle_gives_atan_wheelbase_over_radius(radius, sign):
    speed, wheelbase = 10.0, 3.0
    future = _trajectory(np.full(80, speed), np.full(80, sign * speed / radius))
    accel, steering = ego_prior_action(future, speed, wheelbase, 0.1)
    assert accel == pytest.approx(0.0, abs=1e-12)
    assert steering == pytest.approx(sign * math.atan(wheelbase / radius), rel=1e-9)


def test_ego_prior_at_rest_has_straight_wheels_and_rejects_bad_shapes():
    future = np.zeros((80, 4))
    future[:, 2] = np.linspace(0, 0.5, 80)  # heading noise of a car at rest
    assert ego_prior_action(future, 0.0, 3.0) == (0.0, 0.0)
    with pytest.raises(MbappeError):
        ego_prior_action(np.zeros((80, 2)), 0.0, 3.0)


# --- constant velocity ------------------------------------------------------------------------

def test_constant_velocity_moves_along_heading_and_static_stays():
    obs = observation_with([
        dict(id="car", x=10.0, y=5.0, heading=math.pi / 2, speed=4.0),
        dict(id="cone", kind=AgentKind.STATIC, x=1.0, y=1.0, heading=0.0, speed=3.0),
    ])
    pred = make_predictor("constant_velocity").predict(obs, num_steps=80)
    assert pred.x.shape == (2, 80)
    assert pred.x[0, -1] == pytest.approx(10.0, abs=1e-9)
    assert pred.y[0, -1] == pytest.approx(5.0 + 4.0 * 8.0)
    assert pred.y[0, 9] == pytest.approx(5.0 + 4.0 * 1.0)
    assert np.allclose(pred.x[1], 1.0) and np.allclose(pred.speed[1], 0.0)


# --- oracle -----------------------------------------------------------------------------------

def _logged_window(num_ticks: int = 150) -> pd.DataFrame:
    """car_a drives east at 5 m/s and brakes at tick 40; car_b leaves the log at tick 60."""
    rows = []
    x = 0.0
    for tick in range(-20, num_ticks + 1):
        speed = 5.0 if tick < 40 else max(0.0, 5.0 - 0.5 * (tick - 40) * 0.1 * 10)
        x += speed * 0.1
        rows.append(dict(tick=tick, id="car_a", kind=0, x=x, y=0.0, heading=0.0, speed=speed))
        if tick <= 60:
            rows.append(dict(tick=tick, id="car_b", kind=0, x=0.0, y=2.0 * tick * 0.1,
                             heading=math.pi / 2, speed=2.0))
    return pd.DataFrame(rows)


def _context(logged: pd.DataFrame) -> PlannerContext:
    t = 0.1 * np.arange(151)
    expert = Trajectory(time=t, x=3.0 * t, y=np.zeros_like(t), heading=np.zeros_like(t),
                        speed=np.full_like(t, 3.0))
    return PlannerContext(scenario_id="s", road_map=None, route_edges=(), vehicle=VehicleParameters(),
                          expert=expert, logged_agents=logged)


def test_oracle_is_exact_where_logged_and_constant_velocity_after():
    logged = _logged_window()
    oracle = make_predictor("oracle")
    oracle.initialize(_context(logged))
    tick = 30
    now = logged[logged.tick == tick].set_index("id")
    obs = observation_with([
        dict(id="car_b", x=now.x["car_b"], y=now.y["car_b"], heading=math.pi / 2, speed=2.0),
        dict(id="car_a", x=now.x["car_a"], y=now.y["car_a"], heading=0.0, speed=5.0),
        dict(id="unknown", x=50.0, y=50.0, heading=math.pi, speed=1.0),
    ], tick=tick)
    pred = oracle.predict(obs, num_steps=80)
    a = logged[(logged.id == "car_a") & (logged.tick > tick) & (logged.tick <= tick + 80)]
    assert np.array_equal(pred.x[1], a.x.to_numpy()) and np.array_equal(pred.speed[1], a.speed.to_numpy())
    # car_b is logged up to tick 60 (step 30 of the prediction), then continues at 2 m/s north.
    assert pred.y[0, 29] == pytest.approx(2.0 * 6.0)
    assert pred.y[0, 79] == pytest.approx(2.0 * 6.0 + 2.0 * 5.0)
    assert pred.x[2, 79] == pytest.approx(50.0 - 8.0)
    # The ego future is the expert's, from tick 31 on: 3 m/s east.
    assert pred.ego.shape == (80, 4)
    assert pred.ego[0, 0] == pytest.approx(3.0 * 3.1) and pred.ego[-1, 0] == pytest.approx(3.0 * 11.0)


def test_oracle_without_log_is_constant_velocity():
    oracle = make_predictor("oracle")
    oracle.initialize(_context(None))
    obs = observation_with([dict(id="a", x=0.0, y=0.0, heading=0.0, speed=2.0)], tick=140)
    pred = oracle.predict(obs, num_steps=20)
    assert pred.x[0, -1] == pytest.approx(4.0)
    # The expert ends at tick 150: after it, the ego keeps the last logged speed.
    assert pred.ego[-1, 0] == pytest.approx(3.0 * 15.0 + 3.0 * 1.0)
