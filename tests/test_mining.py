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

from mbappe.errors import InputFileError, MbappeError
from mbappe.types import AgentKind
from sumo_scenarios import schema
from sumo_scenarios.mining import (
    THRESHOLDS,
    LogData,
    MinedWindow,
    MiningThresholds,
    load_net_facts,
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
    # Here the skipped junction is ~10 m wide (one 10 Hz sample never skips that much in SUMO,
    # which is what max_step_jump says): allow the jump to test the connection look-up alone.
    ego = drive(
        junction_net, ["west_in_1", "north_out_1"], np.full(300, 6.0), start_pos=20.0, through_junctions=False
    )
    assert not ego["lane"].str.startswith(":").any()
    windows = mine_log(make_log(junction_net, ego), MiningThresholds(max_step_jump=30.0))
    assert [w.start_step for w in of_type(windows, "starting_left_turn")] == [_entry_step(ego) - 30]
    assert of_type(mine_log(make_log(junction_net, ego)), "starting_left_turn") == []  # a teleport


def test_teleport_splits_the_track(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100])
    jumped = ego["step"] >= 60
    ego.loc[jumped, "x"] += 50.0  # SUMO teleported it 50 m ahead inside the history
    ego.loc[jumped, "lane_pos"] += 50.0
    assert mine_log(make_log(long_two_lane_net, ego)) == []


def test_parked_rows_off_the_road_split_the_track(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100])
    ego.loc[ego["step"].between(180, 190), ["lane", "edge"]] = ""  # in a parking area, off the lane
    assert mine_log(make_log(long_two_lane_net, ego)) == []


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


# ---------------------------------------------------------------------------------------------
# lateral acceleration
# ---------------------------------------------------------------------------------------------


def _curve_windows(net, speed: float):
    ego = drive(net, ["approach_0", "arc_0", "exit_0"], np.full(300, speed), start_pos=5.0)
    return ego, mine_log(make_log(net, ego))


def test_high_lateral_acceleration_on_the_curve(long_curve_net):
    # v^2 / r = 100 / 51.6 = 1.94 m/s^2 > 1.5 on the arc (80.7 m: 8 s at 10 m/s).
    ego, windows = _curve_windows(long_curve_net, 10.0)
    mined = of_type(windows, "high_lateral_acceleration")
    assert len(mined) == 1
    # The event starts about where the centre (2.25 m behind the front) enters the arc; smoothing
    # over 5 steps and the 3-degree shape segments move it by a few steps.
    arc_entry = int(ego.loc[ego["lane"] == "arc_0", "step"].iloc[0]) + 2
    assert abs(mined[0].start_step + 30 - arc_entry) <= 5
    assert mined[0].route_edges == ("approach", "arc", "exit")


def test_gentle_curve_speed_is_not_high_lateral_acceleration(long_curve_net):
    # 36 / 51.6 = 0.70 m/s^2.
    _, windows = _curve_windows(long_curve_net, 6.0)
    assert of_type(windows, "high_lateral_acceleration") == []


def test_lateral_acceleration_shorter_than_1_s_is_not_tagged(long_curve_net):
    # Above 1.5 m/s^2 only while the speed is > 8.8 m/s: a 0.8 s peak of 10 m/s inside the arc.
    speeds = ramp((7, 7, 150), (10, 10, 8), (7, 7, 142))
    ego = drive(long_curve_net, ["approach_0", "arc_0", "exit_0"], speeds, start_pos=5.0)
    assert 150 > ego.loc[ego["lane"] == "arc_0", "step"].iloc[0]
    assert of_type(mine_log(make_log(long_curve_net, ego)), "high_lateral_acceleration") == []


# ---------------------------------------------------------------------------------------------
# lane change, tagging, separation, continuity
# ---------------------------------------------------------------------------------------------


