"""Mining rules on hand-made logs: for every scenario type, a case that must be tagged and one
that must not. Tracks are driven along real lanes of the small netconvert networks of
tests/netfixtures.py; the expected start steps are worked out by hand in each test."""

from __future__ import annotations

import math
from pathlib import Path

import netfixtures
import numpy as np
import pandas as pd
import pytest
import sumolib

from mbappe.types import AgentKind
from sumo_scenarios import schema
from sumo_scenarios.mining import (
    LogData,
    MinedWindow,
    mine_log,
)

DT = 0.1
CAR_LENGTH = 4.5


# ---------------------------------------------------------------------------------------------
# building logs by hand
# ---------------------------------------------------------------------------------------------


def lane_path(net_file: str, lanes: list[str]) -> list[str]:
    """``lanes`` (normal lanes in driving order) with the junction internal lanes between them."""
    net = sumolib.net.readNet(net_file, withInternal=True)
    path = [lanes[0]]
    for from_id, to_id in zip(lanes[:-1], lanes[1:], strict=True):
        lane = net.getLane(from_id)
        via = next(c.getViaLaneID() for c in lane.getOutgoing() if c.getToLane().getID() == to_id)
        while via:
            path.append(via)
            via = next((c.getViaLaneID() for c in net.getLane(via).getOutgoing()), "")
        path.append(to_id)
    return path


def drive(
    net_file: str,
    lanes: list[str],
    speeds,
    start_pos: float = 0.0,
    first_step: int = 0,
    length: float = CAR_LENGTH,
    obj_id: str = "ego",
    kind: int = int(AgentKind.VEHICLE),
    through_junctions: bool = True,
) -> pd.DataFrame:
    """The rows of one object driving ``lanes`` (through the internal lanes between them unless
    ``through_junctions`` is False) with speed ``speeds[i]`` at step ``first_step + i``; lane_pos
    is the front bumper, x/y the box centre on the lane centreline."""
    net = sumolib.net.readNet(net_file, withInternal=True)
    path = lane_path(net_file, lanes) if through_junctions else list(lanes)
    speeds = np.asarray(speeds, dtype=np.float64)
    rows, index, pos = [], 0, float(start_pos)
    for i, speed in enumerate(speeds):
        if i > 0:
            pos += speed * DT
        while pos > net.getLane(path[index]).getLength() and index + 1 < len(path):
            pos -= net.getLane(path[index]).getLength()
            index += 1
        lane = net.getLane(path[index])
        shape = lane.getShape()
        centre = max(pos - length / 2, 0.0)
        x, y = sumolib.geomhelper.positionAtShapeOffset(shape, centre)
        ahead = sumolib.geomhelper.positionAtShapeOffset(shape, min(centre + 0.5, lane.getLength()))
        behind = sumolib.geomhelper.positionAtShapeOffset(shape, max(centre - 0.5, 0.0))
        heading = math.atan2(ahead[1] - behind[1], ahead[0] - behind[0])
        accel = 0.0 if i == 0 else (speed - speeds[i - 1]) / DT
        rows.append(
            (
                first_step + i,
                obj_id,
                kind,
                x,
                y,
                heading,
                speed,
                accel,
                length,
                1.8,
                lane.getID(),
                lane.getEdge().getID(),
                pos,
            )
        )
    return pd.DataFrame(rows, columns=list(schema.OBJECT_COLUMNS))


def standing(
    obj_id: str,
    steps: range,
    x: float,
    y: float,
    lane: str,
    edge: str,
    lane_pos: float,
    length: float = CAR_LENGTH,
    kind: int = int(AgentKind.VEHICLE),
    heading: float = 0.0,
) -> pd.DataFrame:
    """An object standing still at one place over ``steps``."""
    return pd.DataFrame(
        {
            "step": list(steps),
            "id": obj_id,
            "kind": kind,
            "x": x,
            "y": y,
            "heading": heading,
            "speed": 0.0,
            "accel": 0.0,
            "length": length,
            "width": 1.8,
            "lane": lane,
            "edge": edge,
            "lane_pos": lane_pos,
        }
    )


def shifted(
    frame: pd.DataFrame,
    obj_id: str,
    ahead: float,
    right: float = 0.0,
    lane: str | None = None,
    length: float = CAR_LENGTH,
) -> pd.DataFrame:
    """A copy of an eastbound track ``ahead`` m further along x and ``right`` m to the south."""
    other = frame.copy()
    other["id"] = obj_id
    other["x"] += ahead
    other["y"] -= right
    other["lane_pos"] += ahead + (length - CAR_LENGTH) / 2
    other["length"] = length
    if lane is not None:
        other["lane"] = lane
    return other


