"""Report figures (matplotlib, Agg backend): score per scenario type per planner configuration
(with bootstrap intervals), the distribution of each metric, and when the failures happen."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .aggregate import SHORT_NAMES
from .colours import config_colours
from .metrics import METRIC_NAMES


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def score_bars(table: pd.DataFrame, path: Path, by: str = "scenario_type") -> Path:
    """Grouped bars: mean score x100 per ``by`` value (rows), one bar per configuration, with its
    bootstrap 95 % interval (``reports.stats.bootstrap_ci``) and n per group in the tick label.
    A mean of 0 is drawn as 0 (a labelled line on the axis), a missing one as 'n/a'."""
    from .stats import bootstrap_ci

    plt = _pyplot()
    configs = sorted(table["config"].unique())
    colours = config_colours(configs)
    groups = sorted(table[by].astype(str).unique()) + ["(all)"]
    fig, ax = plt.subplots(figsize=(min(16.0, max(8.0, 0.3 * len(groups) * max(1, len(configs)) + 2)), 6.0))
    width = 0.8 / max(1, len(configs))
    positions = np.arange(len(groups))
    counts = []
    for group in groups:
        rows = table if group == "(all)" else table[table[by].astype(str) == group]
        counts.append(rows.groupby("config").size().max() if len(rows) else 0)
    for k, config in enumerate(configs):
        mine = table[table["config"] == config]
        stats = np.array([bootstrap_ci(100.0 * (mine if g == "(all)" else mine[mine[by].astype(str) == g])[
            "score"].to_numpy(float)) for g in groups])
        x = positions + (k - (len(configs) - 1) / 2) * width
        mean = stats[:, 0]
        # one colour per configuration, the run viewer's (reports/colours.py)
        bars = ax.bar(x, np.nan_to_num(mean), width, label=config, color=colours[config])
        colour = bars.patches[0].get_facecolor() if bars.patches else None
        ok = np.isfinite(mean)
        ax.errorbar(x[ok], mean[ok], yerr=[mean[ok] - stats[ok, 1], stats[ok, 2] - mean[ok]], fmt="none",
                    ecolor="black", elinewidth=0.8, capsize=2)
        for xi, m in zip(x, mean, strict=True):
            if not np.isfinite(m):
                ax.text(xi, 1.0, "n/a", ha="center", va="bottom", fontsize=6, rotation=90)
            elif m == 0.0:  # a zero bar has no height: draw it as a thick line and say 0
                ax.plot([xi - width / 2, xi + width / 2], [0.4, 0.4], color=colour, linewidth=3)
                ax.text(xi, 1.0, "0", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(positions)
    ax.set_xticklabels([f"{g} (n={n})" for g, n in zip(groups, counts, strict=True)], rotation=35, ha="right",
                       fontsize=8)
    ax.set_ylabel("score x100 (mean, bootstrap 95 % interval)")
    ax.set_ylim(0, 125)  # headroom for the legend above the 100 line
    ax.set_title(f"Closed-loop score per {by.replace('_', ' ')}"
                 + (" (one scenario per group: no interval)" if max(counts[:-1], default=0) == 1 else ""))
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", ncol=min(3, max(1, len(configs))))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def study_curve(points: pd.DataFrame, series: str, x: str, path: Path) -> Path:
    """Score x100 (with its bootstrap 95 % interval) over option ``x``, one line per value of
    option ``series`` (``reports.study.curve_table``'s frame), x on a log axis when it doubles."""
    plt = _pyplot()
    values = sorted(points[series].unique(), key=str)
    colours = config_colours(values)
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    xs = sorted(points[x].unique())
    log = len(xs) > 2 and min(xs) > 0
    for k, value in enumerate(values):
        line = points[points[series] == value].sort_values(x)
        error = [line["Score"] - line["Score_low"], line["Score_high"] - line["Score"]]
        # the lines side by side around each x, so that their intervals do not hide each other
        dodge = (k - (len(values) - 1) / 2) * 0.03
        at = line[x] * 2.0 ** dodge if log else line[x] + dodge * (max(xs) - min(xs) or 1.0)
        ax.errorbar(at, line["Score"], yerr=error, marker="o", capsize=3, label=f"{series} {value}",
                    color=colours[value])
    if log:
        ax.set_xscale("log", base=2)
    ax.set_xticks(xs)
    ax.set_xticklabels([f"{v:g}" for v in xs])
    ax.set_xlabel(x.replace("_", " "))
    ax.set_ylabel("score x100 (mean, bootstrap 95 % interval)")
    ax.set_title(f"Score over {x.replace('_', ' ')}, per {series}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


FIRST_FAILURE_COLUMNS = {
    "nc_first_failure_s": "at-fault collision (NC)", "dac_first_failure_s": "off road (DAC)",
    "ddc_first_failure_s": "wrong way (DDC)", "ttc_first_failure_s": "TTC < 0.95 s",
    "slc_first_failure_s": "over the limit (SLC)", "comfort_first_failure_s": "comfort (C)",
}


def first_failures(table: pd.DataFrame, path: Path) -> Path:
    """When in the scenarios each metric first fails: one row per metric, one dot per scenario
    (seconds since the scenario start), one colour per configuration; the count on the right."""
    plt = _pyplot()
    configs = sorted(table["config"].unique())
    colours = config_colours(configs)
    names = list(FIRST_FAILURE_COLUMNS)
    fig, ax = plt.subplots(figsize=(10.0, 1.0 + 0.7 * len(names)))
    band = 0.7 / max(1, len(configs))
    rng = np.random.default_rng(0)
    end = 15.0
    for k, config in enumerate(configs):
        mine = table[table["config"] == config]
        for i, name in enumerate(names):
            times = pd.to_numeric(mine.get(name, pd.Series(dtype=float)), errors="coerce").dropna().to_numpy()
            end = max(end, float(times.max()) if times.size else 0.0)
            y = i + (k - (len(configs) - 1) / 2) * band + rng.uniform(-band / 3, band / 3, times.size)
            ax.scatter(times, y, s=10, color=colours[config], alpha=0.7, label=config if i == 0 else None)
    for i, name in enumerate(names):
        label = ", ".join(
            str(int(pd.to_numeric(table.loc[table["config"] == c, name], errors="coerce").notna().sum()))
            if name in table else "0" for c in configs)
        ax.text(1.01, i, label, transform=ax.get_yaxis_transform(), va="center", fontsize=7)
    ax.set_yticks(np.arange(len(names)))
    ax.set_yticklabels([FIRST_FAILURE_COLUMNS[n] for n in names], fontsize=8)
    ax.set_xlim(0, end)
    ax.invert_yaxis()
    ax.set_xlabel("time of the first failing frame (s since the scenario start)")
    ax.set_title("Where in the scenarios the failures happen (right: scenarios failing, per configuration)",
                 fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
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
        ax.hist(data, bins=bins, label=configs, color=[config_colours(configs)[c] for c in configs])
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
