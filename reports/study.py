"""The report of a study (``mbappe study NAME``): one row per configuration, each a run folder.

Per configuration: CR, DA, EP and Score (x100, as ``reports.aggregate.paper_table``: failed
scenarios count 0 in every metric), each with a 95 % percentile bootstrap interval over the
scenarios (``reports.stats.bootstrap_ci``, 2000 resamples, seed 0), the paired difference of the
score to the study's reference configuration (bootstrap of the per-scenario differences over the
scenarios both ran), the number of scenarios, the failed ones, the wall time, and the paper's
number for the matching row. Written as study.md, study.csv and study.parquet.

This module knows nothing of the study definitions (runner/studies/definitions.py): it is given entries.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mbappe.errors import MbappeError

from . import aggregate
from .stats import bootstrap_ci

METRICS = (("CR", "cr"), ("DA", "da_fail"), ("EP", "ep_ratio"), ("Score", "score"))
RESAMPLES = 2000
LEVEL = 0.95


@dataclass(frozen=True)
class StudyEntry:
    name: str  # the configuration's folder name inside the study folder
    label: str
    planner: str
    options: dict[str, Any] = field(default_factory=dict)
    paper: dict[str, Any] | None = None  # paper_row, paper_CR, paper_DA, paper_EP, paper_Score


def _scenario_table(run_dir: Path) -> tuple[pd.DataFrame, aggregate.RunData]:
    run = aggregate.load_run(run_dir)
    return aggregate.combine_runs([run]), run


def _fmt(value, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _interval(estimate, low, high) -> str:
    if not np.isfinite(estimate):
        return "-"
    return f"{estimate:.1f} [{low:.1f}, {high:.1f}]"


def study_rows(study_dir: Path, entries: list[StudyEntry], reference: str | None = None,
               timings: dict[str, dict] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(one row per entry, every scenario row of every entry). An entry without a run folder is a
    row with status 'not run'."""
    timings = timings or {}
    tables: dict[str, pd.DataFrame] = {}
    runs: dict[str, aggregate.RunData] = {}
    for entry in entries:
        run_dir = study_dir / entry.name
        if (run_dir / "run.json").exists() or (run_dir / "rows").is_dir():
            tables[entry.name], runs[entry.name] = _scenario_table(run_dir)
    if runs:
        aggregate.check_catalogue_versions(list(runs.values()))
    ref_table = tables.get(reference) if reference else None
    records = []
    for entry in entries:
        record: dict[str, Any] = {"config": entry.name, "label": entry.label, "planner": entry.planner,
                                  "options": json.dumps(entry.options)}
        table = tables.get(entry.name)
        if table is None:
            record.update(status="not run", n=0, ok=0, failed=0, pending=None)
        else:
            run = runs[entry.name]
            failed = int((table["status"].astype(str) != "ok").sum()) if len(table) else 0
            pending = len(run.pending)
            record.update(status="complete" if pending == 0 else "incomplete", n=len(table),
                          ok=len(table) - failed, failed=failed, pending=pending)
            for column, source in METRICS:
                values = 100.0 * table[source].to_numpy(float) if len(table) else np.array([])
                estimate, low, high = bootstrap_ci(values, n=RESAMPLES, seed=0, level=LEVEL)
                record.update({column: estimate, f"{column}_low": low, f"{column}_high": high})
            if ref_table is not None and entry.name != reference and len(table) and len(ref_table):
                pair = table[["scenario_id", "score"]].merge(ref_table[["scenario_id", "score"]],
                                                             on="scenario_id", suffixes=("", "_ref"))
                diff = 100.0 * (pair["score"] - pair["score_ref"]).to_numpy(float)
                estimate, low, high = bootstrap_ci(diff, n=RESAMPLES, seed=0, level=LEVEL)
                record.update(dScore=estimate, dScore_low=low, dScore_high=high, paired_n=len(pair))
            wall = timings.get(entry.name, {}).get("wall_s")
            record["wall_s"] = float(wall) if wall is not None else np.nan
            record["scenario_s"] = float(pd.to_numeric(table.get("wall_s"), errors="coerce").sum()) \
                if "wall_s" in table else np.nan
            plan = pd.to_numeric(table.get("plan_time_p95_ms"), errors="coerce") \
                if "plan_time_p95_ms" in table else pd.Series(dtype=float)
            record["plan_p95_ms"] = float(plan.median()) if plan.notna().any() else np.nan
            codes = table["code_version"] if "code_version" in table else pd.Series(dtype=str)
            versions = sorted(set(codes.dropna().astype(str)) - {""})
            record["code_version"] = ",".join(versions)
            record["catalogue_version"] = ",".join(aggregate.run_catalogue_versions(run))
        record.update(entry.paper or {"paper_row": None, "paper_CR": None, "paper_DA": None,
                                      "paper_EP": None, "paper_Score": None})
        records.append(record)
    summary = pd.DataFrame.from_records(records)
    for column in ("CR", "DA", "EP", "Score", "dScore"):
        for suffix in ("", "_low", "_high"):
            if column + suffix not in summary:
                summary[column + suffix] = np.nan
    scenarios = (pd.concat([t.assign(study_config=name) for name, t in tables.items()], ignore_index=True)
                 if tables else pd.DataFrame())
    return summary, scenarios


