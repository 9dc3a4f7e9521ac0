"""Building splits: the logs each split needs, a process pool, skip-if-valid, catalogue, split files.

``build_split(split, cache_dir=None, jobs=1)`` builds the maps and logs of ``SPLIT_LOGS[split]``
(each skipped when already built and valid per its meta.json checksums), mines them (cached per
log while the mining code and thresholds are unchanged), rewrites ``catalogue.parquet`` and
writes ``splits/<split>.txt``. Every file is written under a temporary name and renamed.
"""

from __future__ import annotations

import json
import os
import shutil
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from mbappe.errors import MbappeError
from sumo_scenarios import data, perturb, schema
from sumo_scenarios.catalogue import (
    MAX_PER_TYPE,
    build_version,
    load_split,
    mine_log_dir,
    resolve_cache,
    select_split,
    write_catalogue,
    write_split,
)
from sumo_scenarios.maps import MAP_SPECS, build_map, checksums_ok, read_meta, spec_of
from sumo_scenarios.record import RECORDER_VERSION, log_dir, record_log
from sumo_scenarios.sumo_inputs import IMPORT_DEMAND, copy_inputs, parse_sumocfg

# The project's own copy (sumo_scenarios/data/bologna_acosta); MBAPPE_BOLOGNA_SUMOCFG names another.
BOLOGNA_SUMOCFG = Path(os.environ.get("MBAPPE_BOLOGNA_SUMOCFG", data.BOLOGNA_SUMOCFG))
BOLOGNA_NAME = "bologna_acosta"
WILDAU_NAME = "wildau"


@dataclass(frozen=True)
class City:
    """A real SUMO scenario shipped with the project. Its hour of demand is cut into windows of
    ``window_s`` from ``first_s`` (SUMO time): log k (seed k) records window k, so the logs of
    one city differ in time of day and in SUMO's randomness."""

    name: str
    sumocfg: Path
    first_s: float  # the SUMO time its demand starts
    window_s: float = 1200.0
    fill_s: float = 300.0  # SUMO runs this long before a later window, so the network is not empty

    def log_spec(self, k: int) -> ImportLogSpec:
        if k == 0:  # the configuration's own begin, as an import records it
            return ImportLogSpec(self.name, 0, self.window_s, begin_s=self.first_s)
        begin = self.first_s + k * self.window_s - self.fill_s
        return ImportLogSpec(self.name, k, self.window_s + self.fill_s, begin_s=begin,
                             warmup_s=self.fill_s + 20.0)


# Bologna's demand is one evening-peak hour from t = 0; Wildau's counted flows run 15:00-16:00
# and its configuration begins at 53,990 s. Windows 0 and 1 of each are the real split (for
# development), window 2 goes to test14.


@dataclass(frozen=True)
class LogSpec:
    """One log of a synthetic map: its seed fixes the demand and SUMO's randomness."""

    map_id: str
    seed: int
    duration_s: float

    @property
    def log_id(self) -> str:
        return f"{self.map_id}.s{self.seed}"


@dataclass(frozen=True)
class PerturbedLogSpec:
    """One log of a synthetic map with a perturbation recorded in it (``sumo_scenarios.perturb``)."""

    map_id: str
    seed: int
    duration_s: float
    perturbation: str

    @property
    def log_id(self) -> str:
        return f"{self.map_id}.s{self.seed}.{self.perturbation}"


@dataclass(frozen=True)
class ImportLogSpec:
    """One log of an imported map (already copied into <cache>/maps/<map_id>): ``duration_s`` of
    SUMO time from ``begin_s`` (its configuration's begin)."""

    map_id: str
    seed: int
    duration_s: float
    begin_s: float = 0.0
    warmup_s: float = 20.0  # nothing is recorded before begin_s + warmup_s

    @property
    def log_id(self) -> str:
        return f"{self.map_id}.s{self.seed}"


REAL_CITIES = (City(BOLOGNA_NAME, BOLOGNA_SUMOCFG, 0.0),
               City(WILDAU_NAME, Path(os.environ.get("MBAPPE_WILDAU_SUMOCFG", data.WILDAU_SUMOCFG)), 53990.0))
