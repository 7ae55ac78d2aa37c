"""The paper's Fig. 1: average return against the number of demonstrated pairs on the pendulum.

`run_sweep(config, out_dir)` fits every (method, mix, N, seed) cell, evaluates each fit on the
same 100 test episodes, and writes results.csv, a Fig.-1-style PNG and a markdown table. The
seeds of one (method, mix, N) cell are fit in one vmapped program and evaluated in one batched
rollout. Finished cells are kept in results.csv (written atomically after each cell), so an
interrupted sweep started again resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import jax
import numpy as np
from tqdm.auto import tqdm

from mixioc.core.builtin import pendulum_system
from mixioc.core.errors import MixiocError
from mixioc.core.fit import METHODS, FitConfig, family
from mixioc.core.io import atomic_write_text
from mixioc.experiments.batched import episode_returns, fit_stack
from mixioc.experiments.records import claim, read_rows, write_rows
from mixioc.tasks import pendulum

COLUMNS = ("method", "suboptimal_fraction", "n_pairs", "seed", "average_return",
           "normalized_score", "fit_seconds")

TEST_KEY = 10_000
"""Seed of the test episodes' start states; no fit or search ever sees them."""
VALIDATION_KEY = 20_000
"""Seed of the validation start states used by the hyper-parameter search."""

CHOSEN_HYPERPARAMETERS = Path(__file__).with_name("pendulum_hyperparameters.json")
"""Hyper-parameters chosen by `search` (on validation starts), read by the default config."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """One reproduction of Fig. 1."""

    n_pairs: tuple[int, ...] = (25, 50, 100, 200, 400, 800, 1600)
    """Numbers of demonstrated pairs N (optimal plus sub-optimal), log-spaced."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Seeds; each draws its own demonstrations and network initialisation."""
    suboptimal_fractions: tuple[float, ...] = (0.05, 0.1, 0.3)
    """Mixes for IOCfDMQ and label-blind IOCfOD (the paper's 95/5, 90/10, 70/30)."""
    methods: tuple[str, ...] = ("iocfdmq", "iocfod", "iocfod-kernel", "label-blind", "bc")
    """Methods; iocfod, iocfod-kernel and bc see N optimal pairs (the 100/0 mix)."""
    episodes: int = 100
    """Test episodes per fit (200 steps from Pendulum-v1 starts)."""
    bounded: bool = True
    """Torque in [-2, 2] as in gymnasium; False is the unbounded task."""
    mode: str = "rollout"
    """Sub-optimal pairs: 'rollout' of the flipped policy, or 'label-flip' at expert states."""
    expert_grid: int = 201
    """HJB grid points per dimension for the expert."""
    fit: FitConfig = FitConfig()
    """Settings shared by every fit (the static part; hyper-parameters come from `hyper`)."""
    hyper: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    """Per-method hyper-parameters, ((method, ((name, value), ...)), ...); empty: defaults."""

    def cells(self) -> list[tuple[str, float, int]]:
        """(method, suboptimal_fraction, n_pairs) for every cell of the figure."""
        cells = []
        for method in self.methods:
            fractions = self.suboptimal_fractions if METHODS[method].uses_suboptimal else (0.0,)
            cells += [(method, f, n) for f in fractions for n in self.n_pairs]
        return cells

    def fit_config(self, method: str) -> FitConfig:
        """The shared settings with `method`'s chosen hyper-parameters."""
        return self.fit.replace(**dict(dict(self.hyper).get(method, ())))

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(dataclasses.asdict(self), sort_keys=True,
                                         default=str).encode()).hexdigest()[:12]


def record_key(bounded: bool = True, ablation: str | None = None) -> str:
    """Where a search is recorded in pendulum_hyperparameters.json: 'bounded', 'unbounded',
    or, for a search under an ablation's settings, e.g. 'bounded/box-normaliser'."""
    return ("bounded" if bounded else "unbounded") + (f"/{ablation}" if ablation else "")


