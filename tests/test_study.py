"""``mbappe study``: the study definitions, --dry-run, a tiny study end to end, resume, errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from mbappe.mcts.config import PRESETS, MctsConfig
from mbappe.planning import BUILTIN_PLANNERS
from runner.cli.main import main
from runner.studies import definitions as studies
from runner.studies.definitions import STUDIES, PaperRow, Study, StudyConfig, check_config
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171
ALL_CONFIGS = [(study.name, config) for study in STUDIES.values() for config in study.configs]


@pytest.mark.parametrize(("study_name", "config"), ALL_CONFIGS, ids=[f"{s}:{c.name}" for s, c in ALL_CONFIGS])
def test_every_study_configuration_is_a_valid_planner(study_name, config):
    # a study row whose planner is not registered would fail every scenario of the study
    assert config.planner in BUILTIN_PLANNERS, f"planner '{config.planner}' is not registered"
    planner = check_config(config, preflight=False)
    if config.planner == "mbappe":
        # the project's default preset with only the studied options over it
        expected = MctsConfig.from_options(**{k: v for k, v in config.options.items() if k != "predictor"})
        assert planner.config == expected and planner.config.preset == "default"
        for key, value in PRESETS["default"].items():
            assert getattr(planner.config, key) == value
        assert planner.predictor_name == config.options["predictor"]


def test_the_ablations_change_only_the_ablated_option():
    ablations = (("prior-ablation", "prior", ["both", "crafted", "learned", "none"]),
                 ("constraints-ablation", "constraints", ["both", "node", "none", "tree"]))
    for name, option, expected in ablations:
        study = STUDIES[name]
        assert sorted(c.options[option] for c in study.configs) == expected
        rest = [{k: v for k, v in c.options.items() if k != option} for c in study.configs]
        assert all(r == rest[0] for r in rest)
        assert study.reference in {c.name for c in study.configs}
        assert all(c.paper is not None for c in study.configs)
    both = STUDIES["constraints-ablation"].config("constraints-both").paper
    assert (both.cr, both.da, both.ep, both.score) == (5.0, 2.0, 96.0, 86.0)


def test_dry_run_prints_the_configurations(capsys):
    assert main(["study", "prior-ablation", "--dry-run", "--per-type", "2"]) == 0
    out = capsys.readouterr().out
    for config in STUDIES["prior-ablation"].configs:
        assert f"{config.name}: " in out
    assert "--planner mbappe --planner-opt predictor=learned --planner-opt prior=none" in out
    assert "paper no prior: 6/4/31/26" in out and "--per-type 2" in out
    assert main(["study", "paper-comparison", "--dry-run", "--only", "idm,learned"]) == 0
    out = capsys.readouterr().out
    assert "idm: IDM; paper IDM: 12/6/95/76" in out and "learned: " in out and "log-replay" not in out


def test_unknown_study_or_configuration_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["study", "nope", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mbappe: error: unknown study 'nope' (known: paper-comparison, prior-ablation, "
                   "constraints-ablation, anytime)"]
    assert main(["study", "prior-ablation", "--only", "prior-bogus", "--dry-run"]) == 2
    assert "unknown configuration 'prior-bogus'" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


# --- a tiny study end to end ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def cache(straight_net, tmp_path_factory):
    """Two scenarios on the straight road, catalogued as the split 'smoke'."""
    from sumo_scenarios.catalogue import scenarios_table, write_split

    folder = tmp_path_factory.mktemp("study_cache")
    scenarios = []
    for i in range(2):
        ego = track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 10.0))
        lead = track_from_speeds("lead", (60.0 + 10.0 * i, -1.6), 0.0, np.full(STEPS, 10.0))
        scenarios.append(write_scenario(folder, straight_net, [ego, lead], "ego", ["E0"], log_id=f"log{i}"))
    pa.parquet.write_table(scenarios_table(scenarios), f"{folder}/catalogue.parquet")
    write_split(str(folder), "smoke", scenarios)
    return str(folder)


TINY = Study(
    name="tiny", title="A test study", description="log replay and constant velocity",
    configs=(StudyConfig("replay", "log replay", "log_replay", {}, PaperRow("expert", 1.0, 1.0, 100.0, 95.0)),
             StudyConfig("cv", "constant velocity", "constant_velocity", {})),
    reference="replay", paper_source="test", notes=("a note",))


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(studies.STUDIES, "tiny", TINY)
    return TINY


def test_a_planner_that_is_not_registered_stops_the_study_before_anything_runs(monkeypatch, cache, tmp_path,
                                                                              capsys):
    broken = Study("broken", "t", "d", (StudyConfig("ok", "ok", "log_replay"),
                                        StudyConfig("later", "later", "not_a_planner")))
    monkeypatch.setitem(studies.STUDIES, "broken", broken)
    out = tmp_path / "s"
    assert main(["study", "broken", "--split", "smoke", "--cache-dir", cache, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "configuration 'later': unknown planner 'not_a_planner'" in err[0]
    assert not out.exists()


def _argv(cache, out, *extra):
    return ["study", "tiny", "--split", "smoke", "--cache-dir", cache, "--out", str(out), "--max-ticks", "5",
            "--controller", "perfect", "--no-progress", *extra]


def test_a_tiny_study_runs_reports_and_resumes(tiny, cache, tmp_path, capsys):
    out = tmp_path / "study"
    assert main(_argv(cache, out, "--only", "replay")) == 0
    printed = capsys.readouterr().out
    assert "[1/1] replay: running mbappe run --planner log_replay" in printed
    assert "[1/1] replay: 2 ok, 0 failed, score" in printed
    assert "| replay | 2 | 0 |" in printed and "| cv | 0 | - |" in printed  # cv not run yet
    # a normal run folder per configuration
    results = pd.read_parquet(out / "replay" / "results.parquet")
    assert len(results) == 2 and (results["status"] == "ok").all()
    assert json.loads((out / "study.json").read_text())["study"] == "tiny"

    # without --resume a second invocation into the same folder is refused, nothing run
    assert main(_argv(cache, out, "--only", "cv")) == 2
    assert "pass --resume" in capsys.readouterr().err and not (out / "cv").exists()
    # other settings on --resume are refused
    assert main(_argv(cache, out, "--resume", "--seed", "3")) == 2
    assert "different settings (seed)" in capsys.readouterr().err

    replay_mtime = (out / "replay" / "results.parquet").stat().st_mtime_ns
    assert main(_argv(cache, out, "--resume")) == 0
    printed = capsys.readouterr().out
    assert "[1/2] replay: done already, skipped" in printed
    assert "[2/2] cv: running" in printed
    assert (out / "replay" / "results.parquet").stat().st_mtime_ns == replay_mtime

    md = (out / "study.md").read_text()
    assert "# A test study" in md and "Score [95% CI]" in md and "Δ Score vs replay [95% CI]" in md
    summary = pd.read_csv(out / "study.csv")
    assert summary["config"].tolist() == ["replay", "cv"]
    assert (summary["n"] == 2).all() and (summary["failed"] == 0).all()
    for column in ("CR", "DA", "EP", "Score"):
        assert (summary[f"{column}_low"] <= summary[column] + 1e-9).all()
        assert (summary[column] <= summary[f"{column}_high"] + 1e-9).all()
    row = summary.set_index("config").loc["replay"]
    assert f"| replay | 2 | 0 | {row.CR:.1f} [{row.CR_low:.1f}, {row.CR_high:.1f}]" in md
    assert "expert: 1/1/100/95" in md and "a note" in md
    assert summary["wall_s"].notna().all()
    assert pd.read_parquet(out / "study.parquet")["config"].tolist() == ["replay", "cv"]

    # the report alone, from the folders already there
    (out / "study.md").unlink()
    assert main(["study", "tiny", "--report-only", "--out", str(out)]) == 0
    assert "| cv | 2 | 0 |" in capsys.readouterr().out and (out / "study.md").exists()


# --- the report on hand-made run folders ---------------------------------------------------------

def _fake_run(folder, scores, failed=(), perturbations=()):
    """A run folder of rows with the given scores (1 = a perfect scenario)."""
    from reports.metrics import METRIC_NAMES

    rows = folder / "rows"
    rows.mkdir(parents=True)
    ids = [f"s{i:02d}" for i in range(len(scores))]
    for scenario_id, score in zip(ids, scores, strict=True):
        row = {"scenario_id": scenario_id, "scenario_type": "t", "map": "m", "planner": "idm",
               "planner_options": "{}", "agents": "non-reactive", "controller": "lqr",
               "status": "failed" if scenario_id in failed else "ok", "error": "", "wall_s": 2.0,
               "score": score, "ep_ratio": 0.9, **{name: 1.0 for name in METRIC_NAMES},
               **({"perturbation": perturbations[int(scenario_id[1:]) % len(perturbations)]}
                  if perturbations else {})}
        if score < 0.5:
            row["no_ego_at_fault_collisions"] = 0.0
        (rows / f"{scenario_id}.json").write_text(json.dumps(row))
    (folder / "run.json").write_text(json.dumps({"config": {"planner": "idm", "scenario_ids": ids}}))


def test_report_intervals_paired_difference_and_pending(tmp_path):
    from reports.study import StudyEntry, write_study_report

    rng = np.random.default_rng(1)
    base = rng.uniform(0.6, 1.0, 40)
    _fake_run(tmp_path / "a", base.tolist())
    _fake_run(tmp_path / "b", np.clip(base - 0.2, 0, 1).tolist(), failed={"s03"})
    entries = [StudyEntry("a", "A", "idm", {}, {"paper_row": "IDM", "paper_CR": 12.0, "paper_DA": 6.0,
                                                "paper_EP": 95.0, "paper_Score": 76.0}),
               StudyEntry("b", "B", "idm", {}), StudyEntry("c", "C", "idm", {})]
    (tmp_path / "timings.json").write_text(json.dumps({"a": {"wall_s": 33.0}}))
    settings = {"split": "x", "agents": "non-reactive"}
    files = write_study_report(tmp_path, "T", entries, settings, reference="a")
    summary = pd.read_csv(files["csv"]).set_index("config")
    a, b = summary.loc["a"], summary.loc["b"]
    assert a.n == 40 and a.failed == 0 and b.failed == 1
    assert a.Score == pytest.approx(100 * base.mean())
    assert a.Score_low < a.Score < a.Score_high and a.Score_high - a.Score_low < 15
    b_scores = np.clip(base - 0.2, 0, 1)
    b_scores[3] = 0.0  # a failed scenario counts 0
    assert b.Score == pytest.approx(100 * b_scores.mean())
    # the paired difference is much tighter than the two intervals side by side
    assert b.dScore == pytest.approx(100 * (b_scores - base).mean())
    assert b.dScore_high < 0 and b.dScore_high - b.dScore_low < b.Score_high - b.Score_low
    assert summary.loc["c", "status"] == "not run" and a.wall_s == 33.0 and np.isnan(b.wall_s)
    md = files["markdown"].read_text()
    assert "IDM: 12/6/95/76" in md and "| c | 0 | - |" in md and "reference" in md

    # an interrupted configuration says how many scenarios are still to run
    (tmp_path / "b" / "rows" / "s05.json").unlink()
    files = write_study_report(tmp_path, "T", entries, {"agents": "reactive"}, reference="a")
    assert "| b | 39 (+1 pending) |" in files["markdown"].read_text()
    assert "CLS-R" in files["markdown"].read_text()


def test_a_study_on_perturbed_scenes_breaks_the_score_down_per_perturbation(tmp_path):
    from reports.study import StudyEntry, write_study_report

    # s00, s02 stalled (scores 1.0, 0.5), s01, s03 jaywalker (0.0 failed, 1.0)
    _fake_run(tmp_path / "a", [1.0, 1.0, 0.5, 1.0], perturbations=("stalled", "jaywalker"))
    _fake_run(tmp_path / "b", [1.0, 0.0, 0.5, 1.0], failed={"s01"}, perturbations=("stalled", "jaywalker"))
    entries = [StudyEntry("a", "A", "idm", {}), StudyEntry("b", "B", "idm", {})]
    files = write_study_report(tmp_path, "T", entries, {"split": "perturbed"}, reference="a")
    md = files["markdown"].read_text()
    assert "## Score per type (mean x100)" in md and "| t | 4 | 87.5 | 62.5 |" in md
    assert "## Score per perturbation (mean x100)" in md
    assert "| jaywalker | 2 | 100.0 | 50.0 |" in md and "| stalled | 2 | 75.0 | 75.0 |" in md
    assert "perturbation" in pd.read_csv(files["scenarios"]).columns


def test_the_anytime_study_crosses_every_prior_with_every_budget():
    study = STUDIES["anytime"]
    grid = {(c.options["prior"], c.options["time_budget_ms"]) for c in study.configs}
    assert grid == {(p, float(b)) for p in studies.ANYTIME_PRIORS for b in studies.ANYTIME_BUDGETS_MS}
    assert len(study.configs) == len(grid) and study.curve == ("prior", "time_budget_ms")
    assert study.studied_options() == {"prior", "time_budget_ms"}
    # the paper preset can be laid over it, the studied options cannot
    paper = study.with_mbappe_options({"preset": "paper"})
    assert paper.configs[0].options["preset"] == "paper"
    assert "default preset" in paper.description and "`--mbappe-opt preset=paper`" in paper.description
    with pytest.raises(studies.MbappeError, match="time_budget_ms"):
        study.with_mbappe_options({"time_budget_ms": 7})


def test_a_curve_study_reports_the_score_over_the_budget_per_prior(tmp_path):
    from reports.study import StudyEntry, write_study_report

    scores = {("none", 5.0): [0.5, 0.5], ("none", 40.0): [0.9, 0.9], ("both", 5.0): [0.8, 0.8]}
    entries = []
    for (prior, budget), values in scores.items():
        name = f"{prior}-{budget:g}"
        _fake_run(tmp_path / name, values)
        entries.append(StudyEntry(name, name, "mbappe", {"prior": prior, "time_budget_ms": budget}))
    entries.append(StudyEntry("both-40", "both-40", "mbappe", {"prior": "both", "time_budget_ms": 40.0}))
    files = write_study_report(tmp_path, "T", entries, {"split": "x"}, curve=("prior", "time_budget_ms"))
    md = files["markdown"].read_text()
    assert "## Score over time_budget_ms, per prior" in md
    assert "| prior | time_budget_ms 5 | time_budget_ms 40 |" in md
    assert "| both | 80.0 [80.0, 80.0] (- ms) | not run |" in md
    assert "| none | 50.0 [50.0, 50.0] (- ms) | 90.0 [90.0, 90.0] (- ms) |" in md
    assert files["curve"].name == "study_curve.png" and files["curve"].stat().st_size > 5000


def test_mbappe_opt_reaches_every_mbappe_row_and_not_the_baselines(capsys):
    study = STUDIES["paper-comparison"].with_mbappe_options({"preset": "paper"})
    for config in study.configs:
        assert (config.options.get("preset") == "paper") == (config.planner == "mbappe")
    unchanged = STUDIES["paper-comparison"].config("mbappe-learned").options
    assert unchanged == {"predictor": "learned"}
    planner = check_config(study.config("mbappe-oracle"), preflight=False)
    assert planner.config.preset == "paper" and planner.predictor_name == "oracle"
    # the dry run shows the commands that will run, and the default folder names the option
    assert main(["study", "prior-ablation", "--dry-run", "--mbappe-opt", "preset=paper"]) == 0
    out = capsys.readouterr().out
    assert "--planner-opt predictor=learned --planner-opt prior=none --planner-opt preset=paper" in out
    assert "study-prior-ablation-val14-preset-paper-non-reactive-lqr-s0" in out


def test_mbappe_opt_cannot_override_the_studied_option(capsys):
    assert STUDIES["prior-ablation"].studied_options() == {"prior"}
    assert STUDIES["paper-comparison"].studied_options() == {"predictor"}
    assert main(["study", "prior-ablation", "--dry-run", "--mbappe-opt", "prior=none"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mbappe: error: --mbappe-opt prior=...: study prior-ablation varies 'prior' "
                   "across its rows; set another option"]
    # a fixed option of the study may be changed (the constraints ablation under another prior)
    study = STUDIES["constraints-ablation"].with_mbappe_options({"prior": "crafted"})
    assert {c.options["prior"] for c in study.configs} == {"crafted"}


def test_mbappe_opt_is_a_study_setting_that_resume_checks(tiny, cache, tmp_path, capsys):
    out = tmp_path / "study"
    assert main(_argv(cache, out, "--only", "replay", "--mbappe-opt", "preset=paper")) == 0
    capsys.readouterr()
    assert json.loads((out / "study.json").read_text())["settings"]["mbappe_options"] == {"preset": "paper"}
    assert main(_argv(cache, out, "--resume")) == 2
    assert "different settings (mbappe_options)" in capsys.readouterr().err
    assert main(_argv(cache, out, "--resume", "--only", "replay", "--mbappe-opt", "preset=paper")) == 0
    assert "replay: done already, skipped" in capsys.readouterr().out


TINY_MBAPPE = Study(
    name="tiny-mbappe", title="A test prior ablation", description="MBAPPE with and without a prior",
    configs=(StudyConfig("prior-both", "both", "mbappe", {"predictor": "constant_velocity", "prior": "both"}),
             StudyConfig("prior-none", "none", "mbappe",
                         {"predictor": "constant_velocity", "prior": "none"})),
    reference="prior-both", paper_source="test")


def test_a_finished_run_of_the_same_resolved_configuration_is_reused_not_rerun(monkeypatch, cache, tmp_path,
                                                                               capsys):
    """``--reuse CONFIG=RUN``: the default's run (no option: prior=both is the preset's) stands for
    the study's prior-both row, copied in and recorded; a run of another prior, seed or code is
    refused with the difference named, and nothing is copied."""
    monkeypatch.setitem(studies.STUDIES, "tiny-mbappe", TINY_MBAPPE)
    run = tmp_path / "default-run"
    common = ["--split", "smoke", "--cache-dir", cache, "--max-ticks", "5", "--controller", "perfect",
              "--no-progress"]
    assert main(["run", "--planner", "mbappe", "--planner-opt", "predictor=constant_velocity", *common,
                 "--out", str(run)]) == 0
    capsys.readouterr()

    def study(out, *extra):
        return main(["study", "tiny-mbappe", *common, "--out", str(out), *extra])

    refused = tmp_path / "refused"
    assert study(refused, "--reuse", f"prior-both={run}", "--reuse", f"prior-none={run}") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot be reused as 'prior-none'" in err[0]
    assert "prior='both' (study: 'none')" in err[0]
    assert not refused.exists()  # checked before anything is written: prior-both not copied either
    assert study(tmp_path / "s3", "--seed", "3", "--reuse", f"prior-both={run}") == 2
    assert "seed 0 (study: 3)" in capsys.readouterr().err
    assert study(tmp_path / "s4", "--reuse", f"prior-both={tmp_path / 'nowhere'}") == 2
    assert "not a run folder" in capsys.readouterr().err

    out = tmp_path / "study"
    assert study(out, "--only", "prior-both", "--reuse", f"prior-both={run}") == 0
    printed = capsys.readouterr().out
    assert f"prior-both: reused {run}" in printed and "[1/1] prior-both: done already, skipped" in printed
    assert (pd.read_parquet(out / "prior-both" / "results.parquet")["score"].values
            == pd.read_parquet(run / "results.parquet")["score"].values).all()
    recorded = json.loads((out / "study.json").read_text())["reused"]
    assert recorded["prior-both"]["source"] == str(run)
    assert "reused with `--reuse`" in (out / "study.md").read_text()

    # a run still being written is refused
    from runner.batch.runfolder import RunLock

    with RunLock(run):
        assert study(tmp_path / "s6", "--only", "prior-both", "--reuse", f"prior-both={run}") == 2
    assert "another mbappe run is writing to it" in capsys.readouterr().err
    # a run whose predictor was another one (its provenance) is refused
    original = (run / "run.json").read_text()
    run_json = json.loads(original)
    run_json["provenance"]["planner_record"]["predictor"] = "oracle"
    (run / "run.json").write_text(json.dumps(run_json))
    assert study(tmp_path / "s7", "--only", "prior-both", "--reuse", f"prior-both={run}") == 2
    assert "'predictor': 'oracle'" in capsys.readouterr().err
    (run / "run.json").write_text(original)

    # another code version is refused unless allowed
    run_json = json.loads((run / "run.json").read_text())
    run_json["provenance"]["code_version"] = "0000000000000000"
    (run / "run.json").write_text(json.dumps(run_json))
    assert study(tmp_path / "s5", "--only", "prior-both", "--reuse", f"prior-both={run}") == 2
    assert "pass --allow-code-change" in capsys.readouterr().err
