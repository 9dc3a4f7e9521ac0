"""The data of one scenario page: map crop, expert, agents, lights, and per run the ego, its plans,
forecasts, tree, comfort signals and metric rows, all from the stored histories.

Compact encoding (the JavaScript side, ``assets/viewer.js``, decodes it):
- coordinates are integer decimetres relative to ``origin`` (0.1 m: the issue's rounding);
- a polyline or a track is delta-encoded (first value, then differences; ``null`` = absent tick);
- headings are integer degrees; static objects are stored once;
- tables equal between runs (the agents and lights of non-reactive runs) are stored once, in
  ``shared``, and referenced by key.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from mbappe.errors import MbappeError
from mbappe.history import SimulationHistory

MARGIN_M = 40.0  # map and agents kept around the ego's and the expert's paths
SIMPLIFY_M = 0.2  # lane polylines simplified to this tolerance
AGENT_RADIUS_M = 80.0  # agents kept when they come this close to any ego or the expert
TREE_MIN_VISITS = 2  # tree nodes drawn (the root always)

LANE_CAR, LANE_INTERNAL, LANE_WALK, LANE_CROSSING, LANE_OTHER = range(5)
METRIC_KEYS = {
    "no_ego_at_fault_collisions": "NC", "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC", "ego_is_making_progress": "EMP",
    "ego_progress_along_expert_route": "EP", "time_to_collision_within_bound": "TTC",
    "speed_limit_compliance": "SLC", "ego_is_comfortable": "C",
}
FAILURE_KEYS = {"NC": "nc_first_failure_s", "DAC": "dac_first_failure_s", "DDC": "ddc_first_failure_s",
                "TTC": "ttc_first_failure_s", "SLC": "slc_first_failure_s", "C": "comfort_first_failure_s"}
DETAIL_KEYS = ("collision_class", "comfort_failing_signals", "min_ttc_s", "max_da_violation_m",
               "ego_progress_m", "expert_progress_m", "n_at_fault_collisions")


def _dm(values) -> np.ndarray:
    return np.round(np.asarray(values, dtype=float) * 10.0).astype(np.int64)


def _delta(ints: np.ndarray) -> list[int]:
    ints = np.asarray(ints, dtype=np.int64)
    if ints.size == 0:
        return []
    return np.concatenate([ints[:1], np.diff(ints)]).tolist()


def _delta_masked(ints: np.ndarray, valid: np.ndarray) -> list:
    """Delta-encode over the valid entries; invalid entries are None."""
    out: list = [None] * len(ints)
    last = 0
    for i in np.flatnonzero(valid):
        value = int(ints[i])
        out[i] = value - last
        last = value
    return out


class MapCrop:
    """The lanes and junctions of one net, pre-simplified once per process."""

    _cache: dict[str, MapCrop] = {}

    def __init__(self, net_file: str):
        import shapely

        from mbappe.map.roadmap import RoadMap

        road_map = RoadMap.load(net_file)
        self.road_map = road_map
        lanes, boxes = [], []
        for lane in road_map.lanes.values():
            function = road_map.edge_function.get(lane.edge_id, "")
            if lane.is_crossing:
                kind = LANE_CROSSING
            elif lane.is_sidewalk or function == "walkingarea":
                kind = LANE_WALK
            elif lane.allows_car:
                kind = LANE_INTERNAL if lane.is_internal else LANE_CAR
            else:
                kind = LANE_OTHER
            shape = np.asarray(lane.shape, dtype=float)
            if len(shape) < 2:
                continue
            line = shapely.LineString(shape).simplify(SIMPLIFY_M)
            pts = np.asarray(line.coords)
            lanes.append((kind, float(lane.width), pts))
            boxes.append((*pts.min(axis=0), *pts.max(axis=0)))
        self.lanes = lanes
        self.lane_boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        junctions, jboxes = [], []
        for polygon in road_map.junction_shapes.values():
            for part in shapely.get_parts(polygon):
                ring = np.asarray(part.simplify(SIMPLIFY_M).exterior.coords)
                junctions.append(ring)
                jboxes.append((*ring.min(axis=0), *ring.max(axis=0)))
        self.junctions = junctions
        self.junction_boxes = np.asarray(jboxes, dtype=float).reshape(-1, 4)

    @classmethod
    def get(cls, net_file: str) -> MapCrop:
        if net_file not in cls._cache:
            cls._cache[net_file] = cls(net_file)
        return cls._cache[net_file]

    def crop(self, box, origin) -> dict:
        def inside(boxes):
            return np.flatnonzero((boxes[:, 0] <= box[2]) & (boxes[:, 2] >= box[0])
                                  & (boxes[:, 1] <= box[3]) & (boxes[:, 3] >= box[1]))

        lanes = []
        for i in inside(self.lane_boxes):
            kind, width, pts = self.lanes[i]
            lanes.append([kind, round(width, 1), _delta(_dm(pts[:, 0] - origin[0])),
                          _delta(_dm(pts[:, 1] - origin[1]))])
        junctions = [[_delta(_dm(r[:, 0] - origin[0])), _delta(_dm(r[:, 1] - origin[1]))]
                     for r in (self.junctions[i] for i in inside(self.junction_boxes))]
        return {"lanes": lanes, "junctions": junctions}

    def light_position(self, from_lane: str, via_lane: str) -> tuple[float, float] | None:
        """Where a link's light is drawn: 1 m into its junction lane, else the incoming lane's end."""
        lanes = self.road_map.lanes
        if via_lane in lanes and len(lanes[via_lane].shape) >= 2:
            shape = np.asarray(lanes[via_lane].shape, dtype=float)
            step = shape[1] - shape[0]
            norm = float(np.hypot(*step)) or 1.0
            point = shape[0] + step / norm * min(1.0, norm)
            return float(point[0]), float(point[1])
        if from_lane in lanes:
            end = np.asarray(lanes[from_lane].shape, dtype=float)[-1]
            return float(end[0]), float(end[1])
        return None


def _key(obj) -> str:
    return hashlib.sha1(json.dumps(obj, separators=(",", ":")).encode()).hexdigest()[:12]


def _groups(keys: np.ndarray):
    """(start, end) index pairs of the runs of equal values in a sorted key array."""
    if len(keys) == 0:
        return []
    cuts = np.flatnonzero(keys[1:] != keys[:-1]) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(keys)]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _agents(agents: pd.DataFrame, ticks: np.ndarray, origin, near) -> list:
    if agents is None or agents.empty:
        return []
    tick = agents["tick"].to_numpy(np.int64)
    keep = np.isin(tick, ticks)
    ids = agents["id"].astype(str).to_numpy()[keep]
    tick = tick[keep]
    order = np.lexsort((tick, ids))
    ids, tick = ids[order], tick[order]
    col = np.searchsorted(ticks, tick)
    xs = agents["x"].to_numpy(float)[keep][order]
    ys = agents["y"].to_numpy(float)[keep][order]
    x, y = _dm(xs - origin[0]), _dm(ys - origin[1])
    h = np.round(np.degrees(agents["heading"].to_numpy(float)[keep][order])).astype(np.int64)
    kind = agents["kind"].to_numpy(int)[keep][order]
    length = agents["length"].to_numpy(float)[keep][order]
    width = agents["width"].to_numpy(float)[keep][order]
    out = []
    for start, end in _groups(ids):
        if not near(np.stack([xs[start:end], ys[start:end]], axis=1)):
            continue
        cols = col[start:end]
        t0, t1 = int(cols[0]), int(cols[-1])
        ax, ay, ah = x[start:end], y[start:end], h[start:end]
        record = {"id": str(ids[start]), "k": int(kind[start]), "l": round(float(length[start]), 1),
                  "w": round(float(width[start]), 1), "t0": t0}
        if (ax == ax[0]).all() and (ay == ay[0]).all() and (ah == ah[0]).all() and len(cols) == t1 - t0 + 1:
            record.update(n=t1 - t0 + 1, x=int(ax[0]), y=int(ay[0]), h=int(ah[0]))  # static: one pose
        elif len(cols) == t1 - t0 + 1:  # no gap: plain deltas
            record.update(x=_delta(ax), y=_delta(ay), h=_delta(ah))
        else:
            valid = np.zeros(t1 - t0 + 1, dtype=bool)
            valid[cols - t0] = True
            for name, values in (("x", ax), ("y", ay), ("h", ah)):
                full = np.zeros(t1 - t0 + 1, dtype=np.int64)
                full[cols - t0] = values
                record[name] = _delta_masked(full, valid)
        out.append(record)
    return out


def _lights(lights: pd.DataFrame, ticks: np.ndarray, crop: MapCrop, origin, box) -> list:
    if lights is None or lights.empty:
        return []
    frame = lights[lights["tick"].isin(ticks)]
    index = {int(t): i for i, t in enumerate(ticks)}
    out = []
    for (from_lane, via_lane), group in frame.groupby(["from_lane", "via_lane"], sort=True):
        position = crop.light_position(str(from_lane), str(via_lane))
        if position is None or not (box[0] <= position[0] <= box[2] and box[1] <= position[1] <= box[3]):
            continue
        runs, last = [], None
        for tick, state in zip(group["tick"], group["state"].astype(str), strict=True):
            if state != last:
                runs.append([index[int(tick)], state])
                last = state
        out.append({"x": int(_dm(position[0] - origin[0])), "y": int(_dm(position[1] - origin[1])),
                    "s": runs})
    return out


def _finite(value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return None if not math.isfinite(value) else value


def _signals(history: SimulationHistory) -> dict:
    from reports.metrics.comfort import comfort_signals
    from reports.metrics.tracks import ego_track

    track = ego_track(history.ego, history.ego_length, history.ego_width, history.dt)
    sig = comfort_signals(track)

    def r(values, digits=2):
        return [round(float(v), digits) for v in values]

    return {"speed": r(track.speed), "lon_accel": r(sig.lon_accel), "lat_accel": r(sig.lat_accel),
            "lon_jerk": r(sig.lon_jerk), "yaw_rate": r(sig.yaw_rate, 3), "yaw_accel": r(sig.yaw_accel)}


def _per_tick_polylines(table: pd.DataFrame, ticks, origin, group_id: str | None = None):
    """{tick index: delta-encoded [x..., y...]} (or {tick index: {id: ...}} with group_id)."""
    if table is None or table.empty:
        return None
    tick = table["tick"].to_numpy(np.int64)
    keep = np.isin(tick, ticks)
    tick = tick[keep]
    t = table["t"].to_numpy(float)[keep]
    ids = table[group_id].astype(str).to_numpy()[keep] if group_id else np.zeros(len(tick), dtype=object)
    order = np.lexsort((t, ids, tick)) if group_id else np.lexsort((t, tick))
    tick, ids = tick[order], ids[order]
    x = _dm(table["x"].to_numpy(float)[keep][order] - origin[0])
    y = _dm(table["y"].to_numpy(float)[keep][order] - origin[1])
    column = np.searchsorted(ticks, tick)
    out: dict = {}
    for start, end in _groups(column):
        key = int(column[start])
        if group_id is None:
            out[key] = [_delta(x[start:end]), _delta(y[start:end])]
            continue
        sub = ids[start:end]
        entry = {}
        for a, b in _groups(sub):
            entry[str(sub[a])] = [_delta(x[start + a:start + b]), _delta(y[start + a:start + b])]
        out[key] = entry
    return out


def _tree(table: pd.DataFrame, ticks, origin):
    """{tick index: [parents, x, y, visits, q, mx, my]} of the nodes with >= TREE_MIN_VISITS
    visits (and the root); q in hundredths (None when the run stored no values: older runs),
    mx, my the segment's middle pose (None for older runs: the viewer draws straight lines)."""
    if table is None or table.empty:
        return None
    index = {int(t): i for i, t in enumerate(ticks)}
    has_q = "q" in table.columns and table["q"].notna().any()
    has_mid = "mx" in table.columns and table["mx"].notna().any()
    out = {}
    for tick, group in table[table["tick"].isin(index.keys())].groupby("tick", sort=True):
        keep = group[(group["visits"] >= TREE_MIN_VISITS) | (group["parent"] < 0)]
        position = {int(n): i for i, n in enumerate(keep["node"])}
        parents = [position.get(int(p), -1) for p in keep["parent"]]
        q = np.round(keep["q"].to_numpy(float) * 100).astype(np.int64).tolist() if has_q else None
        mid = ([_dm(keep["mx"] - origin[0]).tolist(), _dm(keep["my"] - origin[1]).tolist()] if has_mid
               else [None, None])
        out[index[int(tick)]] = [parents, _dm(keep["x"] - origin[0]).tolist(),
                                 _dm(keep["y"] - origin[1]).tolist(), keep["visits"].astype(int).tolist(),
                                 q, *mid]
    return out


