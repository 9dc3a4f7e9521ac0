"""RoadMap on the hand-made networks of tests/netfixtures.py (values worked out from their XML)."""

from __future__ import annotations

from pathlib import Path

import netfixtures


def test_fixture_nets_are_reproducible(tmp_path):
    first = Path(netfixtures.t_junction(tmp_path / "a")).read_bytes()
    second = Path(netfixtures.t_junction(tmp_path / "b")).read_bytes()
    assert first == second
    assert b"generated on" not in first
