"""The closed loop on libsumo with hand-made scenarios (sumo_scenarios.synthetic) on the test nets."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.errors import MbappeError
from mbappe.planners.constant_velocity import ConstantVelocityPlanner
from mbappe.planners.log_replay import LogReplayPlanner
from mbappe.types import DT, AgentKind, Trajectory
from runner.loop.closed_loop import (
    PlannerFailure,
    PlannerTimeout,
    RunConfig,
    collect_observations,
    run_scenario,
)
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171  # 20 history steps + 150 ticks + the final sample
LANE_Y = -1.6  # centreline of E0_0 on the straight net


@pytest.fixture(scope="module")
def follow_scenario(straight_net, tmp_path_factory):
    """Ego accelerating 8 -> 12 m/s from x=20; a lead 40 m ahead at 10 m/s; a follower behind."""
    cache = tmp_path_factory.mktemp("follow")
    ego = track_from_speeds("ego", (20.0, LANE_Y), 0.0, np.linspace(8.0, 12.0, STEPS))
    lead = track_from_speeds("lead", (60.0, LANE_Y), 0.0, np.full(STEPS, 10.0))
    return write_scenario(cache, straight_net, [ego, lead], "ego", ["E0"])


@pytest.fixture(scope="module")
def brake_scenario(straight_net, tmp_path_factory):
    """Ego at 10 m/s from x=60 (log); follower 'f' at 10 m/s with its front 20 m behind the ego's rear."""
    cache = tmp_path_factory.mktemp("brake")
    ego = track_from_speeds("ego", (60.0, LANE_Y), 0.0, np.full(STEPS, 10.0))
    follower = track_from_speeds("f", (35.0, LANE_Y), 0.0, np.full(STEPS, 10.0))
    return write_scenario(cache, straight_net, [ego, follower], "ego", ["E0"])


def _position_error(history):
    merged = history.ego.merge(history.expert, on="tick", suffixes=("", "_expert"))
    return np.hypot(merged["x"] - merged["x_expert"], merged["y"] - merged["y_expert"]).to_numpy()


@pytest.mark.parametrize("agents", ["non-reactive", "reactive"])
def test_log_replay_with_perfect_tracking_reproduces_the_expert(follow_scenario, agents):
    config = RunConfig(controller="perfect", agents=agents)
    history = run_scenario(follow_scenario, LogReplayPlanner(), config)
    error = _position_error(history)
    assert len(error) == 151
    assert error.max() < 0.1
    assert history.ego["tick"].tolist() == list(range(151))
    assert len(history.planner) == 150


def test_log_replay_sampled_as_nuplan_keeps_every_fifth_pose_and_interpolates_between():
    """The default sample_s = 0.5 (nuPlan's LogFuturePlanner: 16 poses over 8 s): the plan holds
    the logged pose at every 0.5 s and the straight line between, across the heading's +-pi wrap
    too; sample_s = 0.1 returns every logged pose."""
    from types import SimpleNamespace

    t = DT * np.arange(200)
    heading = np.pi - 0.2 + 0.05 * t  # crosses +pi at t = 4 s
    expert = Trajectory(time=t, x=np.cos(t), y=t ** 2, heading=np.angle(np.exp(1j * heading)),
                        speed=1.0 + t, acceleration=np.ones_like(t))
    every, sampled = LogReplayPlanner(sample_s=0.1), LogReplayPlanner()
    for planner in (every, sampled):
        planner.initialize(SimpleNamespace(expert=expert))
    obs = SimpleNamespace(tick=7)
    full, plan = every.plan(obs), sampled.plan(obs)
    assert len(plan) == len(full) == 81
    assert np.allclose(plan.x[::5], full.x[::5]) and np.allclose(plan.y[::5], full.y[::5])
    assert np.allclose(plan.x[1:5], full.x[0] + (full.x[5] - full.x[0]) * np.arange(1, 5) / 5)
    assert not np.allclose(plan.y, full.y)  # y = t^2 is not a straight line between samples
    assert np.allclose(np.angle(np.exp(1j * (plan.heading - full.heading))), 0.0, atol=1e-9)  # linear
    with pytest.raises(ValueError, match="sample_s"):
        LogReplayPlanner(sample_s=0.3)


def test_log_replay_with_lqr_stays_close(follow_scenario):
    history = run_scenario(follow_scenario, "log_replay", RunConfig(controller="lqr"))
    error = _position_error(history)
    # The tracker follows the speed 1 s ahead: on a 0.27 m/s^2 ramp it lags a fraction of a metre.
    assert 0.0 < error.mean() < 0.5
    assert error.max() < 1.0
    assert np.abs(history.ego["y"] - LANE_Y).max() < 1e-6  # straight: no lateral error


def test_non_reactive_agents_follow_the_log(follow_scenario):
    history = run_scenario(follow_scenario, "constant_velocity", RunConfig(max_ticks=30))
    lead = history.agents[history.agents["id"] == "lead"].sort_values("tick")
    assert lead["tick"].tolist() == list(range(31))
    # logged: x = 60 + 10 m/s * 0.1 s * (20 + tick)
    assert np.allclose(lead["x"], 60.0 + 1.0 * (20 + lead["tick"]), atol=1e-6)
    assert len(history.ego) == 31