def make_log(
    net_file: str,
    *frames: pd.DataFrame,
    vclass: dict[str, str] | None = None,
    stopping_places: pd.DataFrame | None = None,
) -> LogData:
    objects = pd.concat(frames, ignore_index=True).sort_values(["step", "id"], ignore_index=True)
    vclass = vclass or {}
    agents = []
    for obj_id, track in objects.groupby("id", sort=True):
        kind = int(track["kind"].iloc[0])
        default = {int(AgentKind.PEDESTRIAN): "pedestrian", int(AgentKind.BICYCLE): "bicycle"}.get(
            kind, "passenger"
        )
        agents.append(
            {
                "id": obj_id,
                "kind": kind,
                "vclass": vclass.get(obj_id, default),
                "type_id": "t",
                "length": float(track["length"].iloc[0]),
                "width": 1.8,
                "route": list(dict.fromkeys(track["edge"])),
                "first_step": int(track["step"].min()),
                "last_step": int(track["step"].max()),
            }
        )
    if stopping_places is None:
        stopping_places = pd.DataFrame(columns=["id", "kind", "lane", "start_pos", "end_pos"])
    return LogData(
        "log",
        "map",
        Path(net_file),
        objects,
        pd.DataFrame(agents),
        pd.DataFrame(columns=list(schema.LIGHT_COLUMNS)),
        stopping_places,
    )


def of_type(windows: list[MinedWindow], scenario_type: str, ego_id: str = "ego") -> list[MinedWindow]:
    return [w for w in windows if w.scenario_type == scenario_type and w.ego_id == ego_id]


def ramp(*pieces: tuple[float, float, int]) -> np.ndarray:
    """Speeds: each piece (from, to, steps) is a linear ramp over that many steps."""
    return np.concatenate([np.linspace(a, b, n) for a, b, n in pieces])


@pytest.fixture(scope="module")
def long_two_lane_net(tmp_path_factory) -> str:
    """Two lanes E0_0 (y=-1.6) / E0_1 (y=-4.8), 600 m."""
    return netfixtures.two_lane_road(
        tmp_path_factory.mktemp("mining_nets"), length=600.0, name="two_lane_600"
    )


@pytest.fixture(scope="module")
def three_lane_net(tmp_path_factory) -> str:
    """Three lanes E0_0 (y=-1.6), E0_1 (y=-4.8), E0_2 (y=-8.0), 400 m."""
    return netfixtures.straight_road(
        tmp_path_factory.mktemp("mining_nets"), length=400.0, lanes=3, name="three_lane"
    )


@pytest.fixture(scope="module")
def long_curve_net(tmp_path_factory) -> str:
    """100 m approach -> quarter circle of radius 50 (lane at 51.6 m from the centre) -> 100 m exit."""
    return netfixtures.curve(tmp_path_factory.mktemp("mining_nets"), lead_length=100.0, name="curve_long")


# ---------------------------------------------------------------------------------------------
# speed types
# ---------------------------------------------------------------------------------------------


def test_high_speed_lone_vehicle_gives_exactly_one_window(straight_net):
    # 10 m/s for 50 steps (50 m), then 15 m/s for 150 steps (225 m): 275 m of the 300 m lane.
    ego = drive(straight_net, ["E0_0"], ramp((10, 10, 50), (15, 15, 150)), start_pos=5.0)
    windows = mine_log(make_log(straight_net, ego))
    # Onset of speed > 13.9 at step 50 -> start 20 (history 0..19 logged, window 20..170 logged).
    assert windows == [MinedWindow("ego", 20, "high_magnitude_speed", ("high_magnitude_speed",), ("E0",))]


def test_moderate_speed_is_neither_high_nor_low(straight_net):
    ego = drive(straight_net, ["E0_0"], ramp((10, 10, 50), (12, 12, 150)), start_pos=5.0)
    assert mine_log(make_log(straight_net, ego)) == []


def test_high_speed_shorter_than_5_s_is_not_tagged(straight_net):
    # 4.9 s above 13.9 m/s, then back to 12 m/s.
    ego = drive(straight_net, ["E0_0"], ramp((10, 10, 50), (15, 15, 49), (12, 12, 100)), start_pos=5.0)
    assert mine_log(make_log(straight_net, ego)) == []


def test_low_speed(straight_net):
    ego = drive(straight_net, ["E0_0"], ramp((2, 2, 50), (0.8, 0.8, 150)), start_pos=5.0)
    windows = mine_log(make_log(straight_net, ego))
    # Onset of 0.3 <= v <= 1.2 at step 50 -> start 20.
    assert [(w.scenario_type, w.start_step) for w in windows] == [("low_magnitude_speed", 20)]


