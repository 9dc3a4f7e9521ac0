"""Builders of tiny hand-made histories for the metric tests (no tests in this file).

The straight fixture net: one lane E0_0, centreline y = -1.6, road y in [-3.2, 0], x in [0, 300],
13.89 m/s. The ego box is 5 m x 2 m unless a test says otherwise; rear axle 1.4 m behind the centre.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

DT = 0.1
EGO_LENGTH, EGO_WIDTH = 5.0, 2.0


def ego_table(x, y, heading=0.0, speed=None, acceleration=0.0) -> pd.DataFrame:
    """Per-frame arrays (scalars broadcast); speed defaults to |dx/dt| from the positions."""
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    y = np.broadcast_to(np.asarray(y, dtype=float), (n,))
    if speed is None:
        speed = np.abs(np.gradient(x, DT)) if n > 1 else np.zeros(n)
    return pd.DataFrame({
        "tick": np.arange(n), "x": x, "y": y, "heading": np.broadcast_to(np.asarray(heading, float), (n,)),
        "speed": np.broadcast_to(np.asarray(speed, float), (n,)),
        "acceleration": np.broadcast_to(np.asarray(acceleration, float), (n,)),
        "steering": 0.0, "yaw_rate": 0.0,
    })


def agent_rows(agent_id, ticks, x, y, heading=0.0, speed=0.0, kind=0, length=5.0, width=2.0) -> pd.DataFrame:
    ticks = np.asarray(ticks)
    n = ticks.shape[0]

    def full(value):
        return np.broadcast_to(np.asarray(value, dtype=float), (n,))

    return pd.DataFrame({"tick": ticks, "id": agent_id, "kind": kind, "x": full(x), "y": full(y),
                         "heading": full(heading), "speed": full(speed), "length": full(length),
                         "width": full(width)})


def agents_table(*parts: pd.DataFrame) -> pd.DataFrame:
    return pd.concat(parts, ignore_index=True)