def chosen_hyper(bounded: bool = True, ablation: str | None = None) -> tuple:
    """The search's choices from pendulum_hyperparameters.json, as `SweepConfig.hyper`."""
    if not CHOSEN_HYPERPARAMETERS.is_file():
        return ()
    table = json.loads(CHOSEN_HYPERPARAMETERS.read_text())
    chosen = table.get(record_key(bounded, ablation), {}).get("chosen", {})
    return tuple((m, tuple(sorted(v.items()))) for m, v in sorted(chosen.items()))


ABLATIONS = {
    "no-hinge": (("iocfdmq",), {"lambda_minus": 0.0}),
    "no-hinge-optimal-regulariser": (("iocfdmq",), {"lambda_minus": 0.0,
                                                    "suboptimal_in_regulariser": False}),
    "no-hinge-optimal-normaliser": (("iocfdmq",), {"lambda_minus": 0.0,
                                                   "suboptimal_in_normaliser": False}),
    "raw-loss": (("iocfdmq", "iocfod"), {"saturated": False}),
    "box-normaliser": (("iocfdmq", "iocfod"), {"state_box": pendulum.STATE_BOX}),
}
"""Methods rerun with settings changed: IOCfDMQ with parts switched off, to tell which part of
it the sub-optimal pairs help through (the hinge L-, their states in B, their states in the
input normalisation), the paper's unsaturated loss instead of the clipped-policy one, and both
methods normalised by the known state box instead of their data (does IOCfOD gain what the
sub-optimal states give the normaliser without any sub-optimal pair?)."""


def default_config(quick: bool = False, bounded: bool = True, ablation: str | None = None,
                   **changes) -> SweepConfig:
    """The full reproduction, or a quick one (N = 50, 200, 400; the 90/10 mix; two seeds; 50
    test episodes).

    An `ablation` (a key of ABLATIONS) runs only its methods, with its settings changed, on
    the hyper-parameters of its own search (`mixioc search pendulum --ablation NAME`) when one
    is recorded, else on the main search's.
    """
    config = SweepConfig(bounded=bounded, hyper=chosen_hyper(bounded))
    if ablation is not None:
        if ablation not in ABLATIONS:
            raise MixiocError(f"unknown ablation {ablation!r}; choose from "
                              f"{', '.join(ABLATIONS)}")
        methods, changed = ABLATIONS[ablation]
        own = dict(chosen_hyper(bounded, ablation))
        hyper = dict(config.hyper)
        for method in methods:
            settings = dict(own.get(method, hyper.get(method, ())))
            hyper[method] = tuple(sorted({**settings, **changed}.items()))
        config = dataclasses.replace(config, methods=methods,
                                     hyper=tuple(sorted(hyper.items())))
    if quick:
        config = dataclasses.replace(config, n_pairs=(50, 200, 400), seeds=(0, 1), episodes=50,
                                     suboptimal_fractions=(0.1,))
    return dataclasses.replace(config, **changes)


# --- demonstrations and references ---------------------------------------------------------


def demonstrations(expert, config: SweepConfig, fraction: float, n_pairs: int, seed: int):
    """The demonstration set of one cell; the same (fraction, N, seed) always gives the same."""
    if not 0.0 <= fraction <= 1.0:
        raise MixiocError(f"suboptimal fraction must be in [0, 1], got {fraction}")
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), n_pairs),
                             round(fraction * 1000))
    return pendulum.make_demonstrations(expert, key, n_pairs, fraction, mode=config.mode,
                                        bounded=config.bounded)


def references(expert, episodes: int, bounded: bool, key: int = TEST_KEY) -> dict:
    """Expert, zero-torque and random returns on the test starts (mean and std)."""
    start = jax.random.key(key)
    out = {}
    for name, returns in [
        ("expert", pendulum.evaluate(expert.policy, start, episodes, bounded)),
        ("zero", pendulum.evaluate(pendulum.zero_policy, start, episodes, bounded)),
        ("random", pendulum.evaluate_random(start, episodes, bounded)),
    ]:
        out[name] = {"mean": float(np.mean(returns)), "std": float(np.std(returns))}
    return out


