"""Issue 12, items 1-6: bad input and faults give one clear line and the documented exit code
(0 all ok, 1 some scenario failed, 2 user error, nothing written), with exact provenance."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from runner.cli.main import main
from sumo_scenarios.catalogue import scenarios_table, write_split
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171
MAX_TICKS = "6"  # short scenarios: the behaviour under test is the harness's, not the planner's


@pytest.fixture
def cache(straight_net, tmp_path):
    """A cache of three scenarios on the straight road (split 'smoke'), logs with checksums."""
    root = tmp_path / "cache"
    scenarios = []
    for i in range(3):
        ego = track_from_speeds("ego", (20.0, -1.6), 0.0, np.full(STEPS, 10.0))
        lead = track_from_speeds("lead", (50.0 + 5.0 * i, -1.6), 0.0, np.full(STEPS, 9.0))
        scenario = write_scenario(root, straight_net, [ego, lead], "ego", ["E0"], log_id=f"log{i}")
        meta_path = root / "logs" / f"log{i}" / "meta.json"
        meta = json.loads(meta_path.read_text())
        meta["checksums"] = {name: hashlib.sha256((meta_path.parent / name).read_bytes()).hexdigest()
                             for name in ("objects.parquet", "agents.parquet", "lights.parquet")}
        meta_path.write_text(json.dumps(meta))
        scenarios.append(scenario)
    pq.write_table(scenarios_table(scenarios), root / "catalogue.parquet")
    write_split(root, "smoke", scenarios)
    return root


def run(cache, out, *extra) -> list[str]:
    return ["run", "--split", "smoke", "--cache-dir", str(cache), "--out", str(out), "--max-ticks", MAX_TICKS,
            "--no-progress", *extra]


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("mbappe: error: ")
    return err[0]


# -- 1. predictor options are checked in the parent -------------------------------------------


@pytest.mark.parametrize("options, expected", [
    (["predictor_checkpoint={bad}"], "{bad}: not a readable predictor checkpoint"),
    (["predictor=learned", "predictor_checkpoint={bad}"], "{bad}: not a readable predictor checkpoint"),
    (["predictor=nosuch"], "unknown predictor 'nosuch'"),
    (["predictor=constant_velocity", "predictor_checkpoint={bad}"], "only read by predictor=learned"),
])
def test_bad_predictor_options_stop_the_run_before_any_worker(cache, tmp_path, capsys, options, expected):
    bad = tmp_path / "random.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    out = tmp_path / "run"
    opts = [a for o in options for a in ("--planner-opt", o.format(bad=bad))]
    assert main(run(cache, out, "--planner", "mbappe", *opts)) == 2
    line = one_error_line(capsys)
    assert expected.format(bad=bad) in line
    assert "weights_only" not in line  # torch's unsafe advice is not repeated (item 6)
    assert not out.exists()


def test_a_plugin_constructor_value_error_is_one_line(cache, tmp_path, capsys):
    out = tmp_path / "run"
    argv = run(cache, out, "--planner", "runner.faults.planners:FaultPlanner", "--planner-opt", "fault=nope")
    assert main(argv) == 2
    assert "unknown fault 'nope'" in one_error_line(capsys)
    assert not out.exists()


# -- 2. exit codes -------------------------------------------------------------------------------


def test_run_exits_1_and_names_the_failed_scenarios(cache, tmp_path, capsys):
    out = tmp_path / "run"
    argv = run(cache, out, "--planner", "runner.faults.planners:FaultPlanner", "--planner-opt", "fault=raise",
               "--limit", "2")
    assert main(argv) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert json.loads(lines[0])["failed"] == 2
    assert sorted(line.split(":")[0] for line in lines[1:]) == ["failed log0-ego-20", "failed log1-ego-20"]
    assert all("planner failure injected" in line for line in lines[1:])


# -- 3. provenance and resume ----------------------------------------------------------------------


def test_resume_keeps_the_start_record_and_refuses_another_code_version(cache, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "1")) == 0
    first = json.loads((out / "run.json").read_text())
    row = json.loads(next((out / "rows").glob("*.json")).read_text())
    assert row["code_version"] == first["provenance"]["code_version"] != ""
    assert row["catalogue_version"] == "unversioned" and len(row["options_hash"]) == 16
    (out / "rows" / "log0-ego-20.json").unlink()  # as if killed before this row was written

    import runner.batch.run

    monkeypatch.setattr(runner.batch.run, "code_version", lambda: "edited0000000000")  # the code was edited
    capsys.readouterr()
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "1", "--resume")) == 2
    line = one_error_line(capsys)
    assert "code version" in line and "--allow-code-change" in line
    assert json.loads((out / "run.json").read_text()) == first  # untouched by the refused resume

    argv = run(cache, out, "--planner", "constant_velocity", "--limit", "1", "--resume",
               "--allow-code-change")
    assert main(argv) == 0
    after = json.loads((out / "run.json").read_text())
    assert {k: after[k] for k in first} == first  # start time, argv, commit of the start kept
    assert [r["code_version"] for r in after["resumes"]] == ["edited0000000000"]
    assert pd.read_parquet(out / "results.parquet")["code_version"].tolist() == ["edited0000000000"]


# -- 4. cache integrity ----------------------------------------------------------------------------


def test_a_damaged_log_is_named_and_the_run_does_not_start(cache, tmp_path, capsys):
    objects = cache / "logs" / "log1" / "objects.parquet"
    data = bytearray(objects.read_bytes())
    data[len(data) // 2] ^= 0xFF
    objects.write_bytes(bytes(data))
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity")) == 2
    line = one_error_line(capsys)
    assert f"{objects}: checksum does not match" in line and "mbappe scenarios build" in line
    assert not out.exists()


def test_the_log_checksum_is_computed_once_per_process(cache, monkeypatch):
    from sumo_scenarios import catalogue

    scenario = catalogue.load_split("smoke", cache)[0]
    calls = []
    real = hashlib.sha256
    monkeypatch.setattr(catalogue.hashlib, "sha256", lambda *a: calls.append(1) or real(*a))
    catalogue._VERIFIED.clear()
    for _ in range(3):
        catalogue.load_log_window(scenario)
        catalogue.load_agents(scenario)
    assert len(calls) == 3  # objects, lights, agents: each hashed once


def test_a_corrupt_catalogue_is_one_line(cache, capsys):
    (cache / "catalogue.parquet").write_bytes(b"PAR1 not really")
    assert main(["scenarios", "list", "--split", "smoke", "--cache-dir", str(cache)]) == 2
    line = one_error_line(capsys)
    assert "catalogue.parquet: the catalogue is corrupt" in line and "mbappe scenarios build" in line


# -- 5. paths and corrupt rows ---------------------------------------------------------------------


def test_unwritable_output_paths_are_one_line(cache, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    bad = blocker / "sub"
    good_run = tmp_path / "good"
    assert main(run(cache, good_run, "--planner", "constant_velocity", "--limit", "1")) == 0
    commands = [
        run(cache, bad, "--planner", "constant_velocity"),
        ["report", str(good_run), "--out", str(bad)],
        ["scenarios", "show", "log0-ego-20", "--cache-dir", str(cache), "--plot", str(bad / "x.png")],
        ["scenarios", "show", "log0-ego-20", "--cache-dir", str(cache), "--plot", str(tmp_path / "x.txt")],
        ["explain", "--scenario", "log0-ego-20", "--cache-dir", str(cache), "--tick", "0", "--out", str(bad)],
        ["scenarios", "build", "--split", "smoke", "--cache-dir", str(bad)],
    ]
    capsys.readouterr()
    for argv in commands:
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        line = [x for x in captured.err.splitlines() if x.startswith("mbappe: error: ")]
        assert len(line) == 1 and "Traceback" not in captured.err, (argv, captured.err)
        assert str(bad) in line[0] or "x.txt" in line[0], line
    assert not (tmp_path / "x.txt").exists()


def test_a_truncated_row_is_named_by_report_and_rerun_by_resume(cache, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "2")) == 0
    row = out / "rows" / "log0-ego-20.json"
    good = json.loads(row.read_text())
    row.write_text(row.read_text()[:60])
    (out / "results.parquet").unlink()  # report then reads the rows
    capsys.readouterr()
    assert main(["report", str(out), "--out", str(tmp_path / "report")]) == 2
    assert f"{row}: corrupt result row" in one_error_line(capsys)
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "2", "--resume")) == 0
    assert "running log0-ego-20 again" in capsys.readouterr().err
    again = json.loads(row.read_text())
    keys = ("status", "ticks", "error")
    assert {k: again[k] for k in keys} == {k: good[k] for k in keys}


# -- 6. retry, lock, foreign folders, max ticks, read-only commands, abbreviations ---------------


def test_retry_failed_reruns_only_the_failed_rows(cache, tmp_path, capsys):
    trigger = tmp_path / "transient"
    trigger.write_text("fail while this file exists")
    out = tmp_path / "run"
    opts = ["--planner", "runner.faults.planners:FaultPlanner", "--planner-opt", "fault=log1-ego-20=kill",
            "--planner-opt", f"when_file={trigger}"]
    assert main(run(cache, out, *opts)) == 1
    assert "log1-ego-20: WorkerDied" in capsys.readouterr().out
    kept = (out / "rows" / "log0-ego-20.json").stat().st_mtime_ns
    trigger.unlink()  # the transient cause is gone
    assert main(run(cache, out, *opts, "--retry-failed")) == 0
    results = pd.read_parquet(out / "results.parquet")
    assert results["status"].tolist() == ["ok", "ok", "ok"]
    assert (out / "rows" / "log0-ego-20.json").stat().st_mtime_ns == kept  # ok rows not rerun
    old = json.loads((out / "retried" / "log1-ego-20.0.json").read_text())
    assert old["status"] == "failed" and "SIGKILL" in old["error"]
    assert json.loads((out / "run.json").read_text())["resumes"][0]["retry_failed"] is True


def test_a_locked_or_foreign_run_folder_is_refused(cache, tmp_path, capsys):
    from runner.batch.runfolder import RunLock

    out = tmp_path / "run"
    out.mkdir()
    with RunLock(out):  # another run is writing there
        assert main(run(cache, out, "--planner", "constant_velocity")) == 2
        assert f"pid {os.getpid()}" in one_error_line(capsys)
    (out / "run.json").write_text(json.dumps({"config": {"planner": "idm"}}))  # another run, no rows yet
    assert main(run(cache, out, "--planner", "constant_velocity")) == 2
    assert "run.json" in one_error_line(capsys)
    assert not (out / "rows").exists()


def test_max_ticks_must_be_positive(cache, tmp_path, capsys):
    argv = run(cache, tmp_path / "run", "--planner", "constant_velocity")
    argv[argv.index("--max-ticks") + 1] = "0"
    assert main(argv) == 2
    assert "--max-ticks must be at least 1" in one_error_line(capsys)
    assert not (tmp_path / "run").exists()


def test_show_with_an_unknown_id_writes_nothing(cache, capsys):
    pq.write_table(scenarios_table([]), cache / "catalogue.parquet")  # stale: show must not rebuild it
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in cache.rglob("*") if p.is_file()}
    assert main(["scenarios", "show", "no-such-id", "--cache-dir", str(cache)]) == 2
    assert "unknown scenario id 'no-such-id'" in one_error_line(capsys)
    after = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in cache.rglob("*") if p.is_file()}
    assert after == before


def test_option_abbreviations_are_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "planner", "--simul", "64"])  # (--planner is an option of its own now)
    assert exit_info.value.code == 2
    assert "unrecognized arguments: --simul" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--plan", "idm", "--split", "smoke"])


# -- 7. issue 25: tracebacks that are one line now ------------------------------------------------


def test_a_binary_scenario_list_is_one_line(cache, tmp_path, capsys):
    binary = tmp_path / "ids.bin"
    binary.write_bytes(bytes(range(128, 256)) * 8)
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--scenarios", f"@{binary}")) == 2
    assert f"{binary}: not a text file of scenario ids" in one_error_line(capsys)
    assert not out.exists()


def test_a_plugin_planner_with_a_syntax_error_is_one_line(cache, tmp_path, capsys, monkeypatch):
    package = tmp_path / "mypkg_issue25"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "bad.py").write_text("class Planner:\n    def plan(self x):\n        pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "mypkg_issue25.bad:Planner")) == 2
    line = one_error_line(capsys)
    assert f"{package / 'bad.py'}:2: planner 'mypkg_issue25.bad:Planner': SyntaxError" in line
    assert not out.exists()


def test_an_unreadable_meta_json_stops_the_run(cache, tmp_path, capsys):
    meta = cache / "logs" / "log1" / "meta.json"
    meta.write_bytes(b"\xff\xfe not json")  # the checksums cannot be read: the log cannot be checked
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity")) == 2
    line = one_error_line(capsys)
    assert f"{meta}: unreadable log record" in line and "cannot be checked" in line
    assert not out.exists()


def test_list_with_a_corrupt_catalogue_and_no_split_is_one_line(cache, capsys):
    (cache / "catalogue.parquet").write_bytes(b"PAR1 not really")
    assert main(["scenarios", "list", "--cache-dir", str(cache)]) == 2
    assert "catalogue.parquet: the catalogue is corrupt" in one_error_line(capsys)


def test_show_plot_on_a_damaged_map_is_one_line(cache, tmp_path, capsys):
    from sumo_scenarios.catalogue import get_scenario

    net = get_scenario("log0-ego-20", cache).net_file
    Path(net).write_text("<net><edge id='a'>")  # truncated
    plot = tmp_path / "x.png"
    assert main(["scenarios", "show", "log0-ego-20", "--cache-dir", str(cache), "--plot", str(plot)]) == 2
    assert f"{net}: cannot be read as a SUMO network" in one_error_line(capsys)
    assert not plot.exists()


@pytest.mark.parametrize("extra, expected", [
    (["--max-samples", "0"], "--max-samples must be >= 1, got 0"),
    (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
    (["--out", "{blocker}/x.pt"], "{blocker}/x.pt: cannot write the checkpoint file"),
])
def test_predictor_train_checks_its_options_before_training(cache, tmp_path, capsys, monkeypatch, extra,
                                                            expected):
    import mbappe.predictors.train

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setattr(mbappe.predictors.train, "train", lambda *a, **k: pytest.fail("trained"))
    argv = ["predictor", "train", "--split", "smoke", "--cache-dir", str(cache),
            "--out", str(tmp_path / "c.pt"), *[e.format(blocker=blocker) for e in extra]]
    assert main(argv) == 2
    assert expected.format(blocker=blocker) in one_error_line(capsys)
    assert not (tmp_path / "c.pt").exists()


def test_export_and_view_name_a_damaged_history(cache, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "2")) == 0
    missing = out / "histories" / "log0-ego-20" / "ego.parquet"
    missing.unlink()
    damaged = out / "histories" / "log1-ego-20" / "agents.parquet"
    damaged.write_bytes(b"PAR1 not really")
    capsys.readouterr()
    for scenario_id, path, problem in (("log0-ego-20", missing, "missing from the stored history"),
                                       ("log1-ego-20", damaged, "damaged history table")):
        export = tmp_path / f"export-{scenario_id}"
        assert main(["export", "sumo", str(out), scenario_id, "--out", str(export)]) == 2
        assert f"{path}: {problem}" in one_error_line(capsys)
        assert not export.exists()
    site = tmp_path / "site"
    assert main(["view", str(out), "--out", str(site), "--jobs", "1"]) == 1  # the site, with two notes
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("mbappe: warning: ") for line in err)
    assert str(missing) in err[0] and str(damaged) in err[1]
    assert (site / "index.html").exists()
    page = (site / "scenarios" / "log1-ego-20.html").read_text()
    assert '"status":"unreadable"' in page.replace(" ", "") and "history unreadable" in page


# -- 8. issue 25: the bad-input audit (python -m runner.faults.audit) ---------------------------------


def test_build_jobs_must_be_positive(tmp_path, capsys):
    cache = tmp_path / "c"
    assert main(["scenarios", "build", "--split", "smoke", "--jobs", "0", "--cache-dir", str(cache)]) == 2
    assert "--jobs must be at least 1, got 0" in one_error_line(capsys)
    assert not cache.exists()


def test_list_with_an_unknown_map_is_an_error_not_an_empty_list(cache, capsys):
    assert main(["scenarios", "list", "--map", "nosuch", "--cache-dir", str(cache)]) == 2
    assert "unknown map 'nosuch'" in one_error_line(capsys)


@pytest.mark.parametrize("damage", ["binary", "folder"])
def test_a_damaged_split_file_is_one_line(cache, capsys, damage):
    split = cache / "splits" / "smoke.txt"
    split.unlink()
    if damage == "binary":
        split.write_bytes(bytes(range(128, 256)) * 8)
    else:
        split.mkdir()
    assert main(["scenarios", "list", "--split", "smoke", "--cache-dir", str(cache)]) == 2
    line = one_error_line(capsys)
    assert f"{split}: " in line and "mbappe scenarios build --split smoke" in line


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf"])
def test_planner_timeout_must_be_a_positive_number(cache, tmp_path, capsys, value):
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--planner-timeout", value)) == 2
    assert "--planner-timeout must be a positive number of seconds" in one_error_line(capsys)
    assert not out.exists()
    study = ["study", "prior-ablation", "--split", "smoke", "--cache-dir", str(cache), "--out", str(out),
             "--planner-timeout", value, "--no-progress"]
    assert main(study) == 2
    assert "--planner-timeout must be a positive number of seconds" in one_error_line(capsys)
    assert not out.exists()


def test_a_planner_option_of_the_wrong_type_stops_the_run(cache, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "idm", "--planner-opt", "target_speed=fast")) == 2
    line = one_error_line(capsys)
    assert "planner 'idm': bad options" in line and "fast" in line
    assert not out.exists()


@pytest.mark.parametrize("missing", ["lights", "net"])
def test_a_missing_cache_file_stops_the_run_before_any_worker(cache, tmp_path, capsys, missing):
    from sumo_scenarios.catalogue import get_scenario

    scenario = get_scenario("log0-ego-20", cache)
    path = scenario.log_dir / "lights.parquet" if missing == "lights" else scenario.net_file
    path.unlink()
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "1")) == 2
    assert f"{path}: missing from the cached" in one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("damage", ["truncated", "unreadable meta.json"])
def test_a_damaged_map_stops_the_run_before_any_worker(cache, tmp_path, capsys, damage):
    from sumo_scenarios.catalogue import get_scenario

    net = get_scenario("log0-ego-20", cache).net_file
    meta = net.parent / "meta.json"
    meta.write_text(json.dumps({"checksums": {net.name: hashlib.sha256(net.read_bytes()).hexdigest()}}))
    if damage == "truncated":
        net.write_bytes(net.read_bytes()[:500])
    else:
        meta.write_bytes(b"\xff\xfe not json")
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "1")) == 2
    line = one_error_line(capsys)
    assert (f"{net}: checksum does not match" in line if damage == "truncated"
            else f"{meta}: unreadable map record" in line)
    assert not out.exists()


@pytest.mark.parametrize("damage", ["folder", "no columns"])
def test_a_results_parquet_that_is_no_table_of_rows_is_named(cache, tmp_path, capsys, damage):
    out = tmp_path / "run"
    assert main(run(cache, out, "--planner", "constant_velocity", "--limit", "1")) == 0
    results = out / "results.parquet"
    results.unlink()
    if damage == "folder":
        results.mkdir()
    else:
        pd.DataFrame({"a": [1]}).to_parquet(results)
    capsys.readouterr()
    report = tmp_path / "report"
    assert main(["report", str(out), "--out", str(report)]) == 2
    assert f"{results}: is " in one_error_line(capsys)
    assert not report.exists()


@pytest.mark.parametrize("option, value", [("--rtol", "-1"), ("--atol", "nan"), ("--rtol", "inf")])
def test_compare_tolerances_must_be_finite_and_non_negative(tmp_path, capsys, option, value):
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), option, value]) == 2
    assert f"{option} must be a finite number >= 0, got {value}" in one_error_line(capsys)


def test_compare_names_a_damaged_history_table(cache, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(run(cache, a, "--planner", "constant_velocity", "--limit", "1")) == 0
    assert main(run(cache, b, "--planner", "constant_velocity", "--limit", "1")) == 0
    ego = b / "histories" / "log0-ego-20" / "ego.parquet"
    ego.write_bytes(ego.read_bytes()[:100])
    capsys.readouterr()
    assert main(["compare", str(a), str(b)]) == 1
    out = capsys.readouterr().out
    assert f"log0-ego-20 history ego.parquet differs ({ego}: damaged history table" in out


def test_explain_checks_the_predictor_before_the_closed_loop(cache, tmp_path, capsys):
    bad = tmp_path / "random.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    out = tmp_path / "explain"
    argv = ["explain", "--scenario", "log0-ego-20", "--tick", "0", "--out", str(out), "--cache-dir",
            str(cache), "--planner-opt", f"predictor_checkpoint={bad}"]
    assert main(argv) == 2
    assert f"{bad}: not a readable predictor checkpoint" in one_error_line(capsys)
    assert not out.exists()


def test_view_checks_its_sources_before_writing(cache, tmp_path, capsys):
    good = tmp_path / "run"
    assert main(run(cache, good, "--planner", "constant_velocity", "--limit", "1")) == 0
    folder = tmp_path / "folder"
    folder.mkdir()
    site = tmp_path / "site"
    capsys.readouterr()
    for argv, expected in (([str(folder)], f"{folder}: has no results.parquet"),
                           ([str(good), "--jobs", "0"], "--jobs must be at least 1, got 0"),
                           ([str(good), "--scenario", "no-such-id"], "none of the scenarios no-such-id")):
        assert main(["view", *argv, "--out", str(site)]) == 2, argv
        assert expected in one_error_line(capsys)
        assert not site.exists()


@pytest.mark.parametrize("option, value", [("--agents", "-1"), ("--repeats", "0")])
def test_bench_metrics_checks_its_numbers(capsys, option, value):
    assert main(["bench", "metrics", option, value]) == 2
    assert f"{option} must be >= " in one_error_line(capsys)


@pytest.mark.parametrize("argv, expected", [
    (["bench", "harness", "--split", "smoke", "--repeat", "0"], "--repeat must be at least 1, got 0"),
    (["bench", "planner", "--split", "smoke", "--simulations", "0"],
     "--simulations must be at least 1, got 0"),
    (["bench", "planner", "--split", "smoke", "--simulations", "64", "--planner-opt", "simulations=128"],
     "--simulations 64 and --planner-opt simulations=128 disagree: give one"),
    (["bench", "predictor", "--agents", "abc"], "--agents 'abc': expected comma-separated agent counts"),
    (["bench", "predictor", "--repeats", "0"], "--repeats must be at least 1, got 0"),
    (["bench", "predictor", "--predictors", "constant_velocity", "--checkpoint", "x.pt"],
     "--checkpoint x.pt: only read by the learned predictor"),
])
def test_bench_options_are_checked_before_timing(cache, capsys, argv, expected):
    assert main([*argv, "--cache-dir", str(cache)] if argv[1] != "predictor" else argv) == 2
    assert expected in one_error_line(capsys)


def test_study_resume_needs_a_study(cache, tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["study", "prior-ablation", "--split", "smoke", "--limit", "1", "--cache-dir", str(cache), "--out",
            str(out), "--resume", "--no-progress"]
    assert main(argv) == 2
    assert f"{out}: does not exist: there is no study to resume" in one_error_line(capsys)
    assert not out.exists()
    out.mkdir()
    assert main(argv) == 2
    assert f"{out}: holds no study.json" in one_error_line(capsys)
    assert list(out.iterdir()) == []


def test_predictor_eval_refuses_an_ignored_checkpoint_and_no_scenarios(cache, tmp_path, capsys):
    bad = tmp_path / "random.pt"
    bad.write_bytes(b"x")
    base = ["predictor", "eval", "--split", "smoke", "--cache-dir", str(cache)]
    assert main([*base, "--predictors", "constant_velocity", "--checkpoint", str(bad)]) == 2
    assert f"--checkpoint {bad}: only read by the learned predictor" in one_error_line(capsys)
    assert main([*base, "--max-scenarios", "0"]) == 2
    assert "--max-scenarios must be >= 1, got 0" in one_error_line(capsys)



def test_a_folder_or_a_missing_file_in_place_of_a_cache_file_says_so(cache, tmp_path, capsys):
    from sumo_scenarios.catalogue import get_scenario

    net = get_scenario("log0-ego-20", cache).net_file
    net.unlink()
    plot = tmp_path / "x.png"
    assert main(["scenarios", "show", "log0-ego-20", "--cache-dir", str(cache), "--plot", str(plot)]) == 2
    assert f"{net}: missing from the cache" in one_error_line(capsys)
    assert not plot.exists()
    (cache / "catalogue.parquet").unlink()
    (cache / "catalogue.parquet").mkdir()
    assert main(["scenarios", "list", "--cache-dir", str(cache)]) == 2
    assert f"{cache / 'catalogue.parquet'}: is a folder, not the catalogue" in one_error_line(capsys)


def test_output_paths_of_view_export_and_eval_are_checked_first(cache, tmp_path, capsys, monkeypatch):
    import mbappe.predictors.evaluate

    good = tmp_path / "run"
    assert main(run(cache, good, "--planner", "constant_velocity", "--limit", "1")) == 0
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    folder = tmp_path / "t.csv"
    folder.mkdir()
    monkeypatch.setattr(mbappe.predictors.evaluate, "evaluate", lambda *a, **k: pytest.fail("evaluated"))
    capsys.readouterr()
    for argv, expected in (
            (["view", str(good), "--out", str(blocker)], f"{blocker}: cannot write the viewer folder"),
            (["export", "sumo", str(good), "log0-ego-20", "--out", str(blocker)],
             f"{blocker}: cannot write the export folder"),
            (["predictor", "eval", "--split", "smoke", "--cache-dir", str(cache), "--predictors",
              "constant_velocity", "--csv", str(folder)], f"{folder}: the CSV file is a folder")):
        assert main(argv) == 2, argv
        assert expected in one_error_line(capsys)
    assert blocker.read_text() == "x"

# The audit's cheapest cases, through its own code path (subprocesses, fixtures, checks), so the
# script cannot rot: python -m runner.faults.audit runs them all (docs/runner.md).
AUDIT_SAMPLE = ["build-unknown-split", "list-no-catalogue", "list-unknown-map", "import-missing-file",
                "run-workers-0", "report-no-sources", "compare-two-non-run-folders",
                "bench-metrics-repeats-0"]


def test_the_audit_script_runs_a_sample_of_its_cases(cache, tmp_path):
    from runner.faults.audit import CASES, markdown, run_audit

    assert len(CASES) >= 45 and len({c.name for c in CASES}) == len(CASES)
    commands = {"scenarios", "run", "report", "explain", "compare", "view", "export", "predictor", "study",
                "bench"}
    assert {c.command.split()[0] for c in CASES} >= commands
    results = run_audit(tmp_path / "audit", cache, AUDIT_SAMPLE, progress=False)
    assert sorted(r["case"] for r in results) == sorted(AUDIT_SAMPLE)
    assert [(r["case"], r["problems"]) for r in results if not r["ok"]] == []
    assert all(r["code"] == 2 and r["answer"].startswith("mbappe") for r in results)
    assert f"{len(AUDIT_SAMPLE)} cases, {len(AUDIT_SAMPLE)} pass, 0 tracebacks" in markdown(results)