def _paper_cell(row: pd.Series) -> str:
    if not isinstance(row.get("paper_row"), str) or not row["paper_row"]:
        return "-"
    values = "/".join(_fmt(row.get(k), 0) for k in ("paper_CR", "paper_DA", "paper_EP", "paper_Score"))
    return f"{row['paper_row']}: {values}"


def markdown_table(summary: pd.DataFrame, reference: str | None = None) -> str:
    delta = f"Δ Score vs {reference} [95% CI]" if reference else None
    columns = ["configuration", "n", "failed", "CR [95% CI]", "DA [95% CI]", "EP [95% CI]", "Score [95% CI]",
               *([delta] if delta else []), "wall s", "paper CR/DA/EP/Score"]
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for _, row in summary.iterrows():
        if row["status"] == "not run":
            cells = [row["config"], "0", "-", "-", "-", "-", "not run", *(["-"] if delta else []), "-",
                     _paper_cell(row)]
        else:
            n = str(int(row["n"])) + (f" (+{int(row['pending'])} pending)" if row.get("pending") else "")
            metrics = [_interval(row[c], row[f"{c}_low"], row[f"{c}_high"])
                       for c in ("CR", "DA", "EP", "Score")]
            cells = [row["config"], n, str(int(row["failed"])), *metrics]
            if delta:
                cells.append("reference" if row["config"] == reference
                             else _interval(row["dScore"], row["dScore_low"], row["dScore_high"]))
            cells += [_fmt(row["wall_s"], 0), _paper_cell(row)]
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def render(title: str, summary: pd.DataFrame, settings: dict[str, Any], reference: str | None = None,
           notes: tuple[str, ...] | list[str] = (), paper_source: str = "", description: str = "") -> str:
    agents = settings.get("agents", "non-reactive")
    score_name = "CLS-R" if agents.startswith("reactive") else "CLS-NR"
    described = ", ".join(f"{k} {v}" for k, v in settings.items() if v not in (None, "", []))
    lines = [
        f"# {title}\n",
        *([description + "\n"] if description else []),
        f"Score: nuPlan closed-loop score {score_name} (x100). CR: share of scenarios with an at-fault "
        "collision; DA: share failing drivable-area compliance; EP: mean progress along the expert route "
        "(all x100). Failed scenarios count 0 in every metric. Brackets: 95 % percentile bootstrap "
        f"interval over scenarios ({RESAMPLES} resamples, seed 0)"
        + (f"; Δ: the paired difference to {reference}'s score on the same scenarios." if reference else ".")
        + "\n",
        f"Settings: {described}  ",
        f"Paper numbers: {paper_source or '-'}"
        + (" (the paper reports CLS-NR; compare CLS-R rows with care)" if score_name == "CLS-R" else "")
        + "\n",
        markdown_table(summary, reference),
    ]
    labels = [f"- `{r['config']}`: {r['label']} (`--planner {r['planner']}`"
              + "".join(f" `--planner-opt {k}={v}`" for k, v in json.loads(r["options"]).items()) + ")"
              for _, r in summary.iterrows()]
    lines += ["Configurations:\n", "\n".join(labels) + "\n"]
    if notes:
        lines += ["Notes:\n", "\n".join(f"- {n}" for n in notes) + "\n"]
    done = summary[summary["status"] != "not run"]
    if len(done):
        versions = sorted(set(",".join(done["code_version"].fillna("")).split(",")) - {""})
        catalogues = sorted(set(",".join(done["catalogue_version"].fillna("")).split(",")) - {""})
        lines.append(f"Code version{'s' * (len(versions) > 1)}: {', '.join(versions) or '-'}; catalogue: "
                     f"{', '.join(catalogues) or '-'}. Wall s: the driver's time for that configuration "
                     "(summed over resumes); the scenarios' own times sum to "
                     + ", ".join(f"{r['config']} {_fmt(r['scenario_s'], 0)} s" for _, r in done.iterrows())
                     + ".\n")
    return "\n".join(lines)