def _failure_details(history: SimulationHistory, road_map, ticks) -> dict:
    """Where the metrics fail and with whom (``reports.metrics.failure_details``), frames as
    indices of the page's ticks."""
    from reports.metrics import failure_details

    details = failure_details(history, road_map, series=True)
    ego_ticks = history.ego.sort_values("tick")["tick"].to_numpy(np.int64)

    def col(frame):
        return int(np.searchsorted(ticks, ego_ticks[min(int(frame), len(ego_ticks) - 1)]))

    out = {"collisions": [{**c, "frame": col(c["frame"])} for c in details["collisions"]],
           "ttc": {**details["ttc"], "frame": col(details["ttc"]["frame"])} if details["ttc"] else None,
           "comfort": [{"signal": e["signal"], "frame": col(e["frame"]), "last": col(e["last"]),
                        "peak": round(e["peak"], 2), "edge": e["edge"]} for e in details["comfort"]]}
    out["series"] = {name: _rounded(values, SERIES_DIGITS[name])
                     for name, values in details.get("series", {}).items()}
    return out


# the metric series of the timelines (``failure_details(..., series=True)``): per ego frame, rounded
# to these decimals (JSON numbers: shorter than float32's 7 digits), None where not finite
SERIES_DIGITS = {"ttc_s": 2, "lead_gap_m": 1, "lane_offset_m": 2, "da_outside_m": 2, "progress_m": 1,
                 "expert_progress_m": 1}


