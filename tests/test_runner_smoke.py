"""Log replay on every scenario of the built ``smoke`` split (slow: run with ``-m slow``).

Uses the scenario cache of ``$MBAPPE_CACHE_DIR`` (or the default cache); skipped when the smoke
split is not built there (``mbappe scenarios build --split smoke``)."""

from __future__ import annotations

import numpy as np
import pytest

from runner.loop.closed_loop import RunConfig, run_scenario

pytestmark = pytest.mark.slow


def _smoke():
    from mbappe.errors import MbappeError
    from sumo_scenarios.catalogue import load_split

    try:
        return load_split("smoke")
    except MbappeError as exc:
        pytest.skip(f"smoke split not built: {exc}")


def _errors(history):
    merged = history.ego.merge(history.expert, on="tick", suffixes=("", "_expert"))
    return np.hypot(merged["x"] - merged["x_expert"], merged["y"] - merged["y_expert"]).to_numpy()


@pytest.mark.parametrize("agents", ["non-reactive", "reactive"])
def test_log_replay_with_perfect_tracking_reproduces_every_smoke_expert(agents):
    for scenario in _smoke():
        history = run_scenario(scenario, "log_replay", RunConfig(controller="perfect", agents=agents))
        error = _errors(history)
        assert len(error) == scenario.duration_steps + 1, scenario.scenario_id
        assert error.max() < 0.1, scenario.scenario_id


def test_log_replay_with_lqr_stays_within_metres_of_the_expert():
    errors = [_errors(run_scenario(s, "log_replay", RunConfig(controller="lqr"))) for s in _smoke()]
    every = np.concatenate(errors)
    print(f"LQR log replay on smoke: mean {every.mean():.3f} m, max {every.max():.3f} m")
    # nuPlan's tracker lags in SUMO's tight junction turns (radius ~7 m): up to ~2 m, see docs/runner.md
    assert every.mean() < 1.5
    assert every.max() < 4.0
