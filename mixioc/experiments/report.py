"""A sweep's summary (means, intervals over seeds, paired differences) and its markdown
tables."""

from __future__ import annotations

import numpy as np

from mixioc.core.methods import get_method
from mixioc.experiments.config import SweepConfig
from mixioc.experiments.paired import (
    FAILING_SCORE,
    bootstrap_ci,
    failing,
    interval_text,
    paired_differences,
    paired_dynamics,
    paired_table,
)


def summarise(rows: list[dict], refs: dict, config: SweepConfig,
              dynamics_rows: list[dict] | None = None) -> dict:
    """Per (method, mix, N): mean and std over seeds of the average return, the mean
    normalised score with its 95% bootstrap interval over seeds, the failing seeds, the mean
    fit time and the task's metrics; the paired differences of `config.comparisons`; per
    (training mix, N), the dynamics' errors."""
    metrics = tuple(config.task.metrics)
    groups: dict = {}
    for r in rows:
        key = (r["method"], float(r["suboptimal_fraction"]))
        groups.setdefault(key, {}).setdefault(int(r["n_pairs"]), []).append(
            [float(r["average_return"]), float(r["normalized_score"]), float(r["fit_seconds"])]
            + [float(r[name]) for name in metrics])
    lines = []
    plain = config.one_draw and len(config.suboptimal_fractions) == 1
    for (method, fraction), by_n in sorted(groups.items()):
        points = []
        for n in sorted(by_n):
            values = np.array(by_n[n])
            low, high = bootstrap_ci(values[:, 1])
            point = {"n_pairs": n, "mean": float(values[:, 0].mean()),
                     "std": float(values[:, 0].std()), "seeds": len(values),
                     "normalized": float(values[:, 1].mean()), "normalized_ci": [low, high],
                     "failing": failing(values[:, 1]),
                     "fit_seconds": float(values[:, 2].mean())}
            point.update({name: float(values[:, 3 + i].mean())
                          for i, name in enumerate(metrics)})
            points.append(point)
        lines.append({"method": method, "suboptimal_fraction": fraction,
                      "label": get_method(method).label if plain
                      else get_method(method).display(fraction), "points": points})
    dynamics: dict = {}
    measured = ("error_optimal", "error_suboptimal") + tuple(config.task.dynamics_metrics)
    for r in dynamics_rows or []:
        dynamics.setdefault(float(r["suboptimal_fraction"]), {}).setdefault(
            int(r["n_pairs"]), []).append([float(r.get(name) or "nan") for name in measured])
    dynamics_lines = []
    for fraction, by_n in sorted(dynamics.items()):
        points = []
        for n, values in sorted(by_n.items()):
            v = np.array(values)
            point = {"n_pairs": n, "optimal_mean": float(v[:, 0].mean()),
                     "optimal_std": float(v[:, 0].std()),
                     "suboptimal_mean": float(v[:, 1].mean()),
                     "suboptimal_std": float(v[:, 1].std()), "seeds": len(v)}
            for i, name in enumerate(measured[2:], start=2):
                point.update({f"{name}_mean": float(v[:, i].mean()),
                              f"{name}_std": float(v[:, i].std())})
            points.append(point)
        dynamics_lines.append({"suboptimal_fraction": fraction, "points": points})
    paired = [line for method, baseline in config.comparisons
              if method in config.methods and baseline in config.methods
              for line in _compared(rows, method, baseline, config)]
    dynamics_paired = [line for test in ("optimal", "suboptimal")
                       for line in paired_dynamics(dynamics_rows or [], test)]
    title = config.task.title + (f" ({config.label})" if config.label else "")
    return {"task": config.task.name, "title": title, "references": refs,
            "lines": lines, "dynamics": dynamics_lines, "metrics": list(metrics),
            "episodes": config.episodes, "seeds": list(config.seeds), "paired": paired,
            "paired_dynamics": dynamics_paired, "failing_score": FAILING_SCORE,
            "axis": config.axis}


def _compared(rows, method: str, baseline: str, config: SweepConfig) -> list[dict]:
    """The paired differences of one comparison: each mix of `method` against the baseline's
    one mix, or with shared draws against the same mix where the baseline ran at it (share 0
    else); a method against itself, each share against share 0 (with shared draws, IOCfOD's
    lines say what the sub-optimal transitions add through its dynamics)."""
    if method == baseline:
        lines = paired_differences(rows, method, baseline, baseline_share=0.0)
        return [line for line in lines if line["suboptimal_fraction"] > 0]
    if config.one_draw and len(config.suboptimal_fractions) == 1:  # one draw: plain names
        names = (get_method(method).label, get_method(baseline).label)
        return paired_differences(rows, method, baseline, labels=names)
    if not (config.shared_draws or config.one_draw):
        return paired_differences(rows, method, baseline)
    shares = config.fractions(baseline)
    if len(shares) == 1:
        return paired_differences(rows, method, baseline)
    return [line for share in config.fractions(method)
            for line in paired_differences(rows, method, baseline, share=share,
                                           baseline_share=share if share in shares else 0.0)]


_REFERENCE_NAMES = {"zero": "zero torque"}


