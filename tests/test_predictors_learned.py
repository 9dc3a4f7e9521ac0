"""The learned predictor: features in the ego frame, the frame round trip, the checkpoint
errors, and one short training epoch on a tiny synthetic split (so the training path cannot rot)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_predictors import observation_with

from mbappe.errors import MbappeError
from mbappe.predictors.base import make_predictor
from mbappe.predictors.features import encode_scene, lane_light_states
from mbappe.predictors.learned import LearnedPredictor, load_model
from mbappe.predictors.logs import LogSource, LogTracks
from mbappe.predictors.model import ModelConfig, MultiAgentPredictor
from mbappe.predictors.synthetic import write_synthetic_log
from mbappe.predictors.train import save_checkpoint, split_logs, train
from mbappe.types import TrafficLights


def test_features_are_in_the_ego_frame():
    # Ego at (100, 50) heading north; an agent 10 m ahead of it, also heading north, at 5 m/s.
    obs = observation_with([dict(id="a", x=100.0, y=60.0, heading=math.pi / 2, speed=5.0),
                            dict(id="far", x=500.0, y=50.0, heading=0.0, speed=1.0)],
                           ego=(100.0, 50.0, math.pi / 2, 3.0))
    scene = encode_scene(obs, max_agents=4, max_lanes=8, agent_radius=60.0)
    assert scene.agent_mask.tolist() == [True, True, False, False]  # 'far' is out of range
    assert scene.agent_rows.tolist() == [-1, 0, -1, -1]
    current = scene.agent_points[1, -1]
    assert current[:2] == pytest.approx([10.0 / 20.0, 0.0], abs=1e-6)  # x ahead, scaled by 20 m
    assert current[2:5] == pytest.approx([1.0, 0.0, 0.5], abs=1e-6)  # cos, sin of 0 rad, 5 m/s / 10
    # 2 s ago the agent was 10 m further back: on the ego itself.
    assert scene.agent_points[1, 0, :2] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert scene.agent_state[0] == pytest.approx([0.0, 0.0, 0.0, 3.0])
    assert scene.agent_attrs[0, 4] == 1.0 and scene.agent_attrs[1, 0] == 1.0  # ego, vehicle


def test_lane_light_states_mark_via_and_incoming_lanes():
    lights = TrafficLights(np.array(["in_0", "in_0"], dtype=object), np.array([":c_0", ":c_1"], dtype=object),
                           np.array(["out_0", "left_0"], dtype=object), np.array(["G", "r"], dtype=object))
    obs = observation_with([])
    obs = type(obs)(**{**obs.__dict__, "lights": lights})
    states = lane_light_states(obs)
    assert states["in_0"].tolist() == [1.0, 1.0, 0.0, 1.0]  # straight green, left red
    assert states[":c_0"].tolist() == [1.0, 1.0, 0.0, 0.0]
    assert states[":c_1"].tolist() == [1.0, 0.0, 0.0, 1.0]


def _zero_head_checkpoint(path):
    """A model whose head outputs 0: its prediction is its anchor, lane following (constant
    velocity without a map)."""
    model = MultiAgentPredictor(ModelConfig())
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.zero_()
    return save_checkpoint(model, path, {"train_logs": []})


def test_learned_with_a_zero_head_is_constant_velocity_in_map_coordinates(tmp_path):
    checkpoint = _zero_head_checkpoint(tmp_path / "zero.pt")
    obs = observation_with([dict(id="a", x=110.0, y=40.0, heading=2.0, speed=6.0),
                            dict(id="b", x=80.0, y=45.0, heading=-0.5, speed=2.0)],
                           ego=(100.0, 50.0, 0.7, 3.0))
    learned = LearnedPredictor(str(checkpoint))
    pred = learned.predict(obs, num_steps=80)
    cv = make_predictor("constant_velocity").predict(obs, num_steps=80)
    assert np.allclose(pred.x, cv.x, atol=1e-4) and np.allclose(pred.y, cv.y, atol=1e-4)
    assert np.allclose(pred.speed, cv.speed, atol=1e-3)
    assert pred.ego[-1, :2] == pytest.approx([100 + 24 * math.cos(0.7), 50 + 24 * math.sin(0.7)], abs=1e-4)


def test_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(MbappeError, match="missing.pt"):
        load_model(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"model_version": "something-else", "config": {}, "state_dict": {}}, other)
    with pytest.raises(MbappeError, match="other.pt.*model version"):
        load_model(other)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(MbappeError, match="junk.pt"):
        load_model(junk)


def test_train_one_short_epoch_on_a_tiny_split_is_deterministic(tmp_path, junction_net):
    sources = [LogSource(f"synthetic{i}", str(write_synthetic_log(junction_net, tmp_path / f"log{i}",
                                                                  seed=i, steps=300)), junction_net)
               for i in range(3)]
    train_logs, held_out = split_logs(sources)
    assert len(held_out) >= 1 and not {s.log_id for s in held_out} & {s.log_id for s in train_logs}
    runs = []
    for name in ("a.pt", "b.pt"):
        record = train(train_logs, tmp_path / name, epochs=1, seed=3, max_samples=48, batch_size=16,
                       stride=20, held_out_sources=held_out, progress=False)
        runs.append(torch.load(tmp_path / name, weights_only=True))
    assert record["samples"] == 48 and record["train_logs"] == [s.log_id for s in train_logs]
    assert np.isfinite(record["history"][0]["held_out_ade"])
    for key, value in runs[0]["state_dict"].items():
        assert torch.equal(value, runs[1]["state_dict"][key]), key
    # The trained checkpoint loads and predicts every agent and the ego on a held-out log.
    tracks = LogTracks(held_out[0])
    ego_id = str(tracks.vehicles_at(100)[0])
    obs, _ = tracks.observation(100, ego_id)
    pred = LearnedPredictor(str(tmp_path / "a.pt")).predict(obs)
    assert pred.x.shape == (obs.agents.num_agents, 80) and pred.ego.shape == (80, 4)
    assert np.all(np.isfinite(pred.x)) and np.all(np.isfinite(pred.ego))


def test_learned_with_a_zero_head_follows_the_lane_like_its_anchor(tmp_path):
    from test_predictors_lane_following import curve_map

    checkpoint = _zero_head_checkpoint(tmp_path / "zero.pt")
    obs = observation_with([dict(id="car", x=90.0, y=0.5, heading=0.0, speed=10.0)],
                           road_map=curve_map(), ego=(50.0, 0.0, 0.0, 5.0))
    pred = LearnedPredictor(str(checkpoint)).predict(obs, num_steps=80)
    lane = make_predictor("lane_following").predict(obs, num_steps=80)
    assert np.allclose(pred.x, lane.x, atol=1e-3) and np.allclose(pred.y, lane.y, atol=1e-3)
    # The ego's anchor too: 40 m along A_0 at 5 m/s in 8 s.
    assert pred.ego[-1, :2] == pytest.approx([90.0, 0.0], abs=1e-3)


def test_features_accept_a_short_history_as_unobserved_old_samples():
    obs = observation_with([dict(id="a", x=10.0, y=0.0, heading=0.0, speed=5.0)])
    a = obs.agents
    short = type(a)(ids=a.ids, kind=a.kind, length=a.length, width=a.width, x=a.x[:, -5:], y=a.y[:, -5:],
                    heading=a.heading[:, -5:], speed=a.speed[:, -5:], valid=a.valid[:, -5:])
    obs = type(obs)(**{**obs.__dict__, "agents": short, "ego_history": obs.ego_history[-3:]})
    scene = encode_scene(obs, max_agents=4, max_lanes=4)
    # 5 samples at 10 Hz -> the last 3 of the 11 points at 5 Hz are observed (t = -0.4, -0.2, 0 s).
    assert scene.agent_point_mask[1].tolist() == [False] * 8 + [True] * 3
    assert scene.agent_point_mask[0].tolist() == [False] * 9 + [True] * 2
    assert scene.agent_points[1, -1, 0] == pytest.approx(10.0 / 20.0)
