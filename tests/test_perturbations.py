"""Perturbed scenes (sumo_scenarios/perturb.py): each kind is in a small build, and the traffic
SUMO drives, the logged experts included, reacts to it."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from mbappe.types import AgentKind
from sumo_scenarios import perturb
from sumo_scenarios.build import PERTURBED_LOGS, LogSpec, PerturbedLogSpec, ensure_log
from sumo_scenarios.maps import MAP_SPECS, VARIANT_SPECS
from sumo_scenarios.record import VTYPES_XML, log_dir
from sumo_scenarios.schema import SPLITS

DURATION_S = 180.0


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("perturbed_cache")


def _record(cache, map_id: str, kind: str, duration_s: float = DURATION_S) -> tuple[dict, dict]:
    spec = PerturbedLogSpec(map_id, perturb.PERTURBED_SEED, duration_s, kind)
    scenarios = ensure_log(str(cache), spec)
    folder = log_dir(cache, spec.log_id)
    facts = perturb.reactions(folder, cache / "maps" / map_id / "net.net.xml")
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["perturbation"]["name"] == kind and scenarios
    assert {s.perturbation for s in scenarios} == {kind}  # every mined scenario names it
    return facts, meta


def test_the_perturbed_split_covers_every_kind_on_maps_that_exist():
    assert "perturbed" in SPLITS
    kinds = {s.perturbation for s in PERTURBED_LOGS}
    assert kinds == set(perturb.PERTURBATIONS) and len(kinds) >= 6
    for s in PERTURBED_LOGS:
        assert s.map_id in MAP_SPECS or s.map_id in VARIANT_SPECS
        assert s.log_id == f"{s.map_id}.s{perturb.PERTURBED_SEED}.{s.perturbation}"
    assert not VARIANT_SPECS.keys() & MAP_SPECS.keys()  # variants never enter val14 / test14


def test_jaywalkers_step_onto_mid_block_crossings_and_drivers_brake_for_them(cache):
    facts, meta = _record(cache, "junctions_a_midblock", "jaywalker")
    objects = pd.read_parquet(log_dir(cache, meta["log_id"]) / "objects.parquet")
    walkers = objects[objects["id"].str.startswith("jaywalker")]
    assert (walkers["kind"] == int(AgentKind.PEDESTRIAN)).all()
    assert walkers["lane"].str.match(r":X\d_c").any()  # on a mid-block crossing
    assert facts["vehicles_slow_near_a_jaywalker"] >= 1  # below 3 m/s within 15 m of one
    assert facts["jaywalker_vehicle_overlaps"] == 0  # and nobody drove through one


def test_traffic_passes_a_stalled_car(cache):
    facts, _ = _record(cache, "arterial_a", "stalled")
    assert facts["standing_agents"] >= 1
    assert facts["vehicles_passing_them"] >= 1  # from behind it to ahead of it while it stood


def test_cones_close_a_lane_and_traffic_passes_them(cache):
    facts, meta = _record(cache, "arterial_a", "cones")
    agents = pd.read_parquet(log_dir(cache, meta["log_id"]) / "agents.parquet").set_index("id")
    cones = [a for a in meta["perturbation"]["perturbed_agents"]]
    assert len(cones) >= 5 and (agents.loc[cones, "kind"] == int(AgentKind.STATIC)).all()
    assert facts["standing_agents"] == len(cones)
    assert facts["vehicles_passing_them"] >= 1


def test_red_runners_and_only_they_enter_junctions_on_red(cache):
    # a light red for less than 4 s, a runner arriving then: rarer than the others, a longer log
    facts, _ = _record(cache, "grid_tls_a", "red_runner", duration_s=perturb.PERTURBED_DURATION_S)
    assert facts["junction_entries_on_red"]["runners"] >= 1
    assert facts["junction_entries_on_red"]["others"] == 0


def test_followers_brake_behind_a_hard_braking_lead_and_keep_a_gap(cache):
    facts, meta = _record(cache, "arterial_a", "hard_brake")
    assert facts["events"] >= 5
    assert facts["leader_min_accel_median"] <= -4.5  # harder than any logged driver's 2.5 m/s^2
    assert facts["follower_min_accel_median"] <= -1.5  # the follower reacts
    assert facts["follower_gap_min_m"] > 0.0  # without running into it
    assert facts["follower_collisions"] == 0
    event = meta["perturbation"]["events"][0]
    assert set(event) == {"id", "t", "speed", "target", "decel", "follower", "gap_m"}


def test_dense_doubles_the_demand(cache):
    facts, _ = _record(cache, "junctions_a", "dense_x2")
    ensure_log(str(cache), LogSpec("junctions_a", perturb.PERTURBED_SEED, DURATION_S))
    base = json.loads((log_dir(cache, f"junctions_a.s{perturb.PERTURBED_SEED}") / "meta.json").read_text())
    assert facts["objects"] >= 1.5 * base["stats"]["objects"]


class _FakeVehicles:
    def __init__(self, type_id="car"):
        self.calls, self.type_id = [], type_id

    def setParameter(self, vid, key, value):  # noqa: N802 - libsumo's names
        self.calls.append(("param", vid, key, value))

    def setTau(self, vid, value):  # noqa: N802
        self.calls.append(("tau", vid, value))

    def setMinGap(self, vid, value):  # noqa: N802
        self.calls.append(("minGap", vid, value))

    def getTypeID(self, vid):  # noqa: N802
        return self.type_id

    def setType(self, vid, type_id):  # noqa: N802
        self.calls.append(("type", vid, type_id))


class _FakeSumo:
    def __init__(self, type_id="car"):
        self.vehicle = _FakeVehicles(type_id)


def test_cut_in_makes_half_the_cars_assertive_through_their_lane_change_model():
    hook, sumo = perturb.PerturbationHook("cut_in", 5), _FakeSumo()
    for k in range(200):
        hook.on_depart(sumo, f"veh{k}", "passenger")
    hook.on_depart(sumo, "bike0", "bicycle")
    assert 70 <= len(hook.agents) <= 130 and "bike0" not in hook.agents
    first = hook.agents[0]
    mine = {c[2]: c[3] for c in sumo.vehicle.calls if c[0] == "param" and c[1] == first}
    assert mine["laneChangeModel.lcAssertive"] == "5" and mine["laneChangeModel.lcCooperative"] == "0"
    assert ("tau", first, 0.6) in sumo.vehicle.calls
    again = perturb.PerturbationHook("cut_in", 5)
    for k in range(200):
        again.on_depart(_FakeSumo(), f"veh{k}", "passenger")
    assert again.agents == hook.agents  # the same seed picks the same cars


def test_red_runners_get_a_red_running_copy_of_their_type():
    hook, sumo = perturb.PerturbationHook("red_runner", 5), _FakeSumo("truck")
    for k in range(60):
        hook.on_depart(sumo, f"veh{k}", "truck")
    assert 10 <= len(hook.agents) <= 30
    assert {c[2] for c in sumo.vehicle.calls if c[0] == "type"} == {"truck@red_runner"}
    vtypes = perturb.route_entries("red_runner", None, 5, 0.0, 60.0, VTYPES_XML)[0]
    assert 'id="truck@red_runner"' in vtypes and 'jmDriveAfterRedTime="4"' in vtypes


def test_a_scene_is_perturbed_only_where_the_perturbation_is_near_the_ego():
    steps = np.arange(100, 130)
    ego = pd.DataFrame({"step": steps, "id": "ego", "x": steps - 100.0, "y": 0.0, "lane": "e_0"})  # 1 m/step

    def agent(agent_id, x, y, lane):
        return pd.DataFrame({"step": steps, "id": agent_id, "x": x, "y": y, "lane": lane})

    objects = pd.concat([ego, agent("jaywalker0", 20.0, 1.0, ":X0_c0_0"),  # crossing the ego's path
                         agent("jaywalker1", 80.0, 0.0, ":X1_c0_0"),  # too far
                         agent("jaywalker2", 5.0, 0.0, "e_s_0"),  # on the sidewalk, not a crossing
                         agent("jaywalker3", 10.0, 8.0, ":X2_c0_0"),  # a crossing beside the path
                         agent("stalled0", 25.0, 0.0, "e_0"), agent("stalled1", 25.0, -3.2, "f_0")])
    rows = pd.DataFrame({"ego_id": ["ego", "ego"], "start_step": [100, 300], "route_edges": [["e"], ["e"]]})
    assert perturb.involved("jaywalker", rows, objects, {"perturbed_agents": ["jaywalker0"]}).tolist() == \
        [True, False]  # the second scenario starts after the crossing
    for others in (["jaywalker1"], ["jaywalker2"], ["jaywalker3"]):
        assert not perturb.involved("jaywalker", rows, objects, {"perturbed_agents": others}).any()
    stalled = perturb.involved("stalled", rows, objects, {"perturbed_agents": ["stalled0"]})
    assert stalled.tolist() == [True, False]
    # stalled on an edge that is not the ego's route (the opposite direction): not its scene
    assert not perturb.involved("stalled", rows, objects, {"perturbed_agents": ["stalled1"]}).any()
    assert perturb.involved("dense", rows, objects, {}).tolist() == [True, True]


def test_the_reactions_table_and_a_figure_of_the_recorded_kinds(cache, tmp_path):
    # the module cache's recordings (made here when this test runs alone): one row per kind, in words
    for map_id, kind in (("junctions_a_midblock", "jaywalker"), ("arterial_a", "stalled")):
        _record(cache, map_id, kind)
    _record(cache, "grid_tls_a", "red_runner", duration_s=perturb.PERTURBED_DURATION_S)
    logs = sorted(p.name for p in (cache / "logs").iterdir() if p.name.count(".") == 2)
    table = perturb.summarise_reactions(cache, logs)
    assert {"jaywalker", "stalled", "red_runner"} <= set(table["perturbation"])
    row = table.set_index("perturbation").loc["red_runner"]
    assert "runners" in row["what_the_traffic_did"] and row["perturbing_agents"] > 0
    from sumo_scenarios.catalogue import mine_log_dir
    from sumo_scenarios.plot import plot_scenario

    scenario = mine_log_dir(cache, f"junctions_a_midblock.s{perturb.PERTURBED_SEED}.jaywalker")[0]
    out = plot_scenario(scenario, tmp_path / "jaywalker.png")
    assert out.stat().st_size > 10_000


def test_perturbing_agents_keep_their_logged_behaviour_in_reactive_runs(cache):
    # a stalled car handed to SUMO would drive on: in a reactive run it stays log-replayed
    from runner.loop.logdata import load_scenario_log
    from runner.loop.sim import SumoSession

    _, meta = _record(cache, "arterial_a", "stalled")  # recorded here when this test runs alone
    log_id = meta["log_id"]
    stalled = set(meta["perturbation"]["perturbed_agents"])
    from sumo_scenarios.catalogue import mine_log_dir

    scenarios = mine_log_dir(cache, log_id)
    scenario = next(s for s in scenarios if stalled & set(load_scenario_log(s).agents["id"]))
    session = SumoSession(load_scenario_log(scenario), agents_mode="reactive")
    in_scene = stalled & set(session.log.agents["id"])
    assert in_scene and session.log_only == in_scene  # they, and no other agent, are held back
