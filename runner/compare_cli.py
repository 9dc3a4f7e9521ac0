"""``mbappe compare RUN_A RUN_B``: are two run folders the same result? Rows equal except the
timing columns (wall_s, plan_time_*), and the ego/agents/lights/expert history tables byte-identical
(planner.parquet holds timings). Exit 0 when they are, 1 when not (each difference printed)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mbappe.errors import InputFileError

HISTORY_TABLES = ("ego", "agents", "lights", "expert")


def compare_runs(a: Path, b: Path, ignore: tuple[str, ...] = ()) -> list[str]:
    """The differences between two run folders (empty when they agree)."""
    from runner.batch import TIMING_COLUMNS, gather

    for folder in (a, b):
        if not (folder / "rows").is_dir():
            raise InputFileError(folder, "is not a run folder (no rows/)")
    ra, rb = gather(a), gather(b)
    skip = set(TIMING_COLUMNS) | set(ignore)
    problems = []
    ids_a, ids_b = set(ra["scenario_id"]), set(rb["scenario_id"])
    if ids_a != ids_b:
        problems.append(f"scenarios: {len(ids_a - ids_b)} only in {a}, {len(ids_b - ids_a)} only in {b}")
    common = sorted(ids_a & ids_b)
    ra = ra.set_index("scenario_id").loc[common]
    rb = rb.set_index("scenario_id").loc[common]
    columns = sorted((set(ra.columns) | set(rb.columns)) - skip)
    for column in columns:
        if column not in ra.columns or column not in rb.columns:
            problems.append(f"column {column}: only in {a if column in ra.columns else b}")
            continue
        va, vb = ra[column], rb[column]
        same = (va == vb) | (va.isna() & vb.isna())
        for scenario_id in same.index[~same.to_numpy(bool)]:
            left, right = (v.item() if hasattr(v, "item") else v for v in (va[scenario_id], vb[scenario_id]))
            problems.append(f"{scenario_id} {column}: {left!r} != {right!r}")
    for scenario_id in common:
        for table in HISTORY_TABLES:
            fa = a / "histories" / scenario_id / f"{table}.parquet"
            fb = b / "histories" / scenario_id / f"{table}.parquet"
            if fa.exists() != fb.exists() or (fa.exists() and fa.read_bytes() != fb.read_bytes()):
                problems.append(f"{scenario_id} history {table}.parquet differs")
    return problems


def handle(args: argparse.Namespace) -> int:
    a, b = Path(args.run_a), Path(args.run_b)
    problems = compare_runs(a, b, tuple(args.ignore))
    rows = len(list((a / "rows").glob("*.json")))
    print(json.dumps({"a": str(a), "b": str(b), "rows": rows, "differences": len(problems),
                      "identical_except_timing": not problems}))
    for line in problems[:50]:
        print(line)
    return 1 if problems else 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "compare", help="two run folders: same rows (timing columns aside) and same histories?",
        description="Compare two run folders: every row equal except the timing columns, and the "
                    "ego/agents/lights/expert histories byte-identical. Exit 0 same, 1 different.")
    parser.add_argument("run_a", metavar="RUN_A")
    parser.add_argument("run_b", metavar="RUN_B")
    parser.add_argument("--ignore", nargs="*", default=[], metavar="COLUMN",
                        help="more columns to ignore (e.g. code_version)")
    parser.set_defaults(func=handle)
