"""Report figures (matplotlib, Agg backend): score per scenario type per planner configuration,
and the distribution of each metric."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .aggregate import SHORT_NAMES
from .metrics import METRIC_NAMES


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def score_bars(table: pd.DataFrame, path: Path, by: str = "scenario_type") -> Path:
    """Grouped bars: mean score x100 per ``by`` value (rows), one bar per configuration."""
    plt = _pyplot()
    pivot = 100.0 * table.pivot_table(index=by, columns="config", values="score", aggfunc="mean")
    overall = 100.0 * table.groupby("config")["score"].mean()
    pivot.loc["(all)"] = overall
    groups, configs = list(pivot.index), list(pivot.columns)
    width = 0.8 / max(1, len(configs))
    fig, ax = plt.subplots(figsize=(min(16.0, max(8.0, 0.3 * len(groups) * max(1, len(configs)) + 2)), 6.0))
    positions = np.arange(len(groups))
    for k, config in enumerate(configs):
        ax.bar(positions + (k - (len(configs) - 1) / 2) * width, pivot[config].to_numpy(), width,
               label=config)
    ax.set_xticks(positions)
    ax.set_xticklabels(groups, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("score x100 (mean)")
    ax.set_ylim(0, 125)  # headroom for the legend above the 100 line
    ax.set_title(f"Closed-loop score per {by.replace('_', ' ')}")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", ncol=min(3, max(1, len(configs))))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def metric_distributions(table: pd.DataFrame, path: Path) -> Path:
    """One panel per metric (and the score): histogram of the per-scenario values per config."""
    plt = _pyplot()
    names = [*METRIC_NAMES, "score"]
    columns = 3
    rows = int(np.ceil(len(names) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(12.0, 3.0 * rows))
    bins = np.linspace(0.0, 1.0, 11)
    configs = sorted(table["config"].unique())
    for ax, name in zip(axes.ravel()[:len(names)], names, strict=True):
        data = [table.loc[table["config"] == c, name].dropna().to_numpy() for c in configs]
        ax.hist(data, bins=bins, label=configs)
        ax.set_title(f"{SHORT_NAMES.get(name, 'Score')}: {name}", fontsize=8)
        ax.set_xlim(0, 1)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.suptitle("Per-scenario metric values (failed scenarios count 0)", x=0.01, ha="left")
    fig.legend(handles, labels, loc="upper right", fontsize=8, ncol=min(3, max(1, len(configs))))
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.93))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
