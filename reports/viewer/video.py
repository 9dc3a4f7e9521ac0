"""``mbappe view RUN... --video ID``: the bird's-eye replay of one scenario as an animated GIF, the
runs side by side (matplotlib's animation with the pillow writer: no ffmpeg).

It draws from the scenario page's data (``data.scenario_page_data``: the same map crop, agents,
plans and colours as the HTML replay), decoded here: lanes and junctions, the expert's path and
box (green, dashed), the agents, each run's driven path, plan and ego box; the view follows each
run's ego. Failures are marked at the ticks they happen, as the HTML replay marks them
(``failure_marks``): the other party of a collision or of the first time-to-collision failure
outlined red, the ego outlined red while a corner is off the drivable area, and a line under the
clock naming what fails at that tick."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .data import scenario_page_data

KIND_COLOURS = ("#7d8fa6", "#8e44ad", "#c0392b", "#555555")  # as viewer.js
LANE_COLOURS = ("#c9c9c9", "#d3d3d3", "#e6e0d2", "#eeeeee", "#dfe8d8")
BACKGROUND = "#f4f4f0"


def _undelta(values) -> np.ndarray:
    """Delta-encoded decimetres (None = absent) -> metres (NaN = absent), as viewer.js decodes them."""
    out = np.full(len(values), np.nan)
    last = 0
    for i, value in enumerate(values):
        if value is None:
            continue
        last += value
        out[i] = last / 10.0
    return out


def _box(x, y, heading_rad, length, width) -> np.ndarray:
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    corners = np.array([[0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]]) * (length, width)
    return np.stack([x + corners[:, 0] * c - corners[:, 1] * s,
                     y + corners[:, 0] * s + corners[:, 1] * c], axis=1)


def _agents(records: list) -> list[dict]:
    out = []
    for a in records:
        o = {"id": a.get("id"), "kind": a["k"], "l": a["l"], "w": a["w"], "t0": a["t0"]}
        if isinstance(a["x"], int):  # static: one pose
            o.update(n=a["n"], x=np.full(a["n"], a["x"] / 10.0), y=np.full(a["n"], a["y"] / 10.0),
                     h=np.full(a["n"], float(a["h"])))
        else:
            o.update(n=len(a["x"]), x=_undelta(a["x"]), y=_undelta(a["y"]), h=_undelta(a["h"]) * 10.0)
        out.append(o)
    return out


MARK_COLOUR = "#d62728"
MARK_TICKS = 10  # a collision or TTC mark stays this many ticks (1 s)
DAC_TOLERANCE_M = 0.3  # reports.metrics.map_metrics.DAC_TOLERANCE


def failure_marks(why: dict | None, ticks: int) -> list[dict]:
    """Per tick of a run: {"parties": ids to outline, "off_road": bool, "text": str}, from the
    page's failure details (``data._failure_details``)."""
    marks = [{"parties": set(), "off_road": False, "text": []} for _ in range(ticks)]
    if not why:
        return [{"parties": set(), "off_road": False, "text": ""} for _ in range(ticks)]
    for c in why.get("collisions", []):
        fault = " (at fault)" if c.get("at_fault") else ""
        label = f"collision{fault}: {c.get('class', '')} {c.get('id', '')}"
        for t in range(c["frame"], min(ticks, c["frame"] + MARK_TICKS)):
            marks[t]["parties"].add(c.get("id"))
            marks[t]["text"].append(label.strip())
    ttc = why.get("ttc")
    if ttc:
        for t in range(ttc["frame"], min(ticks, ttc["frame"] + MARK_TICKS)):
            marks[t]["parties"].add(ttc.get("id"))
            marks[t]["text"].append(f"TTC {ttc.get('ttc_s', 0):.2f} s: {ttc.get('id', '')}")
    for e in why.get("comfort", []):
        for t in range(e["frame"], min(ticks, e["last"] + 1)):
            marks[t]["text"].append(f"comfort: {e['signal']}")
    outside = (why.get("series") or {}).get("da_outside_m") or []
    for t, value in enumerate(outside[:ticks]):
        if value is not None and value > DAC_TOLERANCE_M:
            marks[t]["off_road"] = True
            marks[t]["text"].append(f"off the drivable area by {value:.2f} m")
    return [{"parties": m["parties"] - {None}, "off_road": m["off_road"],
             "text": "; ".join(dict.fromkeys(m["text"]))} for m in marks]


