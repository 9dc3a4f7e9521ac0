"""Junction lanes of imported networks redrawn smooth (sumo_scenarios.lane_geometry.py)."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import netfixtures
import numpy as np
import sumolib

from sumo_scenarios.lane_geometry import cap_bend_speeds, catmull_rom, round_lane_bends, smooth_internal_lanes


def _largest_vertex_turn(points: np.ndarray) -> float:
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return float(np.degrees(np.abs(np.angle(np.exp(1j * np.diff(h))))).max())


def test_catmull_rom_keeps_the_points_and_continues_the_lanes_either_side():
    # A quarter circle of radius 6 m as netconvert keeps it: 5 points, 22.5 degree kinks.
    angle = np.linspace(0, np.pi / 2, 5)
    points = np.stack([6 * np.sin(angle), 6 * (1 - np.cos(angle))], 1)
    curve = catmull_rom(points, before=np.array([-2.0, 0.0]), after=np.array([6.0, 8.0]))
    for p in points:  # every kept point is on the new curve
        assert np.hypot(*(curve - p).T).min() < 1e-9
    assert _largest_vertex_turn(points) > 20 and _largest_vertex_turn(curve) < 6
    radius = np.hypot(curve[:, 0], curve[:, 1] - 6)
    assert np.abs(radius - 6).max() < 0.05  # close to the circle netconvert sampled
    step = np.hypot(*np.diff(curve, axis=0).T)
    assert step.max() <= 0.55
    # leaves along the incoming direction (+x) and joins the outgoing one (+y)
    first, last = curve[1] - curve[0], curve[-1] - curve[-2]
    assert abs(np.arctan2(first[1], first[0])) < np.radians(6)
    assert abs(np.arctan2(last[1], last[0]) - np.pi / 2) < np.radians(6)


def test_only_junction_lane_shapes_change_and_sumo_reads_the_result(tmp_path):
    net = Path(netfixtures.four_way_junction(tmp_path, lanes=2, name="cross"))
    smoothed = tmp_path / "smoothed.net.xml"
    shutil.copyfile(net, smoothed)
    stats = smooth_internal_lanes(smoothed)
    assert stats["junction_lanes_redrawn"] > 0 and stats["points_after"] > 2 * stats["points_before"]

    def elements(path):
        root = ET.parse(path).getroot()
        out = {}
        for el in root.iter():
            key = (el.tag, el.get("id"), el.get("from"), el.get("to"), el.get("fromLane"), el.get("toLane"))
            out[key] = dict(el.attrib)
        return out

    before, after = elements(net), elements(smoothed)
    assert before.keys() == after.keys()
    changed = {k for k in before if before[k] != after[k]}
    assert changed and all(k[0] == "lane" and k[1].startswith(":") for k in changed)
    for k in changed:
        assert set(before[k]) == set(after[k])
        assert {a for a in before[k] if before[k][a] != after[k][a]} <= {"shape", "length"}
    old = sumolib.net.readNet(str(net), withInternal=True)
    new = sumolib.net.readNet(str(smoothed), withInternal=True)
    turns_old, turns_new = [], []
    for edge in new.getEdges(withInternal=True):
        if edge.getFunction() != "internal":
            continue
        for lane in edge.getLanes():
            if len(lane.getShape()) >= 3:
                turns_new.append(_largest_vertex_turn(np.array(lane.getShape())))
                turns_old.append(_largest_vertex_turn(np.array(old.getLane(lane.getID()).getShape())))
                assert abs(lane.getLength() - old.getLane(lane.getID()).getLength()) < 0.05 * lane.getLength()
    assert max(turns_new) < max(turns_old)


def test_a_kinked_road_lane_is_rounded_and_slowed_a_straight_one_is_not(tmp_path):
    # Two lanes of 13.9 m/s: one straight, one with a 60-degree kink between 10 m pieces (as
    # OpenStreetMap draws a bend), and a sidewalk with the same kink (not a road lane: untouched).
    kinked = "0.00,0.00 10.00,0.00 15.00,8.66"
    net = tmp_path / "bend.net.xml"
    net.write_text(
        '<net version="1.20">'
        '<edge id="a" from="n0" to="n1"><lane id="a_0" index="0" speed="13.90" length="20.00" '
        'shape="0.00,-10.00 20.00,-10.00"/></edge>'
        '<edge id="b" from="n2" to="n3"><lane id="b_0" index="0" speed="13.90" length="20.00" '
        f'shape="{kinked}"/><lane id="b_1" index="1" allow="pedestrian" speed="2.00" length="20.00" '
        f'shape="{kinked}"/></edge></net>')
    assert round_lane_bends(net)["rounded"] == 1
    assert cap_bend_speeds(net)["slowed_road_lanes"] == 1
    lanes = {el.get("id"): el for el in ET.parse(net).getroot().iter("lane")}
    assert lanes["a_0"].get("shape") == "0.00,-10.00 20.00,-10.00" and lanes["a_0"].get("speed") == "13.90"
    assert lanes["b_1"].get("shape") == kinked and lanes["b_1"].get("speed") == "2.00"
    shape = np.array([[float(v) for v in p.split(",")] for p in lanes["b_0"].get("shape").split()])
    assert _largest_vertex_turn(shape) < 10  # the 60 degrees spread over the bend
    for p in ((0.0, 0.0), (10.0, 0.0), (15.0, 8.66)):  # through its points, ends kept
        assert np.hypot(*(shape - p).T).min() < 1e-6
    assert lanes["b_0"].get("length") == "20.00"
    speed = float(lanes["b_0"].get("speed"))
    assert 3.0 < speed < 8.0  # sqrt(2.5 R) for the bend's tightest radius over 4 m