REAL_WINDOWS = (0, 1)
TEST_WINDOWS = (2,)
TEST_SYNTHETIC_SEEDS = (3, 4)  # val14 uses 0 (smoke), 1 and 2
POOL_SYNTHETIC_SEEDS = (6,)  # the pool's own seed beside test14's (perturbed uses 5)


# Small maps, one log each. arterial_b (three lanes + a turn lane, dense) is the one that gives
# near_multiple_vehicles, bus_stop_a traversing_pickup_dropoff: their logs are longer so smoke
# keeps one of each when thresholds move a little.
SMOKE_LOGS = [LogSpec(map_id, 0, 480.0 if map_id in ("arterial_b", "bus_stop_a") else 300.0) for map_id in
              ("grid_tls_a", "junctions_a", "arterial_b", "curvy_a", "highway_a", "bus_stop_a")]
VAL14_LOGS = SMOKE_LOGS + [LogSpec(map_id, seed, 600.0) for map_id in MAP_SPECS for seed in (1, 2)]
REAL_LOGS = [city.log_spec(k) for k in REAL_WINDOWS for city in REAL_CITIES]
# test14: scenes no planner was developed on: new seeds of every synthetic map, later windows of
# the cities. For reporting only.
TEST14_LOGS = ([LogSpec(map_id, seed, 600.0) for map_id in MAP_SPECS for seed in TEST_SYNTHETIC_SEEDS]
               + [city.log_spec(k) for k in TEST_WINDOWS for city in REAL_CITIES])
# perturbed: every perturbation on each map it applies to, one new seed (docs/scenarios.md,
# "Perturbed scenes"); up to PERTURBED_PER_TYPE of each type per perturbation, where it happens
# near the ego.
PERTURBED_LOGS = [PerturbedLogSpec(map_id, perturb.PERTURBED_SEED, perturb.PERTURBED_DURATION_S, p.name)
                  for p in perturb.PERTURBATIONS.values() for map_id in p.maps]
PERTURBED_PER_TYPE = 3  # 8 kinds x 14 types x 3: about val14's size
# pool: what hard splits are drawn from (issue 23; `mbappe scenarios select-hard`): test14's logs,
# which nothing was developed on, and a further seed of every synthetic map; up to POOL_PER_TYPE of
# each type. At 220 of a type over 44 logs the round-robin takes about the first five of every
# log's queue, where test14 takes the first one of 20 of its 30 logs: test14's 280 scenes are all in
# the pool (as built at catalogue v3; a hard split drawn from it may share scenes with test14).
# The cities add no log: their demand hour is used whole by real (windows 0-1) and test14 (window
# 2), and another SUMO seed over the same hour replays the same trips (the scenes the real split was
# developed on).
POOL_LOGS = TEST14_LOGS + [LogSpec(map_id, seed, 600.0) for map_id in MAP_SPECS
                           for seed in POOL_SYNTHETIC_SEEDS]
POOL_PER_TYPE = 220  # 14 x 220 = 3,080 scenarios
SPLIT_LOGS: dict[str, list] = {"smoke": SMOKE_LOGS, "val14": VAL14_LOGS, "real": REAL_LOGS,
                               "test14": TEST14_LOGS, "perturbed": PERTURBED_LOGS, "pool": POOL_LOGS}
PER_TYPE = {"smoke": 1, "val14": MAX_PER_TYPE, "real": MAX_PER_TYPE, "test14": MAX_PER_TYPE, "full": None,
            "perturbed": PERTURBED_PER_TYPE, "pool": POOL_PER_TYPE}


