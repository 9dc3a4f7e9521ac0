"""Recorder: box-centre conversion, the log tables, determinism (same seed -> same bytes)."""

from __future__ import annotations

import json
import re

import netfixtures
import numpy as np
import pandas as pd
import pytest

from mbappe.types import AgentKind
from sumo_scenarios import schema
from sumo_scenarios.maps import MAP_SPECS, build_map, is_map_valid
from sumo_scenarios.record import (
    front_to_centre,
    generate_demand,
    kinematic_headings,
    read_stopping_places,
    record_log,
)


def test_front_to_centre_moves_half_a_length_back_along_the_heading():
    # Front bumper at (10, 0) heading east, 4 m long: centre 2 m west.
    x, y = front_to_centre(np.array([10.0]), np.array([0.0]), np.array([0.0]), np.array([4.0]))
    assert x[0] == pytest.approx(8.0) and y[0] == pytest.approx(0.0)
    # Heading north (pi/2), 12 m bus with its front at (5, 20): centre at (5, 14).
    x, y = front_to_centre(np.array([5.0]), np.array([20.0]), np.array([np.pi / 2]), np.array([12.0]))
    assert x[0] == pytest.approx(5.0, abs=1e-9) and y[0] == pytest.approx(14.0)


def test_kinematic_headings_make_the_rear_axle_roll_along_the_heading():
    # A centre driving a circle of radius 6 m at 4 m/s, headed along its tangent as SUMO heads the
    # chord: the headings lag the centre's direction of motion by asin(b / R) (b = 1.29 m, a 4.6 m
    # car's rear axle), as a car's do (its centre, ahead of the rear axle, slips into the turn), so
    # the rear axle rolls on a circle of radius sqrt(R^2 - b^2) with no sideways slip.
    radius, b, speed = 6.0, 0.28 * 4.6, 4.0
    t = np.arange(200) * 0.1
    angle = speed * t / radius
    x, y = radius * np.sin(angle), radius * (1.0 - np.cos(angle))
    tangent = angle.copy()
    n = len(t)
    heading = kinematic_headings(np.arange(n), np.zeros(n, int), x, y, tangent, np.full(n, b),
                                 np.ones(n, bool))
    assert abs(heading[0] - tangent[0]) < 0.05  # a track starts from SUMO's heading
    late = slice(100, None)
    lag = np.angle(np.exp(1j * (tangent[late] - heading[late])))
    np.testing.assert_allclose(lag, np.arcsin(b / radius), atol=0.02)
    rear = np.stack([x - b * np.cos(heading), y - b * np.sin(heading)], 1)
    step = np.diff(rear, axis=0)[late.start:]
    mid = heading[late.start:-1] + 0.5 * np.diff(heading[late.start:])
    sideways = -step[:, 0] * np.sin(mid) + step[:, 1] * np.cos(mid)
    assert np.abs(sideways).max() < 1e-3  # the rear axle moves along its heading: no slip
    # a straight track keeps its heading; standing still keeps the heading it stopped with
    xs = np.concatenate([np.linspace(0, 20, 50), np.full(20, 20.0)])
    h = kinematic_headings(np.arange(70), np.zeros(70, int), xs, np.zeros(70), np.zeros(70),
                           np.full(70, b), np.ones(70, bool))
    assert np.abs(h).max() < 1e-12
    stop_x = np.concatenate([x[:100], np.full(20, x[99])])
    stop_y = np.concatenate([y[:100], np.full(20, y[99])])
    stopped = kinematic_headings(np.arange(120), np.zeros(120, int), stop_x, stop_y, np.zeros(120),
                                 np.full(120, b), np.ones(120, bool))
    assert np.ptp(stopped[101:]) < 1e-12  # stopped in the turn: the heading it stopped with
    # pedestrians (not moving on wheels) keep SUMO's heading; a gap in steps restarts the track
    h = kinematic_headings(np.array([0, 1, 5]), np.zeros(3, int), np.array([0.0, 1.0, 2.0]),
                           np.array([0.0, 0.5, 0.5]), np.array([0.2, 0.2, 0.7]), np.full(3, b),
                           np.array([True, True, True]))
    assert h[1] != 0.2 and h[2] == pytest.approx(0.7)
    h = kinematic_headings(np.array([0, 1]), np.zeros(2, int), np.array([0.0, 1.0]), np.array([0.0, 0.5]),
                           np.array([0.2, 0.2]), np.full(2, b), np.array([False, False]))
    assert list(h) == [0.2, 0.2]