def _lane_change_track(net, change_steps: list[int], n_steps: int = 350, speed: float = 8.0):
    ego = drive(net, ["E0_0"], np.full(n_steps, speed), start_pos=5.0)
    lane_index = np.searchsorted(np.asarray(change_steps), ego["step"].to_numpy(), side="right") % 2
    ego["lane"] = np.where(lane_index == 1, "E0_1", "E0_0")
    ego["y"] = np.where(lane_index == 1, -4.8, -1.6)
    return ego


def test_changing_lane(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100])
    windows = mine_log(make_log(long_two_lane_net, ego))
    assert windows == [MinedWindow("ego", 70, "changing_lane", ("changing_lane",), ("E0",))]


def test_staying_on_the_lane_is_not_changing_lane(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [])
    assert mine_log(make_log(long_two_lane_net, ego)) == []


def test_events_closer_than_15_s_give_one_window(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100, 200])
    assert [w.start_step for w in mine_log(make_log(long_two_lane_net, ego))] == [70]


def test_events_15_s_apart_give_two_windows(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100, 250], n_steps=450, speed=6.0)
    assert [w.start_step for w in mine_log(make_log(long_two_lane_net, ego))] == [70, 220]


def test_gap_in_the_log_drops_the_window(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100])
    ego = ego[(ego["step"] < 60) | (ego["step"] > 62)]  # 3 steps missing inside the 2 s history
    assert mine_log(make_log(long_two_lane_net, ego)) == []
    ego = _lane_change_track(long_two_lane_net, [100])
    ego = ego[ego["step"] <= 219]  # ends one step before start + 150
    assert mine_log(make_log(long_two_lane_net, ego)) == []


def test_window_tagged_with_every_type_active_near_its_start(long_two_lane_net):
    # 10 m/s for 50 steps, then 15 m/s; lane change at step 100.
    ego = drive(long_two_lane_net, ["E0_0"], ramp((10, 10, 50), (15, 15, 250)), start_pos=5.0)
    ego.loc[ego["step"] >= 100, ["lane", "y"]] = ["E0_1", -4.8]
    windows = mine_log(make_log(long_two_lane_net, ego))
    by_type = {w.scenario_type: w for w in windows}
    # High speed: start 20; its tag span [20, 80] misses the lane change at 100.
    assert by_type["high_magnitude_speed"].start_step == 20
    assert by_type["high_magnitude_speed"].types == ("high_magnitude_speed",)
    # Lane change: start 70; high speed is active over [70, 130] -> both, in SCENARIO_TYPES order.
    assert by_type["changing_lane"].start_step == 70
    assert by_type["changing_lane"].types == ("high_magnitude_speed", "changing_lane")
    assert [w.scenario_type for w in windows] == ["changing_lane", "high_magnitude_speed"]


def test_parked_and_non_car_vehicles_are_not_egos(long_two_lane_net):
    ego = _lane_change_track(long_two_lane_net, [100])
    assert mine_log(make_log(long_two_lane_net, ego, vclass={"ego": "bus"})) == []
    parked = standing("ego", range(0, 300), 50.0, -1.6, "E0_0", "E0", 52.25)
    assert mine_log(make_log(long_two_lane_net, parked)) == []


# ---------------------------------------------------------------------------------------------
# stopping places
# ---------------------------------------------------------------------------------------------


def _pickup(net, bus_pos: float | None):
    """A bus stop on E0_0 over [100, 120]; the ego drives E0_1 at 8 m/s from 5 m."""
    places = pd.DataFrame(
        {"id": ["stop"], "kind": ["bus_stop"], "lane": ["E0_0"], "start_pos": [100.0], "end_pos": [120.0]}
    )
    ego = drive(net, ["E0_1"], np.full(300, 8.0), start_pos=5.0)
    frames = [ego]
    if bus_pos is not None:
        frames.append(standing("bus", range(0, 300), bus_pos - 6.0, -1.6, "E0_0", "E0", bus_pos, length=12.0))
    return mine_log(make_log(net, *frames, vclass={"bus": "bus"}, stopping_places=places))


