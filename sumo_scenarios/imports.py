"""``mbappe scenarios import``: a real SUMO scenario into the catalogue. Its inputs are checked
and copied by ``sumo_inputs``, then one log is recorded (``<name>.s<seed>``) and mined
(``build``). A failure leaves no new map or log folder behind.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from mbappe.errors import MbappeError
from sumo_scenarios import build
from sumo_scenarios.catalogue import MAX_PER_TYPE, resolve_cache, sanitise_id
from sumo_scenarios.maps import MAP_SPECS
from sumo_scenarios.schema import SPLITS
from sumo_scenarios.sumo_inputs import DEFAULT_END_S, copy_inputs, inputs_for


def builtin_map_ids(cache_dir) -> set[str]:
    """The maps ``mbappe scenarios build`` makes: the synthetic ones and the real split's imports."""
    return set(MAP_SPECS) | {city.name for city in build.REAL_CITIES}


def check_import_name(name: str, split_name: str | None = None, cache_dir=None) -> None:
    """An import writes ``maps/<name>`` and ``splits/<split_name or name>.txt``: a built-in split
    or map of that name would be replaced without a word, so such names are refused."""
    builtin_maps = builtin_map_ids(resolve_cache(cache_dir))
    for value in (name, split_name or name):
        if value in SPLITS:
            raise MbappeError(f"--name {value}: '{value}' is a built-in split ({', '.join(SPLITS)}); "
                              f"importing would replace it: choose another --name")
        if value in builtin_maps:
            hint = (" (a city of the real split: `mbappe scenarios build --split real` builds it)"
                    if value in {c.name for c in build.REAL_CITIES} else "")
            raise MbappeError(f"--name {value}: '{value}' is a built-in map id{hint}; importing would "
                              f"replace that map: choose another --name")


def import_scenario(path, name: str | None = None, end_s: float | None = None,
                    routes: list[Path] | None = None, cache_dir=None, seed: int = 0,
                    split_name: str | None = None, progress=None):
    """Copy, record and mine a real SUMO scenario; writes ``splits/<split_name or name>.txt``.
    Returns the scenarios of that split."""
    cache = resolve_cache(cache_dir)
    inputs = inputs_for(Path(path), routes)
    if name:
        inputs.name = sanitise_id(name)
    inputs.name = sanitise_id(inputs.name)
    check_import_name(inputs.name, split_name, cache)
    if end_s is None:  # seconds recorded from the configuration's begin (its end - begin by default)
        end_s = inputs.end_s - inputs.begin_s if inputs.end_s else DEFAULT_END_S
    if not math.isfinite(end_s):
        raise MbappeError(f"--end {end_s:g}: not a number of seconds")
    if end_s <= 30:
        raise MbappeError(f"--end {end_s:g}: a log must last more than 30 s")
    existed = (cache / "maps" / inputs.name).exists()
    try:
        copy_inputs(inputs, cache)
        spec = build.ImportLogSpec(inputs.name, int(seed), float(end_s), begin_s=inputs.begin_s)
        return build.build_logs_and_split(cache, [spec], split_name or inputs.name, per_type=MAX_PER_TYPE,
                                          progress=progress, jobs=1, require_scenarios=True)
    except MbappeError as exc:
        if not existed:
            shutil.rmtree(cache / "maps" / inputs.name, ignore_errors=True)
        if str(inputs.source) in str(exc):
            raise
        raise MbappeError(f"{inputs.source}: {exc}") from None
    except BaseException:
        if not existed:
            shutil.rmtree(cache / "maps" / inputs.name, ignore_errors=True)
        raise
