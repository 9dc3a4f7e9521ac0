"""The tree search itself, compiled with numba (``cache=True``), one module a stage.

Why numba and not numpy: one tick is 256 simulations, each a short walk down the tree and at most
one expansion that evaluates ~21 children x 10 poses (169 x 10 without the node constraint)
against the drivable raster, the centreline grid and every agent at the matching time. In numpy
each expansion is ~40 small array calls; at ~5 us of call overhead each, 256 expansions alone
cost ~50 ms, above the 30 ms budget before any arithmetic. Compiled, the whole search is one call
with no per-node Python overhead (measured in docs/experiments/2026-12-12-first-build.md).

Layout: a flat tree of preallocated arrays (struct of arrays, ``layout.Nodes``). Node 0 is the
root; the children of a node are contiguous (``first_child`` .. ``first_child + num_children``).
The edge into a node is stored on the node: its action, prior P, visits N, mean return Q, reward
r and its parts. The inputs travel grouped (``layout.Agents``, ``MapArrays``, ``ActionGrid``,
``Nodes`` and the ``fp``/``ip`` parameter vectors), so a stage takes a few structures, not forty
arrays.

Stages (callers import the public names from ``mbappe.mcts.search``):

- ``layout``: the parameter-vector indices (F_*, I_*), state and control columns, reward terms,
  terminal causes, and the grouped structures;
- ``geometry``: raster look-ups, box-against-agents collisions, the nearest centreline, the
  reference-path look-ups;
- ``motion``: one decision's integration (kinematic bicycle, acceleration ramps, the lateral
  tracking law) and ``extend_path``;
- ``tail``: backup=best's value of the rest of the horizon after an unexpanded child;
- ``expand``: a node's allowed actions, the children's priors, and each child's evaluation;
- ``simulate``: ``run_search``: selection, expansion and backup, simulation after simulation;
- ``replay``: ``replay_checks``, the profiling aid of ``mbappe bench planner``.

Caching across modules: numba's ``cache=True`` checks only the source of the function it loads
(numba issue #1833), yet ``run_search``'s cached machine code holds every stage it calls, so an
edit to ``geometry.py`` alone would leave the cached search running the old checks. Importing
the package therefore hashes the stage modules' sources and, when they changed since the caches
were written, empties every stage's cache index (``_flush_stale_caches``): one recompilation,
as when the search was a single file.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba.core.dispatcher import Dispatcher

from mbappe.mcts.kernel import expand, geometry, layout, motion, replay, simulate, tail

STAGES = (layout, geometry, motion, tail, expand, simulate, replay)


def _flush_stale_caches() -> None:
    caches = [
        value._cache
        for module in STAGES
        for value in vars(module).values()
        if isinstance(value, Dispatcher) and value.py_func.__module__ == module.__name__
    ]
    if not caches or caches[0].cache_path is None:
        return  # caching is off (NUMBA_DISABLE_JIT or no cache directory)
    digest = hashlib.sha256(b"".join(Path(module.__file__).read_bytes() for module in STAGES)).hexdigest()
    stamp = Path(caches[0].cache_path) / "kernel-sources.sha256"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    try:
        for cache in caches:
            cache.flush()
        partial = stamp.with_name(f"{stamp.name}.{os.getpid()}")
        partial.write_text(digest)
        os.replace(partial, stamp)
    except OSError:
        pass  # a read-only cache directory: numba does not write there either


_flush_stale_caches()
