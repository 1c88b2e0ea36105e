"""The plots: bars.png (one panel per metric) and scatter.png (success against exposure), the paper's Table I
as open markers."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from actors.evaluate.stats import METRICS, MethodSummary
from actors.evaluate.tables import PAPER_SOURCE, Reference, method_label


def save_figure(fig: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp)
    os.replace(tmp, path)


def plot_bars(summaries: Sequence[MethodSummary], reference: Reference, path: Path) -> None:
    """One panel per metric: our means with interval error bars, the paper's Table I as open diamonds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = 4
    nrows = math.ceil(len(METRICS) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4 * ncols, 3.2 * nrows), dpi=100, squeeze=False)
    names = [method_label(s) for s in summaries]
    x = np.arange(len(names))
    for ax, m in zip(axes.flat, METRICS, strict=False):
        mean = np.array([s.metrics[m.key].mean for s in summaries]) * m.scale
        lo = np.array([s.metrics[m.key].lo for s in summaries]) * m.scale
        hi = np.array([s.metrics[m.key].hi for s in summaries]) * m.scale
        err = np.nan_to_num(np.stack([mean - lo, hi - mean]), nan=0.0).clip(min=0)
        ax.bar(x, np.nan_to_num(mean), yerr=err, capsize=3, color="tab:blue", alpha=0.8, label="ours: mean, interval")
        if m.paper_column:
            paper = [reference.get(n, {}).get(PAPER_SOURCE, {}).get(m.key, math.nan) * m.scale for n in names]
            ax.scatter(x, paper, marker="D", facecolors="none", edgecolors="k", zorder=5, label="paper Table I")
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        ax.set_title(m.label, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    spare = list(axes.flat)[len(METRICS):]
    for ax in spare:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        (spare[0] if spare else axes.flat[0]).legend(handles, labels, loc="center")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_scatter(summaries: Sequence[MethodSummary], reference: Reference, path: Path) -> None:
    """Success rate against exposure, one point per method with both intervals; the paper's as open markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, s in enumerate(summaries):
        c = colors[i % len(colors)]
        sx, sy = s.metrics["exposure"], s.metrics["success"]
        xerr = np.nan_to_num([[sx.mean - sx.lo], [sx.hi - sx.mean]]).clip(min=0)
        yerr = np.nan_to_num([[sy.mean - sy.lo], [sy.hi - sy.mean]]).clip(min=0)
        ax.errorbar(sx.mean, sy.mean, xerr=xerr, yerr=yerr, fmt="o", color=c, capsize=3, label=method_label(s))
        paper = reference.get(s.method, {}).get(PAPER_SOURCE)
        if paper:
            ax.scatter(paper["exposure"], paper["success"], marker="D", facecolors="none", edgecolors=c)
            ax.annotate("paper", (paper["exposure"], paper["success"]), fontsize=7, color=c, xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("exposure (s)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("success vs exposure (ours: filled, paper Table I: open)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
