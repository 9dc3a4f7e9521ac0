#!/usr/bin/env python3
"""Replay an exported closed-loop run in SUMO (written by ``mbappe export sumo`` as replay.py).

    python replay.py            # sumo-gui, the ego (red, 'ego') tracked; close the window to end
    python replay.py --nogui --check   # sumo without gui: compare every position with the export
    python replay.py --window 1600x1000 --screenshot shots/ --every 10 --quit   # PNGs of the run

Every tick each object of ``replay.fcd.xml`` is put exactly where the run had it (TraCI
``moveToXY`` with keepRoute=2, as the closed loop does), vehicles are added when they appear and
removed when they leave; pedestrians are points of interest (moving SUMO persons by TraCI crashes
SUMO 1.28, see docs/runner.md); the traffic lights take the states of ``lights.add.xml`` (the
states the run saw). Needs SUMO's ``traci`` (pip install eclipse-sumo traci, or $SUMO_HOME/tools).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import xml.etree.ElementTree as ET

HERE = os.path.dirname(os.path.abspath(__file__))


def load_frames(path):
    frames = []
    for timestep in ET.parse(path).getroot().iter("timestep"):
        frames.append([(e.tag, e.attrib) for e in timestep])
    return frames


def load_lights(path):
    """{tls id: [(start tick, end tick, state)]} from the static 'replay' programs."""
    programs = {}
    for logic in ET.parse(path).getroot().iter("tlLogic"):
        start, phases = 0, []
        for phase in logic.iter("phase"):
            ticks = int(round(float(phase.get("duration")) * 10))
            phases.append((start, start + ticks, phase.get("state")))
            start += ticks
        programs[logic.get("id")] = phases
    return programs


def state_at(phases, tick):
    for start, end, state in phases:
        if start <= tick < end:
            return state
    return phases[-1][2]


def window_size(text):
    """'1600x1000' -> (1600, 1000)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--window wants WIDTHxHEIGHT in pixels, e.g. 1600x1000, not {text!r}") from None
    if width < 100 or height < 100:
        raise argparse.ArgumentTypeError(f"--window {text}: at least 100x100")
    return width, height


def sumo_command(args, net):
    """The sumo / sumo-gui command line of ``args`` (parsed by ``parser()``)."""
    binary = args.binary or ("sumo" if args.nogui else "sumo-gui")
    command = [binary, "-n", os.path.join(HERE, net),
               "-a", os.path.join(HERE, "types.add.xml") + "," + os.path.join(HERE, "lights.add.xml"),
               "--begin", "0", "--step-length", "0.1", "--collision.action", "none",
               "--time-to-teleport", "-1", "--no-step-log", "true", "--no-warnings", "true"]
    if not args.nogui:
        command += ["--gui-settings-file", os.path.join(HERE, "gui.xml"), "--start", "true",
                    "--quit-on-end", "true" if args.quit else "false",
                    "--window-size", f"{args.window[0]},{args.window[1]}", "--window-pos", "0,0"]
    return command


def parser():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nogui", action="store_true", help="run sumo instead of sumo-gui")
    parser.add_argument("--check", action="store_true",
                        help="compare every position and light with the export; exit 1 when off")
    parser.add_argument("--dump", metavar="CSV", help="write tick,id,x,y as SUMO reports them (vehicles: "
                                                      "front bumper; pedestrians: centre)")
    parser.add_argument("--tolerance", type=float, default=0.05, help="m, for --check (default 0.05)")
    parser.add_argument("--binary", help="the sumo / sumo-gui binary (default: from PATH)")
    parser.add_argument("--quit", action="store_true",
                        help="close sumo-gui at the end (by default its window stays open until closed)")
    parser.add_argument("--window", type=window_size, default=(1280, 900), metavar="WxH",
                        help="sumo-gui's window size in pixels (default 1280x900)")
    parser.add_argument("--screenshot", metavar="DIR",
                        help="save sumo-gui's view as DIR/tick_NNNN.png every --every ticks")
    parser.add_argument("--every", type=int, default=10, metavar="N",
                        help="ticks between screenshots (default 10: one a second)")
    parser.add_argument("--zoom", type=float, default=800.0, help="sumo-gui zoom on the ego (default 800)")
    return parser


