"""Catalogue: ids, split selection, the loading API and its errors."""

from __future__ import annotations

import pytest

from mbappe.errors import MbappeError
from sumo_scenarios.catalogue import (
    get_scenario,
    load_split,
    sanitise_id,
    select_split,
    windows_to_scenarios,
)
from sumo_scenarios.mining import MinedWindow
from sumo_scenarios.schema import Scenario


def _w(ego, start, stype, types=None):
    return MinedWindow(ego_id=ego, start_step=start, scenario_type=stype, types=types or (stype,),
                       route_edges=("a", "b"))


def test_ids_are_stable_sanitised_and_unique():
    windows = [_w("veh#1", 300, "changing_lane"), _w("veh#1", 300, "following_lane_with_lead"),
               _w("bus 2", 410, "behind_long_vehicle")]
    scenarios = windows_to_scenarios(windows, "grid_tls_a.s0", "grid_tls_a", "grid_tls", 0)
    assert [s.scenario_id for s in scenarios] == [
        "grid_tls_a.s0-veh_1-300", "grid_tls_a.s0-veh_1-300-following_lane_with_lead",
        "grid_tls_a.s0-bus_2-410"]
    assert scenarios[0].ego_id == "veh#1"  # the id is sanitised, the ego id is SUMO's
    assert sanitise_id("a/b:c[0]") == "a_b_c_0_"


def _s(log, ego, start, stype):
    return Scenario(scenario_id=f"{log}-{ego}-{start}", scenario_type=stype, types=(stype,), map_id=log,
                    log_id=log, ego_id=ego, start_step=start)


def test_select_split_round_robins_over_logs_and_skips_overlapping_windows():
    stype = "changing_lane"
    pool = ([_s("A", "e1", 100, stype), _s("A", "e1", 200, stype), _s("A", "e2", 500, stype),
             _s("A", "e3", 900, stype)] + [_s("B", "f1", 300, stype)])
    picked = select_split(pool, per_type=3, log_order=["A", "B"])
    assert len(picked) == 3
    assert sum(s.log_id == "B" for s in picked) == 1  # B's only one is taken in the first round
    # e1 at 100 and at 200 overlap (15 s windows): never both.
    e1 = [s for s in picked if s.ego_id == "e1"]
    assert len(e1) <= 1
    assert select_split(pool, per_type=20, log_order=["A", "B"]) == select_split(
        pool, per_type=20, log_order=["A", "B"])
    assert len(select_split(pool, per_type=20, log_order=["A", "B"])) == 4  # 5 minus one overlap


def test_unknown_split_and_id_raise_one_line_errors(tmp_path):
    with pytest.raises(MbappeError, match="unknown split 'nope'"):
        load_split("nope", tmp_path)
    with pytest.raises(MbappeError, match="not built"):
        load_split("val14", tmp_path)
    with pytest.raises(MbappeError, match="no catalogue"):
        get_scenario("x-y-1", tmp_path)


def test_parked_static_rows_get_their_parking_lane_for_mining():
    import pandas as pd

    from sumo_scenarios.catalogue import place_parked_on_lanes

    places = pd.DataFrame({"id": ["p0", "b0"], "kind": ["parking", "bus_stop"], "lane": ["M_E_1", "W_M_1"],
                           "start_pos": [70.0, 10.0], "end_pos": [130.0, 30.0]})
    objects = pd.DataFrame({
        "id": ["parked0", "parked1", "cone0", "pickup0", "car0"],
        "kind": [3, 3, 3, 0, 0],
        "lane": ["", "", "", "", "M_E_1"],
        "edge": ["M_E", "M_E", "W_M", "M_E", "M_E"],
        "lane_pos": [83.3, 140.0, 20.0, 90.0, 100.0]})
    out = place_parked_on_lanes(objects, places)
    # Inside the parking area: its lane. Beyond its end, beside a bus stop (not a parking area),
    # or not STATIC (a car parked for a pick-up): unchanged.
    assert list(out["lane"]) == ["M_E_1", "", "", "", "M_E_1"]
    assert list(objects["lane"]) == ["", "", "", "", "M_E_1"]  # the input is not modified
