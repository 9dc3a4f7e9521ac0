"""Open-loop evaluation of predictors on logs: ADE and FDE at 1, 3 and 8 s per agent kind.

For every case (a scenario window: log, ego, start step) and every evaluated tick (``ticks``
after the start), each predictor sees the logged observation (agents within ``radius`` m of the
ego) and is compared with the logged future. An agent counts at horizon h when it is logged at
every step up to h: ADE_h is its mean displacement over steps 1..h, FDE_h the one at h. Rows are
means over (agent, tick) samples. Static objects are left out; the ego is its own kind, for the
predictors that forecast it (for the others, their forecast of the ego as an ordinary agent)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from mbappe.predictors.logs import LogSource, LogTracks
from mbappe.types import AgentKind, PlannerContext, Trajectory

HORIZONS_S = (1.0, 3.0, 8.0)
KIND_NAMES = {int(AgentKind.VEHICLE): "vehicle", int(AgentKind.BICYCLE): "bicycle",
              int(AgentKind.PEDESTRIAN): "pedestrian"}
ROW_COLUMNS = ["predictor", "kind", "horizon_s", "ade", "fde", "samples"]


@dataclass(frozen=True)
class EvalCase:
    source: LogSource
    ego_id: str
    start_step: int
    scenario_id: str = ""
    route_edges: tuple[str, ...] = ()


def _expert(tracks: LogTracks, ego_id: str, start: int, last: int) -> Trajectory:
    frame = tracks.window_frame(start, last, start)
    ego = frame[frame["id"] == ego_id].sort_values("tick")
    ticks = ego["tick"].to_numpy()
    full = np.arange(0, int(ticks.max()) + 1) if len(ticks) else np.arange(1)
    columns = {c: np.interp(full, ticks, ego[c].to_numpy()) if len(ticks) else np.zeros(1)
               for c in ("x", "y", "heading", "speed")}
    return Trajectory(time=0.1 * full, **columns)


def _ego_as_agent(obs):
    """The observation with the ego as its only agent (for predictors with no ego output)."""
    from mbappe.types import AgentsHistory

    h = np.asarray(obs.ego_history, dtype=float)
    agents = AgentsHistory(ids=np.array(["__ego__"], dtype=object), kind=np.zeros(1, dtype=np.int8),
                           length=np.array([obs.vehicle.length]), width=np.array([obs.vehicle.width]),
                           x=h[None, :, 0], y=h[None, :, 1], heading=h[None, :, 2], speed=h[None, :, 3],
                           valid=np.ones((1, len(h)), dtype=bool))
    return type(obs)(**{**obs.__dict__, "agents": agents})


def evaluate(cases: list[EvalCase], predictors: dict, ticks=tuple(range(0, 80, 10)), radius: float = 50.0,
             future_steps: int = 80, progress: bool = False) -> pd.DataFrame:
    """DataFrame with ROW_COLUMNS, one row per (predictor, kind, horizon)."""
    from tqdm import tqdm

    horizon_steps = [int(round(h * 10)) for h in HORIZONS_S]
    # (predictor, kind, horizon) -> [sum ade, sum fde, count]
    sums: dict[tuple[str, str, float], np.ndarray] = {}
    cache: dict[str, LogTracks] = {}
    for case in tqdm(cases, desc="eval", unit="scenario", disable=not progress):
        tracks = cache.get(case.source.log_id)
        if tracks is None:
            cache.clear()  # one log in memory at a time
            tracks = cache[case.source.log_id] = LogTracks(case.source)
        last = case.start_step + max(ticks) + future_steps
        context = PlannerContext(
            scenario_id=case.scenario_id, road_map=tracks.road_map, route_edges=case.route_edges,
            vehicle=None, expert=_expert(tracks, case.ego_id, case.start_step, last),
            logged_agents=tracks.window_frame(case.start_step - 20, last, case.start_step))
        for predictor in predictors.values():
            predictor.initialize(context)
        for tick in ticks:
            try:
                obs, future = tracks.observation(case.start_step + tick, case.ego_id, radius, future_steps,
                                                 tick=tick)
            except (KeyError, ValueError):
                continue  # the ego left the log
            if case.route_edges:
                obs = type(obs)(**{**obs.__dict__, "route_edges": case.route_edges})
            for name, predictor in predictors.items():
                pred = predictor.predict(obs, future_steps)
                error = np.hypot(pred.x - future.agents[..., 0], pred.y - future.agents[..., 1])
                kinds = obs.agents.kind.astype(int)
                groups = [(KIND_NAMES[k], error[kinds == k], future.agents_valid[kinds == k])
                          for k in KIND_NAMES]
                if pred.ego is not None:
                    ego_x, ego_y = pred.ego[:, 0], pred.ego[:, 1]
                else:
                    alone = predictor.predict(_ego_as_agent(obs), future_steps)
                    ego_x, ego_y = alone.x[0], alone.y[0]
                ego_error = np.hypot(ego_x - future.ego[:, 0], ego_y - future.ego[:, 1])
                groups.append(("ego", ego_error[None], future.ego_valid[None]))
                for kind, err, ok in groups:
                    for h, steps in zip(HORIZONS_S, horizon_steps, strict=True):
                        full = ok[:, :steps].all(axis=1)
                        acc = sums.setdefault((name, kind, h), np.zeros(3))
                        acc[0] += err[full, :steps].mean(axis=1).sum() if full.any() else 0.0
                        acc[1] += err[full, steps - 1].sum()
                        acc[2] += full.sum()
    rows = [(name, kind, h, acc[0] / acc[2], acc[1] / acc[2], int(acc[2]))
            for (name, kind, h), acc in sums.items() if acc[2] > 0]
    table = pd.DataFrame(rows, columns=ROW_COLUMNS)
    kind_order = {k: i for i, k in enumerate(["vehicle", "bicycle", "pedestrian", "ego"])}
    order = {n: i for i, n in enumerate(predictors)}
    table = table.sort_values(by=["kind", "horizon_s", "predictor"],
                              key=lambda c: c.map(kind_order) if c.name == "kind"
                              else c.map(order) if c.name == "predictor" else c)
    return table.reset_index(drop=True)


def markdown_table(table: pd.DataFrame) -> str:
    """Kinds x horizons as rows, one ADE / FDE column pair per predictor."""
    predictors = list(dict.fromkeys(table["predictor"]))
    header = "| kind | horizon | samples | " + " | ".join(f"{p} ADE | {p} FDE" for p in predictors) + " |"
    lines = [header, "|" + "---|" * (3 + 2 * len(predictors))]
    for (kind, h), group in table.groupby(["kind", "horizon_s"], sort=False):
        by = group.set_index("predictor")
        cells = []
        for p in predictors:
            if p in by.index:
                cells += [f"{by.loc[p, 'ade']:.2f}", f"{by.loc[p, 'fde']:.2f}"]
            else:
                cells += ["-", "-"]
        lines.append(f"| {kind} | {h:g} s | {int(group['samples'].max())} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
