"""``mbappe export sumo``: a SUMO configuration that replays one closed-loop run in sumo-gui.

Written to ``--out``:
- ``net.net.xml`` (a copy of the scenario's network, so the folder travels alone);
- ``replay.fcd.xml``: every tick of the ego (vehicle ``ego``) and of the agents as they were
  driven in the run, as SUMO floating-car data (front-bumper position, navigational angle;
  pedestrians as persons at their centre);
- ``replay.py``: the exact replay (``runner/export/replay_script.py``): TraCI puts every object
  where the run had it each tick (moveToXY keepRoute=2, as the closed loop does), sets the
  lights, tracks the ego in sumo-gui; ``python replay.py --nogui --check`` compares positions;
- ``types.add.xml``: a vehicle type per object size (the ego red and drawn as an emergency car
  shape so it stands out; vehicles grey, bicycles purple, static objects dark);
- ``lights.add.xml``: for every signalised junction the run observed, a static program
  ``replay`` whose phases are the states seen tick by tick (then the last state held);
- ``replay.sumocfg`` (+ ``gui.xml``: real-time delay): SUMO on its own, no script: SUMO's
  fcd-replay device (``--device.fcd-replay.file``) drives the objects along the fcd file. It is
  approximate: the device snaps each vehicle onto its nearest lane (about 1 m off on average in
  junctions and for an ego that left its lane) and drops persons that are not on a walkable
  lane after their first step; ``replay.py`` is exact.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import pandas as pd

from mbappe.errors import MbappeError
from mbappe.history import SimulationHistory

EGO_ID = "ego"
KIND_STYLE = {0: ("passenger", "0.6,0.6,0.6", "passenger"), 1: ("bicycle", "0.56,0.27,0.68", "bicycle"),
              3: ("passenger", "0.3,0.3,0.3", "passenger")}


def _sumo_angle(heading_rad) -> np.ndarray:
    """Navigational degrees (0 = north, clockwise) from radians ccw from +x."""
    return np.mod(90.0 - np.degrees(np.asarray(heading_rad, dtype=float)), 360.0)


def front_bumper(x, y, heading, length):
    return (np.asarray(x) + 0.5 * np.asarray(length) * np.cos(heading),
            np.asarray(y) + 0.5 * np.asarray(length) * np.sin(heading))


def _tls_programs(net_file: str, lights: pd.DataFrame, ticks: np.ndarray, dt: float) -> list[str]:
    """A <tlLogic> per traffic light with the observed state of each link at each tick."""
    import sumolib

    if lights is None or lights.empty:
        return []
    net = sumolib.net.readNet(net_file, withInternal=True)
    link_of: dict[tuple[str, str], tuple[str, int]] = {}
    sizes: dict[str, int] = {}
    for tls in net.getTrafficLights():
        for incoming, outgoing, index in tls.getConnections():
            link_of[(incoming.getID(), outgoing.getID())] = (tls.getID(), int(index))
            sizes[tls.getID()] = max(sizes.get(tls.getID(), 0), int(index) + 1)
    states: dict[str, np.ndarray] = {}
    position = {int(t): i for i, t in enumerate(ticks)}
    for row in lights.itertuples(index=False):
        key = link_of.get((str(row.from_lane), str(row.to_lane)))
        if key is None or int(row.tick) not in position:
            continue
        tls_id, index = key
        if tls_id not in states:
            states[tls_id] = np.full((len(ticks), sizes[tls_id]), "O", dtype="<U1")
        states[tls_id][position[int(row.tick)], index] = str(row.state)[:1] or "O"
    out = []
    for tls_id in sorted(states):
        strings = ["".join(s) for s in states[tls_id]]
        phases, start = [], 0
        for i in range(1, len(strings) + 1):
            if i == len(strings) or strings[i] != strings[start]:
                duration = (i - start) * dt if i < len(strings) else 10000.0  # hold the last state
                phases.append(f'        <phase duration="{duration:.1f}" state="{strings[start]}"/>')
                start = i
        out.append(f'    <tlLogic id={quoteattr(tls_id)} type="static" programID="replay" offset="0">\n'
                   + "\n".join(phases) + "\n    </tlLogic>")
    return out


def export_sumo(run_dir: str | Path, scenario_id: str, out: str | Path) -> dict[str, Path]:
    run_dir, out = Path(run_dir), Path(out)
    directory = run_dir / "histories" / scenario_id
    if not (directory / "meta.json").exists():
        raise MbappeError(f"{run_dir}: no stored history for scenario '{scenario_id}' "
                          f"(expected {directory}/meta.json)")
    history = SimulationHistory.load(directory)
    net_source = Path(history.net_file)
    if not net_source.exists():
        raise MbappeError(f"the scenario's network {net_source} is missing (rebuild the scenarios)")
    out.mkdir(parents=True, exist_ok=True)
    net_name = "net.net.xml.gz" if net_source.name.endswith(".gz") else "net.net.xml"
    shutil.copyfile(net_source, out / net_name)
    dt = float(history.dt)
    ego = history.ego.sort_values("tick")
    ticks = ego["tick"].to_numpy(np.int64)
    index = {int(t): i for i, t in enumerate(ticks)}

    # Types: one per (kind, length, width), the ego its own.
    agents = history.agents[history.agents["tick"].isin(index)].copy()
    agents["length"] = agents["length"].astype(float).round(1)
    agents["width"] = agents["width"].astype(float).round(1)
    type_lines = [f'    <vType id="ego_type" length="{history.ego_length:.2f}" '
                  f'width="{history.ego_width:.2f}" color="1,0,0" guiShape="emergency"/>']
    type_of: dict[tuple, str] = {}
    for (kind, length, width), _ in agents.groupby(["kind", "length", "width"]):
        kind = int(kind)
        name = f"k{kind}_{length:.1f}x{width:.1f}"
        type_of[(kind, length, width)] = name
        if kind == 2:
            type_lines.append(f'    <vType id="{name}" vClass="pedestrian" length="{length:.1f}" '
                              f'width="{width:.1f}" color="0.75,0.22,0.17"/>')
        else:
            vclass, colour, shape = KIND_STYLE.get(kind, KIND_STYLE[0])
            type_lines.append(f'    <vType id="{name}" vClass="{vclass}" length="{length:.1f}" '
                              f'width="{width:.1f}" color="{colour}" guiShape="{shape}"/>')
    (out / "types.add.xml").write_text("<additional>\n" + "\n".join(type_lines) + "\n</additional>\n")

    # Floating-car data: front bumper (persons: centre), navigational angle.
    ex, ey = front_bumper(ego["x"], ego["y"], ego["heading"].to_numpy(float), history.ego_length)
    frames: list[list[str]] = [[] for _ in ticks]
    for i, (x, y, a, v) in enumerate(zip(ex, ey, _sumo_angle(ego["heading"]), ego["speed"], strict=True)):
        frames[i].append(f'<vehicle id="{EGO_ID}" x="{x:.2f}" y="{y:.2f}" angle="{a:.2f}" speed="{v:.2f}" '
                         'type="ego_type"/>')
    if len(agents):
        heading = agents["heading"].to_numpy(float)
        is_person = agents["kind"].to_numpy(int) == 2
        # SUMO places vehicles by their front bumper, persons by their centre
        ax, ay = front_bumper(agents["x"], agents["y"], heading, np.where(is_person, 0.0, agents["length"]))
        angles = _sumo_angle(heading)
        rows = agents.itertuples(index=False)
        for row, x, y, a, person in zip(rows, ax, ay, angles, is_person, strict=True):
            tag = "person" if person else "vehicle"
            name = type_of[(int(row.kind), row.length, row.width)]
            frames[index[int(row.tick)]].append(
                f'<{tag} id={quoteattr("a_" + str(row.id))} x="{x:.2f}" y="{y:.2f}" angle="{a:.2f}" '
                f'speed="{row.speed:.2f}" type="{name}"/>')
    lines = ["<fcd-export>"]
    for i, tick in enumerate(ticks):
        lines.append(f'    <timestep time="{tick * dt:.2f}">' + "".join(frames[i]) + "</timestep>")
    lines.append("</fcd-export>")
    (out / "replay.fcd.xml").write_text("\n".join(lines) + "\n")

    programs = _tls_programs(str(net_source), history.lights, ticks, dt)
    (out / "lights.add.xml").write_text("<additional>\n" + "\n".join(programs) + "\n</additional>\n")
    (out / "gui.xml").write_text(
        '<viewsettings>\n    <scheme name="real world"/>\n    <delay value="100"/>\n</viewsettings>\n')
    end = ticks[-1] * dt if len(ticks) else 0.0
    config = f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- mbappe export sumo: {scenario_id} ({history.scenario_type}) from {run_dir}
     planner {history.extra.get("planner", "?")}, {history.agents_mode} agents; the ego is the red 'ego'.
     sumo-gui -c replay.sumocfg: SUMO's fcd-replay device, approximate (lane-snapped);
     python replay.py: exact (TraCI); time 0 = tick 0, 0.1 s steps -->
<configuration>
    <input>
        <net-file value="{net_name}"/>
        <additional-files value="types.add.xml,lights.add.xml"/>
    </input>
    <time>
        <begin value="0"/>
        <end value="{end + dt / 2:.2f}"/>
        <step-length value="{dt}"/>
    </time>
    <processing>
        <collision.action value="none"/>
        <time-to-teleport value="-1"/>
        <ignore-route-errors value="true"/>
    </processing>
    <fcd_replay_device>
        <device.fcd-replay.file value="replay.fcd.xml"/>
    </fcd_replay_device>
    <report>
        <no-step-log value="true"/>
        <no-warnings value="true"/>
    </report>
    <gui_only>
        <gui-settings-file value="gui.xml"/>
    </gui_only>
</configuration>
"""
    (out / "replay.sumocfg").write_text(config)
    shutil.copyfile(Path(__file__).with_name("replay_script.py"), out / "replay.py")
    return {"config": out / "replay.sumocfg", "net": out / net_name, "fcd": out / "replay.fcd.xml",
            "types": out / "types.add.xml", "lights": out / "lights.add.xml", "gui": out / "gui.xml",
            "script": out / "replay.py"}
