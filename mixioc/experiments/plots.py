"""Figures: a sweep's returns against N (the paper's Fig. 1 and 2b), the dynamics' error (Fig.
2a), performance profiles over several runs, and one fitted model's training curve with its
value and policy over the state box."""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mixioc.core.io import atomic_path  # noqa: E402
from mixioc.core.methods import get_method  # noqa: E402


def _suptitle(figure, text: str) -> None:
    """A figure's title, wrapped so that a long task title is not cut at the edges."""
    figure.suptitle("\n".join(textwrap.wrap(text, 95)), fontsize=11)


def _save(figure, path) -> None:
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png")
    plt.close(figure)


def plot_returns(summary: dict, path, panels=()) -> None:
    """Average return against N, a line per method and mix, shaded +- std over seeds, the
    expert and the random policy as horizontal lines; one panel per (title, methods) of
    `panels` (default one panel of every line)."""
    lines = summary["lines"]
    panels = tuple(panels) or (("", tuple(dict.fromkeys(line["method"] for line in lines))),)
    colours = {(line["method"], line["suboptimal_fraction"]): plt.cm.tab10(i % 10)
               for i, line in enumerate(lines)}
    refs = summary["references"]
    means = [p["mean"] for line in lines for p in line["points"]]
    negative = max(means + [refs["expert"]["mean"]], default=0.0) <= 0.0
    width = 12 if len(panels) > 1 else 7.5
    figure, axes_list = plt.subplots(1, len(panels), figsize=(width, 4.8), dpi=110,
                                     sharey=True, squeeze=False)
    for axes, (title, methods) in zip(axes_list[0], panels, strict=True):
        for line in lines:
            if line["method"] not in methods:
                continue
            n = np.array([p["n_pairs"] for p in line["points"]])
            mean = np.array([p["mean"] for p in line["points"]])
            std = np.array([p["std"] for p in line["points"]])
            colour = colours[(line["method"], line["suboptimal_fraction"])]
            axes.plot(n, mean, linestyle=get_method(line["method"]).plot_style, marker="o",
                      markersize=3, color=colour, label=line["label"])
            axes.fill_between(n, mean - std, mean + std, color=colour, alpha=0.12,
                              linewidth=0)
        for name, colour in (("expert", "black"), ("random", "grey")):
            axes.axhline(refs[name]["mean"], color=colour, linewidth=1.0, linestyle="--",
                         label=f"{name} ({refs[name]['mean']:.1f})")
        axes.set_xscale("log")
        axes.set_xlabel(_axis_label(summary))
        if title:
            axes.set_title(title, fontsize=10)
        if negative:  # returns are costs: the expert near zero, failures far below
            axes.set_ylim(min(min(means, default=0.0), refs["random"]["mean"]) * 1.08, 0.0)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7, loc="lower right" if negative else "upper left")
    axes_list[0][0].set_ylabel(f"average return ({summary['episodes']} test episodes)")
    _suptitle(figure, f"{summary['title']}: mean ± std over {len(summary['seeds'])} seeds")
    figure.tight_layout()
    _save(figure, path)


AXIS_LABELS = {"N": "demonstrated state-control pairs N", "K": "labelled expert episodes K"}
"""The x-axis of the returns and paired figures, by `SweepConfig.axis`."""


def _axis_label(summary: dict) -> str:
    axis = summary.get("axis", "N")
    return AXIS_LABELS.get(axis, axis)


def plot_paired(summary: dict, path) -> None:
    """The paired differences of `summary["paired"]` against N: one panel per baseline, a
    line per mix with its 95% bootstrap interval shaded; above zero the mix is ahead."""
    lines = summary["paired"]
    baselines = list(dict.fromkeys(line["baseline"] for line in lines))
    figure, axes_list = plt.subplots(1, len(baselines), figsize=(5.5 * len(baselines), 4.2),
                                     dpi=110, sharey=True, squeeze=False)
    for axes, baseline in zip(axes_list[0], baselines, strict=True):
        mine = [line for line in lines if line["baseline"] == baseline]
        for i, line in enumerate(mine):
            n = np.array([p["n_pairs"] for p in line["points"]])
            mean = np.array([p["mean"] for p in line["points"]])
            low, high = (np.array([p["ci"][k] for p in line["points"]]) for k in (0, 1))
            colour = plt.cm.viridis(i / max(1, len(mine) - 1))
            axes.plot(n, mean, marker="o", markersize=3, color=colour, label=line["label"])
            axes.fill_between(n, low, high, color=colour, alpha=0.15, linewidth=0)
        axes.axhline(0.0, color="black", linewidth=1.0)
        axes.set_xscale("log")
        axes.set_xlabel(_axis_label(summary))
        axes.set_title(f"against {get_method(baseline).label}", fontsize=10)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    axes_list[0][0].set_ylabel("paired difference of normalised score")
    _suptitle(figure, f"{summary['title']}: mean paired difference over "
                      f"{len(summary['seeds'])} seeds, 95% bootstrap interval")
    figure.tight_layout()
    _save(figure, path)


