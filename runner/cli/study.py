"""``mbappe study NAME``: a named set of planner configurations (runner/studies/definitions.py) run on one
split, one ``mbappe run`` folder per configuration inside the study folder, and one report
(reports/study.py: study.md, study.csv, study.parquet) with bootstrap intervals beside the
paper's numbers.

Study folder ``DIR``: ``study.json`` (the study, its settings, argv, each resume), ``<config>/``
(a normal run folder: run.json, rows/, histories/, results.parquet), ``timings.json`` (driver
wall time per configuration, summed over resumes), ``study.md`` / ``.csv`` / ``.parquet``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from mbappe.errors import MbappeError
from runner.cli.run import add_run_limits, add_selection_options, check_run_limits

# What makes two invocations the same study (checked by --resume): the scenario selection and the
# run settings every configuration shares (and the --mbappe-opt options, recorded only when given).
SETTING_KEYS = ("split", "types", "limit", "per_type", "seed", "agents", "controller", "max_ticks",
                "planner_timeout")


def register(subparsers) -> None:
    from runner.studies.definitions import STUDIES

    parser = subparsers.add_parser(
        "study", help="run a named set of configurations (paper comparison, ablations) and report them",
        description="Run every configuration of a named study on a split (one mbappe run folder per "
                    "configuration inside --out) and write one report, study.md/.csv/.parquet, with 95 % "
                    "bootstrap intervals and the paper's numbers. Studies: " + ", ".join(STUDIES) + ".")
    add = parser.add_argument
    add("name", metavar="NAME", help=f"the study: {', '.join(STUDIES)}")
    add("--split", default="val14", help="scenario split (default val14)")
    add_selection_options(add)
    add("--out", default=None, metavar="DIR",
        help="study folder (default runs/study-NAME-<split>[-ptN]-<agents>-<controller>-s<seed>)")
    add("--only", default=None, metavar="CONFIG[,CONFIG]", help="run only these configurations")
    add("--mbappe-opt", action="append", default=[], metavar="KEY=VALUE",
        help="an MBAPPE option added to every MBAPPE row (repeatable; e.g. preset=paper runs the study on "
             "the paper's literal reading); the option the study varies cannot be set")
    add("--resume", action="store_true",
        help="continue the study in --out: finished configurations are skipped, unfinished ones resumed, "
             "new ones (--only) added")
    add("--allow-code-change", action="store_true",
        help="let --resume finish a configuration's run with another code version than its start")
    add("--reuse", action="append", default=[], metavar="CONFIG=RUN",
        help="take configuration CONFIG from the finished run folder RUN (copied in) instead of running "
             "it, when RUN ran the same planner with the same resolved options on the same scenarios, "
             "agents, controller, seed and catalogue (repeatable; recorded in study.json; a run of other "
             "code needs --allow-code-change)")
    add("--dry-run", action="store_true", help="print the configurations and exit")
    add("--report-only", action="store_true",
        help="write the report from the run folders already in --out (nothing runs)")
    add_run_limits(add)
    parser.set_defaults(func=handle)


def _mbappe_options(args: argparse.Namespace) -> dict:
    from mbappe.planning import parse_options

    return parse_options(getattr(args, "mbappe_opt", None))


def default_out(args: argparse.Namespace) -> Path:
    subset = f"-pt{args.per_type}" if args.per_type else ""
    extra = "".join(f"-{k}-{v}" for k, v in sorted(_mbappe_options(args).items()))
    agents = args.agents.replace(":", "-")  # reactive:cautious -> reactive-cautious
    return Path("runs") / (f"study-{args.name}-{args.split}{subset}{extra}-{agents}-{args.controller}"
                           f"-s{args.seed}")


def _settings(args: argparse.Namespace) -> dict:
    settings = {k: getattr(args, k) for k in SETTING_KEYS}
    extra = _mbappe_options(args)
    if extra:  # only when given, so the study.json of a study without it stays as it was
        settings["mbappe_options"] = extra
    return settings


def _entries_for(study, agents: str):
    """The report's entries: the paper's CLS-NR row, or under reactive agents the published CLS-R
    figure where the study has one (else the CLS-NR row, which the report flags)."""
    from reports.study import StudyEntry

    entries = []
    for config in study.configs:
        reactive = agents.startswith("reactive")
        paper = config.paper_reactive if reactive and config.paper_reactive else config.paper
        entries.append(StudyEntry(config.name, config.label, config.planner, dict(config.options),
                                  paper.as_dict() if paper else None))
    return entries


def _run_args(args: argparse.Namespace, out: Path, config) -> str:
    """The ``mbappe run`` command a configuration amounts to (what the study runs in-process)."""
    parts = [config.run_command(), f"--split {args.split}"]
    if args.types:
        parts.append("--types " + " ".join(args.types))
    if args.per_type:
        parts.append(f"--per-type {args.per_type}")
    if args.limit:
        parts.append(f"--limit {args.limit}")
    parts.append(f"--agents {args.agents} --controller {args.controller} --seed {args.seed}")
    if args.max_ticks:
        parts.append(f"--max-ticks {args.max_ticks}")
    if args.planner_timeout:
        parts.append(f"--planner-timeout {args.planner_timeout}")
    parts.append(f"--workers {args.workers} --out {out / config.name}")
    return " ".join(parts)


def dry_run(study, configs, args) -> int:
    from mbappe.planning import BUILTIN_PLANNERS

    out = Path(args.out) if args.out else default_out(args)
    print(f"study {study.name}: {study.title}")
    print(f"  {study.description}")
    print(f"  split {args.split}" + (f", {args.per_type} per type" if args.per_type else "")
          + f", agents {args.agents}, controller {args.controller}, seed {args.seed}; folder {out}")
    for config in configs:
        paper = config.paper
        values = (paper.cr, paper.da, paper.ep, paper.score) if paper else ()
        paper_text = (f"paper {paper.label}: " + "/".join("-" if v is None else f"{v:.0f}" for v in values)
                      if paper else "paper -")
        missing = config.planner not in BUILTIN_PLANNERS and ":" not in config.planner
        print(f"{config.name}: {config.label}; {paper_text}"
              + ("; planner not registered yet" if missing else ""))
        print(f"    {_run_args(args, out, config)}")
    return 0


def write_report(study, out: Path, settings: dict) -> dict:
    from reports.study import write_study_report

    notes = tuple(study.notes)
    study_json = out / "study.json"
    reused = _read_json(study_json).get("reused", {}) if study_json.is_file() else {}
    notes += tuple(f"`{name}`: the rows of the run `{record['source']}` (code version "
                   f"{record['code_version']}), reused with `--reuse`: the same planner, resolved "
                   f"options, scenarios and catalogue"
                   for name, record in sorted(reused.items()))
    return write_study_report(out, study.title, _entries_for(study, settings.get("agents", "non-reactive")),
                              settings, reference=study.reference, notes=notes,
                              paper_source=study.paper_source, description=study.description,
                              curve=study.curve)


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MbappeError(f"{path}: cannot be read ({exc})") from exc


def _write_json(path: Path, payload: dict) -> None:
    from runner.batch.spec import write_json_atomic

    write_json_atomic(path, payload)


def _finished(run_dir: Path, ids: list[str]) -> bool:
    """A configuration is done when its run.json asked for these scenarios and each has a row."""
    from runner.batch.run import finished_ids

    run_json = run_dir / "run.json"
    if not run_json.exists():
        return False
    config = _read_json(run_json).get("config", {})
    return config.get("scenario_ids") == ids and set(ids) <= finished_ids(run_dir)


def _resolved(planner: str, options: dict, source: Path | None = None) -> dict:
    """What a planner's options amount to under this code: for MBAPPE the resolved search
    configuration (the preset's values under the options given, the preset's name aside), so that
    ``prior=both`` and no option compare equal; any other planner's options as given (JSON
    values). The predictor is compared by what ran (``planner_record``), not here."""
    if planner != "mbappe":
        return {k: json.dumps(v, sort_keys=True, default=str) for k, v in sorted(options.items())}
    from dataclasses import asdict

    from mbappe.mcts.config import MctsConfig

    options = {k: v for k, v in options.items() if k not in ("predictor", "predictor_checkpoint", "seed")}
    try:
        config = MctsConfig.from_options(**options)
    except MbappeError as exc:
        where = f"{source}/run.json: its planner options do not build here: " if source else ""
        raise MbappeError(f"{where}{exc}") from exc
    return {k: v for k, v in asdict(config).items() if k != "preset"}


def check_reuse(specs: list[str], configs, out: Path, ids: list[str], args, catalogue: str) -> list:
    """``--reuse CONFIG=RUN``, checked before anything is written: each RUN must be a finished run,
    not being written, of what the study would run for CONFIG (the planner, its resolved options
    and the predictor it ran, the scenarios, agents, controller, seed, run limits, catalogue, and
    the code unless --allow-code-change). Returns [(config name, RUN, its run.json)] to copy; a
    refusal is an MbappeError naming RUN and each difference."""
    from runner.batch.run import _planner_record
    from runner.batch.runfolder import code_version, is_locked
    from runner.batch.spec import BatchSpec

    by_name = {c.name: c for c in configs}
    planned, seen = [], set()
    for spec in specs:
        name, sep, source = spec.partition("=")
        if not sep or not name or not source:
            raise MbappeError(f"--reuse {spec!r}: expected CONFIG=RUN_FOLDER")
        if name not in by_name:
            raise MbappeError(f"--reuse {spec!r}: '{name}' is not among the configurations this call runs "
                              f"({', '.join(by_name)})")
        if name in seen:
            raise MbappeError(f"--reuse {spec!r}: '{name}' is given twice")
        seen.add(name)
        config, src = by_name[name], Path(source)
        if not (src / "run.json").is_file():
            raise MbappeError(f"{src}: not a run folder (no run.json), cannot be reused as '{name}'")
        if is_locked(src):
            raise MbappeError(f"{src}: another mbappe run is writing to it; wait for it before reusing it")
        if not _finished(src, ids):
            raise MbappeError(f"{src}: not a finished run of this study's {len(ids)} scenarios, cannot be "
                              f"reused as '{name}'")
        recorded = _read_json(src / "run.json")
        ran, provenance = recorded.get("config", {}), recorded.get("provenance", {})
        wanted = {"planner": config.planner, "agents": args.agents, "controller": args.controller,
                  "seed": args.seed, "max_ticks": args.max_ticks, "planner_timeout": args.planner_timeout}
        differ = [f"{k} {ran.get(k)!r} (study: {v!r})" for k, v in wanted.items() if ran.get(k) != v]
        if provenance.get("catalogue_version") != catalogue:
            differ.append(f"catalogue {provenance.get('catalogue_version')} (study: {catalogue})")
        if not differ:
            theirs = _resolved(config.planner, dict(ran.get("planner_options") or {}), src)
            ours = _resolved(config.planner, dict(config.options))
            differ += [f"{k}={theirs.get(k)!r} (study: {ours.get(k)!r})"
                       for k in sorted(set(theirs) | set(ours)) if theirs.get(k) != ours.get(k)]
        if not differ and "planner_record" in provenance:
            would = _planner_record(BatchSpec(config.planner, dict(config.options)))
            if provenance["planner_record"] != would:
                differ.append(f"{provenance['planner_record']} (study: {would})")
        if differ:
            raise MbappeError(f"{src}: cannot be reused as '{name}': it ran {'; '.join(differ)}")
        here = code_version()
        if provenance.get("code_version") != here and not args.allow_code_change:
            raise MbappeError(f"{src}: ran code version {provenance.get('code_version')}, this is {here}: "
                              f"pass --allow-code-change to reuse it as '{name}' anyway")
        dest = out / name
        if dest.exists() and not (_finished(dest, ids) and _read_json(dest / "run.json") == recorded):
            raise MbappeError(f"{dest}: already holds another run; remove it to reuse {src}")
        planned.append((name, src, recorded))
    return planned


def copy_reused(planned: list, out: Path, recorded_before: dict) -> dict:
    """Copy each checked RUN into ``out/CONFIG`` (through a temporary folder, so an interrupted
    copy leaves no half run folder behind). Returns {config: record} for study.json."""
    import shutil

    from runner.batch.runfolder import LOCK_FILES

    records = {}
    for name, src, recorded in planned:
        dest = out / name
        record = {"source": str(src), "code_version": recorded.get("provenance", {}).get("code_version")}
        if dest.exists():  # the same run copied by an earlier call: recorded if that call was not
            if name not in recorded_before:
                records[name] = {**record, "reused_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            continue
        partial = out / f".{name}.partial-{os.getpid()}"
        shutil.rmtree(partial, ignore_errors=True)
        shutil.copytree(src, partial, ignore=shutil.ignore_patterns(*LOCK_FILES))
        os.replace(partial, dest)
        records[name] = {**record, "reused_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        print(f"{name}: reused {src} (same planner, options, predictor, scenarios and catalogue)", flush=True)
    return records


def report_only(study, args) -> int:
    out = Path(args.out) if args.out else default_out(args)
    study_json = out / "study.json"
    if study_json.exists():
        recorded = _read_json(study_json)
        if recorded.get("study") != study.name:
            raise MbappeError(f"{out} holds study '{recorded.get('study')}', not '{study.name}'")
        settings = recorded.get("settings", _settings(args))
        # the report describes the rows as they ran: the study's recorded --mbappe-opt, not this call's
        from runner.studies.definitions import get_study

        study = get_study(study.name).with_mbappe_options(settings.get("mbappe_options") or {})
    else:  # run folders gathered by hand: the command line says what they are
        settings = _settings(args)
    files = write_report(study, out, settings)
    print(files["markdown"].read_text().rstrip())
    print(f"\nwritten: {', '.join(str(p) for p in files.values())}")
    return 0


def handle(args: argparse.Namespace) -> int:
    """Exit codes as ``mbappe run``: 0 every scenario of every configuration ok, 1 some failed,
    2 a user error (unknown study or configuration, a planner that is not registered or refuses
    its options, a bad selection, a folder of another study...), before anything runs."""
    from runner.studies.definitions import check_config, get_study

    study = get_study(args.name).with_mbappe_options(_mbappe_options(args))
    configs = study.select(args.only)
    if args.dry_run and args.report_only:
        raise MbappeError("--dry-run and --report-only exclude each other")
    if args.reuse and (args.dry_run or args.report_only):
        raise MbappeError("--reuse runs nothing to check with --dry-run or --report-only: leave it out")
    if args.dry_run:
        return dry_run(study, configs, args)
    if args.report_only:
        return report_only(study, args)
    check_run_limits(args)
    for config in configs:  # every planner builds (and loads its predictor) before anything runs
        check_config(config)

    from mbappe.paths import writable_dir
    from runner.batch.run import run_batch
    from runner.batch.runfolder import RunLock, is_run_folder
    from runner.batch.selection import select_scenarios
    from runner.batch.spec import BatchSpec
    from runner.loop.closed_loop import RunConfig
    from sumo_scenarios.catalogue import catalogue_version, load_split, resolve_cache, verify_logs

    scenarios = select_scenarios(load_split(args.split, cache_dir=args.cache_dir), args.types, args.limit,
                                 args.per_type, args.seed, ids=args.scenarios)
    if not scenarios:
        raise MbappeError(f"no scenario of split '{args.split}' matches the selection")
    verify_logs(scenarios)
    ids = [s.scenario_id for s in scenarios]
    out = Path(args.out) if args.out else default_out(args)
    settings = _settings(args)
    if args.resume and not (out / "study.json").is_file():  # else --resume would start a new study
        state = "holds no study.json" if out.exists() else "does not exist"
        raise MbappeError(f"{out}: {state}: there is no study to resume")
    if is_run_folder(out):
        raise MbappeError(f"{out}: a run folder (run.json or rows/), not a study folder: choose another "
                          f"--out (a study keeps one run folder per configuration inside its own)")
    planned_reuse = check_reuse(args.reuse, configs, out, ids, args,
                                catalogue_version(args.cache_dir)) if args.reuse else []
    writable_dir(out, "study")
    with RunLock(out):
        study_json = out / "study.json"
        version = catalogue_version(args.cache_dir)
        record = {"study": study.name, "settings": settings, "scenario_ids": ids,
                  "cache_dir": str(resolve_cache(args.cache_dir)), "catalogue_version": version,
                  "argv": sys.argv,
                  "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        if study_json.exists():
            if not args.resume:
                raise MbappeError(f"{out} already holds a study: pass --resume to continue it, "
                                  f"or choose another --out")
            previous = _read_json(study_json)
            if previous.get("study") != study.name:
                raise MbappeError(f"{out} holds study '{previous.get('study')}', not '{study.name}'")
            changed = [k for k in (*SETTING_KEYS, "mbappe_options")
                       if previous.get("settings", {}).get(k) != settings.get(k)]
            if changed:
                raise MbappeError(f"{study_json}: --resume with different settings ({', '.join(changed)})")
            if previous.get("scenario_ids") != ids:
                raise MbappeError(f"{study_json}: --resume selects other scenarios than the study's "
                                  f"(the split changed?)")
            _check_study_catalogue(out, previous, version, configs, args.cache_dir)
            previous.setdefault("resumes", []).append({k: record[k] for k in ("argv", "started_utc")})
            _write_json(study_json, previous)
        else:
            held = [c.name for c in study.configs if (out / c.name).exists()]
            if held and not args.resume:
                raise MbappeError(f"{out} already holds run folders ({', '.join(held)}): pass --resume, "
                                  f"or choose another --out")
            _write_json(study_json, record)
        if planned_reuse:
            before = _read_json(study_json).get("reused", {})
            reused = copy_reused(planned_reuse, out, before)
            if reused:
                recorded = _read_json(study_json)
                recorded.setdefault("reused", {}).update(reused)
                _write_json(study_json, recorded)
        timings_file = out / "timings.json"
        timings = _read_json(timings_file) if timings_file.exists() else {}
        run = RunConfig(agents=args.agents, controller=args.controller, seed=args.seed,
                        planner_timeout=args.planner_timeout, max_ticks=args.max_ticks)
        info = {"split": args.split, "types": args.types, "limit": args.limit, "per_type": args.per_type,
                "cache_dir": str(resolve_cache(args.cache_dir)), "backend": "local", "study": study.name}
        any_failed = False
        for index, config in enumerate(configs, 1):
            run_dir = out / config.name
            head = f"[{index}/{len(configs)}] {config.name}"
            if _finished(run_dir, ids):
                print(f"{head}: done already, skipped", flush=True)
                any_failed |= _failed_rows(run_dir) > 0
                continue
            resume = (run_dir / "run.json").exists() or (run_dir / "rows").is_dir()
            print(f"{head}: {'resuming' if resume else 'running'} {config.run_command()} on "
                  f"{len(ids)} scenarios", flush=True)
            started = time.perf_counter()
            try:
                results = run_batch(scenarios, BatchSpec(config.planner, dict(config.options), run), run_dir,
                                    workers=args.workers, resume=resume, progress=not args.no_progress,
                                    run_info=info, allow_code_change=args.allow_code_change)
            finally:  # an interrupted session's time counts too (--resume adds the rest)
                wall = time.perf_counter() - started
                entry = timings.setdefault(config.name, {"wall_s": 0.0, "sessions": 0})
                entry["wall_s"] = float(entry["wall_s"]) + wall
                entry["sessions"] = int(entry["sessions"]) + 1
                _write_json(timings_file, timings)
            failed = int((results["status"] != "ok").sum())
            any_failed |= failed > 0
            mean = ""
            if "score" in results and len(results):
                scores = results["score"].where(results["status"] == "ok", 0.0).astype(float).fillna(0.0)
                mean = f", score {100.0 * scores.mean():.1f}"
            print(f"{head}: {len(results) - failed} ok, {failed} failed{mean}, {wall:.0f} s", flush=True)
            for row in results[results["status"] != "ok"].itertuples():
                print(f"{head}: failed {row.scenario_id}: {' '.join(str(row.error).split())}", flush=True)
        files = write_report(study, out, settings)
    print()
    print(files["markdown"].read_text().rstrip())
    print(f"\nwritten: {', '.join(str(p) for p in files.values())}")
    return 1 if any_failed else 0


def _check_study_catalogue(out: Path, previous: dict, version: str, configs, cache_dir) -> None:
    """--resume on another catalogue is refused before any configuration runs (a configuration
    not started yet would otherwise be run on the new catalogue before a started one refuses):
    study.json's version (recorded since issue 25) and every started run's."""
    recorded = [(out / "study.json", previous.get("catalogue_version"))]
    for config in configs:
        run_json = out / config.name / "run.json"
        if run_json.is_file():
            provenance = _read_json(run_json).get("provenance") or {}
            recorded.append((run_json, provenance.get("catalogue_version")))
    for path, was in recorded:
        if was is not None and was != version:
            raise MbappeError(f"{path}: the study was run on catalogue version {was} "
                              f"({previous.get('cache_dir', 'its cache')}), this cache has {version}; "
                              f"resuming would mix two catalogues: resume with the study's --cache-dir")


def _failed_rows(run_dir: Path) -> int:
    from runner.batch.run import gather

    rows = gather(run_dir)
    return int((rows["status"] != "ok").sum()) if len(rows) else 0
