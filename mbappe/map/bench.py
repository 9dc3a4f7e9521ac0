"""Timings of the map layer: ``python -m mbappe.map.bench [NET_FILE]`` (default: the Bologna net).

Prints the RoadMap load time, the raster's per-tile build time and the lookup times for 30,000
points, against the exact shapely queries, and how often the raster agrees with them."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

# The Bologna network shipped as sumo_scenarios' package data, found beside this package (mbappe
# reads it as a file and imports nothing of sumo_scenarios, the layer above).
DEFAULT_NET = str(Path(__file__).resolve().parents[2] / "sumo_scenarios" / "data" / "bologna_acosta"
                  / "acosta_buslanes.net.xml")


def _best_of(function, repeats: int = 10) -> float:
    """Best wall time of ``repeats`` calls, in milliseconds (the machine is shared: best is stablest)."""
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - started)
    return best * 1e3


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("net_file", nargs="?", default=DEFAULT_NET)
    parser.add_argument("--points", type=int, default=30_000)
    args = parser.parse_args(argv)

    started = time.perf_counter()
    from mbappe.geometry import pairwise_overlap
    from mbappe.map import RoadMap
    from mbappe.map.raster import MapRaster

    road_map = RoadMap.load(args.net_file)
    loaded = time.perf_counter()
    area = road_map.drivable_area
    unioned = time.perf_counter()
    print(f"{road_map}")
    print(f"load (imports + sumolib + records + polygons): {loaded - started:.3f} s; "
          f"drivable_area union: {unioned - loaded:.3f} s ({area.area:.0f} m2); "
          f"cached reload: {_best_of(lambda: RoadMap.load(args.net_file), 3):.3f} ms")

    raster = MapRaster(road_map)
    xmin, ymin, xmax, ymax = road_map.bounds
    started = time.perf_counter()
    covered = raster.warm(xmin, ymin, xmax, ymax)
    total = time.perf_counter() - started
    per_tile = np.array(raster.tile_build_seconds) * 1e3
    print(f"raster {raster.tile_size:g} m tiles at {raster.resolution:g} m: {covered} tiles cover the map, "
          f"{len(per_tile)} hold road, all built in {total:.2f} s; "
          f"per road tile: mean {per_tile.mean():.1f} ms, "
          f"median {np.median(per_tile):.1f} ms, max {per_tile.max():.1f} ms")

    rng = np.random.default_rng(0)
    car_lanes = [i for i in road_map.lane_ids
                 if road_map.lanes[i].allows_car and not road_map.lanes[i].is_internal]
    centre = road_map.lanes[car_lanes[len(car_lanes) // 2]].shape[0]
    local = centre + rng.uniform(-40.0, 40.0, (args.points, 2))  # a planner's neighbourhood
    spread = rng.uniform([xmin, ymin], [xmax, ymax], (args.points, 2))
    for name, points in (("local (80 m square)", local), ("spread over the map", spread)):
        exact = road_map.is_drivable(points)
        lanes = road_map.lanes_at(points)
        drivable, lane_index = raster.lookup(points)
        lane_agrees = np.mean([(road_map.lane_ids[k] in found) if k >= 0 else not found
                               for k, found in zip(lane_index[exact], np.array(lanes, dtype=object)[exact],
                                                   strict=True)]) if exact.any() else float("nan")
        print(f"{args.points} points {name}: "
              f"raster.drivable {_best_of(lambda p=points: raster.drivable(p)):.2f} ms, "
              f"raster.lane_index {_best_of(lambda p=points: raster.lane_index(p)):.2f} ms, "
              f"raster.lookup (both) {_best_of(lambda p=points: raster.lookup(p)):.2f} ms | "
              f"RoadMap.is_drivable {_best_of(lambda p=points: road_map.is_drivable(p), 3):.2f} ms, "
              f"RoadMap.lanes_at {_best_of(lambda p=points: road_map.lanes_at(p), 1):.1f} ms, "
              f"RoadMap.project {_best_of(lambda p=points: road_map.project(p), 1):.1f} ms | "
              f"drivable agrees {np.mean(drivable == exact):.4f}, lane agrees {lane_agrees:.4f} "
              f"({exact.mean():.1%} drivable)")

    boxes = np.column_stack([rng.uniform(0, 100, 1000), rng.uniform(0, 100, 1000), rng.uniform(-3, 3, 1000),
                             np.full(1000, 4.5), np.full(1000, 1.9)])
    others = boxes[:37].copy()
    others[:, :2] = rng.uniform(0, 100, (37, 2))
    overlap_ms = _best_of(lambda: pairwise_overlap(boxes, others))
    print(f"pairwise_overlap 1000 x 37 boxes (37,000 pairs): {overlap_ms:.2f} ms")


if __name__ == "__main__":
    main()
