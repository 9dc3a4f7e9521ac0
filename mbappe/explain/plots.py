"""Pictures of one tick's tree (matplotlib, Agg backend).

- ``plot_birdseye``: every explored branch over the lanes, coloured by Q, the chosen path
  highlighted, the agents with their predicted paths, lanes behind a red signal hatched (Fig. 1).
- ``plot_decision_tree``: the visited nodes as a tree, coloured by Q, the branches that ended in
  a collision, off-road or off-route marked by cause, the chosen path drawn thick (Fig. 5).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbappe.explain.export import write_tree_json
from mbappe.mcts.actions import ACCELERATIONS, NUM_STEER, STEERINGS
from mbappe.mcts.search import (
    CAUSE_COLLISION,
    CAUSE_COLLISION_STATIC,
    CAUSE_NAMES,
    CAUSE_OFFROAD,
    CAUSE_OFFROUTE,
)
from mbappe.mcts.tree import Tree
from mbappe.types import AgentKind

CAUSE_STYLE = {  # marker, colour, legend label
    CAUSE_COLLISION: ("X", "#d62728", "collision"),
    CAUSE_COLLISION_STATIC: ("P", "#8c564b", "collision (static)"),
    CAUSE_OFFROAD: ("s", "#ff7f0e", "off-road"),
    CAUSE_OFFROUTE: ("^", "#9467bd", "off-route"),
}
KIND_COLOUR = {
    AgentKind.VEHICLE: "#1f77b4",
    AgentKind.BICYCLE: "#17becf",
    AgentKind.PEDESTRIAN: "#e377c2",
    AgentKind.STATIC: "#7f7f7f",
}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _box(x, y, heading, length, width):
    c, s = np.cos(heading), np.sin(heading)
    pts = [
        (x + lon * c - lat * s, y + lon * s + lat * c)
        for lon, lat in (
            (length / 2, width / 2),
            (length / 2, -width / 2),
            (-length / 2, -width / 2),
            (-length / 2, width / 2),
        )
    ]
    return np.array(pts + [pts[0]])


def _q_norm(tree: Tree, nodes: np.ndarray):
    import matplotlib.colors as mcolors

    q = tree.q[nodes] if nodes.size else np.zeros(1)
    lo, hi = float(np.min(q)), float(np.max(q))
    if hi - lo < 1e-9:
        hi = lo + 1.0
    return mcolors.Normalize(vmin=lo, vmax=hi)


def plot_birdseye(
    tree: Tree,
    world,
    observation,
    prediction=None,
    path: str | Path | None = None,
    title: str = "",
    margin: float = 15.0,
):
    """Figure 1: the tree's explored branches over the map. Returns the matplotlib figure."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection, PolyCollection

    visited = np.flatnonzero(tree.visits > 0)
    visited = visited[visited != 0]
    ends = tree.poses[visited, :, :2].reshape(-1, 2) if visited.size else tree.root_center[None, :2]
    pts = np.vstack([ends, tree.root_center[None, :2]])
    xmin, ymin = pts.min(axis=0) - margin
    xmax, ymax = pts.max(axis=0) + margin
    span = max(xmax - xmin, ymax - ymin)
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    xmin, xmax, ymin, ymax = cx - span / 2, cx + span / 2, cy - span / 2, cy + span / 2

    fig, ax = plt.subplots(figsize=(9, 8))
    road_map = observation.road_map
    lane_polys, centre_lines, walk_polys = [], [], []
    for lane in road_map.lanes.values():
        shape = np.asarray(lane.shape)
        if (
            shape.size == 0
            or shape[:, 0].max() < xmin
            or shape[:, 0].min() > xmax
            or shape[:, 1].max() < ymin
            or shape[:, 1].min() > ymax
        ):
            continue
        poly = road_map.lane_polygon(lane.id)
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        coords = np.asarray(poly.exterior.coords)
        (lane_polys if lane.allows_car else walk_polys).append(coords)
        if lane.allows_car:
            centre_lines.append(shape)
    ax.add_collection(PolyCollection(walk_polys, facecolor="#f2efe6", edgecolor="none", zorder=0))
    ax.add_collection(PolyCollection(lane_polys, facecolor="#dcdcdc", edgecolor="#c0c0c0", lw=0.4, zorder=1))
    ax.add_collection(LineCollection(centre_lines, colors="white", linewidths=0.6, linestyles="--", zorder=2))
    for lane_id in world.blocked_lanes:
        poly = road_map.lane_polygon(lane_id)
        ax.fill(
            *np.asarray(poly.exterior.coords).T,
            facecolor="none",
            edgecolor="#d62728",
            hatch="///",
            lw=1,
            zorder=3,
            label="behind a red signal",
        )

    # agents: current boxes and predicted centre paths
    for a in range(world.agent_x.shape[0]):
        colour = KIND_COLOUR.get(int(world.agent_kind[a]), "#1f77b4")
        heading = np.arctan2(world.agent_sin[a, 0], world.agent_cos[a, 0])
        box = _box(
            world.agent_x[a, 0],
            world.agent_y[a, 0],
            heading,
            2 * world.agent_half_length[a],
            2 * world.agent_half_width[a],
        )
        ax.fill(box[:, 0], box[:, 1], color=colour, alpha=0.8, zorder=5)
        if not world.agent_static[a]:
            ax.plot(world.agent_x[a], world.agent_y[a], color=colour, lw=0.8, alpha=0.6, zorder=4)
            ax.plot(world.agent_x[a, 10::10], world.agent_y[a, 10::10], ".", color=colour, ms=3, zorder=4)

    # explored branches coloured by Q
    norm = _q_norm(tree, visited)
    cmap = plt.get_cmap("viridis")
    segments, colours = [], []
    for node in visited:
        parent = int(tree.parent[node])
        start = tree.root_center[:2] if parent == 0 else tree.poses[parent, -1, :2]
        segments.append(np.vstack([start, tree.poses[node, :, :2]]))
        colours.append(cmap(norm(tree.q[node])))
    ax.add_collection(LineCollection(segments, colors=colours, linewidths=1.0, zorder=6))
    for cause, (marker, colour, label) in CAUSE_STYLE.items():
        failed = visited[tree.cause[visited] == cause]
        if failed.size:
            ax.scatter(
                tree.poses[failed, -1, 0],
                tree.poses[failed, -1, 1],
                marker=marker,
                s=18,
                c=colour,
                zorder=7,
                label=label,
            )
    if tree.chosen.size:
        chosen = np.vstack([tree.root_center[None, :2]] + [tree.poses[n, :, :2] for n in tree.chosen])
        ax.plot(chosen[:, 0], chosen[:, 1], color="#00c853", lw=3.0, zorder=8, label="chosen path")
        ax.plot(chosen[10::10, 0], chosen[10::10, 1], "o", color="#00c853", ms=4, zorder=8)
    ego = observation.vehicle
    box = _box(*tree.root_center, ego.length, ego.width)
    ax.fill(box[:, 0], box[:, 1], color="#2ca02c", ec="black", zorder=9, label="ego")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.8, label="Q of the branch")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), loc="upper left", fontsize=8)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        title or f"MBAPPE tree: {int((tree.visits > 0).sum())} visited nodes, {tree.simulations} simulations"
    )
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _layout(tree: Tree, visited: np.ndarray) -> dict[int, tuple[float, float]]:
    """Tidy layout of the visited subtree: leaves in depth-first order, parents centred."""
    keep = set(int(n) for n in visited) | {0}
    children: dict[int, list[int]] = {n: [] for n in keep}
    for n in keep:
        if n != 0 and int(tree.parent[n]) in keep:
            children[int(tree.parent[n])].append(n)
    for kids in children.values():  # order siblings by action for a readable picture
        kids.sort(key=lambda k: int(tree.action[k]))
    pos: dict[int, tuple[float, float]] = {}
    next_x = [0.0]
    stack = [(0, False)]
    while stack:
        node, done = stack.pop()
        kids = children[node]
        if not kids:
            pos[node] = (next_x[0], -float(tree.depth[node]))
            next_x[0] += 1.0
        elif done:
            pos[node] = (float(np.mean([pos[k][0] for k in kids])), -float(tree.depth[node]))
        else:
            stack.append((node, True))
            for k in reversed(kids):
                stack.append((k, False))
    return pos


