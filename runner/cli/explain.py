"""``mbappe explain --scenario ID --tick K --out DIR``: why MBAPPE did what it did at one tick.

Runs MBAPPE in closed loop on the scenario up to tick K (``run_scenario`` with max_ticks = K+1,
so the tree constraint sees the same previous actions as in a full run), or on the expert's own
drive (``--replay``: ``collect_observations``, the planner sees ticks 0..K of the log), then
writes the tree of tick K: ``tick<K>_tree.json``, ``tick<K>_birdseye.png`` (Fig. 1) and
``tick<K>_decision_tree.png`` (Fig. 5).
"""

from __future__ import annotations

import argparse
import json

from mbappe.control import CONTROLLERS
from mbappe.errors import MbappeError
from runner.loop.agent_modes import AGENT_MODES


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "explain",
        help="MBAPPE's tree at one tick: JSON, bird's-eye plot, decision tree",
        description="Write the MBAPPE tree of one tick of a scenario as JSON and two figures.",
    )
    add = parser.add_argument
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scenario", metavar="ID", help="scenario id (mbappe scenarios list)")
    source.add_argument(
        "--hand-built",
        type=int,
        metavar="SEED",
        dest="hand_built",
        help="a hand-built scene on the Bologna net (as mbappe bench planner), ticks run with "
        "perfect tracking and constant-velocity agents",
    )
    add("--tick", type=int, required=True, metavar="K", help="tick to explain (0 = the first)")
    add("--out", required=True, metavar="DIR", help="output folder")
    add("--planner-opt", action="append", default=[], metavar="KEY=VALUE", help="MBAPPE option (repeatable)")
    add("--agents", choices=AGENT_MODES, default="non-reactive")
    add("--controller", choices=list(CONTROLLERS), default="lqr")
    add("--replay", action="store_true", help="plan along the expert's drive instead of closed loop")
    add("--visited-only", action="store_true", help="JSON: only the visited nodes (and the root)")
    add("--seed", type=int, default=0)
    add("--cache-dir", default=None, metavar="DIR", help="scenario cache (default $MBAPPE_CACHE_DIR)")
    parser.set_defaults(func=handle)


def tree_summary(tree) -> str:
    """One line on the tree's size, and why it is small when it is (a root whose children all
    end at once, a root that is itself in a failure, a search stopped early); a second line when
    the chosen first decision fails although another does not (``chosen_failure``)."""
    from mbappe.explain.export import chosen_failure

    line = _size_line(tree)
    failure = chosen_failure(tree) if hasattr(tree, "q") else None
    return f"{line}\n{failure}" if failure else line


def _size_line(tree) -> str:
    from collections import Counter

    from mbappe.mcts.search import CAUSE_NAMES

    nodes = len(tree.parent)
    line = f"tree: {nodes} nodes, {tree.simulations} simulations, chosen path {len(tree.chosen)} decisions"
    if nodes > 1 and tree.num_children[0] and nodes > 1 + tree.num_children[0]:
        return line
    children = range(int(tree.first_child[0]), int(tree.first_child[0]) + int(tree.num_children[0]))
    causes = Counter(CAUSE_NAMES[int(tree.cause[c])] or "open" for c in children)
    if not tree.num_children[0]:
        why = ("the root was never expanded: its state is terminal"
               f" ({CAUSE_NAMES[int(tree.cause[0])] or 'no cause recorded'})")
    else:
        why = "every child of the root ends a branch at once: " + ", ".join(
            f"{n} {cause}" for cause, n in causes.most_common())
    return f"{line}; small because {why}"


def handle(args: argparse.Namespace) -> int:
    from mbappe.explain import write_explanation
    from mbappe.paths import writable_dir
    from mbappe.planning import make_planner, parse_options, preflight_planner
    from sumo_scenarios.catalogue import get_scenario

    if args.tick < 0:
        raise MbappeError(f"--tick must be >= 0, got {args.tick}")
    writable_dir(args.out, "explain output", create=False)  # before the closed loop runs
    options = parse_options(args.planner_opt)
    options.setdefault("seed", args.seed)
    planner = make_planner("mbappe", options)
    preflight_planner(planner)  # a bad predictor or checkpoint: one line, before the closed loop
    if args.hand_built is not None:
        from mbappe.mcts import scenes
        from runner.bench.planner import BOLOGNA_NET, hand_built_observations

        first = hand_built_observations(str(BOLOGNA_NET), 1, 30, args.hand_built)[0]
        planner.initialize(scenes.context(first.road_map, first.route_edges, first.vehicle, args.seed))
        scenes.closed_loop(planner, first, ticks=args.tick + 1)
        meta = {"scene": f"hand-built seed {args.hand_built} on {BOLOGNA_NET.name}", "mode": "hand-built"}
        paths = write_explanation(
            planner, args.out, stem=f"tick{args.tick}", meta=meta, visited_only=args.visited_only
        )
        print(json.dumps({k: str(v) for k, v in paths.items()}))
        print(tree_summary(planner.last_tree))
        return 0
    scenario = get_scenario(args.scenario, cache_dir=args.cache_dir)
    if args.replay:
        from mbappe.mcts import scenes
        from runner.loop.closed_loop import collect_observations

        observations = collect_observations(scenario, ticks=range(args.tick + 1), agents_mode=args.agents)
        first = observations[0]
        planner.initialize(scenes.context(first.road_map, first.route_edges, first.vehicle, args.seed,
                                          controller=args.controller))
        for obs in observations:
            planner.plan(obs)
    else:
        from runner.loop.closed_loop import RunConfig, run_scenario

        config = RunConfig(
            agents=args.agents,
            controller=args.controller,
            seed=args.seed,
            max_ticks=args.tick + 1,
            planner_options=options,
        )
        from runner.loop.closed_loop import PlannerFailure
        from runner.loop.sim import SumoError

        try:
            run_scenario(scenario, planner, config)
        except (PlannerFailure, SumoError) as exc:
            if isinstance(exc.__cause__, MbappeError):
                raise exc.__cause__ from None
            raise MbappeError(f"scenario {args.scenario}: the closed loop stopped before tick {args.tick}: "
                              f"{exc}") from None
    if planner.last_tree is None or planner.last_observation.tick != args.tick:
        got = None if planner.last_observation is None else planner.last_observation.tick
        raise MbappeError(f"scenario {args.scenario}: tick {args.tick} was not reached (last tick {got})")
    meta = {"scenario": args.scenario, "mode": "replay" if args.replay else "closed-loop"}
    paths = write_explanation(
        planner, args.out, stem=f"tick{args.tick}", meta=meta, visited_only=args.visited_only
    )
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    print(tree_summary(planner.last_tree))
    return 0
