"""``mbappe view``: a static HTML site of one or more run folders (no server, opens from disk).

    out/index.html                 every scenario: type, map, score and metrics per planner,
                                   sortable and filterable, failed rows with their errors
    out/scenarios/<id>.html        animated bird's-eye replay of every planner of the scenario,
                                   side by side and synchronised, with plans, forecasts, lights,
                                   first-failure markers and comfort timelines
    out/assets/viewer.{js,css}     the shared script and style

Everything is rendered from the stored histories (``histories/<id>/*.parquet``) and the result
rows; see ``reports/viewer/data.py`` for the compact encoding that keeps a page small.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import pandas as pd

from reports.colours import config_colours

from .data import FAILURE_KEYS, METRIC_KEYS, scenario_page_data, to_script_json

HERE = Path(__file__).parent
ASSETS = ("viewer.js", "index.js", "viewer.css")


def _template(name: str) -> str:
    return (HERE / "templates" / name).read_text()


def _safe_name(scenario_id: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in scenario_id)


def _value(value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return None if not math.isfinite(value) else value


def _write_page(task) -> tuple[str, int]:
    scenario_id, runs, path, with_tree, colours = task
    page = scenario_page_data(scenario_id, runs, with_tree=with_tree, colours=colours)
    html = (_template("scenario.html").replace("__TITLE__", f"{scenario_id} ({page['type']})")
            .replace("__DATA__", to_script_json(page)))
    Path(path).write_text(html)
    return scenario_id, len(html.encode()), page.get("unreadable", [])


def _page_runs(scenario_id: str, group: pd.DataFrame, configs: list[str], paths: dict) -> list[dict]:
    """The runs of one scenario in the order of ``configs`` (``group``: its rows indexed by config)."""
    out = []
    for config in configs:
        if config not in group.index:
            continue
        row = group.loc[config]
        if isinstance(row, pd.DataFrame):
            row = row.iloc[0]
        record = row.to_dict()
        history_dir = paths[record["run"]] / "histories" / scenario_id
        out.append({"label": config, "run": str(record["run"]), "row": record,
                    "history_dir": history_dir if history_dir.exists() else None})
    return out


def load_scenario_runs(run_dirs: list[str], scenario_id: str) -> tuple[list[dict], dict[str, str]]:
    """(the runs of one scenario as ``scenario_page_data`` takes them, {label: colour})."""
    from reports import aggregate

    runs = aggregate.name_runs([aggregate.load_run(d) for d in run_dirs])
    table = aggregate.combine_runs(runs)
    configs = list(dict.fromkeys(table["config"])) if len(table) else []
    group = table[table["scenario_id"].astype(str) == scenario_id].set_index("config")
    return (_page_runs(scenario_id, group, configs, {run.name: run.path for run in runs}),
            config_colours(configs))


def build_site(run_dirs: list[str], out: str | Path, jobs: int = 1, with_tree: bool = True,
               scenarios: list[str] | None = None) -> dict:
    """Write the site; returns {"index": path, "pages": n, "bytes": total, "seconds": wall,
    "largest_page_bytes": n}."""
    from reports import aggregate

    started = time.perf_counter()
    out = Path(out)
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    (out / "assets").mkdir(exist_ok=True)
    for name in ASSETS:
        shutil.copyfile(HERE / "templates" / name, out / "assets" / name)
    runs = aggregate.name_runs([aggregate.load_run(d) for d in run_dirs])
    table = aggregate.combine_runs(runs)
    if scenarios:
        table = table[table["scenario_id"].astype(str).isin(set(scenarios))]
    paths = {run.name: run.path for run in runs}
    configs = list(dict.fromkeys(table["config"])) if len(table) else []
    colours = config_colours(configs)  # the report's plots use the same rule
    tasks, rows = [], []
    for scenario_id, group in table.groupby("scenario_id", sort=True):
        scenario_id = str(scenario_id)
        group = group.set_index("config")
        page_runs, cells = _page_runs(scenario_id, group, configs, paths), {}
        for run in page_runs:
            config, record = run["label"], run["row"]
            cells[config] = {
                "score": _value(record.get("score")), "status": str(record.get("status", "ok")),
                "error": str(record.get("error", "") or "") if str(record.get("status")) != "ok" else "",
                "m": {short: _value(record.get(name)) for name, short in METRIC_KEYS.items()},
                "first": {short: _value(record.get(key)) for short, key in FAILURE_KEYS.items()},
                "da": bool(_value(record.get("da_fail")) or 0.0), "cr": bool(_value(record.get("cr")) or 0.0),
            }
        first = group.iloc[0]
        href = f"scenarios/{_safe_name(scenario_id)}.html"
        rows.append({"id": scenario_id, "type": str(first.get("scenario_type", "?")),
                     "map": str(first.get("map", "?")), "href": href, "cells": cells})
        tasks.append((scenario_id, page_runs, str(out / href), with_tree, colours))
    sizes: dict[str, int] = {}
    unreadable: list[str] = []  # histories that could not be read (their replay shows why)
    if jobs > 1 and len(tasks) > 1:
        import multiprocessing as mp

        tasks.sort(key=lambda t: str(t[1][0]["row"].get("map", "")) if t[1] else "")  # one map per worker
        with mp.get_context("fork").Pool(jobs) as pool:
            for scenario_id, size, problems in pool.imap_unordered(_write_page, tasks, chunksize=4):
                sizes[scenario_id] = size
                unreadable.extend(problems)
    else:
        for task in tasks:
            scenario_id, size, problems = _write_page(task)
            sizes[scenario_id] = size
            unreadable.extend(problems)
    summary = aggregate.paper_table(table) if len(table) else pd.DataFrame()
    index = {"configs": configs, "colours": colours, "rows": rows, "runs": [str(Path(d)) for d in run_dirs],
             "summary": [{k: (_value(v) if not isinstance(v, str) else v) for k, v in r.items()}
                         for r in summary.to_dict("records")],
             "generated": time.strftime("%Y-%m-%d %H:%M:%S")}
    html = _template("index.html").replace("__DATA__", to_script_json(index))
    (out / "index.html").write_text(html)
    assets = sum((out / "assets" / n).stat().st_size for n in ASSETS)
    total = sum(sizes.values()) + len(html.encode()) + assets
    return {"index": out / "index.html", "pages": len(sizes), "bytes": total,
            "largest_page_bytes": max(sizes.values(), default=0), "seconds": time.perf_counter() - started,
            "unreadable": sorted(unreadable)}