def _rounded(values, digits: int) -> list:
    values = np.asarray(values, dtype=float)
    return [round(float(v), digits) if math.isfinite(v) else None for v in values]


def scenario_page_data(scenario_id: str, runs: list[dict], with_tree: bool = True,
                       colours: dict[str, str] | None = None) -> dict:
    """``runs``: [{"label", "run", "row" (dict), "history_dir" (Path or None)}] of one scenario;
    ``colours``: {label: colour} (default: ``reports.colours.config_colours`` of these labels)."""
    from reports.colours import EXPERT, config_colours

    colours = colours or config_colours(run["label"] for run in runs)
    histories, unreadable = [], {}
    for i, run in enumerate(runs):
        directory = run.get("history_dir")
        history = None
        if directory is not None and Path(directory).is_dir():
            try:
                history = SimulationHistory.load(directory)
            except MbappeError as exc:  # this run's replay is left out, the page and the site go on
                unreadable[i] = str(exc)
        histories.append(history)
    base = next((h for h in histories if h is not None), None)
    row0 = runs[0]["row"] if runs else {}
    page: dict = {"id": scenario_id, "type": str(row0.get("scenario_type", "?")),
                  "map": str(row0.get("map", "?")), "dt": 0.1, "runs": [], "shared": {},
                  "expert_colour": EXPERT}
    if base is None:
        page.update(frames=0, origin=[0, 0], geo={"lanes": [], "junctions": []}, expert=None, lights=None)
    else:
        expert = base.expert.sort_values("tick")
        paths = [expert[["x", "y"]].to_numpy(float)]
        paths += [h.ego[["x", "y"]].to_numpy(float) for h in histories if h is not None]
        allxy = np.vstack(paths)
        lo, hi = allxy.min(axis=0) - MARGIN_M, allxy.max(axis=0) + MARGIN_M
        origin = np.round(lo).astype(float)
        box = (lo[0], lo[1], hi[0], hi[1])
        crop = MapCrop.get(base.net_file)
        ticks = np.sort(expert["tick"].to_numpy(np.int64))
        page.update(frames=int(len(ticks)), origin=[float(origin[0]), float(origin[1])],
                    geo=crop.crop(box, origin), dt=float(base.dt),
                    ego_size=[round(base.ego_length, 2), round(base.ego_width, 2)],
                    expert=[_delta(_dm(expert["x"] - origin[0])), _delta(_dm(expert["y"] - origin[1]))],
                    expert_speed=[round(float(v), 2) for v in expert["speed"]])
        page["box"] = [round(v - o, 1) for v, o in zip(box, (*origin, *origin), strict=True)]
        sample = np.vstack([p[::5] for p in paths])

        def near(xy):
            d = np.hypot(xy[::5, None, 0] - sample[None, :, 0], xy[::5, None, 1] - sample[None, :, 1])
            return bool((d <= AGENT_RADIUS_M).any())

    for i, (run, history) in enumerate(zip(runs, histories, strict=True)):
        row = run["row"]
        entry = {"label": run["label"], "colour": colours.get(run["label"], "#1f77b4"), "run": run["run"],
                 "status": str(row.get("status", "ok")), "ticks": _finite(row.get("ticks")),
                 "error": str(row.get("error", "") or ""), "score": _finite(row.get("score")),
                 "metrics": {short: _finite(row.get(name)) for name, short in METRIC_KEYS.items()},
                 "failures": {short: _finite(row.get(key)) for short, key in FAILURE_KEYS.items()},
                 "details": {k: (row.get(k) if isinstance(row.get(k), str) else _finite(row.get(k)))
                             for k in DETAIL_KEYS if k in row}}
        if i in unreadable:
            entry.update(status="unreadable", error=f"history unreadable: {unreadable[i]}")
            page.setdefault("unreadable", []).append(unreadable[i])
        if history is not None:
            ego = history.ego.sort_values("tick")
            entry["ego"] = {"x": _delta(_dm(ego["x"] - origin[0])), "y": _delta(_dm(ego["y"] - origin[1])),
                            "h": np.round(np.degrees(ego["heading"].to_numpy(float))).astype(int).tolist(),
                            "v": [round(float(v), 2) for v in ego["speed"]]}
            entry["size"] = [round(history.ego_length, 2), round(history.ego_width, 2)]
            entry["signals"] = _signals(history) if len(ego) >= 2 else {}
            for name, value in (("agents", _agents(history.agents, ticks, origin, near)),
                                ("lights", _lights(history.lights, ticks, crop, origin, box))):
                key = _key(value)
                page["shared"].setdefault(key, value)
                entry[name] = key
            entry["plans"] = _per_tick_polylines(history.plans, ticks, origin)
            entry["pred"] = _per_tick_polylines(history.predictions, ticks, origin, group_id="id")
            entry["tree"] = _tree(history.tree, ticks, origin) if with_tree else None
            entry["partial"] = bool(history.extra.get("partial", False))
            try:
                entry["why"] = _failure_details(history, crop.road_map, ticks) if len(ego) >= 2 else None
            except Exception as exc:  # noqa: BLE001 - a page without markers beats no page
                entry["why"] = None
                entry["why_error"] = f"{type(exc).__name__}: {exc}"
        page["runs"].append(entry)
    # the expert's progress along its route is the same for every run (over its own ticks): once
    expert_progress = [r["why"]["series"].pop("expert_progress_m") for r in page["runs"]
                       if r.get("why") and "expert_progress_m" in r["why"].get("series", {})]
    if expert_progress:
        page["expert_progress"] = max(expert_progress, key=len)
    return page


def to_script_json(obj) -> str:
    """JSON safe inside a <script> element."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