@pytest.fixture(scope="module")
def straight_log(tmp_path_factory):
    """Two cars (4.6 m) and a 12 m bus on the straight road E0 ((0,0)->(600,0), heading east)."""
    folder = tmp_path_factory.mktemp("rec")
    net = netfixtures.straight_road(folder, length=600.0, speed=13.89, name="long")
    routes = folder / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="car" vClass="passenger" length="4.6" width="1.8"/>'
        '<vType id="bus" vClass="bus" length="12" width="2.5"/>'
        '<vehicle id="c0" type="car" depart="0" departSpeed="max"><route edges="E0"/></vehicle>'
        '<vehicle id="b0" type="bus" depart="2" departSpeed="max"><route edges="E0"/></vehicle>'
        '<vehicle id="c1" type="car" depart="4" departSpeed="max"><route edges="E0"/></vehicle>'
        '</routes>')
    cache = folder / "cache"
    meta = record_log(cache, "straight.s0", "straight", net, seed=0, end_s=40.0, route_files=[routes])
    return cache / "logs" / "straight.s0", meta


def test_recorded_positions_are_box_centres(straight_log):
    folder, _ = straight_log
    objects = pd.read_parquet(folder / "objects.parquet")
    assert list(objects.columns) == list(schema.OBJECT_COLUMNS)
    # The lane runs along +x from x = 0, so SUMO's lane position is the front bumper's x:
    # the recorded centre is half a length behind it.
    moving = objects[objects["lane"] == "E0_0"]
    np.testing.assert_allclose(moving["x"], moving["lane_pos"] - moving["length"] / 2, atol=0.01)
    np.testing.assert_allclose(moving["y"], -1.6, atol=0.01)
    np.testing.assert_allclose(moving["heading"], 0.0, atol=1e-3)
    bus = objects[objects["id"] == "b0"]
    assert set(bus["length"]) == {12.0}
    # Sorted by (step, id), 10 Hz, nothing in the 20 s warm-up.
    assert objects["step"].is_monotonic_increasing
    assert objects["step"].min() >= 200
    first = objects[objects["step"] == objects["step"].min()]
    assert list(first["id"]) == sorted(first["id"])


def test_agents_table_has_types_sizes_routes(straight_log):
    folder, meta = straight_log
    agents = pd.read_parquet(folder / "agents.parquet").set_index("id")
    assert sorted(agents.index) == ["b0", "c0", "c1"]
    assert agents.loc["b0", "vclass"] == "bus" and agents.loc["b0", "type_id"] == "bus"
    assert agents.loc["c0", "kind"] == int(AgentKind.VEHICLE)
    assert list(agents.loc["c1", "route"]) == ["E0"]
    assert agents.loc["c0", "first_step"] == 200
    assert meta["stats"]["tls"] == 0 and len(pd.read_parquet(folder / "lights.parquet")) == 0


def test_same_seed_gives_identical_files(tmp_path):
    spec = MAP_SPECS["junctions_a"]
    folder = build_map(spec, tmp_path)
    assert is_map_valid(tmp_path, spec)
    metas = [record_log(tmp_path / f"c{k}", "j.s3", spec.map_id, folder / "net.net.xml", 3, 60.0,
                        demand=spec.demand, spec=spec) for k in range(2)]
    assert metas[0]["checksums"] == metas[1]["checksums"]
    other = record_log(tmp_path / "c2", "j.s4", spec.map_id, folder / "net.net.xml", 4, 60.0,
                       demand=spec.demand, spec=spec)
    assert other["checksums"]["objects.parquet"] != metas[0]["checksums"]["objects.parquet"]
    meta_file = json.loads((tmp_path / "c0" / "logs" / "j.s3" / "meta.json").read_text())
    assert meta_file["seed"] == 3


def test_bus_stop_demand_has_parked_cars_cones_and_stopping_buses(tmp_path):
    spec = MAP_SPECS["bus_stop_a"]
    folder = build_map(spec, tmp_path)
    places = read_stopping_places([folder / "stops.add.xml"])
    assert set(places["kind"]) == {"bus_stop", "parking", "works"}
    xml = generate_demand(folder / "net.net.xml", spec.demand, 0, 300.0, [folder / "stops.add.xml"])
    assert xml.count('type="parked_car"') == spec.demand.parked_vehicles
    assert xml.count('type="cone"') == spec.demand.cones
    assert "busStop=" in xml and "<person" in xml and 'type="bicycle"' in xml
    assert xml == generate_demand(folder / "net.net.xml", spec.demand, 0, 300.0, [folder / "stops.add.xml"])
    # A window that begins later (an imported .sumocfg's begin): the same draws, shifted into it.
    late = generate_demand(folder / "net.net.xml", spec.demand, 0, 1300.0, [folder / "stops.add.xml"],
                           begin_s=1000.0)
    departs = [float(d) for d in re.findall(r'depart="([0-9.]+)"', late)]
    assert departs and min(departs) == 1000.0 and max(departs) < 1300.0
    times = re.compile(r'(depart|until)="[0-9.]+"')
    assert times.sub("", late) == times.sub("", xml)