def is_log_valid(cache_dir: Path, spec) -> bool:
    folder = log_dir(cache_dir, spec.log_id)
    meta = read_meta(folder)
    if not meta or not checksums_ok(folder, meta):
        return False
    if meta.get("recorder_version") != RECORDER_VERSION or meta.get("seed") != spec.seed:
        return False
    begin_s = getattr(spec, "begin_s", 0.0)
    if abs(float(meta.get("begin_s", 0.0)) - begin_s) > 1e-6:
        return False
    if abs(float(meta.get("warmup_s", 20.0)) - getattr(spec, "warmup_s", 20.0)) > 1e-6:
        return False
    if abs(float(meta.get("end_s", -1)) - (begin_s + spec.duration_s)) > 1e-6:
        return False
    map_meta = read_meta(Path(cache_dir) / "maps" / spec.map_id) or {}
    if isinstance(spec, PerturbedLogSpec):
        recorded = meta.get("perturbation") or {}
        return (recorded.get("name") == spec.perturbation
                and recorded.get("version") == perturb.PERTURB_VERSION
                and meta.get("spec_hash") == spec_of(spec.map_id).spec_hash())
    if isinstance(spec, LogSpec):
        return meta.get("spec_hash") == MAP_SPECS[spec.map_id].spec_hash()
    return meta.get("map_checksums") == map_meta.get("checksums")


def ensure_log(cache_dir: str, spec, progress=None) -> list:
    """Build (if needed) the map and the log of ``spec``, mine it; returns its scenarios."""
    cache = Path(cache_dir)
    if not is_log_valid(cache, spec):
        if isinstance(spec, PerturbedLogSpec):
            map_spec = spec_of(spec.map_id)
            folder = build_map(map_spec, cache)
            meta = read_meta(folder)
            scale = perturb.PERTURBATIONS[spec.perturbation].demand_scale
            demand = perturb.scaled_demand(map_spec.demand, scale)
            record_log(cache, spec.log_id, spec.map_id, folder / "net.net.xml", spec.seed, spec.duration_s,
                       additional_files=[folder / f for f in meta["additional_files"]],
                       demand=demand, spec=map_spec, progress=progress, perturbation=spec.perturbation)
        elif isinstance(spec, LogSpec):
            map_spec = MAP_SPECS[spec.map_id]
            folder = build_map(map_spec, cache)
            meta = read_meta(folder)
            record_log(cache, spec.log_id, spec.map_id, folder / "net.net.xml", spec.seed, spec.duration_s,
                       additional_files=[folder / f for f in meta["additional_files"]],
                       demand=map_spec.demand, spec=map_spec, progress=progress)
        else:
            folder = cache / "maps" / spec.map_id
            meta = read_meta(folder)
            if not meta:
                raise MbappeError(f"{folder}: imported map is missing (run mbappe scenarios import)")
            routes = [folder / f for f in meta["route_files"]]
            record_log(cache, spec.log_id, spec.map_id, folder / "net.net.xml", spec.seed,
                       spec.begin_s + spec.duration_s, begin_s=spec.begin_s, warmup_s=spec.warmup_s,
                       route_files=routes, additional_files=[folder / f for f in meta["additional_files"]],
                       demand=None if routes else IMPORT_DEMAND,
                       extra_meta={"map_checksums": meta["checksums"]}, progress=progress)
    return mine_log_dir(cache, spec.log_id)


def _ensure_log_worker(args):
    cache_dir, spec = args
    return spec.log_id, ensure_log(cache_dir, spec)


def _ensure_map_worker(args):
    cache_dir, map_id = args
    build_map(spec_of(map_id), Path(cache_dir))
    return map_id


def no_scenario_reason(cache_dir: Path, specs: list) -> str:
    """Why the logs of ``specs`` gave no scenario, in one line (from their meta.json stats)."""
    parts = []
    for s in specs:
        meta = read_meta(log_dir(cache_dir, s.log_id)) or {}
        begin, end = float(meta.get("begin_s", 0.0)), float(meta.get("end_s", 0.0))
        objects = int(meta.get("stats", {}).get("objects", 0))
        if objects == 0:
            parts.append(f"SUMO time {begin:g}-{end:g} s of {s.log_id} holds no vehicle or person "
                         "(do its routes depart in that window?)")
        else:
            parts.append(f"none of the {objects} objects of {s.log_id} in SUMO time {begin:g}-{end:g} s "
                         "makes a scenario of any type (record longer: --end)")
    return "no scenario: " + "; ".join(parts)