class BrakingPlanner:
    """Decelerate at 4 m/s^2 to a stop straight ahead."""

    name = "braking"

    def initialize(self, context):
        pass

    def plan(self, observation):
        ego = observation.ego
        t = DT * np.arange(81)
        speed = np.maximum(ego.speed - 4.0 * t, 0.0)
        travelled = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * DT)])
        return Trajectory(t, ego.x + travelled * np.cos(ego.heading), ego.y + travelled * np.sin(ego.heading),
                          np.full(81, ego.heading), speed)


def _gap_to_follower(history):
    """Ego rear minus follower front per tick (both 5 m long, same lane, heading +x)."""
    follower = history.agents[history.agents["id"] == "f"].set_index("tick")["x"]
    ego = history.ego.set_index("tick")["x"]
    return (ego - 2.5) - (follower.reindex(ego.index) + 2.5)


def test_reactive_follower_brakes_for_a_braking_ego(brake_scenario):
    config = RunConfig(controller="perfect", agents="reactive")
    history = run_scenario(brake_scenario, BrakingPlanner(), config)
    gap = _gap_to_follower(history)
    assert history.ego["speed"].iloc[-1] == 0.0
    assert gap.min() > 0.5  # SUMO's car following keeps a gap
    follower = history.agents[history.agents["id"] == "f"].sort_values("tick")
    assert follower["speed"].iloc[-1] < 0.1  # it stopped behind the ego


def test_cautious_followers_stop_further_back_than_assertive_ones(brake_scenario):
    # reactive:cautious / reactive:assertive give every SUMO-driven vehicle that driver profile
    # (runner.loop.agent_modes.AGENT_PROFILES): minGap 3 m, tau 1.8 s against 1 m, 0.6 s.
    final = {}
    for agents in ("reactive:assertive", "reactive", "reactive:cautious"):
        config = RunConfig(controller="perfect", agents=agents)
        history = run_scenario(brake_scenario, BrakingPlanner(), config)
        gap = _gap_to_follower(history)
        follower = history.agents[history.agents["id"] == "f"].sort_values("tick")
        assert follower["speed"].iloc[-1] < 0.1 and gap.min() > 0.3  # each stops behind the ego
        final[agents] = gap.iloc[-1]
        assert history.agents_mode == agents
    assert final["reactive:assertive"] < final["reactive"] < final["reactive:cautious"]
    assert final["reactive:cautious"] - final["reactive:assertive"] > 1.5


class LaneChangeParameterProbe(BrakingPlanner):
    """Reads the follower's lane-change parameters from SUMO while the scenario runs."""

    def __init__(self):
        self.seen = {}

    def plan(self, observation):
        import libsumo

        if "f" in libsumo.vehicle.getIDList():
            for key in ("lcAssertive", "lcCooperative"):
                self.seen[key] = float(libsumo.vehicle.getParameter("f", f"laneChangeModel.{key}"))
        return super().plan(observation)


def test_driver_profiles_reach_the_lane_change_model_of_each_driven_vehicle(brake_scenario):
    # A vType's generic parameter "laneChangeModel.lcAssertive" is inert (the model reads its
    # vType attributes when the vehicle is created), so the profile sets it on each vehicle.
    probes = {}
    for agents in ("reactive", "reactive:assertive", "reactive:cautious"):
        probes[agents] = LaneChangeParameterProbe()
        run_scenario(brake_scenario, probes[agents], RunConfig(controller="perfect", agents=agents))
    assert probes["reactive"].seen == {"lcAssertive": 1.0, "lcCooperative": 1.0}  # SUMO's defaults
    assert probes["reactive:assertive"].seen == {"lcAssertive": 5.0, "lcCooperative": 0.1}
    assert probes["reactive:cautious"].seen == {"lcAssertive": 0.5, "lcCooperative": 1.0}


def test_non_reactive_follower_replays_into_the_braking_ego(brake_scenario):
    history = run_scenario(brake_scenario, BrakingPlanner(), RunConfig(controller="perfect"))
    gap = _gap_to_follower(history)
    assert gap.iloc[0] == pytest.approx(20.0)
    # ego stops after 12.5 m (10^2 / 2 / 4); the follower keeps 10 m/s: it overlaps the ego
    assert gap.min() < -5.0
    follower = history.agents[history.agents["id"] == "f"]
    assert np.allclose(follower["speed"], 10.0)


def test_collect_observations_on_the_expert(follow_scenario):
    observations = collect_observations(follow_scenario, ticks=[0, 50])
    assert [o.tick for o in observations] == [0, 50]
    obs = observations[1]
    assert obs.time == pytest.approx(5.0)
    assert obs.agents.ids.tolist() == ["lead"]
    assert obs.agents.valid.shape == (1, 21) and obs.agents.valid.all()
    # lead at tick 50 - k: x = 60 + (70 - k); history oldest first
    assert obs.agents.x[0, -1] == pytest.approx(130.0)
    assert obs.agents.x[0, 0] == pytest.approx(110.0)
    assert obs.ego_history.shape == (21, 4)
    assert obs.ego_history[-1, 0] == pytest.approx(obs.ego.x)
    assert obs.route_edges == ("E0",)
    assert obs.agents.kind[0] == AgentKind.VEHICLE
    with pytest.raises(MbappeError, match="outside"):
        collect_observations(follow_scenario, ticks=[500])


