"""The predictor interface: an observation in, every agent's future (and optionally the ego's) out."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mbappe.errors import MbappeError
from mbappe.types import DT, PLAN_STEPS, Observation, PlannerContext


@dataclass(frozen=True)
class Prediction:
    """Futures at t = 0.1 ... T*0.1 s after the current tick (the current pose is not repeated).

    Rows follow ``observation.agents`` (same order, same N)."""

    x: np.ndarray  # (N, T) box centre
    y: np.ndarray  # (N, T)
    heading: np.ndarray  # (N, T)
    speed: np.ndarray  # (N, T)
    ego: np.ndarray | None = None  # (T, 4) x, y, heading, speed: the predictor's ego future (for P_l)

    @property
    def num_steps(self) -> int:
        return int(self.x.shape[1])

    @property
    def times(self) -> np.ndarray:
        return DT * np.arange(1, self.num_steps + 1)


@runtime_checkable
class Predictor(Protocol):
    name: str

    def initialize(self, context: PlannerContext) -> None: ...

    def predict(self, observation: Observation, num_steps: int = PLAN_STEPS) -> Prediction: ...


BUILTIN_PREDICTORS: dict[str, str] = {
    "constant_velocity": "mbappe.predictors.constant_velocity:ConstantVelocityPredictor",
    "lane_following": "mbappe.predictors.lane_following:LaneFollowingPredictor",
    "oracle": "mbappe.predictors.oracle:OraclePredictor",
    "learned": "mbappe.predictors.learned:LearnedPredictor",
}


def make_predictor(name: str, **options) -> Predictor:
    """A built-in predictor name or a dotted path ``package.module:Class``."""
    target = BUILTIN_PREDICTORS.get(name, name)
    if ":" not in target:
        known = ", ".join(sorted(BUILTIN_PREDICTORS))
        raise MbappeError(f"unknown predictor '{name}' (built-in: {known})")
    module_name, class_name = target.split(":", 1)
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise MbappeError(f"predictor '{name}': cannot load {target}: {exc}") from exc
    return cls(**options)