def build_logs_and_split(cache_dir: Path, specs: list, split: str, per_type: int | None,
                         jobs: int = 1, progress=None, require_scenarios: bool = False,
                         chosen_ids: list[str] | None = None) -> list:
    """Ensure every log of ``specs``, rewrite the catalogue, write ``splits/<split>.txt``.
    With ``require_scenarios`` (imports), logs that give no scenario at all are an error: the
    logs recorded here are removed and neither catalogue nor split is written. With
    ``chosen_ids`` (a shipped split) the split is those ids, each of which the logs must give."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    synthetic_maps = sorted({s.map_id for s in specs if isinstance(s, (LogSpec, PerturbedLogSpec))})
    todo = [s for s in specs if not is_log_valid(cache, s)]
    by_log: dict[str, list] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), desc=f"build {split}", unit="log")
        bar.update(len(specs) - len(todo))
    try:
        if jobs > 1 and len(todo) > 1:
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("fork")) as pool:
                list(pool.map(_ensure_map_worker, [(str(cache), m) for m in synthetic_maps]))
                futures = [pool.submit(_ensure_log_worker, (str(cache), s)) for s in todo]
                for fut in as_completed(futures):
                    log_id, scenarios = fut.result()
                    by_log[log_id] = scenarios
                    if bar is not None:
                        bar.update(1)
        else:
            for s in todo:
                steps = None
                if bar is not None:  # one log at a time: also show its simulated steps
                    from tqdm import tqdm

                    steps = tqdm(total=int(round(s.duration_s / schema.DT)), desc=f"  {s.log_id}",
                                 unit="step", leave=False)
                try:
                    by_log[s.log_id] = ensure_log(str(cache), s, progress=steps.update if steps else None)
                finally:
                    if steps is not None:
                        steps.close()
                if bar is not None:
                    bar.update(1)
        for s in specs:  # already valid logs: mined (or read from their mining cache) here
            if s.log_id not in by_log:
                by_log[s.log_id] = mine_log_dir(cache, s.log_id)
    finally:
        if bar is not None:
            bar.close()  # also on failure, so the error starts on its own line
    order = [s.log_id for s in specs]
    everything = [sc for log_id in order for sc in by_log[log_id]]
    if require_scenarios and not everything:
        reason = no_scenario_reason(cache, specs)
        for s in todo:
            shutil.rmtree(log_dir(cache, s.log_id), ignore_errors=True)
        raise MbappeError(reason)
    write_catalogue(cache)
    if chosen_ids is not None:
        chosen = _shipped_choice(split, chosen_ids, everything)
    elif split == "perturbed":
        chosen = select_perturbed(cache, specs, by_log, per_type)
    else:
        chosen = everything if per_type is None else select_split(everything, per_type, order)
    write_split(cache, split, chosen)
    return load_split(split, cache)


def _shipped_choice(split: str, ids: list[str], everything: list) -> list:
    """The shipped ids' scenarios, in the shipped order; an id these logs do not give means the
    catalogue is not the one the split was drawn on (its .json names that one)."""
    by_id = {sc.scenario_id: sc for sc in everything}
    missing = [i for i in ids if i not in by_id]
    if missing:
        drawn_on = "?"
        meta = SHIPPED_SPLITS_DIR / f"{split}.json"
        try:
            drawn_on = json.loads(meta.read_text()).get("catalogue_version", "?")
        except (OSError, ValueError):
            pass
        raise MbappeError(f"{SHIPPED_SPLITS_DIR / (split + '.txt')}: {len(missing)} of {len(ids)} ids are "
                          f"not scenarios of this catalogue (e.g. {missing[0]}): the split was drawn on "
                          f"catalogue {drawn_on}, this code builds {build_version()}; draw it again with "
                          f"`mbappe scenarios select-hard` (docs/scenarios.md)")
    return [by_id[i] for i in ids]


def select_perturbed(cache: Path, specs: list, by_log: dict[str, list], per_type: int) -> list:
    """Per perturbation, up to ``per_type`` scenarios of each type among those where it happens
    near the ego (``perturb.involved``), round-robin over its logs."""
    import pandas as pd

    from sumo_scenarios.catalogue import scenarios_table

    chosen = []
    for name in perturb.PERTURBATIONS:
        logs = [s for s in specs if isinstance(s, PerturbedLogSpec) and s.perturbation == name]
        candidates = []
        for s in logs:
            scenarios = by_log.get(s.log_id, [])
            if not scenarios:
                continue
            meta = read_meta(log_dir(cache, s.log_id)) or {}
            objects = pd.read_parquet(log_dir(cache, s.log_id) / "objects.parquet",
                                      columns=["step", "id", "x", "y", "lane"])
            rows = scenarios_table(scenarios).to_pandas()
            keep = perturb.involved(name, rows, objects, meta.get("perturbation") or {})
            candidates += [sc for sc, k in zip(scenarios, keep, strict=True) if k]
        chosen += select_split(candidates, per_type, [s.log_id for s in logs])
    return chosen


def split_specs(split: str, cache_dir: Path | None = None) -> list:
    if split in SPLIT_LOGS:
        return SPLIT_LOGS[split]
    if split == "full":
        seen, out = set(), []
        for s in VAL14_LOGS + REAL_LOGS + POOL_LOGS:
            if s.log_id not in seen:
                seen.add(s.log_id)
                out.append(s)
        return out
    raise MbappeError(f"unknown split '{split}' (known: {', '.join(schema.BUILDABLE_SPLITS)})")


SHIPPED_SPLITS_DIR = Path(__file__).resolve().parent / "splits"


def shipped_split_ids(split: str) -> list[str]:
    """The scenario ids of a shipped split (``sumo_scenarios/splits/<split>.txt``), in file order."""
    path = SHIPPED_SPLITS_DIR / f"{split}.txt"
    try:
        ids = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise MbappeError(f"{path}: the shipped split '{split}' cannot be read ({exc})") from None
    if not ids:
        raise MbappeError(f"{path}: the shipped split '{split}' lists no scenario")
    return ids


def _shipped_log_specs(split: str, ids: list[str]) -> list:
    """The logs of the source split that a shipped split's ids come from (an id is
    ``<log_id>-<ego>-<step>``), in the source split's order."""
    wanted = {i.split("-", 1)[0] for i in ids}
    specs = [s for s in split_specs(schema.SHIPPED_SPLITS[split]) if s.log_id in wanted]
    unknown = sorted(wanted - {s.log_id for s in specs})
    if unknown:
        raise MbappeError(f"{SHIPPED_SPLITS_DIR / (split + '.txt')}: ids of logs that split "
                          f"'{schema.SHIPPED_SPLITS[split]}' does not record (e.g. {unknown[0]})")
    return specs


