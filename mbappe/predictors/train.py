"""Training the learned predictor on recorded logs (CPU, deterministic given the seed).

Samples: at every ``stride`` steps of each log, ``egos_per_step`` logged vehicles become the
ego in turn; every selected agent (and the ego) gets its logged 8 s future as the target, in its
own current frame. Split into train / held-out BY LOG (``split_logs``): no window of a held-out
log is ever seen in training."""

from __future__ import annotations

import logging
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mbappe.errors import MbappeError
from mbappe.predictors.features import encode_scene, stack_scenes, to_frame
from mbappe.predictors.logs import LogSource, LogTracks
from mbappe.predictors.model import MODEL_VERSION, ModelConfig, MultiAgentPredictor, trajectory_loss
from mbappe.types import HISTORY_STEPS, PLAN_STEPS

log = logging.getLogger(__name__)

HELD_OUT_EVERY = 5  # one log in five (by a stable hash of its id) is held out


def is_held_out(log_id: str) -> bool:
    return zlib.crc32(log_id.encode()) % HELD_OUT_EVERY == 0


def split_logs(sources: list[LogSource]) -> tuple[list[LogSource], list[LogSource]]:
    """(train, held-out) by log id; at least one log held out when there are two or more."""
    unique = sorted({s.log_id: s for s in sources}.values(), key=lambda s: s.log_id)
    held = [s for s in unique if is_held_out(s.log_id)]
    if not held and len(unique) >= 2:
        held = [min(unique, key=lambda s: zlib.crc32(s.log_id.encode()))]
    held_ids = {s.log_id for s in held}
    return [s for s in unique if s.log_id not in held_ids], held


@dataclass
class TrainingSet:
    batch: dict[str, np.ndarray]  # stacked SceneFeatures fields
    target: np.ndarray  # (S, A, T, 3) x, y, heading in each agent's current frame
    target_valid: np.ndarray  # (S, A, T) bool
    log_ids: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.target.shape[0])


def scene_targets(scene, observation, future, future_steps: int = PLAN_STEPS):
    """(A, T, 3) targets and (A, T) validity of a scene's tokens from the logged futures."""
    a = scene.agent_mask.shape[0]
    target = np.zeros((a, future_steps, 3), dtype=np.float32)
    valid = np.zeros((a, future_steps), dtype=bool)
    e = observation.ego
    tracks = [(0, np.array([e.x, e.y, e.heading]), future.ego[:future_steps],
               future.ego_valid[:future_steps])]
    agents = observation.agents
    for token in np.nonzero(scene.agent_rows >= 0)[0]:
        r = scene.agent_rows[token]
        pose = np.array([agents.x[r, -1], agents.y[r, -1], agents.heading[r, -1]])
        tracks.append((token, pose, future.agents[r, :future_steps], future.agents_valid[r, :future_steps]))
    for token, pose, fut, ok in tracks:
        x, y, h = to_frame(fut[:, 0], fut[:, 1], fut[:, 2], pose)
        target[token] = np.stack([x, y, np.arctan2(np.sin(h), np.cos(h))], axis=1)
        valid[token] = ok
    return target, valid


def build_training_set(sources: list[LogSource], config: ModelConfig, seed: int = 0, stride: int = 10,
                       egos_per_step: int = 2, max_samples: int | None = None,
                       progress: bool = True) -> TrainingSet:
    rng = np.random.default_rng(seed)
    scenes, targets, valids = [], [], []
    for source in tqdm(sources, desc="logs", unit="log", disable=not progress):
        tracks = LogTracks(source)
        for step in range(tracks.first_step + HISTORY_STEPS, tracks.last_step - 10, stride):
            vehicles = np.sort(tracks.vehicles_at(step).astype(str))
            if len(vehicles) == 0:
                continue
            for ego_id in rng.choice(vehicles, size=min(egos_per_step, len(vehicles)), replace=False):
                obs, future = tracks.observation(step, str(ego_id), radius=80.0)
                if future.ego_valid.sum() < 10:
                    continue
                scene = encode_scene(obs, config.max_agents, config.max_lanes,
                                     future_steps=config.future_steps)
                target, valid = scene_targets(scene, obs, future, config.future_steps)
                scenes.append(scene)
                targets.append(target)
                valids.append(valid)
    if not scenes:
        raise MbappeError("no training samples: the logs hold no vehicle with a logged future")
    order = np.arange(len(scenes))
    if max_samples is not None and len(order) > max_samples:
        order = np.sort(rng.choice(order, size=max_samples, replace=False))
    return TrainingSet(stack_scenes([scenes[i] for i in order]), np.stack([targets[i] for i in order]),
                       np.stack([valids[i] for i in order]), sorted({s.log_id for s in sources}))


def _tensors(data: TrainingSet, index: np.ndarray) -> tuple[dict[str, torch.Tensor], torch.Tensor,
                                                             torch.Tensor]:
    batch = {k: torch.from_numpy(v[index]) for k, v in data.batch.items()}
    return batch, torch.from_numpy(data.target[index]), torch.from_numpy(data.target_valid[index])


