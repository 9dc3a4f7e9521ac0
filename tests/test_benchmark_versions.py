"""Issue 10: the catalogue version (stamped by the build, refused when mixed in a report), the
tracking error of every row, and the human drivers (apex turn speeds, car vTypes)."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from reports import aggregate
from reports.metrics import METRIC_NAMES, tracking_error
from runner.cli.main import main
from sumo_scenarios import catalogue, drivers


def _row(scenario_id, version, planner="log_replay", **extra):
    out = {"scenario_id": scenario_id, "scenario_type": "changing_lane", "map": "m", "planner": planner,
           "planner_options": "{}", "agents": "non-reactive", "controller": "lqr", "seed": 0, "status": "ok",
           "error": "", **{n: 1.0 for n in METRIC_NAMES}, "score": 1.0, "ep_ratio": 1.0,
           "score_name": "CLS-NR",
           "catalogue_version": version, "expert_distance_mean_m": 0.2, "expert_distance_max_m": 0.5,
           "expert_distance_first_tick_over_1m": float("nan"), "expert_path_distance_mean_m": 0.1,
           "expert_path_distance_max_m": 0.3}
    out.update(extra)
    return out


def _run(tmp_path, name, rows):
    path = tmp_path / name
    path.mkdir()
    pd.DataFrame.from_records(rows).to_parquet(path / "results.parquet")
    (path / "run.json").write_text(json.dumps({"config": {"planner": rows[0]["planner"],
                                                          "scenario_ids": [r["scenario_id"] for r in rows]}}))
    return path


def test_report_refuses_two_catalogue_versions_in_one_line(tmp_path, capsys):
    old = _run(tmp_path, "old", [_row("s1", "unversioned")])
    new = _run(tmp_path, "new", [_row("s1", "v2-maps3"), _row("s2", "v2-maps3", expert_distance_max_m=1.2,
                                                              expert_distance_first_tick_over_1m=31.0)])
    assert main(["report", str(old), str(new), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unversioned" in err[0] and "v2-maps3" in err[0] and "--allow-mixed" in err[0]
    assert not (tmp_path / "rep").exists()

    assert main(["report", str(old), str(new), "--out", str(tmp_path / "rep"), "--allow-mixed"]) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "log_replay [non-reactive, lqr] {unversioned}" in text
    assert "log_replay [non-reactive, lqr] {v2-maps3}" in text
    assert "Tracking error of log replay" in text


def test_tracking_table_per_type():
    table = pd.DataFrame([_row("a", "v"), _row("b", "v", expert_distance_max_m=1.5,
                                               expert_distance_first_tick_over_1m=40.0)])
    table["config"] = "lr"
    out = aggregate.tracking_table(table)
    overall = out[out["scenario_type"] == "all"].iloc[0]
    assert overall["n"] == 2 and math.isclose(overall["max_m"], 1.5)
    assert math.isclose(overall["over_1m_%"], 50.0)


def test_tracking_error_same_tick_and_path():
    ticks = np.arange(5)
    expert = pd.DataFrame({"tick": ticks, "x": ticks * 1.0, "y": np.zeros(5)})
    behind = np.array([0, 0, 0.5, 1.5, 2.0])
    ego = pd.DataFrame({"tick": ticks, "x": ticks * 1.0 - behind, "y": np.full(5, 0.2)})
    out = tracking_error(ego, expert)
    assert math.isclose(out["expert_distance_max_m"], math.hypot(2.0, 0.2))
    assert out["expert_distance_first_tick_over_1m"] == 3.0
    assert math.isclose(out["expert_path_distance_max_m"], 0.2)  # behind on the path, not beside it


def test_write_catalogue_stamps_the_build_version(tmp_path):
    catalogue.write_catalogue(tmp_path)
    assert catalogue.catalogue_version(tmp_path) == catalogue.build_version()
    meta = pq.read_schema(tmp_path / "catalogue.parquet").metadata
    assert meta[b"catalogue_version"].decode().startswith(f"v{catalogue.CATALOGUE_VERSION}-maps")


def test_apex_radius_of_a_circle_and_a_bezier():
    angle = np.linspace(0, np.pi / 2, 40)
    circle = np.stack([10 * np.sin(angle), 10 * (1 - np.cos(angle))], axis=1)
    assert abs(drivers.apex_radius(circle) - 10.0) < 0.3
    assert drivers.apex_radius(np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])) == math.inf
    # a quadratic Bezier corner (what SUMO builds) is tighter at its apex than its average radius
    t = np.linspace(0, 1, 21)[:, None]
    bezier = 2 * t * (1 - t) * np.array([10.0, 0.0]) + t ** 2 * np.array([10.0, 10.0])
    assert drivers.apex_radius(bezier) < 10.0


def test_humanise_turn_speeds_and_vtypes(tmp_path):
    net = tmp_path / "net.net.xml"
    arc = " ".join(f"{10 * math.sin(a):.3f},{10 * (1 - math.cos(a)):.3f}" for a in np.linspace(0, 1.57, 30))
    net.write_text('<net><edge id=":J_0" function="internal"><lane id=":J_0_0" index="0" speed="13.89" '
                   'length="15.7" shape="0.00,0.00 5.00,0.00 10.00,0.00"/></edge>'
                   '<edge id=":J_1" function="internal"><lane id=":J_1_0" index="0" speed="13.89" '
                   f'length="15.7" shape="{arc}"/></edge>'
                   '<edge id="E" function=""><lane id="E_0" index="0" speed="13.89" length="50" '
                   'shape="0,0 50,0"/></edge></net>')
    out = drivers.humanise_turn_speeds(net)
    assert out["internal_car_lanes"] == 2 and out["slowed"] == 1
    text = net.read_text()
    assert 'id=":J_0_0" index="0" speed="13.89"' in text
    lanes = ET.fromstring(text.split("?>", 1)[1]).iter("lane")
    turn = next(lane for lane in lanes if lane.get("id") == ":J_1_0")
    assert abs(float(turn.get("speed")) - math.sqrt(drivers.TURN_LATERAL_ACCEL * 10)) < 0.1
    vtypes = tmp_path / "vtypes.add.xml"
    vtypes.write_text('<routes><vType id="c" vClass="passenger" accel="2.6" decel="4.5" sigma="0.5"/>'
                      '<vType id="b" vClass="bus" accel="2.6" decel="4.5"/></routes>')
    assert drivers.humanise_vtypes(vtypes) == 1
    text = vtypes.read_text()
    assert 'carFollowModel="EIDM"' in text and 'id="b" vClass="bus" accel="2.6" decel="4.5"' in text


def test_map_geometry_turn_radii_straight_through_lanes_and_turn_speeds(tmp_path):
    import sumolib

    from sumo_scenarios.maps import MAP_SPECS, build_map, read_meta

    for map_id, min_right in (("arterial_a", 8.0), ("grid_tls_c", 5.0), ("junctions_a", 8.0)):
        folder = build_map(MAP_SPECS[map_id], tmp_path)
        assert read_meta(folder)["turn_speeds"]["slowed"] > 0
        net = sumolib.net.readNet(str(folder / "net.net.xml"), withInternal=True)
        for edge in net.getEdges():
            if edge.getFunction():
                continue
            for lane in edge.getLanes():
                for conn in lane.getOutgoing():
                    if not conn.getViaLaneID() or not lane.allows("passenger"):
                        continue
                    via = net.getLane(conn.getViaLaneID())
                    radius = drivers.apex_radius(np.array(via.getShape()))
                    if conn.getDirection() == "s" and map_id == "arterial_a":  # no jog at the turn bays
                        assert radius > 100.0, (map_id, via.getID(), radius)
                    elif conn.getDirection() == "r":
                        assert radius >= min_right, (map_id, via.getID(), radius)
                    # every turn within the lateral-acceleration budget at its apex
                    assert via.getSpeed() ** 2 / radius <= drivers.TURN_LATERAL_ACCEL + 0.05
