"""``mbappe predictor train|eval``: train the learned predictor on scenario logs, evaluate every
predictor (ADE/FDE at 1, 3, 8 s per agent kind) on held-out logs."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

from mbappe.errors import MbappeError

ALL_PREDICTORS = ("constant_velocity", "lane_following", "learned", "oracle")


def register(subparsers) -> None:
    parser = subparsers.add_parser("predictor", help="train / evaluate the agent predictors")
    sub = parser.add_subparsers(dest="predictor_command", metavar="ACTION")
    sub.required = True

    train = sub.add_parser("train", help="train the learned predictor on the logs of a split (CPU)")
    train.add_argument("--split", default="full", help="scenario split whose logs are used (default full)")
    train.add_argument("--epochs", type=int, default=4, help="default 4: the shipped recipe")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", required=True, help="checkpoint file to write (.pt)")
    train.add_argument("--threads", type=int, default=1, help="torch threads (1 = bitwise reproducible)")
    train.add_argument("--stride", type=int, default=10, help="steps between sampled ticks of a log")
    train.add_argument("--egos-per-step", type=int, default=2, help="vehicles taken as the ego per tick")
    train.add_argument("--max-samples", type=int, default=None, help="cap on training samples")
    train.add_argument("--batch-size", type=int, default=64)
    train.add_argument("--lr", type=float, default=2e-3)
    train.add_argument("--cache-dir", default=None, help="scenario cache (default $MBAPPE_CACHE_DIR)")
    train.set_defaults(func=_train)

    ev = sub.add_parser("eval", help="ADE/FDE of every predictor on held-out logs")
    ev.add_argument("--split", default="val14")
    ev.add_argument("--format", choices=("table", "json", "csv"), default="table")
    ev.add_argument("--csv", default=None, help="also write the rows to this CSV file")
    ev.add_argument("--predictors", default=",".join(ALL_PREDICTORS),
                    help=f"comma-separated (default {','.join(ALL_PREDICTORS)})")
    ev.add_argument("--checkpoint", default=None, help="learned predictor checkpoint (default: shipped)")
    ev.add_argument("--max-scenarios", type=int, default=None, help="evaluate at most this many scenarios")
    ev.add_argument("--cache-dir", default=None)
    ev.set_defaults(func=_eval)


def _sources(scenarios):
    from mbappe.predictors.logs import LogSource

    return {s.log_id: LogSource(s.log_id, str(s.log_dir), str(s.net_file), s.map_id) for s in scenarios}


def _train(args) -> int:
    from mbappe.paths import writable_file
    from mbappe.predictors.train import split_logs, train
    from sumo_scenarios.catalogue import load_split

    if args.epochs < 1:
        raise MbappeError(f"--epochs must be >= 1, got {args.epochs}")
    for option in ("max_samples", "batch_size", "stride", "egos_per_step", "threads"):
        value = getattr(args, option)
        if value is not None and value < 1:
            raise MbappeError(f"--{option.replace('_', '-')} must be >= 1, got {value}")
    if not args.lr > 0 or args.lr == float("inf"):
        raise MbappeError(f"--lr must be a positive number, got {args.lr}")
    writable_file(args.out, "checkpoint")  # before the training, not after it
    sources = list(_sources(load_split(args.split, args.cache_dir)).values())
    train_logs, held_out = split_logs(sources)
    print(f"{len(train_logs)} training logs, {len(held_out)} held out: "
          f"{', '.join(s.log_id for s in held_out)}", file=sys.stderr)
    command = "mbappe " + " ".join(shlex.quote(a) for a in sys.argv[1:])  # as typed
    record = train(train_logs, args.out, epochs=args.epochs, seed=args.seed, batch_size=args.batch_size,
                   learning_rate=args.lr, threads=args.threads, stride=args.stride,
                   egos_per_step=args.egos_per_step, max_samples=args.max_samples,
                   held_out_sources=held_out, command=command)
    last = record["history"][-1]
    print(json.dumps({"out": str(args.out), "samples": record["samples"], "total_s": record["total_s"],
                      **last}))
    return 0


def _eval(args) -> int:
    from mbappe.predictors.base import make_predictor
    from mbappe.predictors.evaluate import EvalCase, evaluate, markdown_table
    from mbappe.predictors.learned import load_model
    from mbappe.predictors.train import is_held_out
    from sumo_scenarios.catalogue import load_split

    names = [n.strip() for n in args.predictors.split(",") if n.strip()]
    if not names:
        raise MbappeError(f"--predictors {args.predictors!r}: no predictor named")
    if args.checkpoint and "learned" not in names:  # it would be ignored without a word
        raise MbappeError(f"--checkpoint {args.checkpoint}: only read by the learned predictor, "
                          f"which --predictors {args.predictors} leaves out")
    if args.max_scenarios is not None and args.max_scenarios < 1:
        raise MbappeError(f"--max-scenarios must be >= 1, got {args.max_scenarios}")
    if args.csv:  # checked before the evaluation, not after it
        from mbappe.paths import writable_file

        writable_file(args.csv, "CSV")
    scenarios = load_split(args.split, args.cache_dir)
    trained_on: set[str] = set()
    if "learned" in names:
        trained_on = set(load_model(args.checkpoint).training_record.get("train_logs", []))
    # Held out: never seen by the learned model (its checkpoint lists its training logs), and
    # in the held-out part of the by-log split, so every predictor sees the same cases.
    held = [s for s in scenarios if s.log_id not in trained_on and (is_held_out(s.log_id) or trained_on)]
    if args.max_scenarios is not None:
        held = held[: args.max_scenarios]
    if not held:
        raise MbappeError(f"split '{args.split}' has no scenario on a held-out log "
                          f"({len(scenarios)} scenarios, all on training logs)")
    sources = _sources(held)
    cases = [EvalCase(sources[s.log_id], s.ego_id, s.start_step, s.scenario_id, tuple(s.route_edges))
             for s in sorted(held, key=lambda s: (s.log_id, s.start_step, s.scenario_id))]
    predictors = {n: make_predictor(n, **({"checkpoint": args.checkpoint} if n == "learned" and
                                          args.checkpoint else {})) for n in names}
    table = evaluate(cases, predictors, progress=sys.stderr.isatty())
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.csv, index=False)
    print(f"{len(cases)} scenarios on {len(sources)} held-out logs", file=sys.stderr)
    if args.format == "json":
        rows = table[["predictor", "kind", "horizon_s", "ade", "fde"]].to_dict(orient="records")
        print(json.dumps(rows, indent=1))
    elif args.format == "csv":
        print(table.to_csv(index=False), end="")
    else:
        print(markdown_table(table))
    return 0