def test_traversing_pickup_dropoff(long_two_lane_net):
    # The ego's front reaches 100 m at step ceil((100 - 5) / 0.8) = 119 -> start 89.
    assert [
        w.start_step for w in of_type(_pickup(long_two_lane_net, 118.0), "traversing_pickup_dropoff")
    ] == [89]


def test_empty_stop_or_bus_elsewhere_is_not_pickup(long_two_lane_net):
    assert of_type(_pickup(long_two_lane_net, None), "traversing_pickup_dropoff") == []
    assert of_type(_pickup(long_two_lane_net, 60.0), "traversing_pickup_dropoff") == []


# ---------------------------------------------------------------------------------------------
# pedestrians on crossings
# ---------------------------------------------------------------------------------------------


def _waiting(junction_net, pedestrian_lane: str, stop_pos: float):
    """The ego drives west_in_1 at 6 m/s and brakes at 2 m/s^2 to stop at ``stop_pos``; a
    pedestrian walks along ``pedestrian_lane`` from step 100."""
    net = sumolib.net.readNet(junction_net, withInternal=True)
    braking = 9.0  # 6^2 / (2 * 2)
    start_pos = stop_pos - braking - 6.0 * 12.0  # 12 s at 6 m/s, then 3 s of braking
    speeds = np.concatenate([np.full(120, 6.0), np.maximum(6.0 - 0.2 * np.arange(1, 181), 0.0)])
    ego = drive(junction_net, ["west_in_1", "east_out_1"], speeds, start_pos=start_pos)
    lane = net.getLane(pedestrian_lane)
    walk = np.minimum(np.arange(200) * 0.1, lane.getLength())
    points = [sumolib.geomhelper.positionAtShapeOffset(lane.getShape(), s) for s in walk]
    walker = pd.DataFrame(
        {
            "step": np.arange(100, 300),
            "id": "walker",
            "kind": int(AgentKind.PEDESTRIAN),
            "x": [p[0] for p in points],
            "y": [p[1] for p in points],
            "heading": -math.pi / 2,
            "speed": 1.0,
            "accel": 0.0,
            "length": 0.5,
            "width": 0.5,
            "lane": pedestrian_lane,
            "edge": lane.getEdge().getID(),
            "lane_pos": walk,
        }
    )
    return ego, mine_log(make_log(junction_net, ego, walker))


def test_waiting_for_pedestrian_on_crossing(junction_net):
    net = sumolib.net.readNet(junction_net)
    stop_pos = net.getLane("west_in_1").getLength() - 1.0
    ego, windows = _waiting(junction_net, ":C_c3_0", stop_pos)  # the crossing over the west arm (x = -5.2)
    mined = of_type(windows, "waiting_for_pedestrian_to_cross")
    # Braking starts at step 120 (accel -2 < -0.5) with the ego centre ~12 m from the crossing;
    # it is within 10 m from then on, and the walker is on the crossing from step 100.
    first_near = int(ego.loc[(ego["step"] >= 120) & (ego["x"] >= -15.2), "step"].iloc[0])
    assert [w.start_step for w in mined] == [first_near - 30]


def test_pedestrian_on_the_sidewalk_is_not_waiting_for_pedestrian(junction_net):
    net = sumolib.net.readNet(junction_net)
    stop_pos = net.getLane("west_in_1").getLength() - 1.0
    _, windows = _waiting(junction_net, "west_in_0", stop_pos)
    assert of_type(windows, "waiting_for_pedestrian_to_cross") == []


def test_stopping_far_from_the_crossing_is_not_waiting_for_pedestrian(junction_net):
    _, windows = _waiting(junction_net, ":C_c3_0", 40.0)
    assert of_type(windows, "waiting_for_pedestrian_to_cross") == []


