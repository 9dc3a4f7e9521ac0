"""``mbappe compare RUN_A RUN_B``: are two run folders the same result (``runner.batch.compare``)?
Exit 0 when they are, 1 when not (each difference printed)."""

from __future__ import annotations

import argparse
import json

from mbappe.errors import MbappeError


def handle(args: argparse.Namespace) -> int:
    from runner.batch.compare import compare_runs, load_rows

    for option in ("rtol", "atol"):  # nan would make every number unequal, a negative one too
        value = getattr(args, option)
        if not value >= 0 or value == float("inf"):
            raise MbappeError(f"--{option} must be a finite number >= 0, got {value}")
    a, b = args.run_a, args.run_b
    problems = compare_runs(a, b, tuple(args.ignore), common_only=args.common,
                            rtol=args.rtol, atol=args.atol)
    ids_a, ids_b = (set(load_rows(x)[0]["scenario_id"]) for x in (a, b))
    rows = len(ids_a & ids_b) if args.common else len(ids_a)
    print(json.dumps({"a": str(a), "b": str(b), "rows": rows, "differences": len(problems),
                      "identical_except_timing": not problems}))
    for line in problems[:50]:
        print(line)
    return 1 if problems else 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "compare", help="two run folders: same rows (timing columns aside) and same histories?",
        description="Compare two run folders: every row equal except the timing columns, and the "
                    "ego/agents/lights/expert histories byte-identical. Either side may be one run of "
                    "a saved table (a report's scenarios.csv:RUN): rows only. Exit 0 same, 1 different.")
    parser.add_argument("run_a", metavar="RUN_A")
    parser.add_argument("run_b", metavar="RUN_B")
    parser.add_argument("--ignore", nargs="*", default=[], metavar="COLUMN",
                        help="more columns to ignore (e.g. code_version)")
    parser.add_argument("--common", action="store_true",
                        help="compare only the scenarios both hold (a subset run again against a whole run)")
    parser.add_argument("--rtol", type=float, default=0.0, metavar="R",
                        help="numbers equal within R relative (default 0: exact; e.g. 1e-9 against rows "
                             "published with other numpy/shapely versions)")
    parser.add_argument("--atol", type=float, default=0.0, metavar="A",
                        help="numbers equal within A absolute as well (default 0; e.g. 1e-6 for signals "
                             "that are numerical noise around zero)")
    parser.set_defaults(func=handle)