def evaluate_group(expert, config: SweepConfig, fits, n_pairs: int, start_key: int,
                   episodes: int):
    """Fit every (method, fraction, seed, FitConfig) of `fits` on N pairs in one vmapped
    program (one family of methods), then run `episodes` episodes per fit from the starts of
    `start_key` in one batched rollout. Returns (mean return per fit, info per fit)."""
    drawn: dict = {}  # IOCfDMQ and label-blind fits of one mix and seed share their data
    for _, f, s, _ in fits:
        if (f, s) not in drawn:
            drawn[f, s] = demonstrations(expert, config, f, n_pairs, s)
    demos = [drawn[f, s] for _, f, s, _ in fits]
    stacked, info = fit_stack(pendulum_system(bounded=config.bounded), demos,
                              [m for m, *_ in fits], [s for _, _, s, _ in fits],
                              [c for *_, c in fits])
    starts = pendulum.sample_start_states(jax.random.key(start_key), episodes)
    tiled = np.tile(np.asarray(starts), (stacked.count, 1))
    rewards = pendulum.rollout(stacked, tiled, bounded=config.bounded).rewards
    return episode_returns(rewards, stacked.count).mean(axis=1), info


def groups(config: SweepConfig) -> list[tuple[int, str, list[tuple[str, float]]]]:
    """The sweep's units of work: (N, family, [(method, fraction), ...]), each one program."""
    out = []
    for n_pairs in config.n_pairs:
        by_family: dict[str, list] = {}
        for method, fraction, n in config.cells():
            if n == n_pairs:
                by_family.setdefault(family(method), []).append((method, fraction))
        out += [(n_pairs, kind, cells) for kind, cells in by_family.items()]
    return out


# --- the sweep -----------------------------------------------------------------------------


def _row_order(row):
    return (row["method"], float(row["suboptimal_fraction"]), int(row["n_pairs"]),
            int(row["seed"]))


def _cell_key(method, fraction, n_pairs, seed):
    return (method, f"{float(fraction):.2f}", int(n_pairs), int(seed))


def run_sweep(config: SweepConfig, out_dir, progress: bool = True, expert=None) -> dict:
    """Run (or resume) the sweep into `out_dir`; returns the summary written to summary.json."""
    out = Path(out_dir)
    claim(out, config.digest(), {"config": dataclasses.asdict(config)})
    expert = expert or pendulum.solve_expert(bounded=config.bounded, grid=config.expert_grid)
    refs = references(expert, config.episodes, config.bounded)
    results_path = out / "results.csv"
    rows = read_rows(results_path, COLUMNS)
    done = {_cell_key(r["method"], r["suboptimal_fraction"], r["n_pairs"], r["seed"])
            for r in rows}
    spread = refs["expert"]["mean"] - refs["random"]["mean"]
    work = groups(config)
    bar = tqdm(total=len(config.cells()) * len(config.seeds), disable=not progress,
               desc="pendulum sweep", unit="fit")
    for n_pairs, kind, cells in work:
        fits = [(m, f, s, config.fit_config(m)) for m, f in cells for s in config.seeds
                if _cell_key(m, f, n_pairs, s) not in done]
        if not fits:
            bar.update(len(cells) * len(config.seeds))
            continue
        bar.set_postfix_str(f"N={n_pairs} {kind}")
        returns, info = evaluate_group(expert, config, fits, n_pairs, TEST_KEY, config.episodes)
        for (method, fraction, seed, _), value, facts in zip(fits, returns, info, strict=True):
            rows.append({"method": method, "suboptimal_fraction": f"{fraction:.2f}",
                         "n_pairs": n_pairs, "seed": seed, "average_return": f"{value:.4f}",
                         "normalized_score": f"{(value - refs['random']['mean']) / spread:.4f}",
                         "fit_seconds": f"{facts['fit_seconds']:.3f}"})
            done.add(_cell_key(method, fraction, n_pairs, seed))
        write_rows(results_path, rows, COLUMNS, _row_order)
        bar.update(len(cells) * len(config.seeds))
    bar.close()
    summary = summarise(rows, refs, config)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "table.md", markdown_table(summary))
    from mixioc.experiments.plots import plot_returns  # matplotlib only when plotting

    plot_returns(summary, out / "fig1_pendulum.png", bounded=config.bounded)
    return summary


