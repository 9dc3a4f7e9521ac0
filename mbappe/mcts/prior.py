"""The prior P over the 13 x 13 action grid (paper, "The prior").

P_h is centred on constant speed and straight wheels (a = 0, delta = 0), P_l on the action
derived from the predictor's ego future; both are kernels over grid indices with a very high
variance (sigma^2 = 100, almost uniform). P = P_h + P_l for children at t <= T (T = 1 s, so the
root's children), P_h after. The search normalises over the allowed actions of each node.
"""

from __future__ import annotations

import numpy as np

from mbappe.mcts.actions import ACCEL_STEP, ACCELERATIONS, NUM_ACCEL, NUM_STEER, STEER_STEP, STEERINGS

_I, _J = np.meshgrid(np.arange(NUM_ACCEL, dtype=float), np.arange(NUM_STEER, dtype=float), indexing="ij")


def continuous_index(
    acceleration: float, steering: float, steerings: np.ndarray | None = None
) -> tuple[float, float]:
    """Grid coordinates (not rounded) of an action, clipped to the grid. ``steerings``: the
    tick's steering grid (None: the paper's uniform one); a non-uniform grid is interpolated
    linearly between its angles."""
    i = (acceleration - ACCELERATIONS[0]) / ACCEL_STEP
    if steerings is None:
        j = (steering - STEERINGS[0]) / STEER_STEP
    else:
        j = np.interp(steering, np.asarray(steerings, dtype=float), np.arange(NUM_STEER, dtype=float))
    return float(np.clip(i, 0, NUM_ACCEL - 1)), float(np.clip(j, 0, NUM_STEER - 1))


def kernel(centre: tuple[float, float], sigma2: float = 100.0, kind: str = "gaussian") -> np.ndarray:
    """(169,) kernel over the grid, normalised to sum 1 over the whole grid."""
    ci, cj = centre
    if kind == "gaussian":
        values = np.exp(-((_I - ci) ** 2 + (_J - cj) ** 2) / (2.0 * sigma2))
    else:  # reference code: exp(-|i - c| / 100) per axis
        values = np.exp(-np.abs(_I - ci) / sigma2) * np.exp(-np.abs(_J - cj) / sigma2)
    values = values.reshape(-1)
    return values / values.sum()


def crafted_centre(mode: str, speed: float, speed_limit: float) -> tuple[float, float]:
    """P_h's centre: a = 0 (paper) or +1 m/s^2 while below the speed cap (reference code)."""
    accel = 1.0 if (mode == "reference" and speed < speed_limit) else 0.0
    return continuous_index(accel, 0.0)


def prior_tables(
    mode: str, crafted: tuple[float, float], learned: tuple[float, float] | None, sigma2: float, kind: str
) -> tuple[np.ndarray, np.ndarray]:
    """(prior for children at t <= T, prior after T), each (169,). ``learned`` is None when the
    predictor gives no ego future: P_l is then left out."""
    uniform = np.full(NUM_ACCEL * NUM_STEER, 1.0 / (NUM_ACCEL * NUM_STEER))
    p_h = kernel(crafted, sigma2, kind)
    p_l = kernel(learned, sigma2, kind) if learned is not None else None
    if mode == "none":
        return uniform, uniform
    if mode == "crafted":
        return p_h, p_h
    if mode == "learned":
        return (p_l if p_l is not None else uniform), uniform
    return (p_h + p_l if p_l is not None else p_h), p_h
