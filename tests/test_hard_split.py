"""mbappe scenarios select-hard: Test14-hard's recipe (sumo_scenarios/hard.py)."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from runner.cli.main import main
from sumo_scenarios.hard import select_hard


def _rows(scores: dict[str, tuple[str, float, str]], version: str = "vX") -> pd.DataFrame:
    return pd.DataFrame([{"scenario_id": sid, "scenario_type": stype, "score": score, "status": status,
                          "catalogue_version": version, "planner": "pdm_closed"}
                         for sid, (stype, score, status) in scores.items()])


def test_the_lowest_planner_scores_among_the_scenes_the_expert_solves():
    planner = _rows({"a": ("changing_lane", 0.2, "ok"), "b": ("changing_lane", 0.1, "ok"),
                     "c": ("changing_lane", 0.0, "ok"), "d": ("changing_lane", 0.9, "ok"),
                     "e": ("changing_lane", 0.05, "failed"), "f": ("stopping_with_lead", 0.5, "ok")})
    expert = _rows({"a": ("changing_lane", 1.0, "ok"), "b": ("changing_lane", 0.85, "ok"),
                    "c": ("changing_lane", 0.5, "ok"),  # unsolvable: the expert fails it too
                    "d": ("changing_lane", 1.0, "ok"), "e": ("changing_lane", 1.0, "ok"),
                    "f": ("stopping_with_lead", 0.8, "ok")})
    ids, counts = select_hard(planner, expert, per_type=2, min_expert=0.8)
    assert set(ids) == {"b", "a", "f"} and ids.index("b") < ids.index("a")  # lowest first
    row = counts.set_index("scenario_type").loc["changing_lane"]
    assert (row["ran"], row["solvable"], row["chosen"], row["planner_mean_x100"]) == (5, 3, 2, 15.0)
    # ties: the seed decides, the same seed the same way
    tied = _rows({f"s{i}": ("changing_lane", 0.5, "ok") for i in range(10)})
    solved = _rows({f"s{i}": ("changing_lane", 1.0, "ok") for i in range(10)})
    first = select_hard(tied, solved, per_type=3, seed=1)[0]
    assert first == select_hard(tied, solved, per_type=3, seed=1)[0]
    assert first != select_hard(tied, solved, per_type=3, seed=2)[0] or first != select_hard(
        tied, solved, per_type=3, seed=3)[0]


def test_select_hard_writes_the_split_and_how_it_was_drawn(smoke_cache, tmp_path, capsys):
    from sumo_scenarios.catalogue import catalogue_version, load_split

    scenarios = load_split("smoke", smoke_cache)
    version = catalogue_version(smoke_cache)
    runs = {}
    for name, score in (("pdm", lambda i: i / 20), ("expert", lambda i: 1.0)):
        folder = tmp_path / name
        folder.mkdir()
        _rows({s.scenario_id: (s.scenario_type, score(i), "ok") for i, s in enumerate(scenarios)},
              version).to_parquet(folder / "results.parquet")
        runs[name] = str(folder)
    cache = str(smoke_cache)
    assert main(["scenarios", "select-hard", runs["pdm"], runs["expert"], "--name", "hardtest",
                 "--per-type", "1", "--cache-dir", cache]) == 0
    assert "split 'hardtest': 14 scenarios" in capsys.readouterr().out
    assert [s.scenario_id for s in load_split("hardtest", smoke_cache)] == [s.scenario_id for s in scenarios]
    meta = json.loads((smoke_cache / "splits" / "hardtest.json").read_text())
    assert meta["catalogue_version"] == version and meta["per_type"] == 1 and len(meta["counts"]) == 14
    # refusals: a built-in name, a folder that is not a run, rows of another catalogue
    assert main(["scenarios", "select-hard", runs["pdm"], runs["expert"], "--name", "val14",
                 "--cache-dir", cache]) == 2
    assert "built-in split" in capsys.readouterr().err
    assert main(["scenarios", "select-hard", str(tmp_path), runs["expert"], "--cache-dir", cache]) == 2
    assert "results.parquet: missing" in capsys.readouterr().err
    _rows({"x": ("changing_lane", 0.1, "ok")}, "v0-old").to_parquet(tmp_path / "pdm" / "results.parquet")
    assert main(["scenarios", "select-hard", runs["pdm"], runs["expert"], "--cache-dir", cache]) == 2
    assert "catalogue v0-old" in capsys.readouterr().err
    (smoke_cache / "splits" / "hardtest.txt").unlink()
    (smoke_cache / "splits" / "hardtest.json").unlink()


@pytest.mark.parametrize("args, message", [(["--per-type", "0"], "at least 1"),
                                           (["--min-expert", "1.5"], "between 0 and 1")])
def test_select_hard_checks_its_options(tmp_path, capsys, args, message):
    assert main(["scenarios", "select-hard", str(tmp_path), str(tmp_path), *args]) == 2
    assert message in capsys.readouterr().err


def test_the_shipped_hard14_is_twenty_of_each_type_from_the_pool():
    """sumo_scenarios/splits/hard14.txt: the ids selected on 2026-12-24 (docs/scenarios.md), so a
    fresh clone runs hard14 with `--split pool --scenarios @sumo_scenarios/splits/hard14.txt`."""
    import json
    from pathlib import Path

    from sumo_scenarios.schema import SCENARIO_TYPES

    folder = Path(__file__).resolve().parents[1] / "sumo_scenarios" / "splits"
    ids = (folder / "hard14.txt").read_text().split()
    meta = json.loads((folder / "hard14.json").read_text())
    assert len(ids) == len(set(ids)) == 280
    assert {c["scenario_type"] for c in meta["counts"]} == set(SCENARIO_TYPES)
    assert all(c["chosen"] == 20 for c in meta["counts"])
    assert (meta["per_type"], meta["min_expert"], meta["seed"]) == (20, 0.8, 0)