def test_only_crossings_of_the_ego_path_count(junction_net):
    # The ego goes west -> east and stops inside the junction, front at x = 0 (centre x = -2.25,
    # y = -1.6): the east-arm crossing (x = 5.2) and the north-arm one (y = 5.2) are both within
    # 10 m and ahead; only the east one crosses an edge of its path (east_out).
    net = sumolib.net.readNet(junction_net, withInternal=True)
    stop_pos = net.getLane("west_in_1").getLength() + 7.2
    ego, windows = _waiting(junction_net, ":C_c1_0", stop_pos)
    assert of_type(windows, "waiting_for_pedestrian_to_cross")
    _, windows = _waiting(junction_net, ":C_c0_0", stop_pos)
    assert of_type(windows, "waiting_for_pedestrian_to_cross") == []


def test_crossing_behind_the_ego_does_not_count(junction_net):
    # The walker is on the crossing of the west arm while the ego has passed it going east.
    ego = drive(junction_net, ["west_in_1", "east_out_1"], np.full(300, 6.0), start_pos=60.0)
    ego = ego.assign(accel=-1.0)  # 'slowing' everywhere
    walker = standing(
        "walker", range(0, 300), -5.2, 0.0, ":C_c3_0", ":C_c3", 3.0, kind=int(AgentKind.PEDESTRIAN)
    )
    windows = mine_log(make_log(junction_net, ego, walker))
    for window in of_type(windows, "waiting_for_pedestrian_to_cross"):
        rows = ego[(ego["step"] >= window.start_step + 30) & (ego["step"] < window.start_step + 31)]
        assert (rows["x"] < -5.2).all()  # only before reaching the crossing


# ---------------------------------------------------------------------------------------------
# crowds
# ---------------------------------------------------------------------------------------------


def test_stationary_in_traffic(two_lane_net):
    # 5 m/s for 60 steps, 10 steps of braking to 0 (v < 0.1 first at step 69), then stopped.
    speeds = ramp((5, 5, 60), (4.5, 0, 10), (0, 0, 180))
    ego = drive(two_lane_net, ["E0_0"], speeds, start_pos=5.0)
    x_stop = float(ego["x"].iloc[-1])
    others = [
        standing("ahead", range(0, 250), x_stop + 7.0, -1.6, "E0_0", "E0", 0.0),
        standing("behind", range(0, 250), x_stop - 7.0, -1.6, "E0_0", "E0", 0.0),
        standing("beside", range(0, 250), x_stop, -4.8, "E0_1", "E0", 0.0),
    ]
    for frame in others:
        frame["lane_pos"] = frame["x"] + CAR_LENGTH / 2
    windows = mine_log(make_log(two_lane_net, ego, *others))
    assert [w.start_step for w in of_type(windows, "stationary_in_traffic")] == [69 - 30]
    windows = mine_log(make_log(two_lane_net, ego, *others[:2]))
    assert of_type(windows, "stationary_in_traffic") == []


def _crowd(net, offsets: list[tuple[float, float]]):
    ego = drive(net, ["E0_1"], np.full(250, 5.0), start_pos=5.0)
    frames = [ego]
    for k, (ahead, right) in enumerate(offsets):
        lane = {0.0: "E0_1", 3.2: "E0_0", -3.2: "E0_2"}[right]
        other = shifted(ego, f"n{k}", ahead=ahead, right=right, lane=lane)
        frames.append(other[other["step"] >= 60])
    return mine_log(make_log(net, *frames))


CROWD = [(6.0, 0.0), (-6.0, 0.0), (0.0, 3.2), (0.0, -3.2), (5.0, 3.2), (-5.0, -3.2)]


def test_near_multiple_vehicles(three_lane_net):
    # Six cars within 8 m (centre distances 6, 6, 3.2, 3.2, 5.9, 5.9) from step 60.
    assert [w.start_step for w in of_type(_crowd(three_lane_net, CROWD), "near_multiple_vehicles")] == [30]


