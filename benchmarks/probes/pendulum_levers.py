"""What the two remaining speed levers of the pendulum sweep would cost in returns.

The full reproduction spends nearly all its time in the network fits: 2000 full-batch Adam steps
per fit. Fewer steps (max_steps 1000) or mini-batches for large N (batch_size 400, which leaves
every N <= 400 untouched) would make it faster, but they change what is fit. This script scores
each variant the way the hyper-parameter search does, never on test starts: the search's own
demonstration seeds (1000, 1001), 50 episodes from the validation starts, at the chosen
hyper-parameters, and prints the mean validation return per method and mix with the seconds
each variant's fits took.

    .venv/bin/python benchmarks/probes/pendulum_levers.py
"""

from __future__ import annotations

import time

import numpy as np

from mixioc.core.methods import get_method
from mixioc.experiments.blocks import run_block
from mixioc.experiments.protocols import default_config, default_search
from mixioc.tasks import PENDULUM

VARIANTS = {
    "as run (2000 steps, full batch)": {},
    "max_steps 1000": {"max_steps": 1000},
    "batch_size 400": {"batch_size": 400},
}
N_PAIRS = (50, 200, 800, 1600)
EPISODES = 50


def score(expert, config, changes: dict) -> tuple[dict, float]:
    """{(method, fraction): {N: mean validation return}} and the seconds spent fitting."""
    by_cell: dict = {}
    seconds = 0.0
    seeds = default_search(config.task).seeds
    for n_pairs in config.n_pairs:
        cells = [c for c in config.block(n_pairs, seeds)
                 if get_method(c.method).trainer.iterative]  # not the closed-form kernel fit
        fits = [config.fit_config(c.method).replace(**changes) for c in cells]
        result = run_block(config, expert, cells, "validation", EPISODES, fits)
        seconds += float(result.fit_seconds.sum())
        for cell, value in zip(cells, result.returns.mean(axis=1), strict=True):
            by_cell.setdefault((cell.method, cell.fraction), {}).setdefault(
                n_pairs, []).append(value)
    means = {cell: {n: float(np.mean(v)) for n, v in by_n.items()}
             for cell, by_n in by_cell.items()}
    return means, seconds


def main() -> None:
    config = default_config(PENDULUM, n_pairs=N_PAIRS)
    expert = config.task.prepare(None)
    results = {}
    for name, changes in VARIANTS.items():
        started = time.perf_counter()
        results[name] = score(expert, config, changes)
        print(f"{name}: {time.perf_counter() - started:.0f} s", flush=True)
    cells = sorted(next(iter(results.values()))[0],
                   key=lambda c: (get_method(c[0]).trainer.name != "value", c[0], c[1]))
    head = " | ".join(f"N={n}" for n in N_PAIRS)
    print(f"\n| variant | method | {head} | mean |")
    print("|---|---|" + "---|" * (len(N_PAIRS) + 1))
    for name, (means, _) in results.items():
        for cell in cells:
            values = [means[cell][n] for n in N_PAIRS]
            print(f"| {name} | {get_method(cell[0]).display(cell[1])} | "
                  + " | ".join(f"{v:.1f}" for v in values) + f" | {np.mean(values):.1f} |")
    print("\n| variant | fit seconds (sum over fits) |")
    print("|---|---|")
    for name, (_, seconds) in results.items():
        print(f"| {name} | {seconds:.1f} |")


if __name__ == "__main__":
    main()
