import numpy as np

from reports.stats import bootstrap_ci


def test_bootstrap_ci_is_deterministic_and_brackets_the_mean():
    values = np.random.default_rng(1).normal(50.0, 10.0, 200)
    mean, low, high = bootstrap_ci(values)
    assert (mean, low, high) == bootstrap_ci(values)  # same seed, same interval
    assert low < mean < high
    # the normal-theory interval of the mean: +-1.96 sd / sqrt(n) = +-1.39
    assert abs((high - low) / 2 - 1.96 * values.std() / np.sqrt(values.size)) < 0.3


def test_bootstrap_ci_edge_cases():
    assert np.isnan(bootstrap_ci([])[0])
    assert bootstrap_ci([0.0]) == (0.0, 0.0, 0.0)
    assert bootstrap_ci([0.0, 0.0, np.nan]) == (0.0, 0.0, 0.0)
    assert bootstrap_ci([1.0, 3.0], statistic=np.median)[0] == 2.0
