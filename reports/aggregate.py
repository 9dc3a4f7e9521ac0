"""Reading run folders and aggregating their rows into the paper's table shape.

A run folder (written by ``mbappe run``) holds ``run.json`` (the configuration) and either
``results.parquet`` (a finished run) or ``rows/<scenario_id>.json`` (one row per finished
scenario, while the run is going). A row has the scenario ids, the planner configuration,
``status`` (ok / failed), ``error`` and every key of ``reports.metrics.evaluate``.

Rules (shared/specs/nuplan-metrics.md): the overall score is the mean over all scenarios (not a
mean of type means); a failed scenario counts as 0 in every metric (so it counts in CR and DA as
a failure, and as EP 0 and score 0) and is listed. Table values are x100.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.errors import InputFileError, MbappeError

from .metrics import METRIC_NAMES

TABLE_COLUMNS = ("CR", "DA", "EP", "Score")  # the paper's columns
SHORT_NAMES = {
    "no_ego_at_fault_collisions": "NC", "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC", "ego_is_making_progress": "EMP",
    "ego_progress_along_expert_route": "EP", "time_to_collision_within_bound": "TTC",
    "speed_limit_compliance": "SLC", "ego_is_comfortable": "C",
}
CONFIG_FIELDS = ("planner", "planner_options", "agents", "controller")


@dataclass
class RunData:
    path: Path
    config: dict
    rows: pd.DataFrame
    expected: int | None  # scenarios the run was asked for, when run.json says
    source: str  # 'results.parquet' or 'rows/*.json'
    pending: list = field(default_factory=list)
    name: str = ""  # how the report names the run: the folder's name, longer when two share it
    from_table: bool = False  # a run of a saved table (its name is the table's 'run' value)

    def __post_init__(self):
        self.name = self.name or self.path.name


def name_runs(runs: list[RunData]) -> list[RunData]:
    """Give runs that share a folder name (``runs/a/idm`` and ``runs/b/idm``) the trailing parts of
    their paths that tell them apart (``a/idm``, ``b/idm``), so their rows are never merged into
    one configuration; MbappeError when the same folder is given twice."""
    full = [(run.name,) if run.from_table else run.path.resolve().parts for run in runs]
    seen: dict[tuple, Path] = {}
    for run, parts in zip(runs, full, strict=True):
        if parts in seen and not run.from_table:
            raise InputFileError(run.path, "is given twice")
        seen[parts] = run.path
    for i, run in enumerate(runs):
        others = [p for j, p in enumerate(full) if j != i]
        k = 1
        while k < len(full[i]) and any(p[-k:] == full[i][-k:] for p in others):
            k += 1
        run.name = "/".join(full[i][-k:]) if k > 1 else run.name
    return runs


def _run_settings(config: dict) -> dict:
    """run.json keeps the configuration under 'config' (runner/batch/run.py); accept it flat too."""
    nested = config.get("config")
    return {**config, **nested} if isinstance(nested, dict) else config


def _expected_scenarios(config: dict) -> tuple[int | None, list]:
    config = _run_settings(config)
    for key in ("scenario_ids", "scenarios"):
        value = config.get(key)
        if isinstance(value, list):
            ids = [str(v.get("scenario_id", v)) if isinstance(v, dict) else str(v) for v in value]
            return len(ids), ids
    for key in ("n_scenarios", "num_scenarios", "total_scenarios", "total"):
        value = config.get(key)
        if isinstance(value, int):
            return value, []
    return None, []


TABLE_SUFFIXES = (".csv", ".parquet")


def table_spec(spec: str | Path) -> tuple[Path, list[str] | None] | None:
    """``FILE`` or ``FILE:RUN,RUN`` when FILE is a saved table (a report's scenarios.csv, or a
    parquet of rows with a ``run`` column), else None (a run folder)."""
    text = str(spec)
    for candidate, runs in ((text, None), *([tuple(text.rsplit(":", 1))] if ":" in text else [])):
        path = Path(candidate)
        if path.suffix in TABLE_SUFFIXES and not path.is_dir():
            names = None if runs is None else [r for r in runs.split(",") if r]
            return path, names
    return None


def load_table_runs(path: Path, names: list[str] | None = None) -> list[RunData]:
    """The runs of a saved table (``mbappe report``'s scenarios.csv keeps every row of the runs
    it was made from, with their ``run`` name), one RunData each, so published rows can be
    reported beside new runs without running them again. ``names``: only these runs."""
    if not path.is_file():
        raise InputFileError(path, "no such file (a report's scenarios.csv, or a run folder)")
    try:
        table = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path, low_memory=False)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad file for the user
        raise InputFileError(path, f"cannot be read as a table of rows ({exc})") from exc
    missing = [c for c in ("run", "scenario_id", "status") if c not in table.columns]
    if missing:
        raise InputFileError(path, f"is not a table of result rows (no {', '.join(missing)} column)")
    available = list(dict.fromkeys(table["run"].astype(str)))
    unknown = [n for n in names or [] if n not in available]
    if unknown:
        raise InputFileError(path, f"has no run '{unknown[0]}' (runs: {', '.join(available)})")
    runs = []
    for name in names or available:
        # the labels the report adds (made again from the rows)
        rows = table[table["run"].astype(str) == name].drop(columns=["run", "config"], errors="ignore")
        runs.append(RunData(Path(name), {}, rows.reset_index(drop=True), len(rows), path.name, [],
                            name=name, from_table=True))
    return runs


def load_sources(specs) -> list[RunData]:
    """Run folders and saved tables (``table_spec``), in the order given."""
    runs: list[RunData] = []
    for spec in specs:
        table = table_spec(spec)
        runs.extend(load_table_runs(*table) if table else [load_run(spec)])
    return name_runs(runs)


def load_run(run_dir: str | Path) -> RunData:
    path = Path(run_dir)
    if not path.is_dir():
        raise InputFileError(path, "is not a run folder")
    config: dict = {}
    run_json = path / "run.json"
    if run_json.exists():
        try:
            config = json.loads(run_json.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputFileError(run_json, f"is not valid JSON ({exc})") from exc
    results = path / "results.parquet"
    rows = None
    if results.exists():
        if not results.is_file():  # pandas would read a folder as an empty dataset
            raise InputFileError(results, "is a folder, not the run's table of rows")
        try:
            rows = pd.read_parquet(results)
        except Exception as exc:  # noqa: BLE001 - any pyarrow failure is a corrupt file for the user
            raise InputFileError(results, f"cannot be read ({exc})") from exc
        missing = [c for c in ("scenario_id", "status") if c not in rows.columns]
        if missing:
            raise InputFileError(results, f"is not a table of result rows (no {', '.join(missing)} column)")
        source = "results.parquet"
        if _rows_newer_than(path, results, rows):  # an interrupted --resume: rows/ holds the truth
            rows = None
    if rows is None:
        records = []
        for row_file in sorted((path / "rows").glob("*.json")):
            # rows are written whole (temporary file + rename), so a row that does not parse is
            # damaged, not half-written: name it rather than report without it
            try:
                record = json.loads(row_file.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise InputFileError(row_file, f"corrupt result row ({exc}); delete it and run "
                                               f"`mbappe run --resume` to run that scenario again") from exc
            if not isinstance(record, dict) or "scenario_id" not in record or "status" not in record:
                raise InputFileError(row_file, "not a result row (no scenario_id/status); delete it and "
                                               "run `mbappe run --resume` to run that scenario again")
            records.append(record)
        if not records and not run_json.exists():
            raise InputFileError(path, "has no results.parquet, rows/*.json or run.json")
        rows = pd.DataFrame.from_records(records)
        source = "rows/*.json"
    expected, ids = _expected_scenarios(config)
    done = set(rows["scenario_id"].astype(str)) if "scenario_id" in rows.columns else set()
    pending = [i for i in ids if i not in done]
    return RunData(path, config, rows, expected, source, pending)


def _rows_newer_than(path: Path, results: Path, table: pd.DataFrame) -> bool:
    """Whether ``rows/`` has a row newer than ``results.parquet`` or one it lacks (a --resume or
    --retry-failed interrupted before it gathered the rows again): then the rows are read."""
    files = list((path / "rows").glob("*.json"))
    if not files:
        return False
    gathered = results.stat().st_mtime_ns
    ids = set(table["scenario_id"].astype(str)) if "scenario_id" in table.columns else set()
    return {f.stem for f in files} != ids or any(f.stat().st_mtime_ns > gathered for f in files)


def _options_label(options) -> str:
    if options is None or (isinstance(options, float) and np.isnan(options)):
        return ""
    if isinstance(options, str):
        try:
            options = json.loads(options) if options.strip() else {}
        except json.JSONDecodeError:
            return options
    if isinstance(options, dict):
        # None is how `--planner-opt prior=none` arrives (parse_options): shown as the word typed
        return ",".join(f"{k}={'none' if options[k] is None else options[k]}" for k in sorted(options))
    return str(options)


def config_label(row: pd.Series) -> str:
    """'planner(k=v,...) [agents, controller]': one planner configuration."""
    planner = str(row.get("planner", "") or "?")
    options = _options_label(row.get("planner_options"))
    extras = [str(row[c]) for c in ("agents", "controller")
              if c in row and isinstance(row[c], str) and row[c]]
    label = planner + (f"({options})" if options else "")
    return label + (f" [{', '.join(extras)}]" if extras else "")


UNRECORDED_VERSION = "unrecorded"


def run_catalogue_versions(run: RunData) -> list[str]:
    """The catalogue versions of a run's rows (run.json's when the rows predate the column)."""
    recorded = (run.config.get("provenance") or {}).get("catalogue_version") or UNRECORDED_VERSION
    if "catalogue_version" in run.rows.columns and len(run.rows):
        values = run.rows["catalogue_version"].fillna(recorded).astype(str)
        return sorted(set(values))
    return [str(recorded)]


def check_catalogue_versions(runs: list[RunData], allow_mixed: bool = False) -> list[str]:
    """The catalogue versions of the runs; MbappeError (one line naming two of them) when they
    differ and ``allow_mixed`` is not set: scores on two versions of the benchmark do not compare."""
    by_version: dict[str, list[str]] = {}
    for run in runs:
        for version in run_catalogue_versions(run):
            by_version.setdefault(version, []).append(run.name)
    versions = sorted(by_version)
    if len(versions) > 1 and not allow_mixed:
        a, b = versions[0], versions[1]
        more = f" (and {len(versions) - 2} more)" if len(versions) > 2 else ""
        raise MbappeError(f"the runs mix catalogue versions {a} ({', '.join(by_version[a])}) and {b} "
                          f"({', '.join(by_version[b])}){more}: pass --allow-mixed to report them together")
    return versions


TRACKING_COLUMNS = ("expert_distance_mean_m", "expert_distance_max_m", "expert_distance_first_tick_over_1m",
                    "expert_path_distance_max_m")


def tracking_table(table: pd.DataFrame, by: str = "scenario_type") -> pd.DataFrame:
    """Tracking error of the log-replay configs (distance of the ego to the expert, m) per ``by``
    value and overall: mean of the scenario means, mean and max of the scenario maxima, share of
    scenarios ever over 1 m (%), max distance to the expert's path."""
    if table.empty or "planner" not in table or not all(c in table for c in TRACKING_COLUMNS):
        return pd.DataFrame()
    rows = table[(table["planner"].astype(str) == "log_replay") & (table["status"].astype(str) == "ok")]
    if rows.empty:
        return pd.DataFrame()
    rows = rows.assign(**{c: pd.to_numeric(rows[c], errors="coerce") for c in TRACKING_COLUMNS})
    frames = []
    for frame in (rows, rows.assign(**{by: "all"})):
        grouped = frame.groupby(["config", by], sort=True)
        frames.append(pd.DataFrame({
            "n": grouped.size(),
            "mean_m": grouped["expert_distance_mean_m"].mean(),
            "max_mean_m": grouped["expert_distance_max_m"].mean(),
            "max_m": grouped["expert_distance_max_m"].max(),
            "over_1m_%": 100.0 * grouped["expert_distance_first_tick_over_1m"].apply(
                lambda v: v.notna().mean()),
            "path_max_m": grouped["expert_path_distance_max_m"].max(),
        }).reset_index())
    return pd.concat(frames, ignore_index=True)


