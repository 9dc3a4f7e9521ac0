"""The learned predictor: the shipped Urban-Driver-style multi-agent model (see model.py).

Predicts the ego and the nearest ``max_agents - 1`` agents within ``agent_radius``; the other
agents (farther, or past the capacity) get the lane-following prediction."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbappe.errors import MbappeError
from mbappe.predictors.base import Prediction
from mbappe.predictors.features import encode_scene, from_frame, stack_scenes
from mbappe.predictors.lane_following import LaneFollowingPredictor, lane_following_futures
from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext, wrap_angle

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "learned.pt"

_MODELS: dict[tuple[str, float], object] = {}


def load_model(path: str | Path | None = None):
    """The model of a checkpoint (cached per file and mtime). MbappeError naming the file when
    it is missing, unreadable or of another model version."""
    import torch

    from mbappe.predictors.model import MODEL_VERSION, ModelConfig, MultiAgentPredictor

    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.exists():
        raise MbappeError(f"{path}: learned predictor checkpoint missing (train one with "
                          f"`mbappe predictor train --out {path}`)")
    key = (str(path.resolve()), path.stat().st_mtime)
    if key in _MODELS:
        return _MODELS[key]
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for foreign/corrupt files
        raise MbappeError(f"{path}: not a readable predictor checkpoint: {_load_problem(exc)}") from exc
    version = payload.get("model_version") if isinstance(payload, dict) else None
    if version != MODEL_VERSION:
        raise MbappeError(f"{path}: checkpoint is for model version {version!r}, this code needs "
                          f"{MODEL_VERSION!r} (retrain with `mbappe predictor train`)")
    try:
        model = MultiAgentPredictor(ModelConfig(**payload["config"]))
        model.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise MbappeError(f"{path}: checkpoint does not match the model: {exc}") from exc
    model.eval()
    model.training_record = payload.get("training", {})
    model.checkpoint_path = str(path)
    model.checkpoint_sha256 = checkpoint_sha256(path)
    _MODELS[key] = model
    return model


def checkpoint_sha256(path: str | Path) -> str:
    """sha256 (16 hex) of a checkpoint file: what run.json and the rows record of the weights a
    run used, so ``--resume`` with other weights is refused."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _load_problem(exc: Exception) -> str:
    """What went wrong, without torch's advice to retry with ``weights_only=False`` (that would run
    whatever code the file holds: never the right advice for a file of unknown origin)."""
    import pickle

    text = str(exc)
    if isinstance(exc, pickle.UnpicklingError) or "weights_only" in text:
        marker = "WeightsUnpickler error:"
        detail = text.split(marker, 1)[1].strip() if marker in text else ""
        detail = detail.splitlines()[0].split(". Please use")[0].strip() if detail else ""
        return ("it holds data other than tensors, or is corrupt" + (f" ({detail})" if detail else "")
                + "; only checkpoints written by `mbappe predictor train` load")
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


class LearnedPredictor:
    name = "learned"

    def __init__(self, checkpoint: str | None = None, max_agents: int | None = None,
                 agent_radius: float = 60.0, threads: int = 1) -> None:
        self.checkpoint = checkpoint
        self.model = load_model(checkpoint)
        self.checkpoint_path = self.model.checkpoint_path
        self.checkpoint_sha256 = self.model.checkpoint_sha256
        self.max_agents = int(max_agents or self.model.config.max_agents)
        self.agent_radius = float(agent_radius)
        self.threads = int(threads)
        self._fallback = LaneFollowingPredictor()

    def initialize(self, context: PlannerContext) -> None:
        self._fallback.initialize(context)

    def predict(self, observation: Observation, num_steps: int = PLAN_STEPS) -> Prediction:
        import torch

        torch.set_num_threads(self.threads)
        config = self.model.config
        a = observation.agents
        # Lane following once for every agent: the anchors of the modelled ones, the forecast of
        # the others.
        lane_x, lane_y, lane_h, lane_v = lane_following_futures(
            observation.road_map, a.x[:, -1], a.y[:, -1], a.heading[:, -1], a.speed[:, -1], a.kind,
            max(num_steps, config.future_steps))
        t_model = config.future_steps
        scene = encode_scene(observation, self.max_agents, config.max_lanes, self.agent_radius,
                             future_steps=t_model,
                             lane_futures=(lane_x[:, :t_model], lane_y[:, :t_model], lane_h[:, :t_model]))
        batch = {k: torch.from_numpy(v) for k, v in stack_scenes([scene]).items()}
        with torch.no_grad():
            local = self.model(batch)[0].numpy().astype(float)  # (A, T_model, 3)
        steps = min(num_steps, local.shape[1])
        # Agent frame -> ego frame -> map frame.
        state = scene.agent_state
        ax, ay, ah = from_frame(local[:, :steps, 0], local[:, :steps, 1], local[:, :steps, 2],
                                np.zeros(3))
        cos, sin = np.cos(state[:, 2:3]), np.sin(state[:, 2:3])
        ex = state[:, 0:1] + cos * ax - sin * ay
        ey = state[:, 1:2] + sin * ax + cos * ay
        mx, my, mh = from_frame(ex, ey, ah + state[:, 2:3], scene.origin)
        mh = wrap_angle(mh)
        start = np.stack([np.cos(scene.origin[2]) * state[:, 0] - np.sin(scene.origin[2]) * state[:, 1],
                          np.sin(scene.origin[2]) * state[:, 0] + np.cos(scene.origin[2]) * state[:, 1]],
                         axis=1) + scene.origin[:2]
        xy = np.stack([mx, my], axis=-1)
        speed = np.linalg.norm(np.diff(np.concatenate([start[:, None], xy], axis=1), axis=1), axis=-1) / DT
        if steps < num_steps:  # beyond the model's horizon: constant velocity from its last step
            extra = DT * np.arange(1, num_steps - steps + 1)
            mx = np.concatenate([mx, mx[:, -1:] + speed[:, -1:] * np.cos(mh[:, -1:]) * extra], axis=1)
            my = np.concatenate([my, my[:, -1:] + speed[:, -1:] * np.sin(mh[:, -1:]) * extra], axis=1)
            mh = np.concatenate([mh, np.repeat(mh[:, -1:], len(extra), axis=1)], axis=1)
            speed = np.concatenate([speed, np.repeat(speed[:, -1:], len(extra), axis=1)], axis=1)
        # The agents beyond the model's reach keep their lane-following forecast.
        x, y, h, v = (f[:, :num_steps].copy() for f in (lane_x, lane_y, lane_h, lane_v))
        tokens = np.nonzero(scene.agent_rows >= 0)[0]
        rows = scene.agent_rows[tokens]
        x[rows], y[rows], h[rows], v[rows] = mx[tokens], my[tokens], mh[tokens], speed[tokens]
        ego = np.stack([mx[0], my[0], mh[0], speed[0]], axis=1)
        return Prediction(x=x, y=y, heading=h, speed=v, ego=ego)
