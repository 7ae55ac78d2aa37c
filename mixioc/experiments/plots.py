"""Figures in the manner of the paper's."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mixioc.core.io import atomic_path  # noqa: E402

_STYLE = {"iocfdmq": "-", "iocfod": "--", "iocfod-kernel": ":", "label-blind": "-.",
          "bc": (0, (1, 1))}


def plot_returns(summary: dict, path, bounded: bool = True) -> None:
    """Fig. 1: average return against N, a line per method and mix, shaded +- std over seeds,
    the expert and the random policy as horizontal lines."""
    figure, axes = plt.subplots(figsize=(7.5, 4.8), dpi=120)
    colours = plt.cm.tab10(np.linspace(0, 1, 10))
    for i, line in enumerate(summary["lines"]):
        n = np.array([p["n_pairs"] for p in line["points"]])
        mean = np.array([p["mean"] for p in line["points"]])
        std = np.array([p["std"] for p in line["points"]])
        colour = colours[i % 10]
        axes.plot(n, mean, linestyle=_STYLE.get(line["method"], "-"), marker="o", markersize=3,
                  color=colour, label=line["label"])
        axes.fill_between(n, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
    refs = summary["references"]
    for name, colour in (("expert", "black"), ("random", "grey")):
        axes.axhline(refs[name]["mean"], color=colour, linewidth=1.2, linestyle="--",
                     label=f"{name} ({refs[name]['mean']:.1f})")
    axes.set_xscale("log")
    axes.set_xlabel("number of demonstrated state-control pairs N")
    axes.set_ylabel(f"average return ({summary['episodes']} episodes)")
    task = "bounded torque" if bounded else "unbounded torque"
    axes.set_title(f"Pendulum ({task}): mean ± std over {len(summary['seeds'])} seeds")
    low = min(refs["random"]["mean"], refs["zero"]["mean"]) * 1.15
    axes.set_ylim(low, max(0.0, refs["expert"]["mean"] * 0.5))
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="lower right", ncol=2)
    figure.tight_layout()
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png")
    plt.close(figure)