def combine_runs(runs: list[RunData]) -> pd.DataFrame:
    """All rows of all runs with a ``config`` label, a ``run`` name and failed rows zeroed. Rows
    of different catalogue versions (allowed by ``--allow-mixed``) get the version in their
    config label."""
    frames = []
    for run in name_runs(runs):
        rows = run.rows.copy()
        if rows.empty:
            continue
        recorded = (run.config.get("provenance") or {}).get("catalogue_version") or UNRECORDED_VERSION
        rows["catalogue_version"] = (rows["catalogue_version"].fillna(recorded).astype(str)
                                     if "catalogue_version" in rows.columns else str(recorded))
        planner = _run_settings(run.config).get("planner", "?")
        for column, default in (("planner", planner), ("scenario_type", "?"), ("map", "?"), ("status", "ok"),
                                ("error", ""), ("perturbation", "")):
            if column not in rows.columns:
                rows[column] = default
        rows["run"] = run.name
        frames.append(rows)
    if not frames:
        return pd.DataFrame(columns=["scenario_id", "scenario_type", "map", "config", "run", "status"])
    table = pd.concat(frames, ignore_index=True)
    table["perturbation"] = table["perturbation"].astype(object).fillna("").astype(str)
    table["config"] = table.apply(config_label, axis=1)
    if table["catalogue_version"].nunique() > 1:
        table["config"] = table["config"] + " {" + table["catalogue_version"] + "}"
    # The same configuration in two run folders stays two rows of the table.
    runs_per_config = table.groupby("config")["run"].nunique()
    doubled = table["config"].map(runs_per_config) > 1
    table.loc[doubled, "config"] = table.loc[doubled, "config"] + " @" + table.loc[doubled, "run"]
    for name in (*METRIC_NAMES, "score", "ep_ratio"):
        if name not in table.columns:
            table[name] = np.nan
        table[name] = pd.to_numeric(table[name], errors="coerce")
    # A run that finished but whose metrics could not be computed is no success either.
    no_metrics = (table["status"].astype(str) == "ok") & table["score"].isna()
    if no_metrics.any():
        if "metrics_error" in table.columns:
            reason = table["metrics_error"]
        else:
            reason = pd.Series("missing", index=table.index)
        table.loc[no_metrics, "status"] = "failed"
        table.loc[no_metrics, "error"] = "metrics: " + reason[no_metrics].fillna("missing").astype(str)
    failed = table["status"].astype(str) != "ok"
    for name in (*METRIC_NAMES, "score", "ep_ratio"):
        table.loc[failed, name] = 0.0
    table["cr"] = np.where(failed, 1.0, (table["no_ego_at_fault_collisions"] < 1.0).astype(float))
    table["da_fail"] = np.where(failed, 1.0, (table["drivable_area_compliance"] == 0.0).astype(float))
    return table