def write_gif(run_dirs: list[str], scenario_id: str, out_dir: str | Path, fps: float = 10.0,
              size: tuple[int, int] = (960, 480), every: int = 1, view_m: float = 70.0) -> dict:
    """Write ``out_dir/<scenario_id>.gif``; returns {"path", "frames", "bytes", "seconds"}.

    ``fps``: frames per second of the GIF (10 with ``every=1`` is real time); ``size``: width x
    height in pixels (the runs share the width); ``every``: draw every N-th tick; ``view_m``: the
    width of each panel's view in metres (it follows the ego)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Polygon

    from mbappe.errors import MbappeError

    from . import _safe_name, load_scenario_runs

    started = time.perf_counter()
    page_runs, colours = load_scenario_runs(run_dirs, scenario_id)
    if not page_runs:
        raise MbappeError(f"scenario {scenario_id} is in none of these runs")
    page = scenario_page_data(scenario_id, page_runs, with_tree=False, colours=colours)
    runs = [r for r in page["runs"] if r.get("ego")]
    if not runs:
        raise MbappeError(f"scenario {scenario_id}: no run of it stored a history to replay")
    dt = page["dt"]
    ticks = max(len(r["ego"]["x"]) for r in runs)  # the runs' own ticks (a short history: short GIF)
    frame_ticks = list(range(0, ticks, max(1, int(every))))
    width, height = size
    dpi = 100
    fig, axes = plt.subplots(1, len(runs), figsize=(width / dpi, height / dpi), dpi=dpi, squeeze=False)
    axes = axes[0]
    top = 1.0 - 36.0 / height  # room for the panel titles and the suptitle at any height
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.005, top=top, wspace=0.02)
    panel_px = width * 0.99 / len(runs)
    view_h = view_m * (height * (top - 0.005)) / panel_px  # metres shown vertically (equal aspect)
    points_per_m = panel_px / view_m * 72.0 / dpi
    lanes = [(kind, w, _undelta(xs), _undelta(ys)) for kind, w, xs, ys in page["geo"]["lanes"]]
    junctions = [np.stack([_undelta(xs), _undelta(ys)], axis=1) for xs, ys in page["geo"]["junctions"]]
    expert = (np.stack([_undelta(page["expert"][0]), _undelta(page["expert"][1])], axis=1)
              if page["expert"] else None)
    agents = {key: _agents(value) for key, value in page["shared"].items()
              if value and isinstance(value[0], dict) and "k" in value[0]}
    ego_l, ego_w = page.get("ego_size", (4.6, 1.9))
    artists = []
    for ax, run in zip(axes, runs, strict=True):
        ax.set_facecolor(BACKGROUND)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        for ring in junctions:
            ax.add_patch(Polygon(ring, closed=True, facecolor="#d3d3d3", edgecolor="none", zorder=1))
        segments = [np.stack([x, y], axis=1) for _, _, x, y in lanes]
        ax.add_collection(LineCollection(segments, colors=[LANE_COLOURS[k] for k, *_ in lanes],
                                         linewidths=[max(0.5, w * points_per_m) for _, w, *_ in lanes],
                                         capstyle="round", zorder=2))
        ax.add_collection(LineCollection([s for s, (k, *_) in zip(segments, lanes, strict=True) if k == 0],
                                         colors="white", linewidths=0.6, linestyles=(0, (4, 6)), zorder=3))
        if expert is not None:
            ax.plot(expert[:, 0], expert[:, 1], color=page["expert_colour"], lw=1.5, alpha=0.8, zorder=4)
        x, y = _undelta(run["ego"]["x"]), _undelta(run["ego"]["y"])
        h = np.radians(np.asarray(run["ego"]["h"], dtype=float))
        plans = {int(k): v for k, v in (run.get("plans") or {}).items()}
        state = {
            "x": x, "y": y, "h": h, "plans": plans, "agents": agents.get(run.get("agents"), []),
            "size": run.get("size", (ego_l, ego_w)), "colour": run["colour"],
            "others": PolyCollection([], facecolors=[], edgecolors="#333", linewidths=0.5, zorder=5),
            "trail": ax.plot([], [], color=run["colour"], lw=1.5, ls=(0, (1, 2)), alpha=0.7, zorder=6)[0],
            "plan": ax.plot([], [], color=run["colour"], lw=2.5, zorder=7)[0],
            "expert_box": Polygon(np.zeros((4, 2)), closed=True, fill=False, edgecolor=page["expert_colour"],
                                  lw=1.5, ls="--", zorder=8),
            "ego": Polygon(np.zeros((4, 2)), closed=True, facecolor=run["colour"], edgecolor="black", lw=1,
                           zorder=9),
            "text": ax.text(0.01, 0.99, "", transform=ax.transAxes, va="top", fontsize=8, zorder=10),
            "alert": ax.text(0.01, 0.93, "", transform=ax.transAxes, va="top", fontsize=8, color=MARK_COLOUR,
                             zorder=10),
            "marks": failure_marks(run.get("why"), len(x)),
        }
        ax.add_collection(state["others"])
        ax.add_patch(state["expert_box"])
        ax.add_patch(state["ego"])
        score = run.get("score")
        ax.set_title(f"{run['label']}" + (f"  (score {100 * score:.1f})" if score is not None else ""),
                     fontsize=9, color=run["colour"])
        artists.append((ax, state))
    fig.suptitle(f"{scenario_id} ({page['type']})", fontsize=9, y=0.995)

    def draw(t: int):
        for ax, st in artists:
            i = min(t, len(st["x"]) - 1)
            mark = st["marks"][i] if st["marks"] else {"parties": set(), "off_road": False, "text": ""}
            verts, faces, edges, widths = [], [], [], []
            for a in st["agents"]:
                j = t - a["t0"]
                if 0 <= j < a["n"] and np.isfinite(a["x"][j]):
                    verts.append(_box(a["x"][j], a["y"][j], np.radians(a["h"][j]), a["l"], a["w"]))
                    faces.append(KIND_COLOURS[a["kind"]] if 0 <= a["kind"] < 4 else KIND_COLOURS[0])
                    party = a["id"] in mark["parties"] and t < len(st["x"])
                    edges.append(MARK_COLOUR if party else "#333")
                    widths.append(2.5 if party else 0.5)
            st["others"].set_verts(verts)
            st["others"].set_facecolors(faces)
            st["others"].set_edgecolors(edges)
            st["others"].set_linewidths(widths)
            off_road = mark["off_road"] and t < len(st["x"])
            st["ego"].set_edgecolor(MARK_COLOUR if off_road else "black")
            st["ego"].set_linewidth(2.5 if off_road else 1)
            st["alert"].set_text(mark["text"] if t < len(st["x"]) else "")
            st["trail"].set_data(st["x"][:i + 1], st["y"][:i + 1])
            plan = st["plans"].get(t)
            st["plan"].set_data(*((_undelta(plan[0]), _undelta(plan[1])) if plan else ([], [])))
            if expert is not None and t < len(expert):
                k = min(t + 1, len(expert) - 1)
                step = expert[k] - expert[t]
                heading = np.arctan2(step[1], step[0]) if np.hypot(*step) > 0.02 else st["h"][i]
                st["expert_box"].set_xy(_box(expert[t, 0], expert[t, 1], heading, ego_l, ego_w))
            st["ego"].set_xy(_box(st["x"][i], st["y"][i], st["h"][i], *st["size"]))
            ahead = 0.2 * view_m
            cx, cy = st["x"][i] + ahead * np.cos(st["h"][i]), st["y"][i] + ahead * np.sin(st["h"][i])
            ax.set_xlim(cx - view_m / 2, cx + view_m / 2)
            ax.set_ylim(cy - view_h / 2, cy + view_h / 2)
            note = "" if t < len(st["x"]) else f"  (stopped at tick {len(st['x']) - 1})"
            st["text"].set_text(f"t = {t * dt:.1f} s{note}")
        return []

    path = Path(out_dir) / f"{_safe_name(scenario_id)}.gif"
    path.parent.mkdir(parents=True, exist_ok=True)
    animation = FuncAnimation(fig, draw, frames=frame_ticks, blit=False, repeat=False)
    animation.save(str(path), writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return {"path": path, "frames": len(frame_ticks), "bytes": path.stat().st_size,
            "seconds": time.perf_counter() - started}
