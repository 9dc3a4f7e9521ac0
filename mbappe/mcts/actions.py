"""The action grid and the kinematic bicycle model of the MCTS (paper, "MCTS design").

Actions are (acceleration a, steering angle delta): 13 accelerations in [-3, 3] m/s^2 (step 0.5)
x 13 steering angles in [-pi/4, pi/4] (step pi/24). Action index = accel_index * 13 + steer_index.
The model integrates the rear axle every 0.1 s:
    v <- max(0, v + a dt);  yaw <- yaw + v tan(delta) / L dt;  p <- p + v [cos yaw, sin yaw] dt
(the order of the spec: updated speed, then updated yaw, then position).

``STEERINGS`` is the paper's grid (``steering_grid=uniform``). With ``steering_grid=curvature``
the 13 angles are recomputed every tick from the ego's speed (``steering_angles``): uniform in
path curvature up to what a lateral acceleration budget allows at that speed, so that gentle
curves at speed have steerable bins. The tree and the constraints work on indices either way.
"""

from __future__ import annotations

import numpy as np

from mbappe.types import DT

NUM_ACCEL = 13
NUM_STEER = 13
NUM_ACTIONS = NUM_ACCEL * NUM_STEER
ACCELERATIONS = np.linspace(-3.0, 3.0, NUM_ACCEL)  # m/s^2, step 0.5
STEERINGS = np.linspace(-np.pi / 4, np.pi / 4, NUM_STEER)  # rad, step pi/24
ACCEL_STEP = float(ACCELERATIONS[1] - ACCELERATIONS[0])
STEER_STEP = float(STEERINGS[1] - STEERINGS[0])
STEPS_PER_DECISION = 10  # a decision every 1 s, held for 10 integration steps of DT
DECISION_TIME = STEPS_PER_DECISION * DT


def accel_index(acceleration: float) -> int:
    """Nearest grid index of an acceleration (clipped to the grid)."""
    return int(np.clip(np.rint((acceleration - ACCELERATIONS[0]) / ACCEL_STEP), 0, NUM_ACCEL - 1))


def steer_index(steering: float, steerings: np.ndarray | None = None) -> int:
    """Nearest grid index of a steering angle (clipped); ``steerings`` is the tick's grid
    (None: the paper's uniform ``STEERINGS``)."""
    if steerings is None:
        return int(np.clip(np.rint((steering - STEERINGS[0]) / STEER_STEP), 0, NUM_STEER - 1))
    return int(np.argmin(np.abs(np.asarray(steerings) - steering)))


STEERING_GRIDS = ("uniform", "curvature", "lane")
# steering_grid=lane: the 13 "steering" bins are lateral-offset targets (m, left positive) from the
# route centreline, finer near 0 (a nudge past a parked car) and up to a lane change either way
LANE_OFFSETS = np.array([-4.0, -3.2, -2.4, -1.6, -1.0, -0.5, 0.0, 0.5, 1.0, 1.6, 2.4, 3.2, 4.0])
_CURVATURE_FRACTIONS = (np.arange(NUM_STEER) - NUM_STEER // 2) / (NUM_STEER // 2)  # -1..1, 0 exact


def steering_angles(
    grid: str, speed: float, wheelbase: float, lat_accel: float = 4.0, speed_floor: float = 3.0
) -> np.ndarray:
    """The tick's 13 steering angles (rad, ascending, middle one 0).

    uniform: the paper's ``STEERINGS`` (the same array object). curvature:
    delta_j = atan(L kappa_j), kappa_j = f_j kappa_max, f_j = -1, -5/6, ..., 1 and
    kappa_max = min(tan(pi/4) / L, lat_accel / max(v, speed_floor)^2)."""
    if grid == "uniform":
        return STEERINGS
    if grid == "lane":
        return LANE_OFFSETS
    if grid != "curvature":
        raise ValueError(f"steering grid {grid!r}, expected one of {', '.join(STEERING_GRIDS)}")
    v = max(float(speed), float(speed_floor))
    kappa_max = min(np.tan(np.pi / 4) / wheelbase, lat_accel / (v * v))
    return np.arctan(wheelbase * kappa_max * _CURVATURE_FRACTIONS)


def rollout(
    rear_x: float,
    rear_y: float,
    heading: float,
    speed: float,
    accels: np.ndarray,
    steers: np.ndarray,
    wheelbase: float,
    dt: float = DT,
) -> np.ndarray:
    """Integrate per-step (a, delta) from a rear-axle state. Returns (T+1, 4): rear x, rear y,
    heading, speed, row 0 the start state. Used once per tick for the output trajectory (the
    tree has its own compiled copy of the same equations in ``kernel/motion.py``)."""
    steps = len(accels)
    out = np.empty((steps + 1, 4))
    out[0] = rear_x, rear_y, heading, speed
    x, y, yaw, v = rear_x, rear_y, heading, speed
    tan_steer = np.tan(np.asarray(steers, dtype=float))
    for k in range(steps):
        v = max(0.0, v + float(accels[k]) * dt)
        yaw = yaw + v * tan_steer[k] / wheelbase * dt
        x = x + v * np.cos(yaw) * dt
        y = y + v * np.sin(yaw) * dt
        out[k + 1] = x, y, yaw, v
    return out