def breakdowns(scenarios: pd.DataFrame) -> str:
    """Mean score (x100) of each configuration per scenario type, and per perturbation when the
    split has perturbed scenes (the ``perturbed`` split), as markdown sections."""
    if scenarios.empty or "score" not in scenarios:
        return ""
    frame = scenarios.assign(score=100.0 * pd.to_numeric(scenarios["score"], errors="coerce").fillna(0.0))
    sections = []
    groups = [("scenario_type", "type")]
    if "perturbation" in frame and (frame["perturbation"].astype(str) != "").any():
        frame = frame.assign(perturbation=frame["perturbation"].astype(str).replace("", "none"))
        groups.append(("perturbation", "perturbation"))
    for column, name in groups:
        if column not in frame:
            continue
        pivot = frame.pivot_table(index=column, columns="study_config", values="score", aggfunc="mean")
        counts = frame.groupby([column, "study_config"]).size().groupby(level=0).max()
        header = f"| {name} | n | " + " | ".join(str(c) for c in pivot.columns) + " |"
        rows = [f"| {idx} | {int(counts.loc[idx])} | " + " | ".join(_fmt(v) for v in pivot.loc[idx]) + " |"
                for idx in pivot.index]
        sections.append(f"\n## Score per {name} (mean x100)\n\n{header}\n|"
                        + "---|" * (len(pivot.columns) + 2) + "\n" + "\n".join(rows) + "\n")
    return "".join(sections)


def curve_table(summary: pd.DataFrame, series: str, x: str) -> pd.DataFrame:
    """The finished configurations' score with its interval and the median plan-time p95, one row
    per (series value, x value), from each row's options: the data of the study's curve."""
    rows = []
    for _, row in summary[summary["status"] != "not run"].iterrows():
        options = json.loads(row["options"])
        if series not in options or x not in options:
            continue
        rows.append({series: str(options[series]), x: float(options[x]), "Score": row["Score"],
                     "Score_low": row["Score_low"], "Score_high": row["Score_high"],
                     "plan_p95_ms": row.get("plan_p95_ms", np.nan), "n": int(row["n"])})
    return pd.DataFrame(rows, columns=[series, x, "Score", "Score_low", "Score_high", "plan_p95_ms", "n"])


def curve_section(curve: pd.DataFrame, series: str, x: str, figure: str | None) -> str:
    """Markdown: one row per series value, one column per x value, each cell the score [95 %]
    and the median of the scenarios' plan-time p95 (what the budget bought on this machine)."""
    if curve.empty:
        return ""
    xs = sorted(curve[x].unique())
    header = f"| {series} | " + " | ".join(f"{x} {v:g}" for v in xs) + " |"
    lines = [f"\n## Score over {x}, per {series}\n",
             f"Each cell: score x100 [95 % bootstrap interval]; in parentheses after it, the median over the "
             f"scenarios of their plan-time p95 (ms).{f' Figure: `{figure}`.' if figure else ''}\n",
             header, "|" + "---|" * (len(xs) + 1)]
    for value in sorted(curve[series].unique(), key=str):
        cells = []
        for v in xs:
            hit = curve[(curve[series] == value) & (curve[x] == v)]
            if hit.empty:
                cells.append("not run")
                continue
            r = hit.iloc[0]
            score = _interval(r["Score"], r["Score_low"], r["Score_high"])
            cells.append(f"{score} ({_fmt(r['plan_p95_ms'])} ms)")
        lines.append(f"| {value} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_study_report(study_dir, title: str, entries: list[StudyEntry], settings: dict[str, Any],
                       reference: str | None = None, notes=(), paper_source: str = "",
                       timings: dict[str, dict] | None = None, description: str = "",
                       curve: tuple[str, str] | None = None) -> dict[str, Path]:
    """study.md, study.csv, study.parquet (and study_scenarios.parquet: every scenario row) in
    ``study_dir``; with ``curve=(series, x)`` also study_curve.png and a section with the score
    over option ``x`` per value of option ``series``. Returns the files written."""
    study_dir = Path(study_dir)
    if not study_dir.is_dir():
        raise MbappeError(f"{study_dir}: no study folder there (run the study first, or give --out)")
    if timings is None:
        timings_file = study_dir / "timings.json"
        timings = json.loads(timings_file.read_text()) if timings_file.exists() else {}
    summary, scenarios = study_rows(study_dir, entries, reference, timings)
    if not (summary["status"] != "not run").any():
        raise MbappeError(f"{study_dir}: none of the study's configurations has a run folder here "
                          f"(expected {', '.join(e.name for e in entries)})")
    files = {"markdown": study_dir / "study.md", "csv": study_dir / "study.csv",
             "parquet": study_dir / "study.parquet"}
    extra = ""
    if curve is not None:
        series, x = curve
        points = curve_table(summary, series, x)
        if not points.empty:
            from .plots import study_curve

            files["curve"] = study_curve(points, series, x, study_dir / "study_curve.png")
            extra = curve_section(points, series, x, files["curve"].name)
    files["markdown"].write_text(render(title, summary, settings, reference, notes, paper_source,
                                        description) + extra + breakdowns(scenarios))
    summary.to_csv(files["csv"], index=False)
    summary.to_parquet(files["parquet"], index=False)
    if not scenarios.empty:
        files["scenarios"] = study_dir / "study_scenarios.csv"
        keep = [c for c in ("study_config", "scenario_id", "scenario_type", "map", "perturbation", "status",
                            "error", "score", "cr", "da_fail", "ep_ratio", "wall_s", "plan_time_p95_ms")
                if c in scenarios]
        scenarios[keep].to_csv(files["scenarios"], index=False)
    return files
