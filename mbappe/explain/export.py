"""The tree of one tick as plain JSON: per node its time, action, P, N, Q, reward parts and the
cause that ended the branch (collision, collision_static, offroad, offroute, horizon or '')."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mbappe.mcts.actions import ACCELERATIONS, DECISION_TIME, NUM_STEER, STEERINGS
from mbappe.mcts.search import CAUSE_NAMES, TERM_NAMES
from mbappe.mcts.tree import Tree


def tree_to_dict(tree: Tree, visited_only: bool = False, meta: dict | None = None) -> dict:
    """``nodes``: one record per node (the root first); ``chosen``: node ids of the chosen path.
    ``time`` is the end of the node's 1 s segment (the root: 0); ``action`` the (a m/s^2,
    delta rad) held over that segment; ``P``/``N``/``Q`` of the edge into the node."""
    chosen = set(int(n) for n in tree.chosen)
    steerings = getattr(tree, "steerings", STEERINGS)  # the tick's steering grid
    nodes = []
    for node in range(tree.num_nodes):
        if visited_only and node != 0 and tree.visits[node] == 0:
            continue
        is_root = node == 0
        record = {
            "id": node,
            "parent": int(tree.parent[node]),
            "depth": int(tree.depth[node]),
            "time": round(float(tree.depth[node] * DECISION_TIME), 3),
            "action": None
            if is_root
            else _action(tree, node, steerings),
            "P": round(float(tree.prior[node]), 6),
            "N": int(tree.visits[node]),
            "Q": round(float(tree.q[node]), 6),
            "reward": round(float(tree.reward[node]), 6),
            "terms": {name: round(float(tree.terms[node, k]), 6) for k, name in enumerate(TERM_NAMES)},
            "terminal": CAUSE_NAMES[int(tree.cause[node])],
            "expanded": bool(tree.first_child[node] >= 0),
            "chosen": node in chosen,
            "end_pose": None if is_root else [round(float(v), 3) for v in tree.poses[node, -1]],
        }
        nodes.append(record)
    chosen_depth = int(tree.depth[tree.chosen[-1]]) if tree.chosen.size else 0
    return {
        "meta": dict(meta or {}),
        "simulations": int(tree.simulations),
        # search depth in 1 s decisions: the chosen path's and the deepest node's
        "chosen_depth": chosen_depth,
        "max_depth": int(tree.depth.max()) if tree.num_nodes else 0,
        "num_nodes": int(tree.num_nodes),
        "root_pose": [round(float(v), 3) for v in tree.root_center],
        "chosen": [int(n) for n in tree.chosen],
        "failure_chosen": chosen_failure(tree),
        "nodes": nodes,
    }


def chosen_failure(tree: Tree) -> str | None:
    """When the chosen first decision ends its branch in a failure (a collision, off the road or
    the route) although a child of the root does not fail: one line on what that child's branch
    pays, else None. With ``backup=best`` a failed child is worth its own reward, while a live
    branch sums its rewards over the horizon: the headway / TTC penalty paid in every decision
    beside a car can outweigh leaving the road once (docs/mbappe.md, "Known limits")."""
    if not len(tree.chosen):
        return None
    first = int(tree.chosen[0])
    cause = int(tree.cause[first])
    if cause == 0:
        return None
    live = [int(c) for c in tree.children(0) if tree.cause[c] == 0]
    if not live:
        return None
    best = max(live, key=lambda c: float(tree.q[c]))
    close, rewards, decisions, node = 0.0, 0.0, 0, best
    while True:  # the best live child's own best path: its rewards and what it pays for being close
        close += min(0.0, float(tree.terms[node, 1]))
        rewards += float(tree.reward[node])
        decisions += 1
        kids = tree.children(node)
        if not kids.size:
            break
        node = int(max(kids, key=lambda c: float(tree.q[c])))
    tail = float(tree.q[best]) - rewards
    return (f"chosen: a first decision that ends in {CAUSE_NAMES[cause]} (Q {float(tree.q[first]):.2f}) over "
            f"{len(live)} that do not fail (best Q {float(tree.q[best]):.2f}: {rewards:.2f} over its "
            f"{decisions} searched decisions, {close:.2f} of it for collisions and being close "
            f"(headway / TTC), {tail:.2f} from the tail value of the horizon after them)")


def _action(tree: Tree, node: int, steerings) -> dict:
    """The node's action: (a, delta) held over the segment; with steering_grid=lane the lateral
    offset aimed at and the steering angle the tracking law ended the segment with."""
    action = {"acceleration": float(ACCELERATIONS[tree.action[node] // NUM_STEER])}
    if getattr(tree, "lane_offsets", False):
        action["lateral_offset"] = float(steerings[tree.action[node] % NUM_STEER])
        action["steering"] = round(float(tree.controls[node, -1, 2]), 6)
    else:
        action["steering"] = round(float(steerings[tree.action[node] % NUM_STEER]), 6)
    return action


def write_tree_json(
    tree: Tree, path: str | Path, visited_only: bool = False, meta: dict | None = None
) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = tree_to_dict(tree, visited_only=visited_only, meta=meta)
    path.write_text(json.dumps(data, indent=1, default=_default), encoding="utf-8")
    return path


def _default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value)}")