def label(method: str, fraction: float) -> str:
    names = {"iocfdmq": "IOCfDMQ", "iocfod": "IOCfOD (net)", "iocfod-kernel": "IOCfOD (kernel)",
             "label-blind": "label-blind IOCfOD", "bc": "BC"}
    if METHODS[method].uses_suboptimal:
        return f"{names[method]} {100 - 100 * fraction:.0f}/{100 * fraction:.0f}"
    return names[method]


def summarise(rows: list[dict], refs: dict, config: SweepConfig) -> dict:
    """Mean and std over seeds of every (method, mix, N)."""
    groups: dict = {}
    for r in rows:
        key = (r["method"], float(r["suboptimal_fraction"]))
        groups.setdefault(key, {}).setdefault(int(r["n_pairs"]), []).append(
            (float(r["average_return"]), float(r["normalized_score"]), float(r["fit_seconds"])))
    lines = []
    for (method, fraction), by_n in sorted(groups.items()):
        points = []
        for n in sorted(by_n):
            values = np.array(by_n[n])
            points.append({"n_pairs": n, "mean": float(values[:, 0].mean()),
                           "std": float(values[:, 0].std()), "seeds": len(values),
                           "normalized": float(values[:, 1].mean()),
                           "fit_seconds": float(values[:, 2].mean())})
        lines.append({"method": method, "suboptimal_fraction": fraction,
                      "label": label(method, fraction), "points": points})
    return {"references": refs, "lines": lines, "bounded": config.bounded, "mode": config.mode,
            "episodes": config.episodes, "seeds": list(config.seeds)}


def markdown_table(summary: dict) -> str:
    """Rows: method and mix; columns: N; cells: mean +- std return (normalised score)."""
    ns = sorted({p["n_pairs"] for line in summary["lines"] for p in line["points"]})
    refs = summary["references"]
    head = "| method | " + " | ".join(f"N={n}" for n in ns) + " |"
    lines = [head, "|" + "---|" * (len(ns) + 1)]
    for line in summary["lines"]:
        by_n = {p["n_pairs"]: p for p in line["points"]}
        cells = [f"{by_n[n]['mean']:.1f} ± {by_n[n]['std']:.1f} ({by_n[n]['normalized']:.2f})"
                 if n in by_n else "" for n in ns]
        lines.append(f"| {line['label']} | " + " | ".join(cells) + " |")
    task = "bounded" if summary["bounded"] else "unbounded"
    lines.append("")
    lines.append(f"Pendulum ({task} torque), sub-optimal pairs by {summary['mode']}; average "
                 f"return over {summary['episodes']} test episodes, mean ± std over "
                 f"{len(summary['seeds'])} seeds; (normalised score). Expert "
                 f"{refs['expert']['mean']:.1f} ± {refs['expert']['std']:.1f}, zero torque "
                 f"{refs['zero']['mean']:.1f} ± {refs['zero']['std']:.1f}, random "
                 f"{refs['random']['mean']:.1f} ± {refs['random']['std']:.1f}.")
    return "\n".join(lines) + "\n"


# --- the hyper-parameter search --------------------------------------------------------------

SEARCH_GRIDS = {
    "iocfod": [{"learning_rate": lr, "output_gain": g}
               for lr in (1e-3, 3e-3, 1e-2) for g in (1.0, 30.0, 1000.0)],
    "label-blind": [{"learning_rate": lr, "output_gain": g}
                    for lr in (1e-3, 3e-3, 1e-2) for g in (1.0, 30.0, 1000.0)],
    "iocfdmq": [{"lambda_minus": lm, "margin": mg}
                for lm in (0.1, 1.0, 10.0) for mg in (0.1, 0.5, 2.0)],
    "bc": [{"learning_rate": lr} for lr in (1e-3, 3e-3, 1e-2)],
    "iocfod-kernel": [{"kernel_width": w, "kernel_ridge": r}
                      for w in (0.25, 0.5, 1.0) for r in (1e-6, 1e-3)],
}
"""Brute-force grids per method. IOCfDMQ's grid varies only its own two settings, on top of the
learning rate and lambda that IOCfOD's search chose (the same network and optimiser)."""

