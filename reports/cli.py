"""``mbappe report RUN_DIR [RUN_DIR ...] [--out DIR] [--by type|map]``: the paper's table
(CR, DA, EP, Score, x100) per planner configuration, overall and per scenario type (or map),
written as report.md, CSV, report.html and plots."""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from mbappe.errors import MbappeError


def _markdown(frame: pd.DataFrame, index: bool = False) -> str:
    """A pipe table without the optional 'tabulate' package."""
    if index:
        frame = frame.reset_index()
    if frame.empty:
        return "(none)\n"
    columns = [str(c) for c in frame.columns]

    def cell(value) -> str:
        if isinstance(value, float):
            return "" if pd.isna(value) else f"{value:.1f}"
        return str(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def _metres(frame: pd.DataFrame) -> pd.DataFrame:
    """Distances with two decimals (the tables' default one is too coarse for tracking errors)."""
    out = frame.copy()
    for column in out.columns:
        if column.endswith("_m"):
            out[column] = out[column].map(lambda v: "" if pd.isna(v) else f"{v:.2f}")
    return out


def _replay_links(frame: pd.DataFrame, out: Path, viewer: Path | None,
                  table: pd.DataFrame | None = None) -> pd.DataFrame:
    """``scenario_id`` as a markdown link to its page of the run viewer site ``viewer`` (``mbappe
    view --out``), relative to the report folder, opened at the row's first failure
    (``#t=<seconds>s``, the earliest ``*_first_failure_s`` of that row in ``table``, the whole
    table of rows, by config and scenario); unchanged where the site has no such page."""
    if viewer is None or frame.empty or "scenario_id" not in frame:
        return frame
    import math
    import os

    from .viewer import _safe_name

    source = frame if table is None else table
    firsts = source[[c for c in source.columns if c.endswith("_first_failure_s")]].min(axis=1)
    keys = [k for k in ("config", "scenario_id") if k in frame.columns and k in source.columns]
    first = dict(zip(map(tuple, source[keys].astype(str).to_numpy()), firsts, strict=True))

    def link(row):
        scenario_id = row["scenario_id"]
        page = Path(viewer) / "scenarios" / f"{_safe_name(str(scenario_id))}.html"
        if not page.exists():
            return scenario_id
        when = first.get(tuple(str(row[k]) for k in keys))
        moment = f"#t={when:.1f}s" if when is not None and math.isfinite(when) else ""
        return f"[{scenario_id}]({Path(os.path.relpath(page.resolve(), out.resolve())).as_posix()}{moment})"

    frame = frame.copy()
    frame["scenario_id"] = frame.apply(link, axis=1)
    return frame


def _per_map_section(table, by: str, aggregate, paper_columns: list[str]) -> list[str]:
    """With ``--by type`` over several maps (the real split's cities, test14's maps): the
    paper columns per map too, so a city's or a map's share of the result is in the same report."""
    if by != "type" or table.empty or table["map"].nunique() < 2:
        return []
    per_map = aggregate.paper_table(table, by="map")
    return ["## Per map\n", _markdown(per_map[["map", *paper_columns]])]


def _per_perturbation_section(table, by: str, aggregate, paper_columns: list[str]) -> list[str]:
    """Runs on perturbed scenes (the ``perturbed`` split): the paper columns and the score per
    type for each perturbation, so a kind's share of the result is in the same report."""
    if by == "perturbation" or table.empty or not (table["perturbation"] != "").any():
        return []
    frame = table.assign(perturbation=table["perturbation"].replace("", "none"))
    per = aggregate.paper_table(frame, by="perturbation")
    pivot = aggregate.score_pivot(frame, by="perturbation")
    pivot.insert(0, "n", frame.groupby(["perturbation", "config"]).size().groupby(level=0).max())
    return ["## Per perturbation\n", _markdown(per[["perturbation", *paper_columns]]),
            "## Score per perturbation (mean x100)\n", _markdown(pivot.reset_index())]


def _interval(est: float, low: float, high: float) -> str:
    return f"{est:+.1f} [{low:+.1f}, {high:+.1f}]"


def _paired_section(table, column: str, by: str, references: list[str], aggregate, files: dict,
                    out: Path) -> list[str]:
    """``--paired-to``: every other config's difference to its reference on the same scenarios,
    with 95 % bootstrap intervals, overall and per ``by`` group (paired.csv keeps every bound).
    With several references (one per agent mode, say), a config is paired to the one that shares
    its agents and controller, else to the first."""
    if not references:
        return []
    labels = [aggregate.reference_config(table, r) for r in references]
    members = aggregate.paired_references(table, labels)
    groups = [(by, column)]
    if by != "perturbation" and (table["perturbation"] != "").any():
        groups.append(("perturbation", "perturbation"))
    frame = table.assign(perturbation=table["perturbation"].replace("", "none"))
    overall_parts, group_parts = [], [[] for _ in groups]
    for label in labels:
        configs = [label] + [c for c, ref in members.items() if ref == label]
        part = frame[frame["config"].isin(configs)]
        overall_parts.append(aggregate.paired_table(part, label).assign(reference=label))
        for i, (_, col) in enumerate(groups):
            group_parts[i].append(aggregate.paired_table(part, label, by=col).assign(reference=label))
    overall = pd.concat(overall_parts, ignore_index=True)
    per_group = [pd.concat(parts, ignore_index=True) for parts in group_parts]
    files["paired_csv"] = out / "paired.csv"
    pd.concat([overall.assign(group="all")]
              + [g.rename(columns={col: "group"}) for (_, col), g in zip(groups, per_group, strict=True)],
              ignore_index=True).to_csv(files["paired_csv"], index=False)
    shown = pd.DataFrame({
        "config": overall["config"], **({"minus": overall["reference"]} if len(labels) > 1 else {}),
        "n": overall["n"],
        **{f"Δ {m} [95% CI]": [_interval(*r) for r in
                                overall[[f"d{m}", f"d{m}_low", f"d{m}_high"]].to_numpy()]
           for m in aggregate.PAIRED_METRICS},
        "better": overall["better"], "worse": overall["worse"]})
    named = " and ".join(labels)
    minus = "its reference (the one of its agent mode)" if len(labels) > 1 else labels[0]
    sections = [f"## Paired differences to {named}\n",
                f"Each configuration minus {minus} "
                "on the scenarios both ran (x100; CR and DA in points "
                "of the share of scenarios): the mean of the per-scenario differences and its 95 % "
                "percentile bootstrap interval (2,000 resamples, seed 0). better / worse: scenarios whose "
                "score differs by more than 0.01.\n", _markdown(shown)]
    for (name, col), grouped in zip(groups, per_group, strict=True):
        cells = grouped.assign(cell=[_interval(*r) for r in
                                     grouped[["dScore", "dScore_low", "dScore_high"]].to_numpy()])
        pivot = cells.pivot_table(index=col, columns="config", values="cell", aggfunc="first")
        sections += [f"## Paired score difference to {named} per {name}\n", _markdown(pivot.reset_index())]
    return sections


def write_report(run_dirs: list[str], out: Path, by: str = "type",
                 allow_mixed: bool = False, viewer: Path | None = None,
                 paired_to: str | list[str] | None = None) -> dict[str, Path]:
    """``viewer``: a run viewer site (``mbappe view --out DIR``): each scenario row links to its replay.
    ``paired_to``: a run (folder name) or config label, or several (one per agent mode), to give
    every other config's paired differences to."""
    import os

    from . import aggregate, plots
    from .html import markdown_to_html

    column = aggregate.check_by(by)
    runs = aggregate.load_sources(run_dirs)
    versions = aggregate.check_catalogue_versions(runs, allow_mixed)
    table = aggregate.combine_runs(runs)
    references = [paired_to] if isinstance(paired_to, str) else list(paired_to or [])
    for reference in references:  # a wrong name fails before anything is written
        aggregate.reference_config(table, reference)
    tracking = aggregate.tracking_table(table, by=column)
    out.mkdir(parents=True, exist_ok=True)
    counts = aggregate.run_counts(runs)
    overall = aggregate.paper_table(table)
    grouped = aggregate.paper_table(table, by=column)
    pivot = aggregate.score_pivot(table, by=column)
    failed = aggregate.failed_rows(table)
    imperfect = aggregate.imperfect_rows(table)
    score_names = sorted(table["score_name"].dropna().astype(str).unique()) if "score_name" in table else []

    files = {"summary_csv": out / "summary.csv", f"by_{by}_csv": out / f"by_{by}.csv",
             "scenarios_csv": out / "scenarios.csv", "failed_csv": out / "failed.csv",
             "markdown": out / "report.md", "html": out / "report.html"}
    overall.to_csv(files["summary_csv"], index=False)
    grouped.to_csv(files[f"by_{by}_csv"], index=False)
    table.to_csv(files["scenarios_csv"], index=False)
    failed.to_csv(files["failed_csv"], index=False)
    if not table.empty:
        files["score_plot"] = plots.score_bars(table, out / f"score_by_{by}.png", by=column)
        files["metrics_plot"] = plots.metric_distributions(table, out / "metric_distributions.png")
        files["failures_plot"] = plots.first_failures(table, out / "first_failures.png")
    if not pivot.empty:  # how many scenarios each per-group mean comes from
        pivot.insert(0, "n", table.groupby([column, "config"]).size().groupby(level=0).max())
    singles = not grouped.empty and int(grouped["n"].max()) == 1

    index_link = (Path(os.path.relpath(Path(viewer).resolve() / "index.html", out.resolve())).as_posix()
                  if viewer is not None else "")
    paper_columns = ["config", "n", "ok", "failed", "CR", "DA", "EP", "Score"]
    detail_columns = ["config", "NC", "DAC", "DDC", "EMP", "TTC", "SLC", "C"]
    sections = [
        "# Closed-loop report\n",
        f"Runs: {', '.join(str(Path(d)) for d in run_dirs)}  \n"
        f"Catalogue version{'s (mixed: each config names its own)' if len(versions) > 1 else ''}: "
        f"{', '.join(versions)}  \n"
        f"Score: {' / '.join(score_names) or 'n/a'} (nuPlan closed-loop score, x100). CR: share of "
        "scenarios with an at-fault collision; DA: share failing drivable-area compliance; EP: mean "
        "progress ratio along the expert route. Failed scenarios count 0 in every metric.\n",
        *([f"Not reproducible for the same seed: {run.name} ({run.config['not_reproducible']}).\n"
           for run in runs if run.config.get("not_reproducible")]),
        *([f"Replays: [the run viewer]({index_link})"
           " (each scenario id below opens its replay, every configuration side by side).\n"]
          if viewer is not None else []),
        "## Runs\n", _markdown(counts),
        "## Overall\n", _markdown(overall[paper_columns] if not overall.empty else overall),
        "## Every metric (mean x100)\n", _markdown(overall[detail_columns] if not overall.empty else overall),
        f"## Score per {by} (mean x100)\n",
        *([f"Every {by} has one scenario here: each per-{by} number is a single scenario.\n"]
          if singles else []),
        _markdown(pivot, index=True),
        f"## Per {by}\n", _markdown(grouped[[column, *paper_columns]] if not grouped.empty else grouped),
        *_per_map_section(table, by, aggregate, paper_columns),
        *_per_perturbation_section(table, by, aggregate, paper_columns),
        *_paired_section(table, column, by, references, aggregate, files, out),
        *([f"## Tracking error of log replay per {by} (m)\n",
           "Distance of the ego's centre to the expert's at the same tick: mean of the scenario means, "
           "mean and max of the scenario maxima, share of scenarios that ever exceed 1 m, and the largest "
           "distance to the expert's path (cross-track).\n", _markdown(_metres(tracking))]
          if not tracking.empty else []),
        f"## Failed scenarios ({len(failed)})\n", _markdown(_replay_links(failed, out, viewer, table)),
        f"## Scenarios below 1 ({len(imperfect)})\n", _markdown(_replay_links(imperfect, out, viewer, table)),
    ]
    if "score_plot" in files:
        sections += ["## Plots\n", f"![score per {by}]({files['score_plot'].name})\n",
                     f"![metric distributions]({files['metrics_plot'].name})\n",
                     f"![time of first failure]({files['failures_plot'].name})\n"]
    files["markdown"].write_text("\n".join(sections))
    # report.html: the same sections as report.md (header and caveats included), styled
    files["html"].write_text(markdown_to_html(files["markdown"].read_text()))
    return files


def _handle(args: argparse.Namespace) -> int:
    if not args.run_dirs:
        raise MbappeError("give at least one RUN_DIR")
    from mbappe.paths import writable_dir

    from . import aggregate

    first = aggregate.table_spec(args.run_dirs[0])
    default = (first[0].parent if first else Path(args.run_dirs[0])) / "report"
    out = Path(args.out) if args.out else default
    writable_dir(out, "report", create=False)  # before any work; write_report creates it
    if args.viewer and not Path(args.viewer, "index.html").exists():
        raise MbappeError(f"--viewer {args.viewer}: no run viewer site there (mbappe view RUN... --out DIR)")
    files = write_report(args.run_dirs, out, by=args.by, allow_mixed=args.allow_mixed,
                         viewer=Path(args.viewer) if args.viewer else None, paired_to=args.paired_to)
    print((out / "report.md").read_text().split("## Every metric")[0].rstrip())
    print(f"\nwritten: {', '.join(str(p) for p in files.values())}")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "report", help="tables and plots of the nuPlan metrics of one or more run folders",
        description="Aggregate run folders (results.parquet, or rows/*.json while a run is going) into "
                    "the paper's table (CR, DA, EP, Score x100) per planner configuration, overall and "
                    "per scenario type or map. Writes report.md, report.html, CSV files and PNG plots.")
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                        help="run folders, or a saved table of rows (a report's scenarios.csv) to report "
                             "its runs again beside new ones: FILE.csv, or FILE.csv:RUN,RUN for some of them")
    parser.add_argument("--out", help="output folder (default: RUN_DIR/report of the first run; for a "
                                      "saved table, report/ beside it)")
    parser.add_argument("--by", choices=("type", "map", "perturbation"), default="type",
                        help="break the table down by scenario type (default), by map or by perturbation")
    parser.add_argument("--allow-mixed", action="store_true",
                        help="report runs made on different catalogue versions together (each config "
                             "is then labelled with its version); refused by default")
    parser.add_argument("--viewer", metavar="DIR",
                        help="a run viewer site of these runs (mbappe view RUN... --out DIR): each scenario "
                             "row of the report links to its replay")
    parser.add_argument("--paired-to", metavar="RUN", action="append",
                        help="a run (its folder name) or configuration label: add every other "
                             "configuration's paired difference to it (score, CR, DA, EP on the scenarios "
                             "both ran, 95 %% bootstrap intervals), overall and per --by group; paired.csv. "
                             "Repeat it with one reference per agent mode: each configuration is then "
                             "paired to the reference of its own agents and controller")
    parser.set_defaults(func=_handle)
