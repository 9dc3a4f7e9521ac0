"""The scenario catalogue: mined windows -> ``Scenario`` records, splits, and the loading API.

Loading API (what the runner uses)::

    load_split(split, cache_dir=None) -> list[Scenario]
    get_scenario(scenario_id, cache_dir=None) -> Scenario
    load_log_window(scenario) -> (objects_df, lights_df)   # steps [start - 20, start + 150]
    load_agents(scenario) -> agents_df

Files: ``<cache>/catalogue.parquet`` (every mined scenario of every log in the cache),
``<cache>/splits/<split>.txt`` (one id a line), ``<cache>/logs/<log_id>/scenarios.parquet`` (the
scenarios mined from that log, with the mining fingerprint in ``mined.json``). Every file is
written under a temporary name and renamed (never a partial file).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import re
import tempfile
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mbappe.errors import MbappeError
from sumo_scenarios import schema
from sumo_scenarios.schema import HISTORY_STEPS, SCENARIO_STEPS, SCENARIO_TYPES, Scenario

MAX_PER_TYPE = 20  # val14 / real: up to this many scenarios of each type
CATALOGUE_COLUMNS = ["scenario_id", "scenario_type", "types", "map_id", "log_id", "ego_id", "start_step",
                     "duration_steps", "route_edges", "map_family", "seed", "perturbation"]


def resolve_cache(cache_dir=None) -> Path:
    return Path(cache_dir).expanduser() if cache_dir else schema.default_cache_dir()


def sanitise_id(raw: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", raw)


def write_atomic(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_parquet_atomic(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp, compression="zstd")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ------------------------------------------------------------------------------------------
# Mining a log into Scenario records


MINING_INPUT_VERSION = 2  # bump when mine_log_dir changes what it hands to mine_log


def mining_fingerprint() -> str:
    """Changes whenever the mining code, its thresholds or its input change (then logs are
    re-mined)."""
    from sumo_scenarios import mining

    src = inspect.getsource(mining)
    payload = f"{src}{mining.THRESHOLDS!r}{MINING_INPUT_VERSION}"
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def place_parked_on_lanes(objects: pd.DataFrame, stopping_places: pd.DataFrame) -> pd.DataFrame:
    """SUMO reports no lane for a vehicle parked in a (roadside) parking area, only its edge and
    position. For mining, STATIC objects standing inside a parking area get that area's lane, so
    'a stopped vehicle beside the ego's lane' sees parked cars. (STATIC objects are never leaders
    or neighbours in the rules; the stored log keeps SUMO's ''.)"""
    parking = stopping_places[stopping_places["kind"] == "parking"]
    if parking.empty:
        return objects
    static = (objects["kind"].to_numpy() == 3) & (objects["lane"].fillna("").to_numpy() == "")
    if not static.any():
        return objects
    rows = pd.DataFrame({"row": np.flatnonzero(static),
                         "edge": objects["edge"].to_numpy()[static],
                         "pos": objects["lane_pos"].to_numpy(np.float64)[static]})
    areas = pd.DataFrame({"edge": parking["lane"].str.rsplit("_", n=1).str[0], "lane": parking["lane"],
                          "start": parking["start_pos"], "end": parking["end_pos"]})
    hits = rows.merge(areas, on="edge")
    hits = hits[(hits["pos"] >= hits["start"]) & (hits["pos"] <= hits["end"])].drop_duplicates("row")
    if hits.empty:
        return objects
    out = objects.copy()
    lane = out["lane"].to_numpy(dtype=object).copy()
    lane[hits["row"].to_numpy()] = hits["lane"].to_numpy(dtype=object)
    out["lane"] = lane
    return out


