"""Bird's-eye plot of a scenario: lanes, the ego's expert path, the agents at the start."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbappe.types import AgentKind
from sumo_scenarios.schema import Scenario

KIND_COLOURS = {int(AgentKind.VEHICLE): "tab:blue", int(AgentKind.BICYCLE): "tab:green",
                int(AgentKind.PEDESTRIAN): "tab:purple", int(AgentKind.STATIC): "tab:gray"}


def _box(x, y, heading, length, width):
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array([[0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]]) * [length, width]
    return np.stack([x + corners[:, 0] * c - corners[:, 1] * s, y + corners[:, 0] * s + corners[:, 1] * c], 1)


def perturbation_moment(scenario: Scenario, objects) -> tuple[set[str], int]:
    """The agents the scenario's perturbation made and the step (first 10 s) where one of them
    is nearest the ego: a perturbed scene is drawn at that moment."""
    import json

    meta = json.loads((scenario.log_dir / "meta.json").read_text())
    pert = meta.get("perturbation") or {}
    ids = set(pert.get("perturbed_agents", []))
    window = range(scenario.start_step, scenario.start_step + 100)
    braking = [e for e in pert.get("events", []) if int(round(e["t"] * 10)) in window]
    if braking:  # hard_brake: the vehicles braking in this scene, drawn as their braking starts
        return {e["id"] for e in braking}, int(round(braking[0]["t"] * 10))
    ego = objects[(objects["id"] == scenario.ego_id) & (objects["step"] >= scenario.start_step)
                  & (objects["step"] < scenario.start_step + 100)]
    agents = objects[objects["id"].isin(ids)]
    if scenario.perturbation == "jaywalker":  # on a crossing, as perturb.involved counts them
        agents = agents[agents["lane"].astype(str).str.contains("_c")]
    near = agents.merge(ego[["step", "x", "y"]], on="step", suffixes=("", "_ego"))
    if near.empty:
        return ids, scenario.start_step
    dist = np.hypot(near["x"] - near["x_ego"], near["y"] - near["y_ego"])
    return ids, int(near["step"].to_numpy()[int(np.argmin(dist.to_numpy()))])


def plot_scenario(scenario: Scenario, out_file, margin: float = 45.0) -> Path:
    """The scenario at its start (a perturbed one at the moment its perturbation is nearest the
    ego, the perturbing agents outlined orange with their tracks)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import sumolib
    from matplotlib.patches import Polygon

    from sumo_scenarios.catalogue import load_log_window

    objects, lights = load_log_window(scenario)
    ego = objects[objects["id"] == scenario.ego_id].sort_values("step")
    future = ego[ego["step"] >= scenario.start_step]
    highlight, moment = set(), scenario.start_step
    if scenario.perturbation:
        highlight, moment = perturbation_moment(scenario, objects)
    start = objects[objects["step"] == moment]
    ego0 = start[start["id"] == scenario.ego_id]
    xs, ys = ego["x"].to_numpy(), ego["y"].to_numpy()
    # A square view around the whole track (history + 15 s), so the map around it shows.
    half = max(xs.max() - xs.min(), ys.max() - ys.min()) / 2 + margin
    cx, cy = (xs.max() + xs.min()) / 2, (ys.max() + ys.min()) / 2
    xmin, xmax, ymin, ymax = cx - half, cx + half, cy - half, cy + half

    if not Path(scenario.net_file).is_file():
        from mbappe.errors import InputFileError

        state = "is a folder, not a network" if Path(scenario.net_file).exists() else "missing from the cache"
        raise InputFileError(scenario.net_file, f"{state}; `mbappe scenarios build` repairs a built map")
    try:
        net = sumolib.net.readNet(str(scenario.net_file), withInternal=True)
    except Exception as exc:  # noqa: BLE001 - a damaged or foreign file: name it, draw nothing
        from mbappe.errors import InputFileError

        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputFileError(scenario.net_file, f"cannot be read as a SUMO network ({first}); "
                                                f"`mbappe scenarios build` repairs a built map") from None
    fig, ax = plt.subplots(figsize=(8, 8))
    for edge in net.getEdges(withInternal=True):
        function = edge.getFunction()
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape())
            if shape[:, 0].max() < xmin or shape[:, 0].min() > xmax or \
                    shape[:, 1].max() < ymin or shape[:, 1].min() > ymax:
                continue
            colour = "#f3e3c3" if function == "crossing" else (
                "#dddddd" if not lane.allows("passenger") else "#bbbbbb")
            ax.plot(shape[:, 0], shape[:, 1], color=colour, lw=max(lane.getWidth() * 2.2, 1.0),
                    solid_capstyle="butt", zorder=1)
            if function == "":
                ax.plot(shape[:, 0], shape[:, 1], color="white", lw=0.4, ls=(0, (4, 6)), zorder=2)
    route = set(scenario.route_edges)
    for edge_id in route:
        if net.hasEdge(edge_id):
            for lane in net.getEdge(edge_id).getLanes():
                if lane.allows("passenger"):
                    shape = np.asarray(lane.getShape())
                    ax.plot(shape[:, 0], shape[:, 1], color="#ffd27f", lw=1.0, zorder=2, alpha=0.8)
    for row in start.itertuples(index=False):
        if row.id == scenario.ego_id:
            continue
        if not (xmin <= row.x <= xmax and ymin <= row.y <= ymax):
            continue
        poly = _box(row.x, row.y, row.heading, max(row.length, 0.9), max(row.width, 0.9))  # VRUs visible
        mine = row.id in highlight
        ax.add_patch(Polygon(poly, closed=True, fc=KIND_COLOURS.get(int(row.kind), "k"),
                             ec="darkorange" if mine else "k", lw=2.0 if mine else 0.4, alpha=0.8, zorder=4))
    for agent_id in sorted(highlight):
        track = objects[(objects["id"] == agent_id) & (objects["step"] >= scenario.start_step)]
        track = track.sort_values("step")
        if len(track) > 1:
            ax.plot(track["x"], track["y"], color="darkorange", lw=1.2, ls="--", zorder=3)
    ax.plot(future["x"], future["y"], color="tab:red", lw=2.0, zorder=5, label="ego expert path (15 s)")
    past = ego[ego["step"] <= scenario.start_step]
    ax.plot(past["x"], past["y"], color="tab:red", lw=1.0, ls=":", zorder=5, label="ego history (2 s)")
    if not ego0.empty:
        r = ego0.iloc[0]
        ax.add_patch(Polygon(_box(r.x, r.y, r.heading, r.length, r.width), closed=True, fc="tab:red",
                             ec="k", lw=0.8, zorder=6))
    event = future[future["step"] == scenario.start_step + 30]
    if not event.empty and not highlight:
        ax.plot(event["x"], event["y"], "x", color="k", ms=8, zorder=7, label="t = 3 s (event)")
    if highlight:
        ax.plot([], [], "s", mfc="none", mec="darkorange", mew=2,
                label=f"{scenario.perturbation} (track dashed)")
    for kind, colour in KIND_COLOURS.items():
        ax.plot([], [], "s", color=colour, label=AgentKind(kind).name.lower())
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    others = ", ".join(t for t in scenario.types if t != scenario.scenario_type)
    title = f"{scenario.scenario_type}\n{scenario.scenario_id}" + (f"\nalso: {others}" if others else "")
    if scenario.perturbation:
        at = (moment - scenario.start_step) * 0.1
        title += f"\nperturbation: {scenario.perturbation}, at t = {at:.1f} s"
    ax.set_title(title, fontsize=9)
    out = Path(out_file)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
