"""The learned multi-agent predictor: Urban Driver (open loop) extended to every agent.

Each polyline (an agent's 2 s history, a lane chunk) is a set of points in the ego frame,
encoded by a PointNet-style block (shared point MLP, max-pool, local+global MLP, max-pool).
Agent and lane tokens then attend to each other (transformer encoder over all tokens, padding
masked). A head maps every agent token (the ego included) to its 8 s future in the agent's own
current frame, as a correction to its lane-following anchor (along / across the anchor's
direction at each step, and a heading offset): the network learns where agents deviate from
"keep the speed along the lane" (stops at lights, queues, turns)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from mbappe.predictors.features import (
    AGENT_ATTR_FEATURES,
    AGENT_POINT_FEATURES,
    LANE_ATTR_FEATURES,
    LANE_POINT_FEATURES,
)
from mbappe.types import DT, PLAN_STEPS

ANCHOR_SAMPLES = 8  # the anchor enters the head at 1, 2, ... 8 s

MODEL_VERSION = "urban-driver-ma-2"


@dataclass(frozen=True)
class ModelConfig:
    d_model: int = 64
    point_width: int = 32  # width of the per-point MLPs (the bulk of the compute)
    heads: int = 4
    layers: int = 2
    head_width: int = 128
    future_steps: int = PLAN_STEPS
    max_agents: int = 24
    max_lanes: int = 48

    def to_dict(self) -> dict:
        return asdict(self)


class PolylineEncoder(nn.Module):
    """PointNet-style: points -> (max-pooled) one vector per polyline.

    The per-polyline attributes and the pooled global feature enter through their own linear
    maps added to the per-point ones (the same as a linear map of the concatenation, without
    materialising the broadcast copies, which dominated the training time)."""

    def __init__(self, point_features: int, attr_features: int, width: int, d: int) -> None:
        super().__init__()
        self.point_in = nn.Linear(point_features, width)
        self.attr_in = nn.Linear(attr_features, width, bias=False)
        self.point_hidden = nn.Linear(width, width)
        self.local = nn.Linear(width, width)
        self.global_in = nn.Linear(width, width, bias=False)
        self.out = nn.Linear(width, d)

    @staticmethod
    def _masked_max(h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        # h >= 0 (after a ReLU): zeroing the masked points leaves the max of the valid ones, and
        # 0 for a polyline with no valid point.
        return (h * mask[..., None]).amax(dim=-2)

    def forward(self, points: torch.Tensor, mask: torch.Tensor, attrs: torch.Tensor) -> torch.Tensor:
        # points (B, K, P, F), mask (B, K, P) float, attrs (B, K, A) -> (B, K, d)
        h = torch.relu(self.point_in(points) + self.attr_in(attrs)[:, :, None, :])
        h = torch.relu(self.point_hidden(h))
        g = self._masked_max(h, mask)
        h = torch.relu(self.local(h) + self.global_in(g)[:, :, None, :])
        return self.out(self._masked_max(h, mask))


class MultiAgentPredictor(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        d = config.d_model
        w = config.point_width
        self.agent_encoder = PolylineEncoder(AGENT_POINT_FEATURES, AGENT_ATTR_FEATURES, w, d)
        self.lane_encoder = PolylineEncoder(LANE_POINT_FEATURES, LANE_ATTR_FEATURES, w, d)
        self.token_type = nn.Embedding(2, d)  # 0 agent, 1 lane
        layer = nn.TransformerEncoderLayer(d, config.heads, 2 * d, dropout=0.0, batch_first=True,
                                           norm_first=True)
        self.attention = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.anchor_in = nn.Linear(ANCHOR_SAMPLES * 3, d)
        self.head = nn.Sequential(nn.Linear(3 * d, config.head_width), nn.ReLU(),
                                  nn.Linear(config.head_width, config.future_steps * 3))
        times = DT * torch.arange(1, config.future_steps + 1, dtype=torch.float32)
        self.register_buffer("times", times, persistent=False)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, A, T, 3): x, y, heading of each agent's future in its own current frame."""
        agent_mask = batch["agent_mask"]
        agents = self.agent_encoder(batch["agent_points"], batch["agent_point_mask"].to(torch.float32),
                                    batch["agent_attrs"])
        lanes = self.lane_encoder(batch["lane_points"], batch["lane_points"].new_ones(
            batch["lane_points"].shape[:3]), batch["lane_attrs"])
        tokens = torch.cat([agents + self.token_type.weight[0], lanes + self.token_type.weight[1]], dim=1)
        padding = ~torch.cat([agent_mask, batch["lane_mask"]], dim=1)
        context = self.norm(self.attention(tokens, src_key_padding_mask=padding))
        num_agents = agents.shape[1]
        anchor = batch["anchor"]  # (B, A, T, 3)
        stride = self.config.future_steps // ANCHOR_SAMPLES
        summary = anchor[:, :, stride - 1::stride][:, :, :ANCHOR_SAMPLES]
        summary = torch.cat([summary[..., :2] / 20.0, summary[..., 2:]], dim=-1).flatten(2)
        features = torch.cat([agents, context[:, :num_agents], self.anchor_in(summary)], dim=-1)
        out = self.head(features).view(*features.shape[:2], self.config.future_steps, 3)
        t = self.times
        along, across = out[..., 0] * (0.5 + t), out[..., 1] * (0.5 + t)
        cos, sin = torch.cos(anchor[..., 2]), torch.sin(anchor[..., 2])
        x = anchor[..., 0] + cos * along - sin * across
        y = anchor[..., 1] + sin * along + cos * across
        heading = anchor[..., 2] + out[..., 2] * 0.1 * (1.0 + t)
        return torch.stack([x, y, heading], dim=-1)


def trajectory_loss(prediction: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean displacement error (m) over valid future steps plus 1 m per radian of heading error."""
    displacement = torch.linalg.vector_norm(prediction[..., :2] - target[..., :2], dim=-1)
    heading = torch.atan2(torch.sin(prediction[..., 2] - target[..., 2]),
                          torch.cos(prediction[..., 2] - target[..., 2])).abs()
    weight = valid.float()
    return ((displacement + heading) * weight).sum() / weight.sum().clamp(min=1.0)
