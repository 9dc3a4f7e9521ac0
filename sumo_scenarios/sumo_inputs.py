"""The inputs of a real SUMO scenario: a ``.net.xml[.gz]`` (with optional route files) or a
``.sumocfg``, checked, and copied into ``<cache>/maps/<name>/`` (net as ``net.net.xml``, routes and
additional files under ``inputs/``); nothing is ever written next to the inputs. GUI-only and
output options of a ``.sumocfg`` are ignored; additional files that only declare detectors are
skipped (they would only write outputs). Used by ``imports`` (``mbappe scenarios import``) and by
``build`` (the built-in real split).
"""

from __future__ import annotations

import gzip
import json
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from mbappe.errors import InputFileError
from sumo_scenarios.drivers import DRIVERS_VERSION, humanise_turn_speeds, humanise_vtypes
from sumo_scenarios.lane_geometry import (
    JUNCTION_LANES_VERSION,
    cap_bend_speeds,
    round_lane_bends,
    smooth_internal_lanes,
)
from sumo_scenarios.maps import Demand, checksums_ok, read_meta, replace_dir, sha256_file, sumo_version

DETECTOR_TAGS = {"e1Detector", "inductionLoop", "e2Detector", "laneAreaDetector", "e3Detector",
                 "entryExitDetector", "instantInductionLoop", "edgeData", "laneData", "routeProbe",
                 "vTypeProbe", "meanData"}
DEFAULT_END_S = 3600.0
IMPORT_DEMAND = Demand(cars_per_hour=900, truck_share=0.08, bus_share=0.03)  # when no routes given


@dataclass
class ImportInputs:
    name: str
    net_file: Path
    route_files: list[Path] = field(default_factory=list)
    additional_files: list[Path] = field(default_factory=list)
    begin_s: float = 0.0
    end_s: float | None = None
    source: Path | None = None


def _seconds(value: str, cfg: Path, option: str) -> float:
    """A SUMO time option: seconds (``53990``) or ``[[D:]H:]M:S`` (``15:00:00``), as SUMO reads it."""
    try:
        parts = [float(p) for p in value.strip().split(":")]
        if len(parts) > 4:
            raise ValueError(value)
    except ValueError:
        raise InputFileError(cfg, f"{option} '{value}' is not a time (seconds or H:M:S)") from None
    return sum(f * p for f, p in zip((86400.0, 3600.0, 60.0, 1.0)[-len(parts):], parts, strict=True))


def _split_files(value: str) -> list[str]:
    return [v for v in value.replace(",", " ").split() if v]


def _check_net(path: Path) -> None:
    if not path.is_file():
        raise InputFileError(path, "network file not found")
    try:
        opener = gzip.open if path.name.endswith(".gz") else open
        with opener(path, "rb") as f:
            root_seen = False
            for event, el in ET.iterparse(f, events=("start", "end")):
                if not root_seen:
                    if el.tag != "net":
                        raise InputFileError(path, f"not a SUMO network (root element <{el.tag}>)")
                    root_seen = True
                elif event == "end":
                    el.clear()  # the whole file must parse, without keeping it in memory
    except (ET.ParseError, OSError, EOFError) as exc:
        raise InputFileError(path, f"not a readable SUMO network ({exc})") from None


def parse_sumocfg(cfg: Path) -> ImportInputs:
    if not cfg.is_file():
        raise InputFileError(cfg, "file not found")
    try:
        root = ET.parse(cfg).getroot()
    except ET.ParseError as exc:
        raise InputFileError(cfg, f"not a readable .sumocfg ({exc})") from None
    if root.tag != "configuration" and root.tag != "sumoConfiguration":
        raise InputFileError(cfg, f"not a SUMO configuration (root element <{root.tag}>)")

    def option(name: str) -> str | None:
        for el in root.iter(name):
            return el.get("value")
        return None

    base = cfg.parent
    net_value = option("net-file")
    if not net_value:
        raise InputFileError(cfg, "names no net-file")

    def resolve(values: str | None) -> list[Path]:
        out = []
        for v in _split_files(values or ""):
            p = (base / v) if not Path(v).is_absolute() else Path(v)
            if not p.is_file():
                raise InputFileError(p, f"named by {cfg.name} does not exist")
            out.append(p)
        return out

    net = resolve(net_value)[0]
    begin, end = option("begin"), option("end")
    return ImportInputs(name=base.resolve().name, net_file=net, route_files=resolve(option("route-files")),
                        additional_files=resolve(option("additional-files")),
                        begin_s=_seconds(begin, cfg, "begin") if begin else 0.0,
                        end_s=_seconds(end, cfg, "end") if end else None, source=cfg)


