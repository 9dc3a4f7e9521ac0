"""mbappe run --per-type N (a seeded stratified subset) and --scenarios (an id list)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from mbappe.errors import MbappeError
from runner.batch.selection import select_scenarios, stratified


def fake_split():
    types = ["changing_lane", "high_magnitude_speed", "stopping_with_lead"]  # sorted, as the ids
    return [SimpleNamespace(scenario_id=f"{t}{k:02d}", scenario_type=t, types=(t,))
            for t in types for k in range(10)]


def test_per_type_takes_n_of_each_type_in_split_order_and_the_same_for_the_same_seed():
    split = fake_split()
    subset = stratified(split, 3, seed=0)
    assert [s.scenario_type for s in subset].count("changing_lane") == 3
    assert len({s.scenario_type for s in subset}) == 3 and len(subset) == 9
    assert [s.scenario_id for s in subset] == sorted(s.scenario_id for s in subset)  # split order kept
    assert [s.scenario_id for s in stratified(split, 3, seed=0)] == [s.scenario_id for s in subset]
    assert [s.scenario_id for s in stratified(split, 3, seed=1)] != [s.scenario_id for s in subset]
    assert len(stratified(split, 50, seed=0)) == 30  # a type with fewer gives them all


def test_per_type_composes_with_types_and_limit_and_rejects_zero():
    split = fake_split()
    assert len(select_scenarios(split, types=["high_magnitude_speed"], per_type=2)) == 2
    assert len(select_scenarios(split, per_type=3, limit=4)) == 4
    with pytest.raises(MbappeError, match="--per-type"):
        stratified(split, 0)


def test_scenarios_takes_ids_and_id_files_in_split_order_and_names_an_unknown_id(tmp_path):
    split = fake_split()
    listing = tmp_path / "failed.txt"
    listing.write_text("# failures of a run\nstopping_with_lead03\n\nchanging_lane07  # cut-in\n")
    picked = select_scenarios(split, ids=["high_magnitude_speed01", f"@{listing}", "changing_lane07"])
    assert [s.scenario_id for s in picked] == [
        "changing_lane07", "high_magnitude_speed01", "stopping_with_lead03"]
    assert [s.scenario_id for s in select_scenarios(split, ids=[f"@{listing}"], types=["changing_lane"])] == [
        "changing_lane07"]
    with pytest.raises(MbappeError, match="unknown scenario 'nope' \\(and 1 more\\)"):
        select_scenarios(split, ids=["changing_lane01", "nope", "nope2"])
    with pytest.raises(MbappeError, match="missing.txt: cannot read"):
        select_scenarios(split, ids=[f"@{tmp_path / 'missing.txt'}"])
