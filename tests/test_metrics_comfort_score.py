"""ego_is_comfortable (Savitzky-Golay signals, each bound just inside / just outside), the score
formula and the CLS-NR / CLS-R label.

Savitzky-Golay filters reproduce polynomials up to their order exactly, so a constant, linear or
quadratic signal gives the hand value everywhere (edges included, scipy's 'interp' mode)."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics_support import EGO_LENGTH, EGO_WIDTH, ego_table

from mbappe.history import SimulationHistory
from mbappe.map import RoadMap
from reports.metrics import (
    METRIC_NAMES,
    RESULT_KEYS,
    closed_loop_score,
    evaluate,
    evaluate_arrays,
    score_name,
)
from reports.metrics.comfort import ego_is_comfortable
from reports.metrics.tracks import ego_track

T = np.arange(51) * 0.1


def comfort(heading=0.0, speed=5.0, acceleration=0.0):
    table = ego_table(np.zeros(T.shape), 0.0, heading=heading, speed=speed, acceleration=acceleration)
    return ego_is_comfortable(ego_track(table, EGO_LENGTH, EGO_WIDTH))


@pytest.mark.parametrize(("accel", "ok"), [(2.39, True), (2.41, False), (-4.04, True), (-4.06, False)])
def test_longitudinal_acceleration_bounds(accel, ok):
    result = comfort(acceleration=accel)
    assert result.extremes["max_lon_accel"] == pytest.approx(accel)
    assert ("lon_accel" not in result.failing_signals) is ok
    assert result.score == (1.0 if ok else 0.0)


@pytest.mark.parametrize(("jerk", "ok"), [(4.12, True), (4.14, False)])
def test_longitudinal_jerk_bound(jerk, ok):
    # a(t) = 0.1 + j t: a linear ramp, its derivative j everywhere.
    result = comfort(acceleration=0.1 + jerk * T)
    assert result.extremes["max_abs_lon_jerk"] == pytest.approx(jerk)
    assert ("lon_jerk" not in result.failing_signals) is ok


@pytest.mark.parametrize(("jerk", "ok"), [(8.36, True), (8.38, False)])
def test_jerk_magnitude_bound(jerk, ok):
    # Straight driving: |a| = a = 0.1 + j t, derivative j.
    result = comfort(acceleration=0.1 + jerk * T)
    assert result.extremes["max_abs_jerk"] == pytest.approx(jerk)
    assert ("jerk" not in result.failing_signals) is ok


@pytest.mark.parametrize(("rate", "ok"), [(0.94, True), (0.96, False)])
def test_yaw_rate_bound(rate, ok):
    result = comfort(heading=rate * T, speed=1.0)
    assert result.extremes["max_abs_yaw_rate"] == pytest.approx(rate)
    assert ("yaw_rate" not in result.failing_signals) is ok


@pytest.mark.parametrize(("accel", "ok"), [(1.92, True), (1.94, False)])
def test_yaw_acceleration_bound(accel, ok):
    result = comfort(heading=0.5 * accel * T**2, speed=0.0)
    assert result.extremes["max_abs_yaw_accel"] == pytest.approx(accel)
    assert ("yaw_accel" not in result.failing_signals) is ok


@pytest.mark.parametrize(("speed", "ok"), [(9.76, True), (9.80, False)])
def test_lateral_acceleration_is_speed_times_yaw_rate(speed, ok):
    # 0.5 rad/s at 9.76 m/s: 4.88 m/s^2 (inside 4.89); at 9.80: 4.90 (outside).
    result = comfort(heading=0.5 * T, speed=speed)
    assert result.extremes["max_abs_lat_accel"] == pytest.approx(0.5 * speed)
    assert ("lat_accel" not in result.failing_signals) is ok


def test_heading_wrap_is_not_a_yaw_spike():
    heading = np.angle(np.exp(1j * (3.0 + 0.3 * T)))  # crosses +pi -> -pi
    result = comfort(heading=heading, speed=1.0)
    assert result.extremes["max_abs_yaw_rate"] == pytest.approx(0.3)


def test_recorded_acceleration_missing_is_derived_from_speed():
    table = ego_table(np.zeros(T.shape), 0.0, speed=3.0 + 2.0 * T).drop(columns=["acceleration"])
    result = ego_is_comfortable(ego_track(table, EGO_LENGTH, EGO_WIDTH))
    assert result.extremes["max_lon_accel"] == pytest.approx(2.0)


# --- score ----------------------------------------------------------------------------------------
def test_score_formula_by_hand():
    metrics = {"no_ego_at_fault_collisions": 0.5, "drivable_area_compliance": 1.0,
               "ego_is_making_progress": 1.0, "driving_direction_compliance": 0.5,
               "ego_progress_along_expert_route": 0.8, "time_to_collision_within_bound": 0.0,
               "speed_limit_compliance": 0.9, "ego_is_comfortable": 1.0}
    # 0.5 * 0.5 * (5*0.8 + 5*0 + 4*0.9 + 2*1) / 16 = 0.25 * 9.6 / 16
    assert closed_loop_score(metrics) == pytest.approx(0.15)
    assert closed_loop_score({**metrics, "drivable_area_compliance": 0.0}) == 0.0


def test_score_name_follows_agents_mode():
    assert score_name("non-reactive") == "CLS-NR" and score_name("reactive") == "CLS-R"


def test_evaluate_a_stored_history(straight_net, tmp_path):
    frames = np.arange(151)
    ego = ego_table(10.0 + 1.0 * frames, -1.6, speed=10.0)
    history = SimulationHistory("s1", "following_lane_with_lead", "straight", straight_net, ("E0",),
                                EGO_LENGTH, EGO_WIDTH, ego, ego.copy(),
                                ego.iloc[:0][["tick"]].assign(id="", kind=0, x=0.0, y=0.0, heading=0.0,
                                                              speed=0.0, length=0.0, width=0.0),
                                agents_mode="reactive")
    loaded = SimulationHistory.load(history.save(tmp_path / "s1"))
    row = evaluate(loaded)  # the map is loaded from the history's net file
    assert set(row) == set(RESULT_KEYS)
    assert all(row[name] == 1.0 for name in METRIC_NAMES)
    assert row["score"] == 1.0 and row["score_name"] == "CLS-R"
    same = evaluate_arrays(ego, ego, None, RoadMap.load(straight_net), ("E0",), EGO_LENGTH, EGO_WIDTH)
    assert same["score"] == 1.0 and same["score_name"] == "CLS-NR"