def test_five_near_vehicles_are_not_multiple(three_lane_net):
    assert of_type(_crowd(three_lane_net, CROWD[:5]), "near_multiple_vehicles") == []


def test_vehicles_just_beyond_8_m_do_not_count(three_lane_net):
    far = CROWD[:5] + [(8.2, 0.0)]
    assert of_type(_crowd(three_lane_net, far), "near_multiple_vehicles") == []


# ---------------------------------------------------------------------------------------------
# contract details
# ---------------------------------------------------------------------------------------------


def test_thresholds_hold_the_spec_numbers():
    assert THRESHOLDS.event_offset_steps == 30 and THRESHOLDS.scenario_steps == 150
    assert THRESHOLDS.history_steps == 20 and THRESHOLDS.min_event_separation_steps == 150
    assert (THRESHOLDS.high_speed, THRESHOLDS.high_speed_min_steps) == (13.9, 50)
    assert (THRESHOLDS.low_speed_min, THRESHOLDS.low_speed_max, THRESHOLDS.low_speed_min_steps) == (
        0.3,
        1.2,
        30,
    )
    assert (THRESHOLDS.lateral_accel, THRESHOLDS.lateral_accel_min_steps) == (1.5, 10)
    assert (THRESHOLDS.long_vehicle_length, THRESHOLDS.long_vehicle_distance) == (8.0, 20.0)
    assert (THRESHOLDS.stationary_neighbours, THRESHOLDS.stationary_radius) == (3, 15.0)
    assert (THRESHOLDS.near_neighbours, THRESHOLDS.near_radius) == (6, 8.0)
    assert (THRESHOLDS.following_speed, THRESHOLDS.following_lead_distance) == (3.5, 20.0)
    assert THRESHOLDS.stopping_lead_distance == 15.0 and THRESHOLDS.crossing_distance == 10.0
    with pytest.raises(AttributeError):
        THRESHOLDS.high_speed = 1.0  # frozen


def test_thresholds_change_the_result(straight_net):
    ego = drive(straight_net, ["E0_0"], ramp((10, 10, 50), (12, 12, 150)), start_pos=5.0)
    windows = mine_log(make_log(straight_net, ego), MiningThresholds(high_speed=11.0))
    assert [(w.scenario_type, w.start_step) for w in windows] == [("high_magnitude_speed", 20)]


def test_same_log_same_windows_whatever_the_row_order(three_lane_net):
    ego = drive(three_lane_net, ["E0_1"], np.full(250, 5.0), start_pos=5.0)
    lanes = {0.0: "E0_1", 3.2: "E0_0", -3.2: "E0_2"}
    frames = [ego] + [
        shifted(ego, f"n{k}", a, r, lanes[r]).query("step >= 60") for k, (a, r) in enumerate(CROWD)
    ]
    log = make_log(three_lane_net, *frames)
    first = mine_log(log)
    log.objects = log.objects.sample(frac=1.0, random_state=3)
    assert mine_log(log) == first
    keys = [(w.scenario_type, w.start_step, w.ego_id) for w in first]
    assert keys == sorted(keys)
    assert {"near_multiple_vehicles", "following_lane_with_lead"} <= {w.scenario_type for w in first}


def test_missing_or_corrupt_network_names_the_file(tmp_path, straight_net):
    ego = drive(straight_net, ["E0_0"], ramp((10, 10, 50), (15, 15, 150)), start_pos=5.0)
    log = make_log(straight_net, ego)
    log.net_file = tmp_path / "absent.net.xml"
    with pytest.raises(InputFileError, match="absent.net.xml"):
        mine_log(log)
    corrupt = tmp_path / "corrupt.net.xml"
    corrupt.write_text("<net><edge id='a'")
    log.net_file = corrupt
    with pytest.raises(InputFileError, match="corrupt.net.xml"):
        mine_log(log)


