import numpy as np
import pytest

from mbappe.errors import MbappeError
from mbappe.planning import make_planner, parse_options, resolve_planner_class
from mbappe.types import Trajectory, heading_to_sumo_angle, sumo_angle_to_heading, wrap_angle


def test_sumo_angle_round_trip():
    # SUMO: 0 deg = north, 90 deg = east (clockwise); ours: 0 rad = east, pi/2 = north.
    assert sumo_angle_to_heading(90.0) == pytest.approx(0.0)
    assert sumo_angle_to_heading(0.0) == pytest.approx(np.pi / 2)
    assert sumo_angle_to_heading(180.0) == pytest.approx(-np.pi / 2)
    for angle in (0.0, 45.0, 181.0, 359.0):
        assert heading_to_sumo_angle(sumo_angle_to_heading(angle)) == pytest.approx(angle)


def test_wrap_angle():
    assert wrap_angle(3 * np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi / 2 - 2 * np.pi) == pytest.approx(-np.pi / 2)


def test_parse_options_converts_types():
    assert parse_options(["simulations=128", "prior=both", "c-puct=2.5", "greedy=false"]) == {
        "simulations": 128, "prior": "both", "c_puct": 2.5, "greedy": False}
    with pytest.raises(MbappeError, match="key=value"):
        parse_options(["oops"])


def test_unknown_planner_is_a_clear_error():
    with pytest.raises(MbappeError, match="unknown planner 'nope'"):
        resolve_planner_class("nope")
    with pytest.raises(MbappeError, match="cannot import module"):
        make_planner("no_such_pkg.mod:Cls")


def test_trajectory_validation_rejects_nan_and_bad_shapes():
    t = np.arange(81) * 0.1
    good = Trajectory(t, t.copy(), np.zeros(81), np.zeros(81), np.ones(81))
    good.validate()
    bad = Trajectory(t, t.copy(), np.full(81, np.nan), np.zeros(81), np.ones(81))
    with pytest.raises(ValueError, match="non-finite"):
        bad.validate()
    with pytest.raises(ValueError, match="shape"):
        Trajectory(t, t[:5], np.zeros(81), np.zeros(81), np.ones(81)).validate()
