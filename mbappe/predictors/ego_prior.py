"""The root action that the learned prior P_l is centred on, from a predicted ego trajectory."""

from __future__ import annotations

import numpy as np

from mbappe.errors import MbappeError
from mbappe.types import DT, wrap_angle

# Below this mean speed the steering angle of a trajectory is undefined (atan(yaw_rate * L / v)
# blows up on heading noise of a car at rest): report straight wheels.
MIN_SPEED_FOR_STEERING = 0.2  # m/s


def ego_prior_action(ego_future: np.ndarray, current_speed: float, wheelbase: float, dt: float = DT,
                     horizon_steps: int = 10) -> tuple[float, float]:
    """(acceleration m/s^2, steering rad) of a predicted ego future.

    ``ego_future`` is (T, 4): x, y, heading, speed at dt, 2 dt, ... after now (the current pose is
    not repeated, as in ``Prediction.ego``). Acceleration is the mean of the first speed
    differences (starting from ``current_speed``), steering is atan(yaw_rate * L / v) with the
    mean yaw rate and speed over the same span. ``horizon_steps`` (default 10 = one 1 s MCTS
    decision) is how many differences are averaged; T smaller than that uses all of T."""
    future = np.asarray(ego_future, dtype=float)
    if future.ndim != 2 or future.shape[1] < 4 or future.shape[0] < 1:
        raise MbappeError(f"ego_prior_action: ego_future must be (T, 4) with T >= 1, got {future.shape}")
    if dt <= 0 or wheelbase <= 0:
        raise MbappeError(f"ego_prior_action: dt ({dt}) and wheelbase ({wheelbase}) must be > 0")
    k = int(max(1, min(horizon_steps, future.shape[0])))
    speeds = np.concatenate([[float(current_speed)], future[:k, 3]])  # (k+1,)
    acceleration = float((speeds[-1] - speeds[0]) / (k * dt))
    if k < 2:
        return acceleration, 0.0
    # Heading differences inside the future only: the current heading is not an argument.
    yaw_rate = float(np.mean(wrap_angle(np.diff(future[:k, 2]))) / dt)
    mean_speed = float(np.mean(speeds[1:]))
    if mean_speed < MIN_SPEED_FOR_STEERING:
        return acceleration, 0.0
    return acceleration, float(np.arctan(yaw_rate * wheelbase / mean_speed))