def windows_to_scenarios(windows, log_id: str, map_id: str, map_family: str, seed: int,
                         perturbation: str = "") -> list[Scenario]:
    """Stable ids ``{log_id}-{ego_id}-{start_step}``; a second window of the same ego and start
    (mined for another primary type) gets ``-{type}`` appended."""
    out, seen = [], set()
    for w in windows:
        sid = sanitise_id(f"{log_id}-{w.ego_id}-{w.start_step}")
        if sid in seen:
            sid = sanitise_id(f"{sid}-{w.scenario_type}")
        if sid in seen:
            continue
        seen.add(sid)
        out.append(Scenario(scenario_id=sid, scenario_type=w.scenario_type, types=tuple(w.types),
                            map_id=map_id, log_id=log_id, ego_id=w.ego_id, start_step=int(w.start_step),
                            duration_steps=SCENARIO_STEPS, route_edges=tuple(w.route_edges),
                            map_family=map_family, seed=int(seed), perturbation=perturbation))
    return out


def scenarios_table(scenarios: Iterable[Scenario]) -> pa.Table:
    rows = list(scenarios)
    return pa.table({
        "scenario_id": pa.array([s.scenario_id for s in rows], pa.string()),
        "scenario_type": pa.array([s.scenario_type for s in rows], pa.string()),
        "types": pa.array([list(s.types) for s in rows], pa.list_(pa.string())),
        "map_id": pa.array([s.map_id for s in rows], pa.string()),
        "log_id": pa.array([s.log_id for s in rows], pa.string()),
        "ego_id": pa.array([s.ego_id for s in rows], pa.string()),
        "start_step": pa.array([s.start_step for s in rows], pa.int32()),
        "duration_steps": pa.array([s.duration_steps for s in rows], pa.int32()),
        "route_edges": pa.array([list(s.route_edges) for s in rows], pa.list_(pa.string())),
        "map_family": pa.array([s.map_family for s in rows], pa.string()),
        "seed": pa.array([s.seed for s in rows], pa.int64()),
        "perturbation": pa.array([s.perturbation for s in rows], pa.string()),
    })


def scenarios_from_frame(df: pd.DataFrame, cache_dir: Path) -> list[Scenario]:
    out = []
    for r in df.itertuples(index=False):
        out.append(Scenario(scenario_id=r.scenario_id, scenario_type=r.scenario_type,
                            types=tuple(r.types), map_id=r.map_id, log_id=r.log_id, ego_id=r.ego_id,
                            start_step=int(r.start_step), duration_steps=int(r.duration_steps),
                            route_edges=tuple(r.route_edges), map_family=r.map_family, seed=int(r.seed),
                            # "": mined before the column existed
                            perturbation=str(getattr(r, "perturbation", "") or ""),
                            cache_dir=str(cache_dir)))
    return out


def mine_log_dir(cache_dir: Path, log_id: str, force: bool = False) -> list[Scenario]:
    """Mine one recorded log (cached in scenarios.parquet while the fingerprint holds)."""
    from sumo_scenarios.mining import LogData, mine_log
    from sumo_scenarios.record import read_stopping_places

    folder = Path(cache_dir) / "logs" / log_id
    meta = json.loads((folder / "meta.json").read_text())
    fingerprint = mining_fingerprint()
    mined_file, mined_meta = folder / "scenarios.parquet", folder / "mined.json"
    if not force and mined_file.is_file() and mined_meta.is_file():
        try:
            if json.loads(mined_meta.read_text()).get("fingerprint") == fingerprint:
                return scenarios_from_frame(pd.read_parquet(mined_file), cache_dir)
        except ValueError:
            pass
    map_folder = Path(cache_dir) / "maps" / meta["map_id"]
    map_meta = json.loads((map_folder / "meta.json").read_text())
    stops = read_stopping_places([map_folder / f for f in map_meta.get("additional_files", [])])
    stops = stops[stops["kind"] != "works"].reset_index(drop=True)
    log = LogData(log_id=log_id, map_id=meta["map_id"], net_file=map_folder / "net.net.xml",
                  objects=place_parked_on_lanes(pd.read_parquet(folder / "objects.parquet"), stops),
                  agents=pd.read_parquet(folder / "agents.parquet"),
                  lights=pd.read_parquet(folder / "lights.parquet"), stopping_places=stops)
    scenarios = windows_to_scenarios(mine_log(log), log_id, meta["map_id"],
                                     map_meta.get("family", "real"), meta.get("seed", 0),
                                     perturbation=(meta.get("perturbation") or {}).get("name", ""))
    write_parquet_atomic(scenarios_table(scenarios), mined_file)
    write_atomic(mined_meta, json.dumps({"fingerprint": fingerprint, "count": len(scenarios)}))
    return [Scenario(**{**s.__dict__, "cache_dir": str(cache_dir)}) for s in scenarios]


