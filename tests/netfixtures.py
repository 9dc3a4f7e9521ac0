"""The hand-made test networks now live in ``sumo_scenarios.testnets`` (so that installed
benchmarks can build them too); this module keeps the tests' import name."""

from sumo_scenarios.testnets import (  # noqa: F401
    DEFAULT_SPEED,
    curve,
    four_way_junction,
    netconvert_binary,
    straight_road,
    t_junction,
    two_lane_road,
    two_way_road,
)
