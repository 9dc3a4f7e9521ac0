"""Before / after figures of MBAPPE on the two scenes issue 9 named: the tight right turn of the
junction fixture and a 400 m curve at 25 m/s. For each preset (paper, default) the scene is driven
in closed loop (perfect tracking, constant-velocity forecasts) and the tree of one tick is drawn
(bird's-eye view and decision tree), with the executed path of the whole drive in the title.

    python scripts/mbappe_figures.py --out docs/figures/mbappe
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mbappe.explain import write_explanation
from mbappe.map.roadmap import RoadMap
from mbappe.mcts import scenes
from mbappe.planners.mbappe_planner import MbappePlanner
from sumo_scenarios.testnets import curve, four_way_junction


def corners_off_road(road_map, observations) -> float:
    """Largest share of box corners off the drivable area over the drive (0: never off)."""
    worst = 0.0
    for o in observations:
        c, s = np.cos(o.ego.heading), np.sin(o.ego.heading)
        hl, hw = o.vehicle.length / 2, o.vehicle.width / 2
        pts = np.array([[o.ego.x + lon * c - lat * s, o.ego.y + lon * s + lat * c]
                        for lon, lat in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))])
        worst = max(worst, 1.0 - float(road_map.is_drivable(pts).mean()))
    return worst


def drive(road_map, route, start, ticks, explain_tick, out, stem, lights=None, **options):
    planner = MbappePlanner(predictor="constant_velocity", **options)
    planner.initialize(scenes.context(road_map, route))
    obs = scenes.observation(road_map, start, route, lights=lights)
    observations, _ = scenes.closed_loop(planner, obs, ticks=explain_tick + 1)
    paths = write_explanation(planner, out, stem=stem, visited_only=True)
    rest, _ = scenes.closed_loop(planner, observations[-1], ticks=max(0, ticks - explain_tick - 1))
    drive_obs = observations + rest
    off = corners_off_road(road_map, drive_obs)
    speeds = [o.ego.speed for o in drive_obs]
    end = drive_obs[-1].ego
    print(f"{stem}: {len(drive_obs)} ticks, box corners off road at worst {100 * off:.0f} %, speed "
          f"{min(speeds):.1f}..{max(speeds):.1f} m/s, end ({end.x:.1f}, {end.y:.1f}); "
          f"figures {paths['birdseye'].name}, {paths['decision_tree'].name}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="docs/figures/mbappe")
    args = parser.parse_args()
    out = Path(args.out)
    with tempfile.TemporaryDirectory() as tmp:
        junction = RoadMap.load(four_way_junction(tmp))
        green = scenes.tls_lights(junction, "C", "G")
        highway = RoadMap.load(curve(tmp, radius=400.0, lead_length=100.0, speed=27.78,
                                     name="highway_curve"))
        for preset in ("paper", "default"):
            drive(junction, ("west_in", "south_out"), (-37.0, -1.6, 0.0, 8.0), 110, 40, out,
                  f"right_turn_{preset}", lights=green, preset=preset)
            drive(highway, ("approach", "arc", "exit"), (-60.0, -1.6, 0.0, 25.0), 150, 60, out,
                  f"highway_curve_{preset}", preset=preset)


if __name__ == "__main__":
    main()
