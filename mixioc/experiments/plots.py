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


_PANELS = (
    ("the paper's comparison", ("iocfdmq", "iocfod", "iocfod-kernel")),
    ("ignoring labels or the model", ("iocfod", "label-blind", "bc")),
)


def plot_returns(summary: dict, path, bounded: bool = True) -> None:
    """Fig. 1: average return against N, a line per method and mix, shaded +- std over seeds,
    the expert and the random policy as horizontal lines. Two panels: IOCfDMQ against the
    IOCfOD baselines (the paper's figure), and the label-blind and behaviour-cloning
    baselines."""
    lines = summary["lines"]
    colours = {(line["method"], line["suboptimal_fraction"]): plt.cm.tab10(i % 10)
               for i, line in enumerate(lines)}
    refs = summary["references"]
    means = [p["mean"] for line in lines for p in line["points"]]
    low = min(min(means, default=0.0), refs["random"]["mean"]) * 1.08
    figure, panels = plt.subplots(1, 2, figsize=(12, 4.8), dpi=110, sharey=True)
    for axes, (title, methods) in zip(panels, _PANELS, strict=True):
        for line in lines:
            if line["method"] not in methods:
                continue
            n = np.array([p["n_pairs"] for p in line["points"]])
            mean = np.array([p["mean"] for p in line["points"]])
            std = np.array([p["std"] for p in line["points"]])
            colour = colours[(line["method"], line["suboptimal_fraction"])]
            axes.plot(n, mean, linestyle=_STYLE.get(line["method"], "-"), marker="o",
                      markersize=3, color=colour, label=line["label"])
            axes.fill_between(n, mean - std, mean + std, color=colour, alpha=0.12,
                              linewidth=0)
        for name, colour in (("expert", "black"), ("random", "grey")):
            axes.axhline(refs[name]["mean"], color=colour, linewidth=1.0, linestyle="--",
                         label=f"{name} ({refs[name]['mean']:.1f})")
        axes.set_xscale("log")
        axes.set_xlabel("demonstrated state-control pairs N")
        axes.set_title(title, fontsize=10)
        axes.set_ylim(low, 0.0)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7, loc="lower right")
    panels[0].set_ylabel(f"average return ({summary['episodes']} test episodes)")
    task = "bounded torque" if bounded else "unbounded torque"
    figure.suptitle(f"Pendulum ({task}), sub-optimal pairs by {summary['mode']}: mean ± std "
                    f"over {len(summary['seeds'])} seeds", fontsize=11)
    figure.tight_layout()
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png")
    plt.close(figure)


def _save(figure, path) -> None:
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png")
    plt.close(figure)


def plot_dynamics_error(summary: dict, path) -> None:
    """Fig. 2a: the dynamic network's next-state L2 error against N, a line per sub-optimal
    share of the training pairs, on held-out optimal (left) and sub-optimal (right) pairs."""
    figure, panels = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    for axes, which in zip(panels, ("optimal", "suboptimal"), strict=True):
        for i, line in enumerate(summary["dynamics"]):
            n = np.array([p["n_pairs"] for p in line["points"]])
            mean = np.array([p[which + "_mean"] for p in line["points"]])
            std = np.array([p[which + "_std"] for p in line["points"]])
            colour = plt.cm.viridis(i / max(1, len(summary["dynamics"]) - 1))
            axes.plot(n, mean, marker="o", markersize=3, color=colour,
                      label=f"{line['suboptimal_fraction']:.0%} sub-optimal")
            axes.fill_between(n, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
        axes.set_xlabel("training pairs N")
        axes.set_title(f"test on held-out {which.replace('sub', 'sub-')} pairs", fontsize=10)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    panels[0].set_ylabel("next-state L2 error")
    figure.suptitle(f"{summary['task']}: dynamic network prediction error, mean ± std over "
                    f"{len(summary['seeds'])} seeds", fontsize=11)
    figure.tight_layout()
    _save(figure, path)


def plot_mujoco_returns(summary: dict, path) -> None:
    """Fig. 2b: average return against N (log scale), a line per method and mix, shaded
    +- std over seeds, with the expert and the random policy as horizontal lines."""
    figure, axes = plt.subplots(figsize=(7.5, 4.8), dpi=110)
    refs = summary["references"]
    for i, line in enumerate(summary["lines"]):
        n = np.array([p["n_pairs"] for p in line["points"]])
        mean = np.array([p["mean"] for p in line["points"]])
        std = np.array([p["std"] for p in line["points"]])
        colour = plt.cm.tab10(i % 10)
        axes.plot(n, mean, linestyle=_STYLE.get(line["method"], "-"), marker="o", markersize=3,
                  color=colour, label=line["label"])
        axes.fill_between(n, mean - std, mean + std, color=colour, alpha=0.12, linewidth=0)
    for name, colour in (("expert", "black"), ("random", "grey")):
        axes.axhline(refs[name]["mean"], color=colour, linewidth=1.0, linestyle="--",
                     label=f"{name} ({refs[name]['mean']:.0f})")
    axes.set_xscale("log")
    axes.set_xlabel("demonstrated pairs N")
    axes.set_ylabel(f"average return ({summary['episodes']} test episodes)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="upper left")
    axes.set_title(f"{summary['task']}: learned dynamics, mean ± std over "
                   f"{len(summary['seeds'])} seeds", fontsize=11)
    figure.tight_layout()
    _save(figure, path)