def plot_dynamics_error(summary: dict, path) -> None:
    """The dynamic network's next-state L2 error against N, a line per sub-optimal share of
    the training pairs, on held-out optimal (left) and sub-optimal (right) pairs."""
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
        axes.set_xlabel("training pairs N" if summary.get("axis", "N") == "N"
                        else _axis_label(summary))
        axes.set_title(f"test on held-out {which.replace('sub', 'sub-')} pairs", fontsize=10)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    panels[0].set_ylabel("next-state L2 error")
    figure.suptitle(f"{summary['task']}: dynamic network prediction error, mean ± std over "
                    f"{len(summary['seeds'])} seeds", fontsize=11)
    figure.tight_layout()
    _save(figure, path)


def plot_profile(curves: dict, thresholds, path, title: str) -> None:
    """Performance profiles: for each method (label -> fractions), the fraction of its runs
    (tasks x seeds) whose normalised score is above tau, against tau."""
    figure, axis = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    for label, fractions in curves.items():
        axis.plot(thresholds, fractions, label=label)
    axis.axvline(1.0, color="black", linestyle="--", linewidth=0.8)
    axis.set_xlabel("normalised score tau (expert 1, random policy 0)")
    axis.set_ylabel("fraction of runs with score > tau")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    _suptitle(figure, title)
    _save(figure, path)


def plot_model(model, path, resolution: int = 81) -> None:
    """A fitted model: its training curve (loss and its parts per chunk of steps), and, for a
    2-D state, V and the policy's first control over the box its training states span."""
    history = model.history
    two_d = model.system.state_dim == 2 and "state_low" in model.metadata
    columns = 1 + (1 + (model.value_model is not None) if two_d else 0)
    figure, axes = plt.subplots(1, columns, figsize=(5.2 * columns, 4.2), dpi=110,
                                squeeze=False)
    axes = axes[0]
    curve = axes[0]
    if history is not None and len(history.get("step", ())):
        for name, values in history.items():
            if name != "step" and np.any(np.asarray(values) > 0):
                curve.plot(history["step"], values, label=name, linewidth=1.2)
        curve.set_yscale("log")
        curve.legend(fontsize=8)
    else:
        curve.text(0.5, 0.5, "no training history\n(a closed-form fit)", ha="center",
                   va="center", transform=curve.transAxes)
    curve.set_xlabel("optimiser step")
    curve.set_title(f"{model.method}: loss (control-scale units)", fontsize=10)
    curve.grid(alpha=0.3)
    if two_d:
        low, high = model.metadata["state_low"], model.metadata["state_high"]
        x0, x1 = (np.linspace(a, b, resolution) for a, b in zip(low, high, strict=True))
        mesh = np.stack(np.meshgrid(x0, x1, indexing="xy"), axis=-1).reshape(-1, 2)
        panels = [("policy u[0]", model.policy(mesh)[:, 0])]
        if model.value_model is not None:  # a cloned policy has no V to draw
            panels.insert(0, ("value V", model.value(mesh)))
        for ax, (title, values) in zip(axes[1:], panels, strict=True):
            shown = ax.pcolormesh(x0, x1, values.reshape(resolution, resolution),
                                  shading="auto", cmap="viridis")
            figure.colorbar(shown, ax=ax)
            ax.set_xlabel("x[0]")
            ax.set_ylabel("x[1]")
            ax.set_title(title, fontsize=10)
    figure.tight_layout()
    _save(figure, path)
