"""Do longer and wider value fits buy return where the sweep's IOC fits fail?

The representability benchmark shows a (256, 256) value network fitted for 6000 steps
lowering IOCfOD's policy error at held-out expert states (Walker2d-coverage: 0.209 -> 0.131,
squashed). This asks what that buys in return. On one seed's 10^4 coverage pairs (the
sweep's draw, seed 0) with the dynamic network learned from them, it fits IOCfOD in the
squashed form at the sweep's width and length (64x64, 2000 steps), at 256x256 for 2000
steps and for 6000, and BC at the sweep's settings, and prints each fit's policy error at
the held-out expert states and its normalised score over the sweep's test episodes.

One seed: a probe, not a sweep. The settings are the squashed ablation's recorded choices.

    .venv/bin/python benchmarks/probes/long_fits.py [TASK] [--work DIR] [--episodes E]
        (default: walker2d-coverage, its sweep's 100 test episodes)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import mixioc
from mixioc.cli.common import positive_int
from mixioc.core.dynamics import fit_dynamics
from mixioc.core.errors import MixiocError
from mixioc.core.io import default_cache_dir
from mixioc.experiments.protocols import default_config
from mixioc.experiments.sweep import read_references
from mixioc.tasks import gym

N_PAIRS = 10_000
FITS = (("iocfod", (64, 64), 2000), ("iocfod", (256, 256), 2000),
        ("iocfod", (256, 256), 6000), ("bc", (64, 64), 2000))
"""(method, network width, optimiser steps) of each fit."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", nargs="?", default="walker2d-coverage")
    parser.add_argument("--work", metavar="DIR",
                        help="where the pools are made or reused (a sweep's folder of the same "
                             "task reuses its pools and its references; default the cache "
                             "folder)")
    parser.add_argument("--episodes", type=positive_int, default=100)
    args = parser.parse_args()
    squashed = default_config(args.task, ablation="squashed")
    plain = default_config(args.task)
    task = squashed.task
    work = Path(args.work) if args.work else default_cache_dir() / "bench" / task.slug
    data = task.prepare(work, seeds=(0,))
    train = gym.draw(data["pools"].of(0), N_PAIRS, 0.0, 0, task.sampling)
    test = data["pools"].test_optimal
    references = read_references(work / "references.json")
    if references is None:
        references = task.references(data, args.episodes)
    expert, random = references["expert"]["mean"], references["random"]["mean"]
    dynamics = fit_dynamics(train, config=squashed.dynamics, periods=task.periods)
    system = dynamics.as_system(task.control_cost, task.tau, task.control_bounds, dt=task.dt)
    print(f"{task.name}: {train.n} optimal pairs of seed 0, {test.n} held-out expert pairs, "
          f"{args.episodes} test episodes (expert {expert:.0f}, random {random:.0f})")
    print("| method | width | steps | policy | held-out error | return | normalised | fit s |")
    print("|---|---|---|---|---|---|---|---|")
    for method, width, steps in FITS:
        config = (squashed if method == "iocfod" else plain).fit_config(method)
        config = config.replace(hidden=width, max_steps=steps)
        started = time.perf_counter()
        model = mixioc.fit(system, train, method, seed=0, config=config)
        seconds = time.perf_counter() - started
        error = float(np.sqrt(np.mean((model.policy(test.states) - test.controls) ** 2)))
        returns = gym.evaluate(task.env_id, gym.jax_policy(model.policy_fn()), args.episodes)
        score = (returns.mean() - random) / (expert - random)
        form = "squashed" if config.squashed else ("clipped" if method != "bc" else "-")
        print(f"| {method} | {width[0]}x{width[1]} | {steps} | {form} | {error:.3f} | "
              f"{returns.mean():.0f} +- {returns.std():.0f} | {score:.2f} | {seconds:.0f} |",
              flush=True)


if __name__ == "__main__":
    try:
        main()
    except MixiocError as error:  # an unknown task, a damaged pool file: one line
        raise SystemExit(f"long_fits: {error}") from None