def test_observation_radius_drops_far_agents(follow_scenario):
    history_far = collect_observations(follow_scenario, ticks=[0])[0]
    assert history_far.agents.num_agents == 1
    from runner.loop.closed_loop import ClosedLoop

    loop = ClosedLoop(follow_scenario, RunConfig(radius=10.0))
    try:
        loop.start()
        assert loop.observation().agents.num_agents == 0  # lead is 40 m ahead
    finally:
        loop.close()


class _Raises(ConstantVelocityPlanner):
    def plan(self, observation):
        if observation.tick == 3:
            raise ValueError("boom")
        return super().plan(observation)


class _NaN(ConstantVelocityPlanner):
    def plan(self, observation):
        traj = super().plan(observation)
        traj.x[5] = np.nan
        return traj


class _WrongShape(ConstantVelocityPlanner):
    def plan(self, observation):
        traj = super().plan(observation)
        return Trajectory(traj.time, traj.x[:-1], traj.y, traj.heading, traj.speed)


class _Slow(ConstantVelocityPlanner):
    def plan(self, observation):
        import time

        time.sleep(0.3)
        return super().plan(observation)


@pytest.mark.parametrize(("planner", "message"), [(_Raises(), "planner raised at tick 3: ValueError: boom"),
                                                  (_NaN(), "non-finite"), (_WrongShape(), "shape")])
def test_planner_faults_are_reported(follow_scenario, planner, message):
    with pytest.raises(PlannerFailure, match=message):
        run_scenario(follow_scenario, planner, RunConfig(max_ticks=10))


def test_planner_timeout(follow_scenario):
    with pytest.raises(PlannerTimeout, match="0.1 s time limit at tick 0"):
        run_scenario(follow_scenario, _Slow(), RunConfig(max_ticks=3, planner_timeout=0.1))


def test_lights_per_link_follow_the_log(junction_net, tmp_path):
    from mbappe.map.roadmap import RoadMap

    road_map = RoadMap.load(junction_net)
    links = road_map.tls_links("C")
    lane_y = float(road_map.lanes["west_in_1"].shape[-1][1])
    ego = track_from_speeds("ego", (-80.0, lane_y), 0.0, np.full(STEPS, 5.0))
    # west_in_1 -> east_out_1 is link 10: green for the first 25 log steps (ticks -20..4), then red
    states = ["r" * 10 + ("G" if step < 25 else "r") + "r" * (len(links) - 11) for step in range(STEPS)]
    scenario = write_scenario(tmp_path, junction_net, [ego], "ego", ["west_in", "east_out"],
                              lights={"C": states})
    observations = collect_observations(scenario, ticks=[4, 5])
    for obs, expected in zip(observations, ["G", "r"], strict=True):
        assert obs.lights.state.shape == (len(links),)
        row = np.nonzero((obs.lights.from_lane == "west_in_1") & (obs.lights.to_lane == "east_out_1"))[0]
        assert obs.lights.state[row].tolist() == [expected]
        assert obs.lights.via_lane[row].tolist() == [":C_10_0"]
    history = run_scenario(scenario, "constant_velocity", RunConfig(max_ticks=6))
    lights = history.lights
    link = lights[(lights["from_lane"] == "west_in_1") & (lights["to_lane"] == "east_out_1")]
    assert link["state"].tolist() == ["G"] * 5 + ["r"] * 2  # ticks 0..6


def test_reactive_lights_start_in_the_logged_phase(junction_net, tmp_path):
    """The net's static program starts with phase 0 (north-south red); the log shows phase 3
    (north-south green, 37 s) since 2 s before the start: SUMO's program must continue it."""
    import libsumo

    from mbappe.map.roadmap import RoadMap

    road_map = RoadMap.load(junction_net)
    lane_y = float(road_map.lanes["west_in_1"].shape[-1][1])
    ego = track_from_speeds("ego", (-80.0, lane_y), 0.0, np.full(STEPS, 1.0))
    libsumo.start(["sumo", "-n", junction_net, "--no-step-log", "true"])
    try:
        phases = [p.state for p in libsumo.trafficlight.getAllProgramLogics("C")[0].phases]
    finally:
        libsumo.close()
    states = [phases[3]] * STEPS
    scenario = write_scenario(tmp_path, junction_net, [ego], "ego", ["west_in", "east_out"],
                              lights={"C": states})
    history = run_scenario(scenario, "constant_velocity", RunConfig(agents="reactive", max_ticks=20))
    link0 = history.lights[history.lights["from_lane"] == "north_in_1"].groupby("tick")["state"].first()
    assert phases[0][0] == "r" and phases[3][0] == "g"
    assert set(link0.tolist()) == {"g"}  # ticks 0..20 stay in the logged phase