def plot_decision_tree(tree: Tree, path: str | Path | None = None, title: str = "", label_depth: int = 1):
    """Figure 5: the visited nodes, coloured by Q; failures marked by cause; chosen path thick."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection

    visited = np.flatnonzero(tree.visits > 0)
    pos = _layout(tree, visited)
    nodes = np.array(sorted(pos))
    width = max(8.0, min(30.0, 0.06 * len(pos)))
    fig, ax = plt.subplots(figsize=(width, 6))
    chosen = set(int(n) for n in tree.chosen)
    edges, thick = [], []
    for n in nodes:
        if n == 0:
            continue
        p = int(tree.parent[n])
        (edges if n not in chosen else thick).append([pos[p], pos[n]])
    ax.add_collection(LineCollection(edges, colors="#b0b0b0", linewidths=0.6, zorder=1))
    ax.add_collection(LineCollection(thick, colors="#00c853", linewidths=3.0, zorder=2))
    others = nodes[nodes != 0]
    norm = _q_norm(tree, others)
    xy = np.array([pos[n] for n in others]) if others.size else np.zeros((0, 2))
    sc = ax.scatter(
        xy[:, 0], xy[:, 1], c=tree.q[others], cmap="viridis", norm=norm, s=22, zorder=3, edgecolors="none"
    )
    for cause, (marker, colour, label) in CAUSE_STYLE.items():
        failed = others[tree.cause[others] == cause]
        if failed.size:
            fxy = np.array([pos[n] for n in failed])
            ax.scatter(fxy[:, 0], fxy[:, 1] - 0.18, marker=marker, c=colour, s=26, zorder=4, label=label)
    ax.scatter([pos[0][0]], [pos[0][1]], marker="*", s=200, c="black", zorder=5, label="root (now)")
    for n in others:
        if tree.depth[n] <= label_depth and tree.visits[n] >= 2:
            a = ACCELERATIONS[tree.action[n] // NUM_STEER]
            value = getattr(tree, "steerings", STEERINGS)[tree.action[n] % NUM_STEER]
            lane = getattr(tree, "lane_offsets", False)
            lateral = f"{value:+.1f} m" if lane else f"{np.degrees(value):+.0f}°"
            ax.annotate(
                f"{a:+.1f}\n{lateral}\nN{tree.visits[n]}",
                pos[n],
                textcoords="offset points",
                xytext=(0, 6),
                ha="center",
                fontsize=6,
            )
    fig.colorbar(sc, ax=ax, shrink=0.8, label="Q")
    ax.set_yticks(-np.arange(0, int(tree.depth.max()) + 1))
    ax.set_yticklabels([f"{d} s" for d in range(0, int(tree.depth.max()) + 1)])
    ax.set_xticks([])
    ax.set_ylabel("decision time")
    ax.legend(loc="lower left", fontsize=8)
    causes = {CAUSE_NAMES[c]: int((tree.cause[others] == c).sum()) for c in CAUSE_STYLE}
    ax.set_title(
        title or "MBAPPE decision tree (visited nodes): " + ", ".join(f"{k} {v}" for k, v in causes.items())
    )
    ax.margins(x=0.02, y=0.08)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def write_explanation(
    planner, out_dir: str | Path, stem: str = "tick", meta: dict | None = None, visited_only: bool = False
) -> dict[str, Path]:
    """Write the planner's last tree as ``<stem>_tree.json``, ``<stem>_birdseye.png`` and
    ``<stem>_decision_tree.png`` into ``out_dir``. Returns the paths."""
    from mbappe.errors import MbappeError

    if getattr(planner, "last_tree", None) is None:
        raise MbappeError("explain: the planner has no tree yet (plan() was never called)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tree, world, obs = planner.last_tree, planner.last_world, planner.last_observation
    meta = dict(meta or {})
    meta.setdefault("tick", int(obs.tick))
    meta.setdefault("ego", [float(obs.ego.x), float(obs.ego.y), float(obs.ego.heading), float(obs.ego.speed)])
    meta.setdefault("options", {k: v for k, v in vars(planner.config).items()})
    meta.setdefault("predictor", planner.predictor_name)
    meta.setdefault("blocked_lanes", list(world.blocked_lanes))
    paths = {
        "json": write_tree_json(tree, out / f"{stem}_tree.json", visited_only=visited_only, meta=meta),
        "birdseye": out / f"{stem}_birdseye.png",
        "decision_tree": out / f"{stem}_decision_tree.png",
    }
    plot_birdseye(tree, world, obs, planner.last_prediction, paths["birdseye"])
    plot_decision_tree(tree, paths["decision_tree"])
    return paths