def build_split(split: str, cache_dir=None, jobs: int = 1, progress: bool = False) -> list:
    """Build what ``split`` needs into the cache and return its scenarios (see module doc)."""
    cache = resolve_cache(cache_dir)
    chosen_ids = None
    if split in schema.SHIPPED_SPLITS:
        chosen_ids = shipped_split_ids(split)
        specs = _shipped_log_specs(split, chosen_ids)
    else:
        specs = split_specs(split, cache)
    for city in REAL_CITIES:
        if any(isinstance(s, ImportLogSpec) and s.map_id == city.name for s in specs):
            inputs = parse_sumocfg(city.sumocfg)
            inputs.name = city.name
            copy_inputs(inputs, cache)
    return build_logs_and_split(cache, specs, split, PER_TYPE.get(split), jobs=max(1, int(jobs)),
                                progress=progress, chosen_ids=chosen_ids)


def log_stats(cache_dir=None) -> list[dict]:
    """meta.json stats of every log in the cache (for the docs' measured figures)."""
    out = []
    for meta_file in sorted((resolve_cache(cache_dir) / "logs").glob("*/meta.json")):
        meta = json.loads(meta_file.read_text())
        out.append({"log_id": meta["log_id"], **meta.get("stats", {}), **meta.get("bytes", {})})
    return out