# ------------------------------------------------------------------------------------------
# Catalogue and split selection


# The benchmark's version: bump CATALOGUE_VERSION whenever the maps, the logged drivers or the
# mining change what a scenario is (1: before issue 10; 2: realistic corner radii and lane widths,
# apex turn speeds, human car drivers; 3: real cities' junction lanes redrawn smooth, kinematic
# headings in every log, the real split of two cities, test14). The full string also names the
# versions of the parts.
CATALOGUE_VERSION = 3


def build_version() -> str:
    """The version this code stamps on a catalogue it writes: ``v<N>-maps<M>-drivers<R>.<D>-
    mining<I>.<thresholds hash>`` (maps.SPEC_VERSION, record.RECORDER_VERSION,
    drivers.DRIVERS_VERSION, MINING_INPUT_VERSION and the mining thresholds)."""
    from sumo_scenarios import mining
    from sumo_scenarios.drivers import DRIVERS_VERSION
    from sumo_scenarios.maps import SPEC_VERSION
    from sumo_scenarios.record import RECORDER_VERSION

    thresholds = hashlib.sha256(repr(mining.THRESHOLDS).encode()).hexdigest()[:6]
    return (f"v{CATALOGUE_VERSION}-maps{SPEC_VERSION}-drivers{RECORDER_VERSION}.{DRIVERS_VERSION}"
            f"-mining{MINING_INPUT_VERSION}.{thresholds}")


def write_catalogue(cache_dir: Path) -> pd.DataFrame:
    """catalogue.parquet = the mined scenarios of every log in the cache (sorted by id), with the
    catalogue version (``build_version()``) in its metadata (key ``catalogue_version``)."""
    df = gather_catalogue(cache_dir)
    table = pa.Table.from_pandas(df[CATALOGUE_COLUMNS], schema=scenarios_table([]).schema,
                                 preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           b"catalogue_version": build_version().encode()})
    write_parquet_atomic(table, Path(cache_dir) / "catalogue.parquet")
    return df


def _with_perturbation(df: pd.DataFrame) -> pd.DataFrame:
    """Scenarios mined before perturbed scenes existed have no ``perturbation`` column: none ("")."""
    column = df["perturbation"] if "perturbation" in df.columns else pd.Series("", index=df.index)
    return df.assign(perturbation=column.astype(object).fillna("").astype(str))


def gather_catalogue(cache_dir: Path) -> pd.DataFrame:
    """The mined scenarios of every log in the cache (sorted by id), read, never written: what the
    read-only commands use when catalogue.parquet lacks an id (a build ran meanwhile)."""
    frames = []
    for mined in sorted((Path(cache_dir) / "logs").glob("*/scenarios.parquet")):
        if mined.parent.name.startswith("."):
            continue
        try:
            frames.append(pd.read_parquet(mined))
        except Exception as exc:  # noqa: BLE001 - a damaged file, to the user
            raise MbappeError(f"{mined}: corrupt ({_first_line(exc)}); "
                              f"`mbappe scenarios build` repairs it") from None
    df = (pd.concat(frames, ignore_index=True) if frames else
          scenarios_table([]).to_pandas())
    df = _with_perturbation(df)
    return df.sort_values("scenario_id", kind="stable").reset_index(drop=True)