def paper_table(table: pd.DataFrame, by: str | None = None) -> pd.DataFrame:
    """CR, DA, EP, Score (x100) and the counts, per config (and per ``by`` column when given)."""
    keys = ["config"] if by is None else [by, "config"]
    if table.empty:
        return pd.DataFrame(columns=[*keys, "n", "ok", "failed", *TABLE_COLUMNS])
    grouped = table.groupby(keys, sort=True)
    out = pd.DataFrame({
        "n": grouped.size(),
        "ok": grouped["status"].apply(lambda s: int((s == "ok").sum())),
        "failed": grouped["status"].apply(lambda s: int((s != "ok").sum())),
        "CR": 100.0 * grouped["cr"].mean(),
        "DA": 100.0 * grouped["da_fail"].mean(),
        "EP": 100.0 * grouped["ep_ratio"].mean(),
        "Score": 100.0 * grouped["score"].mean(),
    })
    for name, short in SHORT_NAMES.items():
        if short != "EP":
            out[short] = 100.0 * grouped[name].mean()
    return out.reset_index()


def score_pivot(table: pd.DataFrame, by: str = "scenario_type") -> pd.DataFrame:
    """Mean score x100: one row per ``by`` value, one column per config."""
    if table.empty:
        return pd.DataFrame()
    return 100.0 * table.pivot_table(index=by, columns="config", values="score", aggfunc="mean")


