"""Benchmark and survey of the mining rules on recorded logs.

    python -m sumo_scenarios.mining_bench [--cache-dir DIR] [--log LOG_ID ...] [--repeat N]

Mines every log of ``<cache>/logs`` (or the named ones) with ``mine_log`` and prints, per log,
its rows, the seconds to load it and to mine it (wall and CPU time of this process, best of
``--repeat``: on a shared machine the CPU time is the steadier figure), and the windows per
primary type; then the totals per primary type and per tag. Reads the logs only: writes nothing.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import pandas as pd

from mbappe.errors import MbappeError
from sumo_scenarios import schema
from sumo_scenarios.mining import STOPPING_PLACE_COLUMNS, LogData, MinedWindow, mine_log


def load_log(cache_dir: Path, log_id: str) -> LogData:
    """A recorded log of ``<cache>/logs/<log_id>`` with its map's network and stopping places."""
    from sumo_scenarios.record import read_stopping_places  # the recorder owns the additional format

    folder = cache_dir / "logs" / log_id
    meta_file = folder / "meta.json"
    if not meta_file.is_file():
        raise MbappeError(f"{meta_file}: no such log")
    meta = json.loads(meta_file.read_text())
    map_folder = cache_dir / "maps" / meta["map_id"]
    net_file = map_folder / "net.net.xml"
    if not net_file.is_file():
        net_file = Path(meta["net_file"])
    additional = [Path(p) for p in meta.get("additional_files", [])]
    places = read_stopping_places([p for p in additional if p.is_file()]) if additional else None
    if places is None or len(places) == 0:
        places = pd.DataFrame(columns=list(STOPPING_PLACE_COLUMNS))
    places = places[places["kind"].isin(["bus_stop", "parking"])].reset_index(drop=True)
    return LogData(log_id=log_id, map_id=meta["map_id"], net_file=net_file,
                   objects=pd.read_parquet(folder / "objects.parquet"),
                   agents=pd.read_parquet(folder / "agents.parquet"),
                   lights=pd.read_parquet(folder / "lights.parquet"), stopping_places=places)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache-dir", type=Path, default=schema.default_cache_dir())
    parser.add_argument("--log", nargs="*", default=None, help="log ids (default: every log)")
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args(argv)
    logs_dir = args.cache_dir / "logs"
    log_ids = args.log or sorted(p.name for p in logs_dir.glob("*") if (p / "meta.json").is_file())
    if not log_ids:
        print(f"no logs under {logs_dir}")
        return 1
    primary: Counter[str] = Counter()
    tagged: Counter[str] = Counter()
    columns = ("rows", "load_s", "mine_s", "cpu_s", "windows")
    print(f"{'log':28s} {columns[0]:>9s} " + " ".join(f"{c:>7s}" for c in columns[1:]) + "  per primary type")
    for log_id in log_ids:
        started = time.perf_counter()
        log = load_log(args.cache_dir, log_id)
        load_s = time.perf_counter() - started
        best = best_cpu = float("inf")
        windows: list[MinedWindow] = []
        for _ in range(max(args.repeat, 1)):
            started, started_cpu = time.perf_counter(), time.process_time()
            windows = mine_log(log)
            best = min(best, time.perf_counter() - started)
            best_cpu = min(best_cpu, time.process_time() - started_cpu)
        counts = Counter(w.scenario_type for w in windows)
        primary.update(counts)
        tagged.update(t for w in windows for t in w.types)
        summary = " ".join(f"{name[:14]}={counts[name]}" for name in schema.SCENARIO_TYPES if counts[name])
        print(f"{log_id:28s} {len(log.objects):9d} {load_s:7.2f} {best:7.2f} {best_cpu:7.2f} "
              f"{len(windows):7d}  {summary}", flush=True)
    print(f"\n{'type':56s} {'primary':>8s} {'tagged':>8s}")
    for name in schema.SCENARIO_TYPES:
        print(f"{name:56s} {primary[name]:8d} {tagged[name]:8d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
