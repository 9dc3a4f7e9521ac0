"""``mbappe run``: closed-loop batch runs of a planner on a scenario split."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mbappe.control import CONTROLLERS
from mbappe.errors import MbappeError
from mbappe.planning import BUILTIN_PLANNERS
from runner.loop.agent_modes import AGENT_MODES


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="closed-loop runs of a planner on a split (one process per scenario)",
        description="Run a planner in closed loop on every scenario of a split; rows are saved as "
                    "scenarios end (DIR/rows), histories under DIR/histories, DIR/results.parquet "
                    "at the end.")
    add = parser.add_argument
    add("--planner", required=True,
        help=f"built-in name ({', '.join(BUILTIN_PLANNERS)}) or package.module:Class")
    add("--split", required=True, help="smoke, val14, real, full (built by mbappe scenarios build)")
    add_selection_options(add)
    add("--out", default=None, metavar="DIR",
        help="run folder (default runs/<planner>-<split>-<agents>-<controller>-s<seed>)")
    add("--resume", action="store_true", help="finish the run in --out, skipping finished rows")
    add("--retry-failed", action="store_true",
        help="with --resume's checks, run the failed rows of --out again (old rows kept in DIR/retried)")
    add("--allow-code-change", action="store_true",
        help="let --resume add rows made by another code version than the run's (each row records it)")
    add("--backend", choices=["local", "ray"], default="local",
        help="local processes (default) or Ray tasks (pip install 'mbappe-sumo[cluster]')")
    add("--address", default=None, metavar="ADDR",
        help="Ray cluster address (default: start Ray on this machine)")
    add("--planner-opt", action="append", default=[], metavar="KEY=VALUE",
        help="planner constructor option (repeatable)")
    add("--record-tree", action="store_true",
        help="store MBAPPE's tree of every tick for mbappe view (large; same as MBAPPE_RECORD_TREE=1)")
    add_run_limits(add)
    parser.set_defaults(func=handle)


def add_selection_options(add) -> None:
    """Which scenarios run and how (shared by ``mbappe run`` and ``mbappe study``)."""
    add("--types", nargs="+", default=None, metavar="TYPE", help="only scenarios tagged with one of these")
    add("--scenarios", nargs="+", default=None, metavar="ID",
        help="only these scenario ids; @FILE reads ids from FILE, one per line (# comments)")
    add("--limit", type=int, default=None, metavar="N", help="the first N scenarios (after --types)")
    add("--per-type", type=int, default=None, metavar="N",
        help="a stratified subset: N scenarios of each type, drawn with --seed (before --limit)")
    add("--workers", type=int, default=1, metavar="N", help="scenarios run at a time (processes)")
    add("--agents", choices=AGENT_MODES, default="non-reactive",
        help="non-reactive (CLS-NR, default), reactive (CLS-R: SUMO drives the agents) or "
             "reactive:assertive / reactive:cautious (reactive with those driver profiles)")
    add("--controller", choices=list(CONTROLLERS), default="lqr",
        help="lqr (nuPlan's LQR tracker and bicycle, default), perfect (the ego placed on the plan), "
             "lqr_lateral (a diagnostic: the LQR's steering with the plan's along-track motion exact)")
    add("--seed", type=int, default=0)


def add_run_limits(add) -> None:
    """Per-scenario limits, the cache and the progress bar (shared by ``run`` and ``study``)."""
    add("--planner-timeout", type=float, default=None, metavar="S",
        help="fail a scenario whose planner takes longer than S seconds in one call")
    add("--max-ticks", type=int, default=None, metavar="N", help="stop each scenario after N ticks")
    add("--cache-dir", default=None, metavar="DIR", help="scenario cache (default $MBAPPE_CACHE_DIR)")
    add("--no-progress", action="store_true", help="no progress bar")


def check_run_limits(args: argparse.Namespace) -> None:
    """The numbers shared by ``run`` and ``study``, checked before anything is read or written."""
    import math

    if args.max_ticks is not None and args.max_ticks < 1:
        raise MbappeError(f"--max-ticks must be at least 1, got {args.max_ticks}")
    if args.workers < 1:
        raise MbappeError(f"--workers must be at least 1, got {args.workers}")
    timeout = args.planner_timeout
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise MbappeError(f"--planner-timeout must be a positive number of seconds, got {timeout}")


def handle(args: argparse.Namespace) -> int:
    """Exit codes: 0 every scenario ok, 1 some failed (each printed with its error), 2 a user
    error before anything ran (nothing written)."""
    from mbappe.planning import make_planner, parse_options, preflight_planner
    from runner.batch.run import run_batch
    from runner.batch.selection import select_scenarios
    from runner.batch.spec import BatchSpec
    from runner.loop.closed_loop import RunConfig
    from sumo_scenarios.catalogue import load_split

    check_run_limits(args)
    if args.address and args.backend != "ray":
        raise MbappeError("--address is for --backend ray")
    if args.backend == "ray":
        from runner.batch.backends.ray_tasks import check_ray

        check_ray()  # installed? (the cluster is joined below, before anything is written)
    options = parse_options(args.planner_opt)
    # A bad name or option (a predictor, a checkpoint) fails here, once, before any process starts.
    preflight_planner(make_planner(args.planner, options))
    scenarios = select_scenarios(load_split(args.split, cache_dir=args.cache_dir), args.types, args.limit,
                                 args.per_type, args.seed, ids=args.scenarios)
    if not scenarios:
        raise MbappeError(f"no scenario of split '{args.split}' matches the selection")
    from sumo_scenarios.catalogue import verify_logs

    verify_logs(scenarios)  # a damaged cached log stops the run here (workers check again on read)
    run = RunConfig(agents=args.agents, controller=args.controller, seed=args.seed,
                    planner_timeout=args.planner_timeout, max_ticks=args.max_ticks,
                    record_tree=args.record_tree)
    safe_planner = args.planner.replace(":", ".").replace("/", "_")
    out = Path(args.out) if args.out else Path("runs") / (
        f"{safe_planner}-{args.split}-{args.agents}-{args.controller}-s{args.seed}")
    from sumo_scenarios.catalogue import resolve_cache

    info = {"split": args.split, "types": args.types, "limit": args.limit, "per_type": args.per_type,
            "cache_dir": str(resolve_cache(args.cache_dir)), "backend": args.backend}
    from runner.batch.runfolder import check_run_out

    check_run_out(out, resume=args.resume or args.retry_failed)
    if args.backend == "ray":
        from runner.batch.backends.ray_tasks import connect

        connect(args.address, args.workers)
    results = run_batch(scenarios, BatchSpec(args.planner, options, run), out, workers=args.workers,
                        resume=args.resume, progress=not args.no_progress, run_info=info,
                        retry_failed=args.retry_failed, allow_code_change=args.allow_code_change,
                        backend=args.backend, address=args.address)
    ok = int((results["status"] == "ok").sum())
    failed = results[results["status"] != "ok"]
    summary = {"out": str(out), "scenarios": len(results), "ok": ok, "failed": len(failed)}
    if "score" in results.columns:
        scores = results["score"].where(results["status"] == "ok", 0.0).astype(float).fillna(0.0)
        summary["mean_score_x100"] = round(100 * float(scores.mean()), 2)  # as the reports say it
    print(json.dumps(summary))
    for row in failed.itertuples():
        print(f"failed {row.scenario_id}: {row.error}")
    return 1 if len(failed) else 0
