"""``mbappe scenarios build|list|show|import``: the scenario catalogue on the command line."""

from __future__ import annotations

import argparse
import json
import os
import sys

from mbappe.errors import MbappeError
from sumo_scenarios.schema import BUILDABLE_SPLITS, SCENARIO_TYPES

LIST_COLUMNS = ["scenario_id", "scenario_type", "map", "ego_id", "start_time", "duration"]


def register(subparsers) -> None:
    p = subparsers.add_parser("scenarios", help="build, list, show and import scenarios")
    sub = p.add_subparsers(dest="scenarios_command", metavar="ACTION")
    sub.required = True

    def cache_arg(q):
        q.add_argument("--cache-dir", default=None,
                       help="cache folder (default: $MBAPPE_CACHE_DIR or ~/.cache/mbappe)")

    b = sub.add_parser("build", help="build the maps, logs and scenarios of a split")
    b.add_argument("--split", default="smoke", help=f"one of {', '.join(BUILDABLE_SPLITS)} (default smoke)")
    default_jobs = min(4, os.cpu_count() or 1)
    b.add_argument("--jobs", type=int, default=default_jobs,
                   help=f"worker processes (default: cores, at most 4; here {default_jobs})")
    cache_arg(b)
    b.set_defaults(func=cmd_build)

    ls = sub.add_parser("list", help="one row per scenario")
    ls.add_argument("--split", default=None, help="only this split (default: the whole catalogue)")
    ls.add_argument("--type", default=None, help="only this scenario type")
    ls.add_argument("--map", default=None, help="only this map id")
    ls.add_argument("--format", choices=["table", "csv", "json"], default="table")
    cache_arg(ls)
    ls.set_defaults(func=cmd_list)

    sh = sub.add_parser("show", help="details of one scenario, optionally a plot")
    sh.add_argument("scenario_id")
    sh.add_argument("--plot", default=None, metavar="FILE.png", help="draw map, expert path, agents")
    cache_arg(sh)
    sh.set_defaults(func=cmd_show)

    im = sub.add_parser("import", help="import a SUMO network or .sumocfg, record and mine it")
    im.add_argument("path", help=".sumocfg or .net.xml[.gz]")
    im.add_argument("--name", default=None, help="map id and split name (default from the path)")
    im.add_argument("--end", type=float, default=None, metavar="SECONDS",
                    help="simulated seconds to record, counted from the .sumocfg's begin (default: its "
                         "end - begin, else 3600)")
    im.add_argument("--routes", nargs="*", default=None, help="route files (with a .net.xml)")
    im.add_argument("--seed", type=int, default=0)
    cache_arg(im)
    im.set_defaults(func=cmd_import)

    hd = sub.add_parser("select-hard", help="a split of the scenarios a planner finds hardest (Test14-hard's "
                                            "recipe: per type the lowest-scoring ones the expert solves)")
    hd.add_argument("planner_run", metavar="PLANNER_RUN",
                    help="finished run folder of the planner (PDM-Closed)")
    hd.add_argument("expert_run", metavar="EXPERT_RUN", help="finished log-replay run of the same scenarios")
    hd.add_argument("--name", default="hard14", help="split name (default hard14)")
    hd.add_argument("--per-type", type=int, default=20, metavar="N")
    hd.add_argument("--min-expert", type=float, default=0.8, metavar="SCORE",
                    help="keep scenarios the expert scores at least this (0-1, default 0.8: solvable)")
    hd.add_argument("--seed", type=int, default=0, help="breaks ties between equal planner scores")
    cache_arg(hd)
    hd.set_defaults(func=cmd_select_hard)

    pt = sub.add_parser("perturbations", help="what each perturbation of the perturbed split did, per kind "
                                              "(SUMO's traffic reacting to it), and a figure of each")
    pt.add_argument("--split", default="perturbed",
                    help="a built split of perturbed scenes (default perturbed)")
    pt.add_argument("--figures", default=None, metavar="DIR",
                    help="draw one scenario of each kind at its perturbation's moment: "
                         "DIR/perturbed_<kind>.png")
    cache_arg(pt)
    pt.set_defaults(func=cmd_perturbations)


