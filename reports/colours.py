"""One colour per planner configuration, shared by the run viewer and the report plots.

The rule depends only on the set of labels, never on their order on the command line:
- a log replay configuration (``log_replay...``) is brown (``LOG_REPLAY``); the expert, the
  logged ego drawn by the viewer, is green (``EXPERT``) and no configuration gets it;
- a known planner (``PREFERRED``) gets its own palette slot, any other label the slot its hash
  picks; labels are placed in sorted order and a taken slot passes to the next free one, so two
  configurations of one set never share a colour (up to ``len(PALETTE)``, then it repeats).
"""

from __future__ import annotations

import hashlib

EXPERT = "#2ca02c"
LOG_REPLAY = "#8c564b"
FAILURE = "#d62728"
PALETTE = ("#1f77b4", "#ff7f0e", "#9467bd", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f", "#393b79",
           "#637939", "#ad494a", "#6b6ecf", "#e7969c")
PREFERRED = {"mbappe": 0, "idm": 1, "pdm_closed": 2, "constant_velocity": 3, "urban_driver": 4}


def planner_of(label: str) -> str:
    """'mbappe(k=v) [non-reactive, lqr]' -> 'mbappe'."""
    return str(label).split("(")[0].split(" [")[0].split(" {")[0].split(" @")[0].strip()


def config_colours(labels) -> dict[str, str]:
    """{label: '#rrggbb'} for a set of configuration labels."""
    out: dict[str, str] = {}
    taken: set[int] = set()
    replay_done = False
    rest = []
    for label in sorted(set(map(str, labels))):
        if planner_of(label).startswith("log_replay") and not replay_done:
            out[label] = LOG_REPLAY
            replay_done = True
        else:
            rest.append(label)
    # known planners first, so that an unknown label never pushes a known one off its slot
    rest.sort(key=lambda label: (planner_of(label) not in PREFERRED, label))
    for label in rest:
        planner = planner_of(label)
        if planner in PREFERRED:
            slot = PREFERRED[planner]
        else:
            slot = int(hashlib.sha1(label.encode()).hexdigest(), 16) % len(PALETTE)
        for step in range(len(PALETTE)):
            if (slot + step) % len(PALETTE) not in taken:
                slot = (slot + step) % len(PALETTE)
                break
        taken.add(slot)
        if len(taken) == len(PALETTE):
            taken.clear()
        out[label] = PALETTE[slot]
    return out
