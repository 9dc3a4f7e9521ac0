"""Tight junction turns of imported networks widened to a car's radius (sumo_scenarios.junction_turns)."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import netfixtures
import numpy as np
import pytest

from mbappe.map.roadmap import RoadMap
from sumo_scenarios.drivers import apex_radius
from sumo_scenarios.junction_turns import TURN_RADIUS_M, turn_arc, widen_tight_turns


def _lanes(path) -> dict[str, ET.Element]:
    return {lane.get("id"): lane for lane in ET.parse(path).getroot().iter("lane")}


def _shape(lane: ET.Element) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")] for p in lane.get("shape").split()])


def _right_turn_chains(path) -> list[tuple[str, list[str], str]]:
    """(from lane, junction lanes, to lane) of every car right turn."""
    root = ET.parse(path).getroot()
    after = {}
    for c in root.iter("connection"):
        if c.get("from").startswith(":"):
            after[f"{c.get('from')}_{c.get('fromLane')}"] = c.get("via") or f"{c.get('to')}_{c.get('toLane')}"
    chains = []
    for c in root.iter("connection"):
        if c.get("dir") == "r" and c.get("via") and not c.get("from").startswith(":"):
            chain = [c.get("via")]
            while after.get(chain[-1], "").startswith(":"):
                chain.append(after[chain[-1]])
            chains.append((f"{c.get('from')}_{c.get('fromLane')}", chain, after[chain[-1]]))
    return chains


@pytest.fixture(scope="module")
def tight_cross(tmp_path_factory) -> Path:
    # sidewalks in the edge and SUMO's 4 m junction radius: right turns of about 4 m (as imported cities)
    return Path(netfixtures.four_way_junction(tmp_path_factory.mktemp("cross"), lanes=2, name="tight"))


def test_turn_arc_is_tangent_to_both_lanes_at_the_radius_asked():
    # a right turn from heading +y into heading +x, corner at the origin, 9 m of room each side
    up, east = np.array([0.0, 1.0]), np.array([1.0, 0.0])
    arc = turn_arc(np.array([0.0, -9.0]), up, np.array([9.0, 0.0]), east, 6.0)
    assert np.allclose(arc[0], [0, -9]) and np.allclose(arc[-1], [9, 0])
    assert apex_radius(arc) == pytest.approx(6.0, rel=0.03)
    first, last = arc[1] - arc[0], arc[-1] - arc[-2]
    assert abs(first[0]) < 1e-9 and abs(last[1]) < 1e-9  # leaves along the lane before, joins the lane after
    # with 3 m of room only, the widest arc that fits: radius 3 m
    small = turn_arc(np.array([0.0, -3.0]), up, np.array([3.0, 0.0]), east, 6.0)
    assert apex_radius(small) == pytest.approx(3.0, rel=0.05)


def test_right_turns_are_widened_and_every_lane_stays_joined(tight_cross, tmp_path):
    widened = tmp_path / "widened.net.xml"
    shutil.copyfile(tight_cross, widened)
    before_chains = _right_turn_chains(tight_cross)
    old = _lanes(tight_cross)
    radii_before = [apex_radius(np.vstack([_shape(old[k]) for k in chain])) for _, chain, _ in before_chains]
    assert max(radii_before) < 5.0  # the fixture is as tight as an imported city

    stats = widen_tight_turns(widened)
    assert stats["turns_widened"] >= 4 and stats["edges_cut"] > 0
    new = _lanes(widened)
    for src, chain, dst in _right_turn_chains(widened):
        path = np.vstack([_shape(new[k]) for k in chain])
        assert apex_radius(path) >= TURN_RADIUS_M - 0.3
        # joined: the turn starts where its lane now ends and ends where the next lane now starts
        assert np.hypot(*(_shape(new[src])[-1] - path[0])) < 0.02
        assert np.hypot(*(_shape(new[dst])[0] - path[-1])) < 0.02
    root = ET.parse(widened).getroot()
    for edge in root.iter("edge"):
        if edge.get("function") in (None, "normal"):
            lengths = {lane.get("length") for lane in edge.iter("lane")}
            assert len(lengths) == 1, f"lanes of {edge.get('id')} have different lengths {lengths}"
    for lane_id, lane in new.items():  # every junction lane still starts at the end of the lane before
        if not lane_id.startswith(":") and float(lane.get("length")) < float(old[lane_id].get("length")):
            cut = float(old[lane_id].get("length")) - float(lane.get("length"))
            assert 0 < cut <= 4.0 + 1e-6
    # the roadway is no smaller than before: the junction took in what the lanes gave up
    area_before = RoadMap.load(str(tight_cross)).drivable_area
    area_after = RoadMap.load(str(widened)).drivable_area
    assert area_before.difference(area_after).area < 0.5


def test_a_car_drives_the_widened_turn_in_sumo(tight_cross, tmp_path):
    import libsumo

    widened = tmp_path / "widened.net.xml"
    shutil.copyfile(tight_cross, widened)
    widen_tight_turns(widened)
    src, chain, dst = next(c for c in _right_turn_chains(widened) if c[0].startswith("west_in"))
    routes = tmp_path / "r.rou.xml"
    (src_edge, src_index), dst_edge = src.rsplit("_", 1), dst.rsplit("_", 1)[0]
    routes.write_text(f'<routes><route id="r" edges="{src_edge} {dst_edge}"/>'
                      f'<vehicle id="car" route="r" depart="0" departLane="{src_index}"/></routes>')
    libsumo.start(["sumo", "-n", str(widened), "-r", str(routes), "--step-length", "0.1", "--no-step-log",
                   "--no-warnings"])
    try:
        arc = np.vstack([_shape(_lanes(widened)[k]) for k in chain])
        seen_in_turn = 0
        for _ in range(400):
            libsumo.simulationStep()
            if "car" not in libsumo.vehicle.getIDList():
                if seen_in_turn:
                    break
                continue
            if libsumo.vehicle.getLaneID("car") in chain:
                seen_in_turn += 1
                x, y = libsumo.vehicle.getPosition("car")  # front bumper, on the lane's shape
                assert np.hypot(arc[:, 0] - x, arc[:, 1] - y).min() < 0.3
        assert seen_in_turn > 5
    finally:
        libsumo.close()


def test_an_edge_with_a_bus_stop_is_not_cut(tight_cross, tmp_path):
    widened = tmp_path / "widened.net.xml"
    shutil.copyfile(tight_cross, widened)
    stops = tmp_path / "stops.add.xml"
    stops.write_text('<additional><busStop id="b" lane="west_in_1" startPos="40" endPos="60"/></additional>')
    widen_tight_turns(widened, input_files=[stops])
    old, new = _lanes(tight_cross), _lanes(widened)
    for lane_id in ("west_in_0", "west_in_1", "west_in_2"):
        assert new[lane_id].get("shape") == old[lane_id].get("shape")
        assert new[lane_id].get("length") == old[lane_id].get("length")