def _print_counts(scenarios, out=None) -> None:
    from sumo_scenarios.catalogue import type_counts

    out = out or sys.stdout  # looked up at call time (pytest swaps sys.stdout)
    counts = type_counts(scenarios)
    print("", file=out)
    print("per-type counts:", file=out)
    for stype in SCENARIO_TYPES:
        print(f"  {stype:<56} {counts.get(stype, 0):>5}", file=out)
    print(f"  {'total':<56} {len(scenarios):>5}", file=out)
    kinds = sorted({s.perturbation for s in scenarios if s.perturbation})
    if kinds:
        print("per-perturbation counts:", file=out)
        for kind in kinds:
            print(f"  {kind:<56} {sum(s.perturbation == kind for s in scenarios):>5}", file=out)


def cmd_build(args: argparse.Namespace) -> int:
    import time

    from mbappe.paths import writable_dir
    from sumo_scenarios.build import build_split
    from sumo_scenarios.catalogue import resolve_cache

    if args.split not in BUILDABLE_SPLITS:
        raise MbappeError(f"unknown split '{args.split}' (known: {', '.join(BUILDABLE_SPLITS)})")
    if args.jobs < 1:
        raise MbappeError(f"--jobs must be at least 1, got {args.jobs}")
    writable_dir(resolve_cache(args.cache_dir), "cache")
    t0 = time.perf_counter()
    scenarios = build_split(args.split, args.cache_dir, jobs=args.jobs, progress=True)
    print(f"split {args.split}: {len(scenarios)} scenarios in {time.perf_counter() - t0:.1f} s")
    _print_counts(scenarios)
    return 0


def _rows(scenarios):
    return [{"scenario_id": s.scenario_id, "scenario_type": s.scenario_type, "map": s.map_id,
             "ego_id": s.ego_id, "start_time": round(s.start_time, 1), "duration": round(s.duration, 1)}
            for s in scenarios]


