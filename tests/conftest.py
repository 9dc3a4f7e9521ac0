"""Session-wide fixtures: the small hand-made networks of tests/netfixtures.py, each built once.

Each fixture is the path (str) of a .net.xml in a session temporary folder; see the
netfixtures function named in its docstring for ids and coordinates."""

from __future__ import annotations

import netfixtures
import pytest


@pytest.fixture(scope="session")
def net_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("nets")


@pytest.fixture(scope="session")
def straight_net(net_dir) -> str:
    """``netfixtures.straight_road``: edge E0, one lane, (0, 0) -> (300, 0), 13.89 m/s."""
    return netfixtures.straight_road(net_dir)


@pytest.fixture(scope="session")
def two_lane_net(net_dir) -> str:
    """``netfixtures.two_lane_road``: edge E0, lanes E0_0 (rightmost, y=-4.8) and E0_1 (y=-1.6), 300 m."""
    return netfixtures.two_lane_road(net_dir)


@pytest.fixture(scope="session")
def two_way_net(net_dir) -> str:
    """``netfixtures.two_way_road``: E0 east (E0_0 at y=-1.6) and -E0 west (-E0_0 at y=1.6), 300 m."""
    return netfixtures.two_way_road(net_dir)


@pytest.fixture(scope="session")
def junction_net(net_dir) -> str:
    """``netfixtures.four_way_junction``: traffic light C, sidewalks, crossings, one car lane per arm."""
    return netfixtures.four_way_junction(net_dir)


@pytest.fixture(scope="session")
def t_junction_net(net_dir) -> str:
    """``netfixtures.t_junction``: unsignalised priority T, main road west-east, stem from the south."""
    return netfixtures.t_junction(net_dir)


@pytest.fixture(scope="session")
def curve_net(net_dir) -> str:
    """``netfixtures.curve``: approach -> quarter-circle arc (radius 50, left) -> exit."""
    return netfixtures.curve(net_dir)


@pytest.fixture(scope="session")
def smoke_cache(tmp_path_factory):
    """The smoke split built once per session in a temporary cache (~15 s): tests that run
    scenarios need no cache of the machine's (a fresh CI machine has none)."""
    from sumo_scenarios.build import build_split

    cache = tmp_path_factory.mktemp("smoke_cache")
    build_split("smoke", cache, jobs=2)
    return cache
