"""RoadMap on the hand-made networks of tests/netfixtures.py (values worked out from their XML).

Lane width 3.2 m everywhere: lanes lie right of their edge's node line, lane 0 the rightmost, so
on an edge of n lanes heading east lane i has its centreline at y = -(n - i - 0.5) * 3.2; a
sidewalk (2 m) is lane 0 and the car lane is then at y = -1.6.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import netfixtures
import numpy as np
import pytest

from mbappe.errors import InputFileError, MbappeError
from mbappe.map import RoadMap
from sumo_scenarios.data import BOLOGNA_NET


def test_fixture_nets_are_reproducible(tmp_path):
    first = Path(netfixtures.t_junction(tmp_path / "a")).read_bytes()
    second = Path(netfixtures.t_junction(tmp_path / "b")).read_bytes()
    assert first == second
    assert b"generated on" not in first


# --- records ------------------------------------------------------------------------------------
def test_straight_road_lane_record(straight_net):
    road_map = RoadMap.load(straight_net)
    assert set(road_map.lanes) == {"E0_0"}
    assert road_map.edges == {"E0": ("E0_0",)}
    assert road_map.edge_function == {"E0": ""}
    lane = road_map.lanes["E0_0"]
    assert (lane.width, lane.speed_limit, lane.length, lane.index) == (3.2, 13.89, 300.0, 0)
    np.testing.assert_allclose(lane.shape, [[0.0, -1.6], [300.0, -1.6]])
    assert lane.allows_car and not lane.is_internal and not lane.is_sidewalk
    assert road_map.connections == ()
    assert road_map.bounds == pytest.approx((0.0, -3.2, 300.0, 0.0))
    assert road_map.lane_polygon("E0_0").area == pytest.approx(300.0 * 3.2)


def test_two_lane_road_lanes(two_lane_net):
    road_map = RoadMap.load(two_lane_net)
    assert road_map.edges["E0"] == ("E0_0", "E0_1")
    np.testing.assert_allclose(road_map.lanes["E0_0"].shape[:, 1], [-4.8, -4.8])
    np.testing.assert_allclose(road_map.lanes["E0_1"].shape[:, 1], [-1.6, -1.6])
    found = road_map.lanes_at(np.array([[100.0, -4.8], [100.0, -1.6], [100.0, -3.2], [100.0, 5.0]]))
    assert found == [("E0_0",), ("E0_1",), ("E0_0", "E0_1"), ()]


def test_load_is_cached_per_path_and_mtime(tmp_path):
    net = netfixtures.straight_road(tmp_path)
    first = RoadMap.load(net)
    assert RoadMap.load(str(Path(net).parent / "." / Path(net).name)) is first
    stat = os.stat(net)
    os.utime(net, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    assert RoadMap.load(net) is not first


def test_gzipped_network_loads(tmp_path, straight_net):
    import gzip

    packed = tmp_path / "straight.net.xml.gz"
    packed.write_bytes(gzip.compress(Path(straight_net).read_bytes()))
    assert set(RoadMap.load(str(packed)).lanes) == {"E0_0"}


def test_missing_and_corrupt_files_raise_input_file_error(tmp_path):
    missing = tmp_path / "nothing.net.xml"
    with pytest.raises(InputFileError, match="nothing.net.xml"):
        RoadMap.load(str(missing))
    corrupt = tmp_path / "broken.net.xml"
    corrupt.write_text('<net version="1.20"><edge id="a" from="x"', encoding="utf-8")
    with pytest.raises(InputFileError, match="broken.net.xml"):
        RoadMap.load(str(corrupt))
    empty = tmp_path / "empty.net.xml"
    empty.write_text('<net version="1.20"></net>', encoding="utf-8")
    with pytest.raises(InputFileError, match="no edges"):
        RoadMap.load(str(empty))


# --- drivable area and projection ---------------------------------------------------------------
def test_on_road_is_drivable_and_five_metres_off_is_not(straight_net):
    road_map = RoadMap.load(straight_net)
    points = np.array([[150.0, -1.6], [150.0, 3.4], [150.0, -6.6], [-5.0, -1.6], [299.0, -0.1]])
    np.testing.assert_array_equal(road_map.is_drivable(points), [True, False, False, False, True])
    # Any leading shape is kept: (2, 3, 2) points -> (2, 3).
    assert road_map.is_drivable(points[:2].reshape(1, 2, 2).repeat(3, axis=0)).shape == (3, 2)


def test_distance_outside_the_road_is_zero_on_it_and_exact_off_it(straight_net):
    # The lane E0_0 covers y in [-3.2, 0] for x in [0, 300]: a point 3.4 above the centreline is
    # 1.8 m off, one 5 m beyond the end 5 m off; leading shapes are kept.
    road_map = RoadMap.load(straight_net)
    points = np.array([[150.0, -1.6], [150.0, 1.8], [150.0, -6.6], [-5.0, -1.6]])
    np.testing.assert_allclose(road_map.distance_outside(points), [0.0, 1.8, 3.4, 5.0], atol=1e-9)
    assert road_map.distance_outside(points.reshape(2, 2, 2)).shape == (2, 2)


def test_project_on_straight_road_is_exact(straight_net):
    road_map = RoadMap.load(straight_net)
    projection = road_map.project(np.array([[123.0, -0.6], [50.0, -2.1], [50.0, 20.0]]))
    np.testing.assert_array_equal(projection.lane_id, ["E0_0", "E0_0", ""])
    np.testing.assert_allclose(projection.distance[:2], [1.0, 0.5])
    np.testing.assert_allclose(projection.lateral[:2], [1.0, -0.5])
    np.testing.assert_allclose(projection.s[:2], [123.0, 50.0])
    np.testing.assert_allclose(projection.heading[:2], [0.0, 0.0])
    assert np.isnan(projection.distance[2])
    # Driving west: the only lane heads east, 180 deg off, so it is ignored.
    against = road_map.project(np.array([[123.0, -0.6]]), heading=np.array([math.pi]))
    assert against.lane_id[0] == ""
    along = road_map.project(np.array([[123.0, -0.6]]), heading=np.array([0.3]))
    assert along.lane_id[0] == "E0_0"
    on_lane = road_map.project_on_lane("E0_0", np.array([[310.0, -1.6]]))
    np.testing.assert_allclose([on_lane.distance[0], on_lane.s[0]], [10.0, 300.0])


def test_project_on_curve_follows_the_arc(curve_net):
    road_map = RoadMap.load(curve_net)
    # The arc is centred on (0, 50); its lane lies right of the (left-turning) edge: radius 51.6.
    angle = math.radians(-45.0)
    centre = np.array([0.0, 50.0])
    outside = centre + 55.0 * np.array([math.cos(angle), math.sin(angle)])
    projection = road_map.project(outside[None], lane_ids=["arc_0"])
    assert projection.distance[0] == pytest.approx(3.4, abs=0.05)
    assert projection.lateral[0] == pytest.approx(-3.4, abs=0.05)  # outside of a left turn = right
    assert projection.heading[0] == pytest.approx(math.pi / 4, abs=0.03)
    assert projection.s[0] == pytest.approx(51.6 * math.pi / 4, rel=0.01)


# --- junctions ----------------------------------------------------------------------------------
def test_four_way_connections_have_left_straight_right(junction_net):
    road_map = RoadMap.load(junction_net)
    for arm, (left, straight, right) in {"west": ("north", "east", "south"),
                                         "north": ("east", "south", "west"),
                                         "east": ("south", "west", "north"),
                                         "south": ("west", "north", "east")}.items():
        links = road_map.connections_from(f"{arm}_in_1")  # lane 0 is the sidewalk
        by_direction = {c.direction: c.to_lane for c in links}
        assert by_direction == {"l": f"{left}_out_1", "s": f"{straight}_out_1", "r": f"{right}_out_1"}
        assert all(c.tls_id == "C" and c.junction_id == "C" and c.via_lane.startswith(":C_") for c in links)
    sidewalk = road_map.lanes["west_in_0"]
    assert sidewalk.is_sidewalk and not sidewalk.allows_car
    assert len(road_map.crossings) == 4
    assert all(road_map.lanes[c].is_crossing and not road_map.lanes[c].allows_car for c in road_map.crossings)


def test_tls_links_are_ordered_by_link_index(junction_net):
    road_map = RoadMap.load(junction_net)
    links = road_map.tls_links("C")
    # 12 vehicle links (4 arms x r, s, l) and 4 signalised crossings.
    assert [c.link_index for c in links] == list(range(16))
    vehicle = links[:12]
    # SUMO numbers the links of each incoming lane together, from its rightmost turn to its leftmost.
    assert [c.direction for c in vehicle] == ["r", "s", "l"] * 4
    assert [c.from_lane for c in vehicle[::3]] == ["north_in_1", "east_in_1", "south_in_1", "west_in_1"]
    assert all(road_map.lanes[c.to_lane].is_crossing for c in links[12:])
    assert road_map.tls_links("nope") == ()


def test_internal_lanes_map_back_to_their_connection(junction_net):
    road_map = RoadMap.load(junction_net)
    left = next(c for c in road_map.connections_from("west_in_1") if c.direction == "l")
    chain = road_map.via_chain(left)
    assert chain[0] == left.via_lane and len(chain) == 2  # a left turn waits inside the junction
    assert all(road_map.connection_via(i) == left for i in chain)
    assert road_map.lanes["west_in_1"].successors == tuple(
        c.via_lane for c in road_map.connections_from("west_in_1"))
    assert road_map.lanes[chain[1]].successors == ("north_out_1",)
    assert road_map.connection_via("west_in_1") is None


def test_junction_centre_is_drivable_but_sidewalks_are_not(junction_net):
    road_map = RoadMap.load(junction_net)
    points = np.array([[0.0, 0.0], [-50.0, -1.6], [-50.0, -4.2], [-50.0, 1.6], [-50.0, 6.0]])
    np.testing.assert_array_equal(road_map.is_drivable(points), [True, True, False, True, False])


def test_pedestrian_areas_are_found_only_when_asked(junction_net):
    road_map = RoadMap.load(junction_net)
    # The north-west corner walking area, the west_in sidewalk, the north crossing (y = 5.2).
    points = np.array([[-5.5, 5.5], [-50.0, -4.2], [0.0, 5.2]])
    found = road_map.lanes_at(points, car_only=False)
    assert found[0] == (":C_w0_0",) and found[1] == ("west_in_0",) and ":C_c0_0" in found[2]
    assert road_map.lanes_at(points[:2]) == [(), ()]
    # Sidewalks end at the fringe nodes (+-100 m); the flat fringe walking areas add 1 m.
    assert road_map.bounds == pytest.approx((-101.0, -101.0, 101.0, 101.0))


def test_internal_speed_limit_is_the_max_of_its_ends(tmp_path):
    road_map = RoadMap.load(netfixtures.four_way_junction(tmp_path, minor_speed=8.33))
    links = {c.direction: c for c in road_map.connections_from("north_in_1")}
    assert road_map.speed_limit(links["s"].via_lane) == pytest.approx(8.33)  # north -> south, both minor
    assert road_map.speed_limit(links["r"].via_lane) == pytest.approx(13.89)  # minor -> major west
    assert road_map.lanes[links["r"].via_lane].speed_limit < 8.33  # SUMO's own turn speed is lower
    assert road_map.speed_limit("north_in_1") == pytest.approx(8.33)


# --- routes -------------------------------------------------------------------------------------
def test_route_lanes_include_the_internal_lanes(junction_net):
    road_map = RoadMap.load(junction_net)
    left = next(c for c in road_map.connections_from("west_in_1") if c.direction == "l")
    expected = {"west_in_0", "west_in_1", "north_out_0", "north_out_1", *road_map.via_chain(left)}
    assert road_map.route_lanes(["west_in", "north_out"]) == frozenset(expected)
    with pytest.raises(MbappeError, match="nowhere"):
        road_map.route_lanes(["west_in", "nowhere"])


def _headings(polyline):
    steps = np.diff(polyline, axis=0)
    return np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))


def test_route_centerline_follows_a_left_turn(junction_net):
    road_map = RoadMap.load(junction_net)
    line = road_map.route_centerline(["west_in", "north_out"], np.array([-50.0, -1.0]))
    np.testing.assert_allclose(line[0], [-50.0, -1.6])  # starts at the projection on west_in_1
    np.testing.assert_allclose(line[-1], [1.6, 100.0])  # ends where north_out_1 ends
    spacing = np.linalg.norm(np.diff(line, axis=0), axis=1)
    assert spacing.max() <= 0.5 + 1e-9 and spacing.min() > 0.45
    headings = _headings(line)
    assert headings[0] == pytest.approx(0.0, abs=1e-9)
    assert headings[-1] == pytest.approx(math.pi / 2, abs=1e-9)
    assert np.all(np.diff(headings) >= -1e-9)  # only ever turns left
    assert road_map.is_drivable(line[1:-1]).all()


def test_routes_may_list_internal_edges(junction_net):
    road_map = RoadMap.load(junction_net)
    left = next(c for c in road_map.connections_from("west_in_1") if c.direction == "l")
    internal_edges = [road_map.lanes[i].edge_id for i in road_map.via_chain(left)]
    with_internal = ["west_in", *internal_edges, "north_out"]
    assert road_map.route_lanes(with_internal) == road_map.route_lanes(["west_in", "north_out"])
    start = np.array([-50.0, -1.0])
    np.testing.assert_allclose(road_map.route_centerline(with_internal, start),
                               road_map.route_centerline(["west_in", "north_out"], start))


def test_route_centerline_starting_inside_the_junction(junction_net):
    road_map = RoadMap.load(junction_net)
    right = next(c for c in road_map.connections_from("west_in_1") if c.direction == "r")
    inside = road_map.lanes[right.via_lane].shape[1]
    line = road_map.route_centerline(["west_in", "south_out"], inside)
    np.testing.assert_allclose(line[0], inside, atol=1e-6)
    np.testing.assert_allclose(line[-1], [-1.6, -100.0])
    assert _headings(line)[-1] == pytest.approx(-math.pi / 2, abs=1e-9)


def test_route_centerline_changes_lane_before_a_left_turn(tmp_path):
    # Two lanes per arm, no sidewalks: on west_in lane 0 (y = -4.8) goes right/straight, lane 1
    # (y = -1.6) straight/left, so a left turn from lane 0 must move over before the junction.
    net = netfixtures.four_way_junction(tmp_path, lanes=2, sidewalks=False, crossings=False)
    road_map = RoadMap.load(net)
    assert {c.direction for c in road_map.connections_from("west_in_0")} == {"r", "s"}
    line = road_map.route_centerline(["west_in", "north_out"], np.array([-80.0, -4.8]))
    np.testing.assert_allclose(line[0], [-80.0, -4.8])
    np.testing.assert_allclose(line[-1], [1.6, 100.0])  # north_out_1, reached by west_in_1's left link
    # west_in ends at x = -10.4: the blend runs over the 30 m ending 5 m before that.
    before, after = line[line[:, 0] < -45.7], line[(line[:, 0] > -15.1) & (line[:, 0] < -10.4)]
    np.testing.assert_allclose(before[:, 1], -4.8, atol=1e-6)
    np.testing.assert_allclose(after[:, 1], -1.6, atol=1e-6)
    assert np.linalg.norm(np.diff(line, axis=0), axis=1).max() <= 0.5 + 1e-9


def test_route_centerline_on_two_lanes_keeps_the_nearest_lane(two_lane_net):
    road_map = RoadMap.load(two_lane_net)
    line = road_map.route_centerline(["E0"], np.array([10.0, -5.0]))
    np.testing.assert_allclose(line[[0, -1]], [[10.0, -4.8], [300.0, -4.8]])
    line = road_map.route_centerline(["E0"], np.array([10.0, -2.0]))
    np.testing.assert_allclose(line[[0, -1]], [[10.0, -1.6], [300.0, -1.6]])


# --- the real Bologna network -------------------------------------------------------------------
def test_bologna_loads():
    road_map = RoadMap.load(str(BOLOGNA_NET))  # the project's own copy
    assert len(road_map.lanes) > 500
    assert len(road_map.tls_ids) >= 1
    assert road_map.drivable_area.area > 10_000.0
    car_lanes = [lane for lane in road_map.lanes.values() if lane.allows_car and not lane.is_internal]
    middles = np.array([lane.shape[len(lane.shape) // 2 - 1:len(lane.shape) // 2 + 1].mean(axis=0)
                        for lane in car_lanes])
    assert road_map.is_drivable(middles).all()


# --- raster -------------------------------------------------------------------------------------
def test_raster_drivable_and_lane_index_on_two_lanes(two_lane_net):
    from mbappe.map.raster import MapRaster

    road_map = RoadMap.load(two_lane_net)
    raster = MapRaster(road_map, resolution=0.25, tile_size=50.0)
    # Across a tile border (x = 50), off the road ends (x < 0, x > 300), 5 m off the road.
    points = np.array([[49.9, -4.8], [50.1, -1.6], [-0.2, -1.6], [300.2, -1.6], [150.0, 5.0], [150.0, -11.4]])
    np.testing.assert_array_equal(raster.drivable(points), [True, True, False, False, False, False])
    lane_0, lane_1 = road_map.lane_index["E0_0"], road_map.lane_index["E0_1"]
    np.testing.assert_array_equal(raster.lane_index(points), [lane_0, lane_1, -1, -1, -1, -1])
    assert road_map.lane_ids[lane_0] == "E0_0"
    # Leading shapes are kept, and lookup gives both answers at once.
    drivable, lane_index = raster.lookup(points.reshape(2, 3, 2))
    assert drivable.shape == lane_index.shape == (2, 3) and lane_index.dtype == np.int32
    mask = raster.lanes_mask(["E0_1"])
    np.testing.assert_array_equal(raster.in_lanes(points, mask), [False, True, False, False, False, False])


def test_raster_agrees_with_the_exact_map_around_a_junction(junction_net):
    from mbappe.map.raster import MapRaster

    road_map = RoadMap.load(junction_net)
    raster = MapRaster.of(road_map)
    assert MapRaster.of(road_map) is raster
    rng = np.random.default_rng(3)
    points = rng.uniform(-30.0, 30.0, (5000, 2))
    exact = road_map.is_drivable(points)
    drivable, lane_index = raster.lookup(points)
    # Only cells cut by a polygon edge can differ (their centre is on the other side).
    assert np.mean(drivable == exact) > 0.98
    lanes = road_map.lanes_at(points)
    inside = [k for k, found in enumerate(lanes) if found]
    agrees = np.mean([road_map.lane_ids[lane_index[k]] in lanes[k] for k in inside if lane_index[k] >= 0])
    assert agrees > 0.95
    # The junction centre is drivable; its lane is one of the internal lanes.
    centre = raster.lane_index(np.array([[0.1, 0.1]]))[0]
    assert raster.drivable(np.array([[0.1, 0.1]]))[0]
    assert road_map.lanes[road_map.lane_ids[centre]].is_internal
    # Sidewalks (y = -4.2 on west_in) are not car lanes.
    assert raster.lane_index(np.array([[-50.0, -4.2]]))[0] == -1


def test_t_junction_is_unsignalised_with_turns_from_the_stem(t_junction_net):
    road_map = RoadMap.load(t_junction_net)
    assert road_map.tls_ids == ()
    assert all(c.tls_id == "" and c.link_index == -1 and c.junction_id == "C" for c in road_map.connections)
    from_stem = {c.direction: c.to_lane for c in road_map.connections_from("south_in_0")}
    assert from_stem == {"l": "west_out_0", "r": "east_out_0"}
    from_west = {c.direction: c.to_lane for c in road_map.connections_from("west_in_0")}
    assert from_west == {"s": "east_out_0", "r": "south_out_0"}
    # 3 arms x 2 links, no U-turns.
    assert len(road_map.connections) == 6


def test_network_without_internal_lanes(tmp_path):
    net = netfixtures.four_way_junction(tmp_path, sidewalks=False, crossings=False, internal_links=False)
    road_map = RoadMap.load(net)
    assert not any(lane.is_internal for lane in road_map.lanes.values())
    links = road_map.connections_from("west_in_0")
    assert {c.direction for c in links} == {"l", "s", "r"} and all(c.via_lane == "" for c in links)
    assert set(road_map.lanes["west_in_0"].successors) == {c.to_lane for c in links}
    assert road_map.route_lanes(["west_in", "north_out"]) == frozenset({"west_in_0", "north_out_0"})
    # The centreline bridges the junction straight from lane end to lane start, still on the road.
    line = road_map.route_centerline(["west_in", "north_out"], np.array([-50.0, -1.6]))
    np.testing.assert_allclose(line[[0, -1]], [[-50.0, -1.6], [1.6, 100.0]])
    assert road_map.is_drivable(line[1:-1]).all()


def test_a_route_that_starts_past_the_junction_the_ego_is_in(junction_net):
    """A scenario that starts inside a junction lists the edges after it (its route is mined from
    where the ego goes next). The junction's links into the first edge are on the route, and the
    centreline starts where the ego is: it started 10 m away, at the edge's start, and the
    tree, finding the ego off its route, steered across the junction to get back on it."""
    road_map = RoadMap.load(junction_net)
    right = next(c for c in road_map.connections_from("west_in_1") if c.direction == "r")
    inside = road_map.lanes[right.via_lane].shape[1]
    assert set(road_map.via_chain(right)) <= road_map.route_lanes(["south_out"])
    line = road_map.route_centerline(["south_out"], inside)
    np.testing.assert_allclose(line[0], inside, atol=1e-6)
    np.testing.assert_allclose(line[-1], [-1.6, -100.0])
    # only links into the route's first edge join it, not the junction's others
    straight = next(c for c in road_map.connections_from("west_in_1") if c.direction == "s")
    assert not set(road_map.via_chain(straight)) & road_map.route_lanes(["south_out"])