def test_speed_just_above_low_band_is_not_low(straight_net):
    ego = drive(straight_net, ["E0_0"], ramp((2, 2, 50), (1.5, 1.5, 150)), start_pos=5.0)
    assert of_type(mine_log(make_log(straight_net, ego)), "low_magnitude_speed") == []


# ---------------------------------------------------------------------------------------------
# junction connections
# ---------------------------------------------------------------------------------------------


def _turn(junction_net, to_lane: str, through_junctions: bool = True):
    # 6 m/s from 20 m along west_in_1 (about 72 m long): reaches the junction after ~12 s.
    ego = drive(
        junction_net,
        ["west_in_1", to_lane],
        np.full(300, 6.0),
        start_pos=20.0,
        through_junctions=through_junctions,
    )
    return ego, mine_log(make_log(junction_net, ego))


def _entry_step(track: pd.DataFrame) -> int:
    """First step off west_in_1."""
    return int(track.loc[track["lane"] != "west_in_1", "step"].iloc[0])


@pytest.mark.parametrize(
    "to_lane, expected, not_expected",
    [
        (
            "north_out_1",
            "starting_left_turn",
            ("starting_right_turn", "starting_straight_traffic_light_intersection_traversal"),
        ),
        (
            "south_out_1",
            "starting_right_turn",
            ("starting_left_turn", "starting_straight_traffic_light_intersection_traversal"),
        ),
        (
            "east_out_1",
            "starting_straight_traffic_light_intersection_traversal",
            ("starting_left_turn", "starting_right_turn"),
        ),
    ],
)
def test_junction_direction_from_the_connection(junction_net, to_lane, expected, not_expected):
    ego, windows = _turn(junction_net, to_lane)
    mined = of_type(windows, expected)
    assert [w.start_step for w in mined] == [_entry_step(ego) - 30]
    assert expected in mined[0].types
    assert all(of_type(windows, other) == [] for other in not_expected)
    assert mined[0].route_edges == ("west_in", to_lane.rsplit("_", 1)[0])  # internal edges left out


def test_the_left_turn_entry_step_is_worked_out_by_hand(junction_net):
    ego, windows = _turn(junction_net, "north_out_1")
    lane_length = sumolib.net.readNet(junction_net).getLane("west_in_1").getLength()
    # pos = 20 + 0.6 * i exceeds the lane length at the first i > (L - 20) / 0.6.
    entry = math.floor((lane_length - 20.0) / 0.6) + 1
    assert _entry_step(ego) == entry
    assert of_type(windows, "starting_left_turn")[0].start_step == entry - 30


def test_turn_found_when_the_log_skips_the_internal_lanes(junction_net):
    ego, windows = _turn(junction_net, "north_out_1", through_junctions=False)
    assert not ego["lane"].str.startswith(":").any()
    assert [w.start_step for w in of_type(windows, "starting_left_turn")] == [_entry_step(ego) - 30]


def test_straight_through_unsignalised_junction_is_not_traffic_light_traversal(t_junction_net):
    ego = drive(t_junction_net, ["west_in_0", "east_out_0"], np.full(300, 6.0), start_pos=20.0)
    windows = mine_log(make_log(t_junction_net, ego))
    assert of_type(windows, "starting_straight_traffic_light_intersection_traversal") == []
    assert of_type(windows, "starting_left_turn") == [] and of_type(windows, "starting_right_turn") == []


def test_left_turn_at_unsignalised_t(t_junction_net):
    ego = drive(t_junction_net, ["south_in_0", "west_out_0"], np.full(300, 6.0), start_pos=20.0)
    windows = mine_log(make_log(t_junction_net, ego))
    entry = int(ego.loc[ego["lane"] != "south_in_0", "step"].iloc[0])
    assert [w.start_step for w in of_type(windows, "starting_left_turn")] == [entry - 30]


# ---------------------------------------------------------------------------------------------
# leading vehicles
# ---------------------------------------------------------------------------------------------


def _stopping_pair(net, gap: float):
    # Both at 10 m/s for 60 steps, then -2 m/s^2 (0.2 m/s per step) to a stop, then standing.
    speeds = np.concatenate([np.full(60, 10.0), np.maximum(10.0 - 0.2 * np.arange(1, 181), 0.0)])
    ego = drive(net, ["E0_0"], speeds, start_pos=5.0)
    lead = drive(net, ["E0_0"], speeds, start_pos=5.0 + gap + CAR_LENGTH, obj_id="lead")
    return make_log(net, ego, lead)


