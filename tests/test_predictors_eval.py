"""Open-loop evaluation on a synthetic log: the oracle is exact, rows cover kinds and horizons."""

from __future__ import annotations

import numpy as np
import pytest

from mbappe.predictors.base import make_predictor
from mbappe.predictors.evaluate import EvalCase, evaluate, markdown_table
from mbappe.predictors.logs import LogSource, LogTracks
from mbappe.predictors.synthetic import write_synthetic_log


def test_evaluate_scores_every_predictor_and_the_oracle_is_exact(tmp_path, junction_net):
    log_dir = write_synthetic_log(junction_net, tmp_path / "log", seed=4, steps=400, vehicles=10)
    source = LogSource("synthetic", str(log_dir), junction_net)
    tracks = LogTracks(source)
    ego = str(sorted(tracks.vehicles_at(40).astype(str))[0])
    cases = [EvalCase(source, ego, start_step=40)]
    predictors = {name: make_predictor(name) for name in ("constant_velocity", "lane_following", "oracle")}
    table = evaluate(cases, predictors, ticks=(0, 20))
    assert set(table["horizon_s"]) == {1.0, 3.0, 8.0}
    assert {"vehicle", "pedestrian", "ego"} <= set(table["kind"])
    oracle = table[table["predictor"] == "oracle"]
    assert np.allclose(oracle["ade"], 0.0, atol=1e-9) and np.allclose(oracle["fde"], 0.0, atol=1e-9)
    # Synthetic pedestrians walk straight at 1.2 m/s: constant velocity is exact for them too.
    walkers = table[(table["predictor"] == "constant_velocity") & (table["kind"] == "pedestrian")]
    assert np.allclose(walkers["fde"], 0.0, atol=1e-6)
    # Vehicles turn and brake: constant velocity is off at 8 s, and FDE >= ADE (errors grow).
    cars = table[(table["predictor"] == "constant_velocity") & (table["kind"] == "vehicle")
                 & (table["horizon_s"] == 8.0)].iloc[0]
    assert cars["fde"] > 0.5 and cars["fde"] >= cars["ade"]
    text = markdown_table(table)
    assert text.splitlines()[0].startswith("| kind | horizon | samples | constant_velocity ADE")
    assert len(text.splitlines()) == 2 + len(table.groupby(["kind", "horizon_s"]))


def test_logged_observation_matches_the_log(tmp_path, junction_net):
    log_dir = write_synthetic_log(junction_net, tmp_path / "log", seed=5, steps=200, vehicles=4)
    tracks = LogTracks(LogSource("synthetic", str(log_dir), junction_net))
    ego = str(sorted(tracks.vehicles_at(100).astype(str))[0])
    obs, future = tracks.observation(100, ego, radius=1e6)
    frame = tracks.window_frame(80, 180, 100)
    me = frame[frame["id"] == ego].set_index("tick")
    assert obs.ego.x == pytest.approx(me.loc[0, "x"])
    assert obs.ego_history[0, 0] == pytest.approx(me.loc[-20, "x"])
    assert future.ego[9, 0] == pytest.approx(me.loc[10, "x"])
    assert ego not in set(obs.agents.ids)
    row = list(obs.agents.ids).index("ped0")
    ped = frame[frame["id"] == "ped0"].set_index("tick")
    assert obs.agents.x[row, -1] == pytest.approx(ped.loc[0, "x"])
    assert future.agents[row, 79, 1] == pytest.approx(ped.loc[80, "y"])