SEARCH_SEEDS = (1000, 1001)
"""Demonstration seeds of the search: disjoint from the sweep's seeds."""


def search(config: SweepConfig, n_pairs=(50, 200, 800), seeds=SEARCH_SEEDS, episodes: int = 50,
           progress: bool = True, expert=None, record=None, fixed=None, prior=None) -> dict:
    """Choose each method's hyper-parameters by the mean return on validation starts.

    `fixed` settings (an ablation's) apply under every grid point and are not recorded as
    choices. `prior` ({method: settings}) stands in for choices this search does not make:
    IOCfDMQ builds on IOCfOD's, from `prior` when IOCfOD is not searched.

    Every grid point is fit on fresh demonstration seeds and scored on `episodes` episodes from
    VALIDATION_KEY starts, averaged over `n_pairs`, seeds and (for mixed methods) the sweep's
    mixes; the test starts are never used. Returns {"chosen": {method: settings}, "table": [...]};
    `record(partial_result)`, if given, is called after each method.
    """
    expert = expert or pendulum.solve_expert(bounded=config.bounded, grid=config.expert_grid)
    order = [m for m in ("iocfod", "iocfdmq", "label-blind", "bc", "iocfod-kernel")
             if m in config.methods]
    chosen: dict[str, dict] = {}
    table = []
    bar = tqdm(total=sum(len(SEARCH_GRIDS[m]) for m in order) * len(n_pairs), disable=not progress,
               desc="pendulum search", unit="setting")
    for method in order:
        base = (dict(chosen.get("iocfod", dict(prior or {}).get("iocfod", {})))
                if method == "iocfdmq" else {})
        fractions = config.suboptimal_fractions if METHODS[method].uses_suboptimal else (0.0,)
        points = [{**base, **point} for point in SEARCH_GRIDS[method]]
        scores = np.zeros(len(points))
        for n in n_pairs:
            fits = [(method, f, s, config.fit.replace(**{**point, **dict(fixed or {})}))
                    for point in points for f in fractions for s in seeds]
            returns, _ = evaluate_group(expert, config, fits, n, VALIDATION_KEY, episodes)
            per_point = returns.reshape(len(points), -1).mean(axis=1)
            scores += per_point / len(n_pairs)
            for point, value in zip(points, per_point, strict=True):
                table.append({"method": method, "n_pairs": n, **point,
                              "validation_return": float(value)})
            bar.update(len(points))
        chosen[method] = points[int(np.argmax(scores))]
        if record is not None:
            record({"chosen": dict(chosen), "table": list(table)})
    bar.close()
    return {"chosen": chosen, "table": table}


def run_search(bounded: bool = True, path=None, progress: bool = True,
               ablation: str | None = None, **search_options) -> dict:
    """Run `search` and record its choices (and its whole table and cost) in `path` (default
    the package's pendulum_hyperparameters.json, which `default_config` reads), under
    `record_key(bounded, ablation)`. With an `ablation`, only its methods are searched, with
    its settings fixed."""
    import time

    path = Path(path) if path is not None else CHOSEN_HYPERPARAMETERS
    started = time.perf_counter()
    config = dataclasses.replace(default_config(bounded=bounded, ablation=ablation), hyper=())
    fixed = ABLATIONS[ablation][1] if ablation else {}
    prior = {m: dict(v) for m, v in chosen_hyper(bounded)} if ablation else {}

    def record(result):
        result["seconds"] = time.perf_counter() - started
        result["command"] = ("mixioc search pendulum" + ("" if bounded else " --unbounded")
                             + (f" --ablation {ablation}" if ablation else ""))
        table = {}
        if path.is_file():
            try:
                table = json.loads(path.read_text())
            except json.JSONDecodeError:
                table = {}
        table[record_key(bounded, ablation)] = result
        atomic_write_text(path, json.dumps(table, indent=1) + "\n")

    result = search(config, progress=progress, record=record, fixed=fixed, prior=prior,
                    **search_options)
    record(result)
    return result