def test_stopping_with_lead(straight_net):
    windows = mine_log(_stopping_pair(straight_net, gap=10.0))
    # v(i) = 10 - 0.2 (i - 59) for i >= 60 is < 0.3 first at i = 108 (0.2) -> start 78.
    mined = of_type(windows, "stopping_with_lead")
    assert [w.start_step for w in mined] == [78]
    assert "following_lane_with_lead" in mined[0].types
    assert of_type(windows, "stopping_with_lead", "lead") == []  # the leader stops with nobody ahead


def test_stopping_with_lead_too_far(straight_net):
    assert of_type(mine_log(_stopping_pair(straight_net, gap=16.0)), "stopping_with_lead") == []


def test_stopping_alone_is_not_stopping_with_lead(straight_net):
    log = _stopping_pair(straight_net, gap=10.0)
    log.objects = log.objects[log.objects["id"] == "ego"]
    assert of_type(mine_log(log), "stopping_with_lead") == []


def _behind(net, lead_length: float, gap: float):
    ego = drive(net, ["E0_0"], np.full(250, 8.0), start_pos=5.0)
    lead = shifted(ego, "lead", ahead=gap + (CAR_LENGTH + lead_length) / 2, length=lead_length)
    lead = lead[lead["step"] >= 60]  # appears at step 60: the event has 6 s of history
    return make_log(net, ego, lead, vclass={"lead": "truck"})


def test_behind_long_vehicle(straight_net):
    windows = mine_log(_behind(straight_net, lead_length=12.0, gap=10.0))
    assert [w.start_step for w in of_type(windows, "behind_long_vehicle")] == [30]
    assert [w.start_step for w in of_type(windows, "following_lane_with_lead")] == [30]


def test_behind_a_car_is_not_behind_long_vehicle(straight_net):
    windows = mine_log(_behind(straight_net, lead_length=5.0, gap=10.0))
    assert of_type(windows, "behind_long_vehicle") == []
    assert [w.start_step for w in of_type(windows, "following_lane_with_lead")] == [30]


def test_long_vehicle_too_far(straight_net):
    windows = mine_log(_behind(straight_net, lead_length=12.0, gap=21.0))
    assert (
        of_type(windows, "behind_long_vehicle") == [] and of_type(windows, "following_lane_with_lead") == []
    )


def test_following_needs_speed(straight_net):
    ego = drive(straight_net, ["E0_0"], np.full(250, 3.0), start_pos=5.0)
    lead = shifted(ego, "lead", ahead=10.0)
    lead = lead[lead["step"] >= 60]
    assert of_type(mine_log(make_log(straight_net, ego, lead)), "following_lane_with_lead") == []


def test_long_vehicle_ahead_beyond_the_junction(junction_net):
    # A 12 m truck stands on east_out_1 with its front at 13 m (rear at 1 m). The ego drives
    # west_in_1 (length L) at 5 m/s from 10 m; from west_in_1 the gap is (L - pos) + len(:C_10_0) + 1,
    # within 20 m once pos >= L + len + 1 - 20.
    net = sumolib.net.readNet(junction_net, withInternal=True)
    lane_length = net.getLane("west_in_1").getLength()
    internal = lane_path(junction_net, ["west_in_1", "east_out_1"])[1:-1]
    assert internal == [":C_10_0"]
    internal_length = net.getLane(":C_10_0").getLength()
    ego = drive(junction_net, ["west_in_1", "east_out_1"], np.full(320, 5.0), start_pos=10.0)
    x, y = sumolib.geomhelper.positionAtShapeOffset(net.getLane("east_out_1").getShape(), 7.0)
    truck = standing("truck", range(0, 320), x, y, "east_out_1", "east_out", 13.0, length=12.0)
    windows = mine_log(make_log(junction_net, ego, truck, vclass={"truck": "truck"}))
    threshold_pos = lane_length + internal_length + 1.0 - 20.0
    onset = math.ceil((threshold_pos - 10.0) / 0.5)
    assert [w.start_step for w in of_type(windows, "behind_long_vehicle")] == [onset - 30]


def test_leader_on_another_lane_is_no_leader(two_lane_net):
    ego = drive(two_lane_net, ["E0_0"], np.full(250, 8.0), start_pos=5.0)
    beside = shifted(ego, "truck", ahead=15.0, right=3.2, lane="E0_1", length=12.0)
    beside = beside[beside["step"] >= 60]
    windows = mine_log(make_log(two_lane_net, ego, beside, vclass={"truck": "truck"}))
    assert (
        of_type(windows, "behind_long_vehicle") == [] and of_type(windows, "following_lane_with_lead") == []
    )