def failed_rows(table: pd.DataFrame) -> pd.DataFrame:
    columns = [c for c in ("config", "scenario_id", "scenario_type", "map", "error") if c in table.columns]
    return table.loc[table["status"].astype(str) != "ok", columns].reset_index(drop=True)


def imperfect_rows(table: pd.DataFrame) -> pd.DataFrame:
    """ok scenarios that did not score 1, with the metrics that cost them (for 'why not 1').
    Score and metric values x100, like every other table."""
    ok = table[(table["status"].astype(str) == "ok") & (table["score"] < 1.0)]
    if ok.empty:
        return pd.DataFrame(columns=["config", "scenario_id", "scenario_type", "score", "lost"])

    def lost(row: pd.Series) -> str:
        parts = [f"{SHORT_NAMES[n]}={100.0 * row[n]:.0f}" for n in METRIC_NAMES if row[n] < 1.0]
        for detail in ("collision_class", "comfort_failing_signals"):
            if detail in row and isinstance(row[detail], str) and row[detail]:
                parts.append(f"{detail}={row[detail]}")
        return " ".join(parts)

    out = ok[["config", "scenario_id", "scenario_type", "score"]].copy()
    out["score"] = 100.0 * out["score"]
    out["lost"] = ok.apply(lost, axis=1)
    return out.sort_values(["config", "score"]).reset_index(drop=True)