def inputs_for(path: Path, routes: list[Path] | None = None) -> ImportInputs:
    path = Path(path)
    if path.name.endswith(".sumocfg"):
        inputs = parse_sumocfg(path)
        for r in routes or []:
            if not Path(r).is_file():
                raise InputFileError(r, "route file not found")
            inputs.route_files.append(Path(r))
        return inputs
    if path.name.endswith((".net.xml", ".net.xml.gz")):
        for r in routes or []:
            if not Path(r).is_file():
                raise InputFileError(r, "route file not found")
        stem = path.name.split(".net.xml")[0]
        return ImportInputs(name=stem, net_file=path, route_files=[Path(r) for r in routes or []],
                            source=path)
    if not path.exists():
        raise InputFileError(path, "file not found")
    raise InputFileError(path, "expected a .sumocfg or a .net.xml[.gz]")


def _only_detectors(path: Path) -> bool:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputFileError(path, f"not a readable additional file ({exc})") from None
    tags = {el.tag for el in root}
    return bool(tags) and tags <= DETECTOR_TAGS


def copy_inputs(inputs: ImportInputs, cache_dir: Path) -> Path:
    """Copy the scenario's files into ``<cache>/maps/<name>`` (skipped when already there with
    the same source checksums). Returns the map folder."""
    _check_net(inputs.net_file)
    final = Path(cache_dir) / "maps" / inputs.name
    sources = {"net": sha256_file(inputs.net_file),
               "routes": [sha256_file(p) for p in inputs.route_files],
               "additional": [sha256_file(p) for p in inputs.additional_files],
               "drivers_version": DRIVERS_VERSION, "junction_lanes_version": JUNCTION_LANES_VERSION}
    meta = read_meta(final)
    if meta and meta.get("sources") == sources and checksums_ok(final, meta):
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{inputs.name}-", dir=final.parent))
    try:
        if inputs.net_file.name.endswith(".gz"):
            with gzip.open(inputs.net_file, "rb") as src, open(tmp / "net.net.xml", "wb") as dst:
                shutil.copyfileobj(src, dst)
        else:
            shutil.copyfile(inputs.net_file, tmp / "net.net.xml")
        (tmp / "inputs").mkdir()
        routes, additional, skipped = [], [], []
        for k, p in enumerate(inputs.route_files):
            target = f"inputs/r{k}_{p.name}"
            shutil.copyfile(p, tmp / target)
            routes.append(target)
        for k, p in enumerate(inputs.additional_files):
            if _only_detectors(p):
                skipped.append(str(p))
                continue
            target = f"inputs/a{k}_{p.name}"
            shutil.copyfile(p, tmp / target)
            additional.append(target)
        # The network keeps its geometry but for its junction lanes, redrawn as the smooth curves
        # netconvert computed, and the kinks of its roads, rounded (lane_geometry); its logged
        # drivers drive as people do there: turns and bends at the apex speed of
        # drivers.TURN_LATERAL_ACCEL, car vTypes with HUMAN_CAR.
        junction_lanes = smooth_internal_lanes(tmp / "net.net.xml")
        bends = round_lane_bends(tmp / "net.net.xml")
        turn_speeds = humanise_turn_speeds(tmp / "net.net.xml")
        bend_speeds = cap_bend_speeds(tmp / "net.net.xml")
        humanised = sum(humanise_vtypes(tmp / f) for f in [*routes, *additional])
        files = ["net.net.xml", *routes, *additional]
        meta = {"map_id": inputs.name, "family": "real", "source": str(inputs.source),
                "sources": sources, "sumo_version": sumo_version(), "net_file": "net.net.xml",
                "route_files": routes, "additional_files": additional, "skipped_files": skipped,
                "begin_s": inputs.begin_s, "end_s": inputs.end_s,
                "drivers": {"turn_speeds": turn_speeds, "humanised_vtypes": humanised},
                "lane_geometry": {"junction_lanes": junction_lanes, "bends": bends,
                                  "bend_speeds": bend_speeds},
                "checksums": {f: sha256_file(tmp / f) for f in files}}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
