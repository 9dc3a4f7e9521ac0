"""Explaining one MBAPPE tick: the tree as JSON, the explored branches over the map (the paper's
Figure 1) and the decision tree (Figure 5)."""

from mbappe.explain.export import tree_to_dict, write_tree_json
from mbappe.explain.plots import plot_birdseye, plot_decision_tree, write_explanation

__all__ = ["plot_birdseye", "plot_decision_tree", "tree_to_dict", "write_explanation", "write_tree_json"]
