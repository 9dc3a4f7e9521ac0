"""``mbappe scenarios select-hard``: a split of the scenarios one planner finds hardest, as
nuPlan's Test14-hard was drawn (the 20 scenarios per type where PDM-Closed scored lowest, of those
the expert solves).

Inputs are two finished runs over the same pool (e.g. ``--split full``): the planner's (PDM-Closed,
default LQR, non-reactive) and the expert's (log replay, same settings). Per scenario type, among
the scenarios both ran without failure and the expert scored at least ``min_expert``, the
``per_type`` with the lowest planner score; ties broken by a seeded hash of the id, so the same
runs and seed give the same split. Written: ``splits/<name>.txt`` (the ids) and
``splits/<name>.json`` (how it was drawn: runs, catalogue version, counts per type).

Its bias, by construction: hard *for that planner*. A planner that fails where PDM-Closed fails
(a rule-based lane follower with a fixed proposal set) is hit hardest; one that fails elsewhere
looks better on it than on a random split. Report it beside an unbiased split (test14).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pandas as pd

from mbappe.errors import InputFileError, MbappeError
from sumo_scenarios.catalogue import catalogue_version, resolve_cache, write_atomic
from sumo_scenarios.schema import SCENARIO_TYPES, SPLITS

ROW_COLUMNS = ("scenario_id", "scenario_type", "status", "score", "catalogue_version")


def read_run_rows(run_dir: Path) -> pd.DataFrame:
    """The rows of a finished run folder (``results.parquet``)."""
    path = Path(run_dir) / "results.parquet"
    if not path.is_file():
        raise InputFileError(path, "missing: not a finished run folder (mbappe run writes it at the end)")
    try:
        rows = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise InputFileError(path, f"cannot be read as Parquet ({exc})") from None
    missing = [c for c in ROW_COLUMNS if c not in rows.columns]
    if missing:
        raise InputFileError(path, f"has no column {missing[0]} (not a run of this project?)")
    return rows


def _tie_key(scenario_id: str, seed: int) -> str:
    return hashlib.sha1(f"{seed}:{scenario_id}".encode()).hexdigest()


def select_hard(planner: pd.DataFrame, expert: pd.DataFrame, per_type: int = 20, min_expert: float = 0.8,
                seed: int = 0) -> tuple[list[str], pd.DataFrame]:
    """(ids, counts): the hard split's ids in type order, and per type the candidates, the
    solvable ones and the chosen ones with their planner's mean score."""
    ok_planner = planner[planner["status"].astype(str) == "ok"][["scenario_id", "scenario_type", "score"]]
    ok_expert = expert[expert["status"].astype(str) == "ok"][["scenario_id", "score"]]
    both = ok_planner.merge(ok_expert, on="scenario_id", suffixes=("", "_expert"))
    solvable = both[both["score_expert"] >= min_expert].copy()
    solvable["tie"] = [_tie_key(i, seed) for i in solvable["scenario_id"]]
    ids, counts = [], []
    for stype in SCENARIO_TYPES:
        group = solvable[solvable["scenario_type"] == stype].sort_values(["score", "tie"], kind="stable")
        chosen = group.head(per_type)
        ids.extend(chosen["scenario_id"].tolist())
        mean = round(100 * float(chosen["score"].mean()), 1) if len(chosen) else None
        counts.append({"scenario_type": stype, "ran": int((planner["scenario_type"] == stype).sum()),
                       "solvable": len(group), "chosen": len(chosen), "planner_mean_x100": mean})
    return ids, pd.DataFrame(counts)


def write_hard_split(planner_run: Path, expert_run: Path, name: str = "hard14", per_type: int = 20,
                     min_expert: float = 0.8, seed: int = 0, cache_dir=None) -> tuple[Path, pd.DataFrame]:
    """Select (``select_hard``) and write ``splits/<name>.txt`` + ``.json`` into the cache."""
    if name in SPLITS:
        raise MbappeError(f"--name {name}: '{name}' is a built-in split ({', '.join(SPLITS)}): "
                          "choose another")
    if per_type < 1:
        raise MbappeError(f"--per-type {per_type}: must be at least 1")
    if not 0.0 <= min_expert <= 1.0:
        raise MbappeError(f"--min-expert {min_expert:g}: a score between 0 and 1")
    cache = resolve_cache(cache_dir)
    version = catalogue_version(cache)
    planner, expert = read_run_rows(planner_run), read_run_rows(expert_run)
    for run, rows in ((planner_run, planner), (expert_run, expert)):
        versions = set(rows["catalogue_version"].astype(str))
        if versions != {version}:
            raise MbappeError(f"{run}: its rows are of catalogue {', '.join(sorted(versions))}, the cache "
                              f"{cache} is {version}: run both on this cache")
    ids, counts = select_hard(planner, expert, per_type, min_expert, seed)
    if not ids:
        raise MbappeError(f"no scenario of {planner_run} has an expert score >= {min_expert:g} "
                          f"in {expert_run}")
    path = cache / "splits" / f"{name}.txt"
    write_atomic(path, "".join(i + "\n" for i in ids))
    meta = {"name": name, "planner_run": str(planner_run), "expert_run": str(expert_run),
            "planner": str(planner["planner"].iloc[0]) if "planner" in planner and len(planner) else None,
            "per_type": per_type, "min_expert": min_expert, "seed": seed, "catalogue_version": version,
            "counts": counts.to_dict(orient="records")}
    write_atomic(path.with_suffix(".json"), json.dumps(meta, indent=1))
    return path, counts