def _digits(summary: dict) -> int:
    """Decimals for returns: one for returns of order 10-100 (the pendulum), none from 1000."""
    scale = max(abs(r["mean"]) for r in summary["references"].values())
    return 0 if scale >= 1000 else 1


def markdown_table(summary: dict) -> str:
    """The returns (rows: method and mix; columns: N; cells: mean ± std (normalised score)),
    then each metric, the dynamics' errors where measured, and the normalised scores' 95%
    intervals."""
    digits = _digits(summary)
    ns = sorted({p["n_pairs"] for line in summary["lines"] for p in line["points"]})
    axis = summary.get("axis", "N")

    def grid(cell) -> list[str]:
        out = ["| method | " + " | ".join(f"{axis}={n}" for n in ns) + " |",
               "|" + "---|" * (len(ns) + 1)]
        for line in summary["lines"]:
            by_n = {p["n_pairs"]: p for p in line["points"]}
            out.append(f"| {line['label']} | "
                       + " | ".join(cell(by_n[n]) if n in by_n else "" for n in ns) + " |")
        return out

    lines = grid(lambda p: f"{p['mean']:.{digits}f} ± {p['std']:.{digits}f} "
                           f"({p['normalized']:.2f})")
    described = ", ".join(f"{_REFERENCE_NAMES.get(name, name)} {r['mean']:.{digits}f} ± "
                          f"{r['std']:.{digits}f}" for name, r in summary["references"].items())
    lines += ["", f"{summary['title']}; average return over {summary['episodes']} test "
              f"episodes, mean ± std over {len(summary['seeds'])} seeds; (normalised score). "
              f"{described[0].upper()}{described[1:]}."]
    for name in summary.get("metrics", []):
        if name.startswith("probe_"):
            caption = (f"A linear probe's R^2 from each fit's latent to {name[6:]} on held-out "
                       f"observations (fit on half of them, scored on the other half), mean "
                       f"over seeds:")
        elif name == "fit_g_error":
            caption = ("Each fit's own G (a joint fit's refined one) against the simulator's at "
                       "held-out expert states, RMS of ||G_nu - G||_F relative to ||G||_F, "
                       "mean over seeds (nan: no dynamic network of its own):")
        else:
            caption = (f"{name.replace('_', ' ').capitalize()} at held-out expert states (RMS, "
                       f"control units; the expert's controls' own RMS is "
                       f"{summary.get('control_rms', float('nan')):.2f}):")
        lines += ["", caption, ""]
        lines += grid(lambda p, name=name: f"{p[name]:.3f}")
    if summary.get("dynamics"):
        dns = sorted({p["n_pairs"] for line in summary["dynamics"] for p in line["points"]})
        lines += ["", "Next-state L2 error of the dynamic network on held-out pairs, mean ± std "
                  "over seeds:", "",
                  "| sub-optimal share | test set | "
                  + " | ".join(f"{axis}={n}" for n in dns) + " |",
                  "|" + "---|" * (len(dns) + 2)]
        for line in summary["dynamics"]:
            by_n = {p["n_pairs"]: p for p in line["points"]}
            for which in ("optimal", "suboptimal"):
                cells = [f"{by_n[n][which + '_mean']:.3f} ± {by_n[n][which + '_std']:.3f}"
                         if n in by_n else "" for n in dns]
                lines.append(f"| {line['suboptimal_fraction']:.0%} | {which} | "
                             + " | ".join(cells) + " |")
        if "g_error_mean" in summary["dynamics"][0]["points"][0]:
            lines += ["", "The learned G_nu against the simulator's one-step G at the held-out "
                      "expert states, RMS of ||G_nu - G||_F relative to ||G||_F, mean ± std over "
                      "seeds:", "", "| sub-optimal share | "
                      + " | ".join(f"{axis}={n}" for n in dns) + " |",
                      "|" + "---|" * (len(dns) + 1)]
            for line in summary["dynamics"]:
                by_n = {p["n_pairs"]: p for p in line["points"]}
                cells = [f"{by_n[n]['g_error_mean']:.3f} ± {by_n[n]['g_error_std']:.3f}"
                         if n in by_n else "" for n in dns]
                lines.append(f"| {line['suboptimal_fraction']:.0%} | " + " | ".join(cells) + " |")
    lines += ["", "Normalised score, mean over seeds [95% bootstrap interval over seeds]:", ""]
    lines += grid(lambda p: f"{p['normalized']:.2f} {interval_text(p['normalized_ci'])}")
    lines += ["", f"Failing seeds (normalised score below "
              f"{summary.get('failing_score', FAILING_SCORE)}), of the seeds run:", ""]
    lines += grid(lambda p: f"{p.get('failing', 0)} of {p['seeds']}")
    paired = paired_table(summary.get("paired", []), axis=axis)
    if paired:
        lines += ["", paired.rstrip("\n")]
    dynamics = paired_table(summary.get("paired_dynamics", []), what=(
        "the dynamics' next-state error, each mix minus the optimal pairs alone of the same "
        "draw, over seeds: mean [95% bootstrap interval] and seeds above/below (below zero, "
        "the mix predicts better)"), digits=3)
    if dynamics:
        lines += ["", dynamics.rstrip("\n")]
    return "\n".join(lines) + "\n"