def _stable_key(scenario_id: str) -> str:
    return hashlib.sha1(scenario_id.encode()).hexdigest()


def select_split(scenarios: list[Scenario], per_type: int, log_order: list[str]) -> list[Scenario]:
    """Up to ``per_type`` scenarios of each primary type, taken round-robin over the logs (in
    ``log_order``) so maps and seeds are spread; within a log in a stable pseudo-random order;
    never the same ego twice with overlapping windows."""
    chosen: list[Scenario] = []
    for stype in SCENARIO_TYPES:
        by_log: dict[str, list[Scenario]] = defaultdict(list)
        for s in scenarios:
            if s.scenario_type == stype:
                by_log[s.log_id].append(s)
        queues = [sorted(by_log[log], key=lambda s: _stable_key(s.scenario_id))
                  for log in log_order if by_log.get(log)]
        if queues:  # each type starts its round-robin at another log, so small splits mix maps
            shift = SCENARIO_TYPES.index(stype) % len(queues)
            queues = queues[shift:] + queues[:shift]
        picked: list[Scenario] = []
        used: dict[tuple[str, str], list[int]] = defaultdict(list)
        while len(picked) < per_type and any(queues):
            for q in queues:
                while q:
                    s = q.pop(0)
                    starts = used[(s.log_id, s.ego_id)]
                    if all(abs(s.start_step - t) >= SCENARIO_STEPS for t in starts):
                        picked.append(s)
                        starts.append(s.start_step)
                        break
                if len(picked) >= per_type:
                    break
        chosen.extend(picked)
    return chosen


def write_split(cache_dir: Path, split: str, scenarios: list[Scenario]) -> Path:
    path = Path(cache_dir) / "splits" / f"{split}.txt"
    write_atomic(path, "".join(s.scenario_id + "\n" for s in scenarios))
    return path


# ------------------------------------------------------------------------------------------
# Loading API


def _read_catalogue(cache: Path) -> pd.DataFrame:
    path = cache / "catalogue.parquet"
    if path.exists() and not path.is_file():
        raise MbappeError(f"{path}: is a folder, not the catalogue; `mbappe scenarios build` repairs it")
    if not path.is_file():
        raise MbappeError(f"{path}: no catalogue (run: mbappe scenarios build --split smoke)")
    try:
        df = pd.read_parquet(path)
        df = _with_perturbation(df)
        missing = [c for c in CATALOGUE_COLUMNS if c not in df.columns]
    except Exception as exc:  # noqa: BLE001 - any pyarrow failure means a damaged file to the user
        raise MbappeError(f"{path}: the catalogue is corrupt ({_first_line(exc)}); "
                          f"`mbappe scenarios build` repairs it") from None
    if missing:
        raise MbappeError(f"{path}: the catalogue lacks column '{missing[0]}'; "
                          f"`mbappe scenarios build` repairs it")
    return df


def catalogue_version(cache_dir=None) -> str:
    """The version the build stamped on the catalogue (``build_version()`` of the code that
    wrote it, in the parquet metadata, key ``catalogue_version``), or "unversioned" (a catalogue
    written before versions existed); recorded in run.json and every run row."""
    path = resolve_cache(cache_dir) / "catalogue.parquet"
    try:
        meta = pq.read_schema(path).metadata or {}
    except Exception:  # noqa: BLE001 - no or unreadable catalogue: _read_catalogue says why
        return "unversioned"
    value = meta.get(b"catalogue_version")
    return value.decode() if value else "unversioned"


def available_splits(cache_dir=None) -> list[str]:
    folder = resolve_cache(cache_dir) / "splits"
    return sorted(p.stem for p in folder.glob("*.txt")) if folder.is_dir() else []


