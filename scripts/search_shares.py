"""Where a tick's search time goes: the default against the default with one check switched off
(the TTC test, the headway test, the LQR-tracked check of the root choices), on the same val14
observations, in one process, in turn, the minimum of ``--reps`` calls each. The trees change
when a check is off, so the ratios are shares of the time, not exact costs.

    MBAPPE_CACHE_DIR=<cache> python scripts/search_shares.py --ticks 40
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {"default": {}, "no TTC test": {"ttc_penalty": 0.0}, "no headway test": {"headway_penalty": 0.0},
            "no tracked_check": {"tracked_check": 0}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="val14")
    parser.add_argument("--ticks", type=int, default=40)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from mbappe.mcts import scenes
    from mbappe.planners.mbappe_planner import MbappePlanner
    from runner.bench.planner import split_observations

    observations = split_observations(args.split, args.ticks)
    planners = {name: MbappePlanner(**options) for name, options in VARIANTS.items()}
    search = {name: [] for name in VARIANTS}
    for obs in observations:
        best = dict.fromkeys(VARIANTS, np.inf)
        for _ in range(args.reps):
            for name, planner in planners.items():
                # the same problem every time: a fresh scenario state, caches warm, then the timed call
                planner.initialize(scenes.context(obs.road_map, obs.route_edges, controller="lqr"))
                planner.plan(obs)
                planner.plan(obs)
                best[name] = min(best[name], planner.last_timing["search_ms"])
        for name in VARIANTS:
            search[name].append(best[name])
    base = np.sum(search["default"])
    print(f"{len(observations)} ticks of {args.split}, search phase (tree + tracked check), "
          f"min of {args.reps}")
    for name, values in search.items():
        values = np.array(values)
        print(f"  {name:<18} mean {values.mean():6.2f} ms, p95 {np.percentile(values, 95):6.2f} ms, "
              f"{values.sum() / base:.3f} of the default")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
