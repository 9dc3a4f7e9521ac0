"""Side-by-side timing of MBAPPE at an earlier commit and in the working tree, in one process.

On a shared machine two benchmark runs one after the other swing by +-40 % with the load; two
planners timed in turn on the same observations, in the same process, see the same load. The
earlier commit's ``mbappe/`` package is exported with ``git archive`` into a temporary folder
under another name (``mbappe_at_<rev>``, its absolute imports rewritten), so both versions load
side by side. Per tick: each planner plans once to warm its caches, then ``--reps`` times in
turn; the minimum of each is kept. The trees and plans are compared (q, reward parts, poses, the
plan's x and y): an optimisation that should change nothing must print "equal N/N".

    python scripts/bench_ab.py --rev 0fb49a0 --split val14 --ticks 40
    python scripts/bench_ab.py --rev HEAD~1 --split val14 --planner-opt stop_over_failure=true

Needs the split's scenarios in the cache ($MBAPPE_CACHE_DIR). Pins itself to one core (--cpu). numba
compiles both kernels into a temporary cache of its own, so the working tree's cache stays clean.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def export_package(rev: str, into: Path) -> str:
    """``mbappe/`` at ``rev`` as the package ``mbappe_at_<rev>`` under ``into``; returns its name."""
    name = "mbappe_at_" + re.sub(r"\W", "_", rev)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "mbappe"], check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4 / 3.12: refuse links out of the folder
            tar.extractall(into, filter="data")
        else:
            tar.extractall(into)  # our own git archive of our own tree
    (into / "mbappe").rename(into / name)
    for path in (into / name).rglob("*.py"):
        text = path.read_text()
        text = re.sub(r"\b(from|import) mbappe\.", rf"\1 {name}.", text)
        text = re.sub(r"\"mbappe\.(\w)", rf'"{name}.\1', text)
        path.write_text(text)
    return name


def digest(planner, trajectory) -> str:
    tree = planner.last_tree
    parts = [tree.q, tree.terms.ravel(), tree.poses[1:].ravel(), trajectory.x, trajectory.y]
    return hashlib.sha1(np.concatenate(parts).tobytes()).hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rev", required=True, help="the earlier commit (any git revision)")
    parser.add_argument("--split", default="val14")
    parser.add_argument("--ticks", type=int, default=40)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--cpu", type=int, default=0, help="core to pin to (-1: do not pin)")
    parser.add_argument("--planner-opt", action="append", default=[], metavar="KEY=VALUE",
                        help="option of the working tree's planner only (repeatable)")
    args = parser.parse_args()
    if args.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})
    # numba's caches in a folder of their own: the two planners share each observation's road map
    # and the per-map arrays cached on it, so the working tree's kernel is compiled for the other
    # package's structures too, and such an entry in the tree's own cache fails to load afterwards
    # (No module named 'mbappe_at_...'). Both kernels compile from scratch (~3 min on 2 busy cores).
    numba_cache = tempfile.TemporaryDirectory(prefix="bench-ab-numba-")
    os.environ["NUMBA_CACHE_DIR"] = numba_cache.name
    sys.path.insert(0, str(ROOT))
    from mbappe.mcts import scenes
    from mbappe.planners.mbappe_planner import MbappePlanner
    from mbappe.planning import parse_options
    from runner.bench.planner import split_observations

    with tempfile.TemporaryDirectory() as tmp:
        name = export_package(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        old_class = importlib.import_module(f"{name}.planners.mbappe_planner").MbappePlanner
        observations = split_observations(args.split, args.ticks)
        planners = {"old": old_class(), "new": MbappePlanner(**parse_options(args.planner_opt))}
        best = {k: [] for k in planners}
        search = {k: [] for k in planners}
        kernel = {k: [] for k in planners}  # the compiled run_search alone (Tree.search_ms)
        equal = 0
        for obs in observations:
            ticks, searches, kernels, digests = {}, {}, {}, {}
            for key, planner in planners.items():
                planner.initialize(scenes.context(obs.road_map, obs.route_edges, controller="lqr"))
                planner.plan(obs)  # caches warm (the first tick of a scenario builds them)
                ticks[key] = np.inf
            for _ in range(args.reps):
                for key, planner in planners.items():
                    started = time.perf_counter()
                    trajectory = planner.plan(obs)
                    elapsed = 1e3 * (time.perf_counter() - started)
                    if elapsed < ticks[key]:
                        ticks[key], searches[key] = elapsed, planner.last_timing["search_ms"]
                        kernels[key] = planner.last_tree.search_ms
                    digests[key] = digest(planner, trajectory)
            equal += digests["old"] == digests["new"]
            for key in planners:
                best[key].append(ticks[key])
                search[key].append(searches[key])
                kernel[key].append(kernels[key])
    old, new = np.array(best["old"]), np.array(best["new"])
    print(f"{len(old)} ticks of {args.split}, {args.rev} against the working tree, min of {args.reps} each, "
          f"in turn, one process")
    print(f"  trees and plans equal {equal}/{len(old)}")
    for key, values in (("old", old), ("new", new)):
        print(f"  {key}: per tick median {np.median(values):.1f} ms, p95 {np.percentile(values, 95):.1f} ms, "
              f"mean {values.mean():.1f} ms; search mean {np.mean(search[key]):.1f} ms "
              f"(compiled run_search {np.mean(kernel[key]):.1f} ms)")
    search_ratio = np.sum(search["new"]) / np.sum(search["old"])
    kernel_ratio = np.sum(kernel["new"]) / np.sum(kernel["old"])
    print(f"  new / old: total {new.sum() / old.sum():.3f}, search {search_ratio:.3f}, "
          f"run_search {kernel_ratio:.3f}, median per-tick ratio {np.median(new / old):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
