"""``mbappe predictor train|eval`` end to end on a tiny catalogue of synthetic logs."""

from __future__ import annotations

import json
import shutil

import pyarrow.parquet as pq

from mbappe.predictors.logs import LogSource, LogTracks
from mbappe.predictors.synthetic import write_synthetic_log
from mbappe.predictors.train import is_held_out
from runner.cli.main import main
from sumo_scenarios.catalogue import scenarios_table
from sumo_scenarios.schema import Scenario

LOG_IDS = ("synth_a.s0", "synth_a.s1", "synth_a.s2")  # s0 is the held-out one (CRC32 % 5 == 0)


def _tiny_cache(tmp_path, net_file):
    cache = tmp_path / "cache"
    (cache / "maps" / "synth_a").mkdir(parents=True)
    net = cache / "maps" / "synth_a" / "net.net.xml"
    shutil.copy(net_file, net)
    scenarios = []
    for seed, log_id in enumerate(LOG_IDS):
        log_dir = write_synthetic_log(str(net), cache / "logs" / log_id, seed=seed, steps=300, vehicles=8)
        ego = str(sorted(LogTracks(LogSource(log_id, str(log_dir), str(net))).vehicles_at(40).astype(str))[0])
        scenarios.append(Scenario(scenario_id=f"{log_id}-{ego}-40", scenario_type="following_lane_with_lead",
                                  types=("following_lane_with_lead",), map_id="synth_a", log_id=log_id,
                                  ego_id=ego, start_step=40, seed=seed))
    pq.write_table(scenarios_table(scenarios), cache / "catalogue.parquet")
    (cache / "splits").mkdir()
    (cache / "splits" / "smoke.txt").write_text("".join(s.scenario_id + "\n" for s in scenarios))
    return cache


def test_predictor_train_then_eval_on_held_out_logs(tmp_path, junction_net, capsys):
    assert [is_held_out(i) for i in LOG_IDS] == [True, False, False]
    cache = _tiny_cache(tmp_path, junction_net)
    checkpoint = tmp_path / "tiny.pt"
    assert main(["predictor", "train", "--split", "smoke", "--cache-dir", str(cache), "--epochs", "1",
                 "--max-samples", "16", "--batch-size", "16", "--stride", "40",
                 "--out", str(checkpoint)]) == 0
    assert checkpoint.exists()
    capsys.readouterr()
    assert main(["predictor", "eval", "--split", "smoke", "--cache-dir", str(cache), "--format", "json",
                 "--checkpoint", str(checkpoint)]) == 0
    captured = capsys.readouterr()
    rows = json.loads(captured.out)
    assert {tuple(sorted(r)) for r in rows} == {("ade", "fde", "horizon_s", "kind", "predictor")}
    assert {r["predictor"] for r in rows} == {"constant_velocity", "lane_following", "learned", "oracle"}
    assert "1 scenarios on 1 held-out logs" in captured.err
    assert all(r["ade"] == 0.0 for r in rows if r["predictor"] == "oracle")


def test_predictor_eval_unknown_split_exits_2(tmp_path, capsys):
    assert main(["predictor", "eval", "--split", "nope", "--cache-dir", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err