def load_split(split: str, cache_dir=None) -> list[Scenario]:
    """The scenarios of a built split, in split-file order."""
    cache = resolve_cache(cache_dir)
    path = cache / "splits" / f"{split}.txt"
    if path.exists() and not path.is_file():
        raise MbappeError(f"{path}: the split file is a folder; `mbappe scenarios build --split {split}` "
                          f"rewrites it")
    if not path.is_file():
        if split not in schema.SPLITS and split not in schema.SHIPPED_SPLITS:
            raise MbappeError(f"unknown split '{split}' (known: {', '.join(schema.BUILDABLE_SPLITS)})")
        raise MbappeError(f"split '{split}' is not built in {cache} "
                          f"(run: mbappe scenarios build --split {split})")
    try:
        ids = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise MbappeError(f"{path}: not a readable split file of scenario ids ({_first_line(exc)}); "
                          f"`mbappe scenarios build --split {split}` rewrites it") from None
    df = _read_catalogue(cache).set_index("scenario_id", drop=False)
    missing = [i for i in ids if i not in df.index]
    if missing:  # another build may have mined them meanwhile: regather (read only) once
        df = gather_catalogue(cache).set_index("scenario_id", drop=False)
        missing = [i for i in ids if i not in df.index]
    if missing:
        raise MbappeError(f"{path}: {len(missing)} ids are not in the catalogue (e.g. {missing[0]}); "
                          f"rebuild the split")
    return scenarios_from_frame(df.loc[ids], cache)


def get_scenario(scenario_id: str, cache_dir=None) -> Scenario:
    cache = resolve_cache(cache_dir)
    df = _read_catalogue(cache)
    row = df[df["scenario_id"] == scenario_id]
    if row.empty and (cache / "logs").is_dir():  # maybe mined by a build that ran meanwhile
        df = gather_catalogue(cache)
        row = df[df["scenario_id"] == scenario_id]
    if row.empty:
        raise MbappeError(f"unknown scenario id '{scenario_id}' in {cache / 'catalogue.parquet'}")
    return scenarios_from_frame(row, cache)[0]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# (path, size, mtime_ns) of every log file whose sha256 matched meta.json in this process: each
# file is hashed once per process (a few ms for the largest val14 log, against seconds per scenario).
_VERIFIED: set[tuple[str, int, int]] = set()


def verify_log_file(path: Path) -> None:
    """MbappeError naming ``path`` when its sha256 differs from the one its log's meta.json holds
    (files without a recorded checksum, e.g. hand-written test logs, are not checked)."""
    try:
        stat = path.stat()
    except OSError:
        return  # the read that follows names the missing file
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key in _VERIFIED:
        return
    meta = path.parent / "meta.json"
    if not meta.exists():
        return  # a hand-written log without meta.json: nothing to check against
    try:
        expected = json.loads(meta.read_text()).get("checksums", {}).get(path.name)
    except (OSError, ValueError, AttributeError) as exc:  # damaged: the checksum cannot be checked
        raise MbappeError(f"{meta}: unreadable log record ({_first_line(exc)}), so {path.name} cannot be "
                          f"checked; `mbappe scenarios build` repairs it") from None
    if expected:
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
        if digest.hexdigest() != expected:
            raise MbappeError(f"{path}: checksum does not match {path.parent / 'meta.json'} (the cached "
                              f"log is damaged); `mbappe scenarios build` repairs it")
    _VERIFIED.add(key)


def verify_logs(scenarios: Iterable[Scenario]) -> None:
    """Check the log files of every scenario's log once, and that its map's files are there (what
    ``mbappe run`` does in the parent, so a damaged cache stops the run before any worker starts)."""
    scenarios = list(scenarios)
    for folder in sorted({s.log_dir for s in scenarios}):
        for name in ("objects.parquet", "lights.parquet", "agents.parquet"):
            if not (folder / name).is_file():
                raise MbappeError(f"{folder / name}: missing from the cached log; `mbappe scenarios build` "
                                  f"repairs it")
            verify_log_file(folder / name)
    for scenario in {s.map_id: s for s in scenarios}.values():
        verify_map(Path(scenario.cache_dir) / "maps" / scenario.map_id, scenario.net_file)


