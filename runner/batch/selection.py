"""Which scenarios of a split a batch runs: ``--types``, ``--scenarios ID|@FILE``, ``--per-type N``
(a seeded stratified subset) and ``--limit N``, in that order."""

from __future__ import annotations

from pathlib import Path

from mbappe.errors import MbappeError


def stratified(scenarios, per_type: int, seed: int = 0):
    """N scenarios of each type (fewer where a type has fewer), the same for the same seed: each
    type's scenarios ordered by a hash of (seed, id), the first N kept, the split's order kept."""
    import hashlib

    if per_type < 1:
        raise MbappeError(f"--per-type must be at least 1, got {per_type}")
    by_type: dict[str, list] = {}
    for s in scenarios:
        by_type.setdefault(s.scenario_type, []).append(s)
    keep = set()
    for group in by_type.values():
        group = sorted(group, key=lambda s: hashlib.sha256(f"{seed}:{s.scenario_id}".encode()).hexdigest())
        keep.update(s.scenario_id for s in group[:per_type])
    return [s for s in scenarios if s.scenario_id in keep]


def read_scenario_ids(items) -> list[str]:
    """The ids of ``--scenarios``: each item an id or @FILE (one id per line, blank lines and
    ``#`` comments skipped), so a run's failures can be run again from a list."""
    ids: list[str] = []
    for item in items:
        if not item.startswith("@"):
            ids.append(item)
            continue
        path = Path(item[1:])
        try:
            lines = path.read_text().splitlines()
        except OSError as exc:
            raise MbappeError(f"{path}: cannot read the scenario list ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise MbappeError(f"{path}: not a text file of scenario ids (one per line)") from None
        ids.extend(line.split("#", 1)[0].strip() for line in lines)
    return [i for i in dict.fromkeys(ids) if i]


def select_scenarios(scenarios, types=None, limit=None, per_type=None, seed=0, ids=None):
    if ids is not None:
        wanted = read_scenario_ids(ids)
        known = {s.scenario_id for s in scenarios}
        unknown = [i for i in wanted if i not in known]
        if unknown:
            more = f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""
            raise MbappeError(f"unknown scenario '{unknown[0]}'{more} in --scenarios")
        wanted_set = set(wanted)
        scenarios = [s for s in scenarios if s.scenario_id in wanted_set]
    if types:
        from sumo_scenarios.schema import SCENARIO_TYPES

        unknown = [t for t in types if t not in SCENARIO_TYPES]
        if unknown:
            raise MbappeError(f"unknown scenario type '{unknown[0]}' (known: {', '.join(SCENARIO_TYPES)})")
        wanted = set(types)
        scenarios = [s for s in scenarios if s.scenario_type in wanted or wanted & set(s.types)]
    if per_type is not None:
        scenarios = stratified(scenarios, per_type, seed)
    if limit is not None:
        if limit < 1:
            raise MbappeError(f"--limit must be at least 1, got {limit}")
        scenarios = scenarios[:limit]
    return scenarios