def cmd_list(args: argparse.Namespace) -> int:
    from sumo_scenarios import catalogue

    if args.type is not None and args.type not in SCENARIO_TYPES:
        raise MbappeError(f"unknown scenario type '{args.type}'")
    cache = catalogue.resolve_cache(args.cache_dir)
    if args.split:
        scenarios = catalogue.load_split(args.split, cache)
    else:
        scenarios = catalogue.scenarios_from_frame(catalogue._read_catalogue(cache), cache)
    if args.type:
        scenarios = [s for s in scenarios if s.scenario_type == args.type]
    if args.map:
        known = sorted(set(catalogue._read_catalogue(cache)["map_id"].astype(str)))
        if args.map not in known:  # a typo is not an empty list
            raise MbappeError(f"unknown map '{args.map}' in {cache / 'catalogue.parquet'} "
                              f"(known: {', '.join(known[:20])}{', ...' if len(known) > 20 else ''})")
        scenarios = [s for s in scenarios if s.map_id == args.map]
    rows = _rows(scenarios)
    try:
        _print_rows(rows, scenarios, args.format)
    except BrokenPipeError:  # `mbappe scenarios list | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _print_rows(rows, scenarios, fmt: str) -> None:
    if fmt == "json":
        print(json.dumps(rows, indent=1))
    elif fmt == "csv":
        import csv

        writer = csv.DictWriter(sys.stdout, fieldnames=LIST_COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    else:
        widths = {c: max([len(c)] + [len(str(r[c])) for r in rows]) for c in LIST_COLUMNS}
        print("  ".join(c.ljust(widths[c]) for c in LIST_COLUMNS))
        for r in rows:
            print("  ".join(str(r[c]).ljust(widths[c]) for c in LIST_COLUMNS))
        _print_counts(scenarios)


def cmd_show(args: argparse.Namespace) -> int:
    from mbappe.paths import writable_file
    from sumo_scenarios import catalogue

    if args.plot:  # checked before any work: a bad path fails at once, with nothing drawn
        writable_file(args.plot, "plot", suffixes=("png", "pdf", "svg", "jpg", "jpeg"))
    s = catalogue.get_scenario(args.scenario_id, args.cache_dir)
    print(f"scenario_id   {s.scenario_id}")
    print(f"scenario_type {s.scenario_type}")
    print(f"types         {', '.join(s.types)}")
    print(f"map           {s.map_id} ({s.map_family})")
    print(f"log           {s.log_id} (seed {s.seed})")
    if s.perturbation:
        from sumo_scenarios.perturb import PERTURBATIONS

        print(f"perturbation  {s.perturbation}: {PERTURBATIONS[s.perturbation].mechanism}")
    print(f"ego           {s.ego_id}")
    print(f"start         step {s.start_step} = {s.start_time:.1f} s, duration {s.duration:.1f} s")
    print(f"route         {' '.join(s.route_edges)}")
    print(f"net           {s.net_file}")
    if args.plot:
        from sumo_scenarios.plot import plot_scenario

        plot_scenario(s, args.plot)
        print(f"plot          {args.plot}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from sumo_scenarios.catalogue import resolve_cache
    from sumo_scenarios.imports import import_scenario

    scenarios = import_scenario(args.path, name=args.name, end_s=args.end, routes=args.routes,
                                cache_dir=resolve_cache(args.cache_dir), seed=args.seed, progress=True)
    split = scenarios[0].map_id if scenarios else (args.name or "")
    print(f"imported {args.path}: {len(scenarios)} scenarios (split '{split}')")
    _print_counts(scenarios)
    return 0


FIGURE_TYPES = {"jaywalker": "waiting_for_pedestrian_to_cross", "stalled": "changing_lane",
                "cut_in": "following_lane_with_lead",
                "red_runner": "starting_straight_traffic_light_intersection_traversal",
                "hard_brake": "stopping_with_lead", "cones": "changing_lane",
                "dense": "stationary_in_traffic", "dense_x2": "near_multiple_vehicles"}


def _on_midblock_crossing(scenario) -> bool:
    """Whether the jaywalker nearest the ego in the scene's first 10 s is on a mid-block crossing
    (``:X<k>_c..``, the ``*_midblock`` maps)."""
    from sumo_scenarios.catalogue import load_log_window
    from sumo_scenarios.plot import perturbation_moment

    if not scenario.map_id.endswith("_midblock"):
        return False
    import numpy as np

    objects, _ = load_log_window(scenario)
    ids, step = perturbation_moment(scenario, objects)
    now = objects[objects["step"] == step]
    ego = now[now["id"] == scenario.ego_id]
    here = now[now["id"].isin(ids) & now["lane"].astype(str).str.contains("_c")]
    if ego.empty or here.empty:
        return False
    nearest = here.iloc[int(np.argmin(np.hypot(here["x"] - ego["x"].iloc[0], here["y"] - ego["y"].iloc[0])))]
    return bool(str(nearest["lane"]).startswith(":X"))


def cmd_perturbations(args: argparse.Namespace) -> int:
    import pandas as pd

    from sumo_scenarios import catalogue
    from sumo_scenarios.perturb import PERTURBATIONS, summarise_reactions

    cache = catalogue.resolve_cache(args.cache_dir)
    scenarios = catalogue.load_split(args.split, cache)
    kinds = sorted({s.perturbation for s in scenarios if s.perturbation}, key=list(PERTURBATIONS).index)
    if not kinds:
        raise MbappeError(f"split '{args.split}' holds no perturbed scenario (build: mbappe scenarios build "
                          "--split perturbed)")
    table = summarise_reactions(cache, sorted({s.log_id for s in scenarios}))
    counts = pd.Series([s.perturbation for s in scenarios]).value_counts()
    table.insert(1, "scenarios", [int(counts.get(k, 0)) for k in table["perturbation"]])
    print(table.to_string(index=False))
    if args.figures:
        from mbappe.paths import writable_dir
        from sumo_scenarios.plot import plot_scenario

        folder = writable_dir(args.figures, "figures")
        for kind in kinds:
            # the first of the kind (split order) of the type that shows it best, else the first
            mine = [s for s in scenarios if s.perturbation == kind]
            shown = next((s for s in mine if s.scenario_type == FIGURE_TYPES.get(kind)), mine[0])
            if kind == "jaywalker":  # the kind's own case: a jaywalker on a mid-block crossing
                shown = next((s for s in mine if _on_midblock_crossing(s)), shown)
            out = plot_scenario(shown, folder / f"perturbed_{kind}.png")
            print(f"{kind:<12} {shown.scenario_id} -> {out}")
    return 0


def cmd_select_hard(args: argparse.Namespace) -> int:
    from sumo_scenarios.hard import write_hard_split

    path, counts = write_hard_split(args.planner_run, args.expert_run, name=args.name, per_type=args.per_type,
                                    min_expert=args.min_expert, seed=args.seed, cache_dir=args.cache_dir)
    chosen = int(counts["chosen"].sum())
    print(f"split '{args.name}': {chosen} scenarios -> {path} (how: {path.with_suffix('.json')})")
    print(counts.to_string(index=False))
    return 0