def test_missing_columns_is_a_user_error(straight_net):
    ego = drive(straight_net, ["E0_0"], ramp((10, 10, 50), (15, 15, 150)), start_pos=5.0)
    log = make_log(straight_net, ego)
    log.objects = log.objects.drop(columns=["lane_pos"])
    with pytest.raises(MbappeError, match="lane_pos"):
        mine_log(log)


def test_net_facts_of_the_junction(junction_net):
    facts = load_net_facts(junction_net)
    assert facts.connections[("west_in_1", "north_out_1")] == ("l", "C")
    assert facts.connections[("west_in_1", "east_out_1")] == ("s", "C")
    assert facts.via_lanes[":C_9_0"] == ("r", "C")
    assert set(facts.crossing_shape) == {":C_c0", ":C_c1", ":C_c2", ":C_c3"}


def test_overlapping_leader_is_no_leader(straight_net):
    # Centres 2 m apart: gap = 2 - 4.5 = -2.5 m < min_lead_gap (-0.5): no leader, no following.
    ego = drive(straight_net, ["E0_0"], np.full(250, 8.0), start_pos=5.0)
    other = shifted(ego, "other", ahead=2.0).query("step >= 60")
    assert of_type(mine_log(make_log(straight_net, ego, other)), "following_lane_with_lead") == []
    other = shifted(ego, "other", ahead=5.0).query("step >= 60")  # gap 0.5 m: a leader
    assert [
        w.start_step
        for w in of_type(mine_log(make_log(straight_net, ego, other)), "following_lane_with_lead")
    ] == [30]


# ---------------------------------------------------------------------------------------------
# real recorded logs (the recorder of sumo_scenarios.record on two small maps, 150 s each)
# ---------------------------------------------------------------------------------------------


def record_and_load(cache: Path, map_ids: tuple[str, ...], end_s: float, seed: int = 7) -> list[LogData]:
    import json

    from sumo_scenarios.maps import MAP_SPECS, build_map
    from sumo_scenarios.mining_bench import load_log
    from sumo_scenarios.record import record_log

    logs = []
    for map_id in map_ids:
        spec = MAP_SPECS[map_id]
        folder = build_map(spec, cache)
        additional = [folder / f for f in json.loads((folder / "meta.json").read_text())["additional_files"]]
        record_log(
            cache,
            f"{map_id}-{seed}",
            map_id,
            folder / "net.net.xml",
            seed,
            end_s,
            additional_files=additional,
            demand=spec.demand,
            spec=spec,
        )
        logs.append(load_log(cache, f"{map_id}-{seed}"))
    return logs


@pytest.fixture(scope="module")
def recorded_cache(tmp_path_factory):
    cache = tmp_path_factory.mktemp("mining_cache")
    return cache, record_and_load(cache, ("grid_tls_a", "bus_stop_b"), 150.0)


@pytest.fixture(scope="module")
def recorded_logs(recorded_cache):
    return recorded_cache[1]


def test_mining_bench_prints_counts_per_log_and_type(recorded_cache, capsys):
    from sumo_scenarios.mining_bench import main

    cache, logs = recorded_cache
    assert main(["--cache-dir", str(cache)]) == 0
    out = capsys.readouterr().out
    counts = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] in schema.SCENARIO_TYPES:
            counts[parts[0]] = int(parts[1])
    assert set(counts) == set(schema.SCENARIO_TYPES)
    windows = [w for log in logs for w in mine_log(log)]
    assert sum(counts.values()) == len(windows)
    assert counts["starting_left_turn"] == sum(w.scenario_type == "starting_left_turn" for w in windows)
    assert all(log.log_id in out for log in logs)
    assert main(["--cache-dir", str(cache / "nowhere")]) == 1