def evaluate_loss(model: MultiAgentPredictor, data: TrainingSet, batch_size: int = 128) -> dict[str, float]:
    """Mean displacement over valid steps (ADE) and at 8 s (FDE), all tokens; ego ADE apart."""
    model.eval()
    sums = np.zeros(4)
    with torch.no_grad():
        for start in range(0, len(data), batch_size):
            index = np.arange(start, min(start + batch_size, len(data)))
            batch, target, valid = _tensors(data, index)
            error = torch.linalg.vector_norm(model(batch)[..., :2] - target[..., :2], dim=-1)
            sums[0] += float((error * valid).sum())
            sums[1] += float(valid.sum())
            sums[2] += float((error[..., -1] * valid[..., -1]).sum())
            sums[3] += float(valid[..., -1].sum())
    return {"ade": float(sums[0] / max(sums[1], 1)), "fde_8s": float(sums[2] / max(sums[3], 1))}


def anchor_error(data: TrainingSet) -> dict[str, float]:
    """The same figures as ``evaluate_loss`` for the anchor alone (lane following)."""
    error = np.linalg.norm(data.batch["anchor"][..., :2] - data.target[..., :2], axis=-1)
    valid = data.target_valid
    return {"ade": float((error * valid).sum() / max(valid.sum(), 1)),
            "fde_8s": float((error[..., -1] * valid[..., -1]).sum() / max(valid[..., -1].sum(), 1))}


def train(train_sources: list[LogSource], out: str | Path, epochs: int = 4, seed: int = 0,
          config: ModelConfig | None = None, batch_size: int = 64, learning_rate: float = 2e-3,
          threads: int = 1, stride: int = 10, egos_per_step: int = 2, max_samples: int | None = None,
          held_out_sources: list[LogSource] | None = None, command: str = "",
          progress: bool = True) -> dict:
    """Train from scratch and save the checkpoint to ``out``; returns its 'training' record."""
    if not train_sources:
        raise MbappeError("no training logs (the split is empty or every log is held out)")
    config = config or ModelConfig()
    torch.manual_seed(seed)
    torch.set_num_threads(max(1, int(threads)))
    torch.use_deterministic_algorithms(True)
    started = time.perf_counter()
    data = build_training_set(train_sources, config, seed, stride, egos_per_step, max_samples, progress)
    held = (build_training_set(held_out_sources, config, seed + 1, stride * 3, 1, 2000, progress)
            if held_out_sources else None)
    prepared = time.perf_counter() - started
    baseline = {f"held_out_lane_following_{k}": v for k, v in anchor_error(held).items()} if held else {}
    log.info("%d training samples, %d held-out; %s", len(data), len(held) if held else 0, baseline)
    model = MultiAgentPredictor(config)
    optimiser = torch.optim.AdamW(model.parameters(), lr=learning_rate, weight_decay=1e-4)
    steps_per_epoch = max(1, int(np.ceil(len(data) / batch_size)))
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=learning_rate,
                                                   total_steps=epochs * steps_per_epoch, pct_start=0.1)
    rng = np.random.default_rng(seed)
    history = []
    bar = tqdm(total=epochs * steps_per_epoch, desc="train", unit="batch", disable=not progress)
    for epoch in range(epochs):
        model.train()
        order = rng.permutation(len(data))
        total, count = 0.0, 0
        for start in range(0, len(data), batch_size):
            batch, target, valid = _tensors(data, order[start:start + batch_size])
            loss = trajectory_loss(model(batch), target, valid)
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimiser.step()
            schedule.step()
            total += loss.item()
            count += 1
            bar.update(1)
            bar.set_postfix(epoch=epoch + 1, loss=f"{total / count:.3f}")
        record = {"epoch": epoch + 1, "train_loss": total / max(count, 1)}
        if held is not None:
            record.update({f"held_out_{k}": v for k, v in evaluate_loss(model, held).items()})
        history.append(record)
        log.info("epoch %s", record)
    bar.close()
    training = {
        "command": command, "seed": seed, "epochs": epochs, "batch_size": batch_size,
        "learning_rate": learning_rate, "samples": len(data), "stride": stride,
        "egos_per_step": egos_per_step, "train_logs": [s.log_id for s in train_sources],
        "held_out_logs": [s.log_id for s in held_out_sources or []], "history": history,
        "held_out_samples": len(held) if held else 0, **baseline, "prepare_s": round(prepared, 1),
        "total_s": round(time.perf_counter() - started, 1),
        "torch": str(torch.__version__),
    }
    save_checkpoint(model, out, training)
    return training


def save_checkpoint(model: MultiAgentPredictor, out: str | Path, training: dict) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    payload = {"model_version": MODEL_VERSION, "config": model.config.to_dict(), "state_dict": state,
               "training": training}
    tmp = out.with_name(out.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(out)
    return out
