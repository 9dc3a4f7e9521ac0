"""The compiled tree search's public names, re-exported from its stages in ``mbappe.mcts.kernel``
(that package's docstring says what each stage does, and why the search is compiled with numba):
the layout constants and grouped structures, ``run_search``, ``extend_path``, the reference-path
and centreline look-ups, and ``replay_checks``.
"""

from __future__ import annotations

from mbappe.mcts.kernel.geometry import centreline, lateral_offset, nearest_ref_global
from mbappe.mcts.kernel.layout import *  # noqa: F403 (the constants and structures)
from mbappe.mcts.kernel.layout import __all__ as _layout_names
from mbappe.mcts.kernel.motion import extend_path
from mbappe.mcts.kernel.replay import replay_checks
from mbappe.mcts.kernel.simulate import run_search

__all__ = [
    *_layout_names,
    "centreline",
    "extend_path",
    "lateral_offset",
    "nearest_ref_global",
    "replay_checks",
    "run_search",
]