def main(argv=None):
    args = parser().parse_args(argv)
    if args.screenshot and args.nogui:
        print("--screenshot needs sumo-gui (leave out --nogui)", file=sys.stderr)
        return 2
    if args.every < 1:
        print("--every must be at least 1", file=sys.stderr)
        return 2
    import traci

    net = "net.net.xml.gz" if os.path.exists(os.path.join(HERE, "net.net.xml.gz")) else "net.net.xml"
    command = sumo_command(args, net)
    if args.screenshot:
        os.makedirs(args.screenshot, exist_ok=True)
    frames = load_frames(os.path.join(HERE, "replay.fcd.xml"))
    lights = load_lights(os.path.join(HERE, "lights.add.xml"))
    dump = open(args.dump, "w") if args.dump else None  # noqa: SIM115 - closed in finally
    if dump is not None:
        dump.write("tick,id,x,y\n")
    traci.start(command)
    present, pois, routes, worst, checked = set(), set(), set(), 0.0, 0
    try:
        for tick, frame in enumerate(frames):
            seen = set()
            for tag, a in frame:
                oid, x, y = a["id"], float(a["x"]), float(a["y"])
                angle, speed = float(a.get("angle", 0.0)), float(a.get("speed", 0.0))
                seen.add(oid)
                if tag == "person":  # a point of interest at the pedestrian's centre
                    if oid not in present:
                        traci.poi.add(oid, x, y, (192, 57, 43, 255), "pedestrian", 5, width=0.6, height=0.6)
                    else:
                        traci.poi.setPosition(oid, x, y)
                    present.add(oid)
                    pois.add(oid)
                    continue
                if oid not in present:
                    vclass = "bicycle" if a.get("type", "").startswith("k1_") else "passenger"
                    edge, _, _ = traci.simulation.convertRoad(x, y, False, vclass)
                    route = "r_" + edge
                    if route not in routes:
                        traci.route.add(route, [edge])
                        routes.add(route)
                    traci.vehicle.add(oid, route, typeID=a.get("type", "DEFAULT_VEHTYPE"), departSpeed="0")
                    traci.vehicle.setSpeedMode(oid, 0)
                    traci.vehicle.setLaneChangeMode(oid, 0)
                    present.add(oid)
                    if oid == "ego" and not args.nogui:
                        traci.gui.trackVehicle("View #0", "ego")
                        traci.gui.setZoom("View #0", args.zoom)
                traci.vehicle.moveToXY(oid, "", -1, x, y, angle, keepRoute=2)
                traci.vehicle.setSpeed(oid, speed)
            for oid in present - seen:
                if oid in pois:
                    traci.poi.remove(oid)
                    pois.discard(oid)
                else:
                    traci.vehicle.remove(oid)
            present &= seen
            for tls, phases in lights.items():
                traci.trafficlight.setRedYellowGreenState(tls, state_at(phases, tick))
            if args.screenshot and tick % args.every == 0:  # written by sumo-gui at the next step
                png = os.path.abspath(os.path.join(args.screenshot, f"tick_{tick:04d}.png"))
                traci.gui.screenshot("View #0", png, args.window[0], args.window[1])
            traci.simulationStep()
            if dump is not None:
                for oid in sorted(present):
                    px, py = traci.poi.getPosition(oid) if oid in pois else traci.vehicle.getPosition(oid)
                    dump.write(f"{tick},{oid},{px:.3f},{py:.3f}\n")
            if args.check:
                for tag, a in frame:
                    oid = a["id"]
                    if tag == "person":
                        px, py = traci.poi.getPosition(oid)
                    else:
                        px, py = traci.vehicle.getPosition(oid)
                    error = math.hypot(px - float(a["x"]), py - float(a["y"]))
                    worst = max(worst, error)
                    checked += 1
                for tls, phases in lights.items():
                    if traci.trafficlight.getRedYellowGreenState(tls) != state_at(phases, tick):
                        seen_state = traci.trafficlight.getRedYellowGreenState(tls)
                        print(f"tick {tick}: light {tls} is {seen_state}, expected {state_at(phases, tick)}")
                        return 1
    finally:
        traci.close()
        if dump is not None:
            dump.close()
    if args.check:
        print(f"checked {checked} positions over {len(frames)} ticks: max error {worst:.3f} m "
              f"(tolerance {args.tolerance} m); lights of {len(lights)} junctions as recorded")
        return 0 if worst <= args.tolerance else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
