"""The ``mbappe`` command line. Each command lives in its owner's module, which exposes
``register(subparsers)`` adding its parser with ``set_defaults(func=handler)``; the handler
takes the parsed ``argparse.Namespace`` and returns an exit code.

Keep heavy imports (libsumo, torch, matplotlib) inside the handlers so ``mbappe --help`` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from mbappe.errors import MbappeError

# (module, attribute): top-level commands, in the order --help lists them.
COMMANDS = [
    ("sumo_scenarios.cli", "register"),  # mbappe scenarios build|list|show|import
    ("runner.cli.run", "register"),  # mbappe run
    ("reports.cli", "register"),  # mbappe report
    ("runner.cli.explain", "register"),  # mbappe explain
    ("runner.cli.compare", "register"),  # mbappe compare
    ("runner.cli.view", "register"),  # mbappe view
    ("runner.cli.export", "register"),  # mbappe export sumo
    ("runner.cli.predictor", "register"),  # mbappe predictor train|eval
    ("runner.cli.study", "register"),  # mbappe study NAME (paper comparison, ablations)
]
# Benchmarks: ``mbappe bench NAME``; each module adds its own sub-command under ``bench``.
BENCHMARKS = [
    ("runner.bench.harness", "register"),  # mbappe bench harness
    ("runner.bench.planner", "register"),  # mbappe bench planner
    ("reports.bench", "register"),  # mbappe bench metrics
    ("runner.bench.predictor", "register"),  # mbappe bench predictor
    ("runner.bench.tracker", "register"),  # mbappe bench tracker
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mbappe",
        description="MBAPPE on SUMO: scenarios, closed-loop runs, nuPlan metrics and reports.",
        allow_abbrev=False,
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module_name, attr in COMMANDS:
        getattr(importlib.import_module(module_name), attr)(sub)
    bench = sub.add_parser("bench", help="benchmarks that print timings")
    bench_sub = bench.add_subparsers(dest="bench", metavar="NAME")
    bench_sub.required = True
    for module_name, attr in BENCHMARKS:
        getattr(importlib.import_module(module_name), attr)(bench_sub)
    _no_abbreviations(parser)
    return parser


def _no_abbreviations(parser: argparse.ArgumentParser) -> None:
    """``allow_abbrev=False`` on every sub-command: otherwise ``--planner mbappe`` on a command
    that has only ``--planner-opt`` is silently read as ``--planner-opt mbappe``. Set after the
    fact so each module's ``add_parser`` call needs nothing (argparse reads it at parse time)."""
    parser.allow_abbrev = False
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _no_abbreviations(child)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except MbappeError as exc:
        print(f"mbappe: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the user gave (unwritable, missing folder, disk full): one line
        if exc.filename is None:
            raise
        print(f"mbappe: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mbappe: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