def run_counts(runs: list[RunData]) -> pd.DataFrame:
    records = []
    for run in runs:
        status = run.rows["status"].astype(str) if "status" in run.rows.columns else pd.Series(dtype=str)
        done = len(run.rows)
        records.append({
            "run": run.name, "catalogue_version": ", ".join(run_catalogue_versions(run)),
            "source": run.source, "done": done, "ok": int((status == "ok").sum()),
            "failed": int((status != "ok").sum()) if done else 0,
            "pending": (run.expected - done) if run.expected is not None else "unknown",
        })
    return pd.DataFrame.from_records(records)


def check_by(by: str) -> str:
    columns = {"type": "scenario_type", "map": "map", "perturbation": "perturbation"}
    if by not in columns:
        raise MbappeError(f"--by {by}: expected 'type', 'map' or 'perturbation'")
    return columns[by]


PAIRED_METRICS = {"Score": "score", "CR": "cr", "DA": "da_fail", "EP": "ep_ratio"}


def reference_config(table: pd.DataFrame, reference: str) -> str:
    """The config label that ``reference`` names: a run's name (its folder) or a config label."""
    if table.empty:
        raise MbappeError(f"--paired-to {reference}: the report has no rows")
    labels = sorted(table["config"].unique())
    if reference in labels:
        return reference
    by_run = table.loc[table["run"].astype(str) == reference, "config"].unique()
    if len(by_run) == 1:
        return str(by_run[0])
    runs = sorted(table["run"].astype(str).unique())
    raise MbappeError(f"--paired-to {reference}: no run or configuration of that name in the report "
                      f"(runs: {', '.join(runs)})")


def paired_references(table: pd.DataFrame, references: list[str]) -> dict[str, str]:
    """Which reference config each other config is paired to: the one with the same agents and
    controller (a reactive MBAPPE to a reactive PDM-Closed), else the first reference."""
    def mode(config: str) -> tuple:
        rows = table.loc[table["config"] == config]
        return tuple(str(rows[c].iloc[0]) if c in rows and len(rows) else ""
                     for c in ("agents", "controller"))

    by_mode: dict[tuple, str] = {}
    for reference in references:
        by_mode.setdefault(mode(reference), reference)
    return {config: by_mode.get(mode(config), references[0])
            for config in sorted(table["config"].unique()) if config not in references}


def paired_table(table: pd.DataFrame, reference: str, by: str | None = None,
                 n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per config (and per ``by`` value), the paired difference to ``reference`` (a config label)
    on the scenarios both ran: mean of the per-scenario differences x100 and its 95 % percentile
    bootstrap interval, for the score, CR, DA and EP; ``better``/``worse``: scenarios whose score
    differs by more than 0.01. Paired, because two planners on the same scenes share the scenes'
    difficulty: the interval of a difference is much narrower than the two scores' own."""
    from .stats import bootstrap_ci

    keys = ["scenario_id"] + ([by] if by else [])
    values = list(PAIRED_METRICS.values())
    ref = table[table["config"] == reference].set_index("scenario_id")[values]
    records = []
    for config, rows in table[table["config"] != reference].groupby("config", sort=True):
        joined = rows[keys + values].merge(ref.add_suffix("_ref"), left_on="scenario_id", right_index=True,
                                           how="inner")
        groups = [(None, joined)] if by is None else list(joined.groupby(by, sort=True))
        for value, part in groups:
            record = {"config": config} | ({by: value} if by else {}) | {"n": len(part)}
            for short, name in PAIRED_METRICS.items():
                diff = 100.0 * (part[name] - part[f"{name}_ref"]).to_numpy(dtype=float)
                est, low, high = bootstrap_ci(diff, n=n_boot, seed=seed)
                record |= {f"d{short}": est, f"d{short}_low": low, f"d{short}_high": high}
            delta = (part["score"] - part["score_ref"]).to_numpy(dtype=float)
            record |= {"better": int((delta > 0.01).sum()), "worse": int((delta < -0.01).sum())}
            records.append(record)
    columns = ["config", *([by] if by else []), "n",
               *[f"d{s}{x}" for s in PAIRED_METRICS for x in ("", "_low", "_high")], "better", "worse"]
    return pd.DataFrame.from_records(records, columns=columns)