def test_windows_of_recorded_logs_keep_the_contract(recorded_logs):
    found: set[str] = set()
    for log in recorded_logs:
        windows = mine_log(log)
        assert windows == mine_log(log)
        assert [(w.scenario_type, w.start_step, w.ego_id) for w in windows] == sorted(
            (w.scenario_type, w.start_step, w.ego_id) for w in windows
        )
        net = sumolib.net.readNet(str(log.net_file), withInternal=True)
        agents = log.agents.set_index("id")
        objects = log.objects
        tracks = {
            ego: track.set_index("step")
            for ego, track in objects[objects["id"].isin({w.ego_id for w in windows})].groupby("id")
        }
        last_start: dict[tuple[str, str], int] = {}
        for w in windows:
            found.add(w.scenario_type)
            assert w.scenario_type in w.types
            assert list(w.types) == [t for t in schema.SCENARIO_TYPES if t in w.types]
            assert agents.loc[w.ego_id, "vclass"] in THRESHOLDS.ego_vclasses
            track = tracks[w.ego_id]
            span = track.loc[w.start_step - 20 : w.start_step + 150]
            assert len(span) == 171 and (span["lane"] != "").all()  # logged, on lanes, no gap
            assert w.route_edges and all(net.hasEdge(e) and not e.startswith(":") for e in w.route_edges)
            assert len(set(w.route_edges)) == len(w.route_edges)
            key = (w.ego_id, w.scenario_type)
            assert w.start_step - last_start.get(key, -(10**6)) >= 150
            last_start[key] = w.start_step
            event = track.loc[w.start_step + 30]
            if w.scenario_type == "high_magnitude_speed":
                assert (track.loc[w.start_step + 30 : w.start_step + 79, "speed"] > 13.9).all()
            if w.scenario_type == "changing_lane":
                before = track.loc[w.start_step + 29]
                assert event["edge"] == before["edge"] and event["lane"] != before["lane"]
            if w.scenario_type in ("starting_left_turn", "starting_right_turn"):
                before = track.loc[w.start_step + 29]
                outgoing = net.getLane(before["lane"]).getOutgoing()
                directions = {
                    c.getDirection()
                    for c in outgoing
                    if event["lane"] in (c.getViaLaneID(), c.getToLane().getID())
                }
                assert directions <= ({"l", "L"} if w.scenario_type == "starting_left_turn" else {"r", "R"})
                assert directions
    # 150 s of two small maps already show these types.
    assert {
        "starting_left_turn",
        "starting_right_turn",
        "stopping_with_lead",
        "high_lateral_acceleration",
        "following_lane_with_lead",
    } <= found


@pytest.mark.slow
def test_fifteen_minutes_of_six_families_show_every_type(tmp_path):
    maps = ("grid_tls_b", "junctions_a", "arterial_b", "curvy_b", "highway_b", "bus_stop_b")
    found = {w.scenario_type for log in record_and_load(tmp_path, maps, 900.0) for w in mine_log(log)}
    assert found == set(schema.SCENARIO_TYPES)


def test_other_stopping_place_kinds_are_ignored(long_two_lane_net):
    places = pd.DataFrame(
        {"id": ["works0"], "kind": ["works"], "lane": ["E0_0"], "start_pos": [100.0], "end_pos": [120.0]}
    )
    ego = drive(long_two_lane_net, ["E0_1"], np.full(300, 8.0), start_pos=5.0)
    cone = standing(
        "cone", range(0, 300), 110.0, -1.6, "E0_0", "E0", 110.25, length=0.5, kind=int(AgentKind.STATIC)
    )
    windows = mine_log(make_log(long_two_lane_net, ego, cone, stopping_places=places))
    assert of_type(windows, "traversing_pickup_dropoff") == []
    windows = mine_log(make_log(long_two_lane_net, ego, cone, stopping_places=places.assign(kind="parking")))
    assert [w.start_step for w in of_type(windows, "traversing_pickup_dropoff")] == [89]