def verify_map(folder: Path, net: Path) -> None:
    """MbappeError naming the file when the map's network is missing, or a file its meta.json
    lists a checksum for is missing or differs (a map without meta.json, hand-written, is only
    checked for its network)."""
    if not net.is_file():
        raise MbappeError(f"{net}: missing from the cached map; `mbappe scenarios build` repairs it")
    meta = folder / "meta.json"
    if not meta.exists():
        return
    try:
        checksums = json.loads(meta.read_text()).get("checksums", {})
        items = list(checksums.items())
    except (OSError, ValueError, AttributeError) as exc:
        raise MbappeError(f"{meta}: unreadable map record ({_first_line(exc)}), so {net.name} cannot be "
                          f"checked; `mbappe scenarios build` repairs it") from None
    for name, expected in items:
        path = folder / name
        if not path.is_file():
            raise MbappeError(f"{path}: missing from the cached map; `mbappe scenarios build` repairs it")
        key = (str(path), path.stat().st_size, path.stat().st_mtime_ns)
        if key in _VERIFIED:
            continue
        if hashlib.sha256(path.read_bytes()).hexdigest() != expected:
            raise MbappeError(f"{path}: checksum does not match {meta} (the cached map is damaged); "
                              f"`mbappe scenarios build` repairs it")
        _VERIFIED.add(key)


def load_log_window(scenario: Scenario, history_steps: int = HISTORY_STEPS) -> tuple[pd.DataFrame,
                                                                                      pd.DataFrame]:
    """(objects, lights) rows of the scenario's log over steps [start - 20, start + duration]."""
    lo = scenario.start_step - history_steps
    hi = scenario.start_step + scenario.duration_steps
    filters = [("step", ">=", lo), ("step", "<=", hi)]
    folder = scenario.log_dir
    verify_log_file(folder / "objects.parquet")
    verify_log_file(folder / "lights.parquet")
    try:
        objects = pq.read_table(folder / "objects.parquet", filters=filters).to_pandas()
        lights = pq.read_table(folder / "lights.parquet", filters=filters).to_pandas()
    except (OSError, pa.ArrowInvalid) as exc:
        raise MbappeError(f"{folder}: cannot read the log of {scenario.scenario_id} ({exc})") from None
    return objects.reset_index(drop=True), lights.reset_index(drop=True)


def load_agents(scenario: Scenario) -> pd.DataFrame:
    path = scenario.log_dir / "agents.parquet"
    verify_log_file(path)
    try:
        return pd.read_parquet(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise MbappeError(f"{path}: cannot read agents ({exc})") from None


def type_counts(scenarios: list[Scenario]) -> dict[str, int]:
    counts = dict.fromkeys(SCENARIO_TYPES, 0)
    for s in scenarios:
        counts[s.scenario_type] = counts.get(s.scenario_type, 0) + 1
    return counts


def map_files(scenario: Scenario) -> dict[str, list[Path] | Path]:
    """The SUMO inputs of the scenario's map: ``net`` (Path), ``additional`` and ``routes`` (lists
    of Paths; bus stops, parking areas, tls programs of imported maps) - what a SUMO session
    replaying the scenario loads besides the net."""
    folder = Path(scenario.cache_dir) / "maps" / scenario.map_id
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError) as exc:
        raise MbappeError(f"{folder / 'meta.json'}: cannot read the map ({exc})") from None
    return {"net": folder / meta.get("net_file", "net.net.xml"),
            "additional": [folder / f for f in meta.get("additional_files", [])],
            "routes": [folder / f for f in meta.get("route_files", [])]}
