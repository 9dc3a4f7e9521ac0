"""Small statistics shared by the report figures and tables."""

from __future__ import annotations

import numpy as np


def bootstrap_ci(values, n: int = 2000, seed: int = 0, level: float = 0.95,
                 statistic=np.mean) -> tuple[float, float, float]:
    """(estimate, low, high): ``statistic`` of ``values`` and its percentile bootstrap interval.

    ``n`` resamples with replacement (``numpy.random.default_rng(seed)``: the same inputs give
    the same interval). NaN values are dropped. No values: (nan, nan, nan); one value: the value
    three times (a single scenario has no spread to resample, the interval is degenerate).
    ``statistic`` must accept an ``axis`` keyword (np.mean, np.median...)."""
    data = np.asarray(values, dtype=float).ravel()
    data = data[np.isfinite(data)]
    if data.size == 0:
        return float("nan"), float("nan"), float("nan")
    estimate = float(statistic(data))
    if data.size == 1:
        return estimate, estimate, estimate
    rng = np.random.default_rng(seed)
    samples = data[rng.integers(0, data.size, size=(int(n), data.size))]
    stats = statistic(samples, axis=1)
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(stats, [alpha, 1.0 - alpha])
    return estimate, float(low), float(high)
