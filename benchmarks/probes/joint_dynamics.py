"""Does a G shaped by the IOC loss as well as by the dynamics NLL buy return?

(`FitConfig.joint_dynamics`.)

The representability benchmark found IOC's policy error floor set by G: the simulator's own G
allows no better than about 45% of the expert's RMS, a learned G about half of that. This
probes the remedy it points to: the value network and the dynamic network fitted together
(`mixioc.core.joint`), with the NLL's weight beta, against the separate fit (dynamics by NLL
alone, then V on that G). On one seed's coverage pairs (the sweep's draw, seed 0) at each N
it fits the squashed IOCfOD and IOCfDMQ 90/10 separately and jointly at each beta, and BC,
and prints each fit's policy error at the held-out expert states, the dynamic network's
next-state error there and its G against the simulator's, and the normalised score over the
test episodes.

One seed: a probe, not a sweep. The settings are the squashed ablation's recorded choices.
With `--validation` it draws from the first search seed (1000) and scores on validation
episodes instead, which is how beta may be chosen without looking at the test episodes; the
policy and dynamics errors are still measured at the held-out test pool's expert states.

    .venv/bin/python benchmarks/probes/joint_dynamics.py [TASK] [--n-pairs N,...] [--weights B,...]
        [--work DIR] [--episodes E] [--validation]
        (default: walker2d-coverage, N = 10^4, beta = 0.01, 0.1, 1, 100 test episodes)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import mixioc
from mixioc.cli.common import positive_int
from mixioc.core.dynamics import fit_dynamics, prediction_error
from mixioc.core.errors import MixiocError
from mixioc.core.io import default_cache_dir
from mixioc.experiments.dynamics_table import control_matrix_error
from mixioc.experiments.protocols import default_config
from mixioc.experiments.sweep import read_references
from mixioc.tasks import gym, mujoco

FRACTIONS = {"iocfod": 0.0, "iocfdmq": 0.1, "bc": 0.0}
"""The sub-optimal share of each method's draw."""


def _numbers(kind):
    def parse(text):
        try:
            values = [kind(v) for v in text.split(",") if v]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated numbers, got {text!r}") from None
        if not values or any(not np.isfinite(v) or v < 0 for v in values):
            raise argparse.ArgumentTypeError(f"expected non-negative numbers, got {text!r}")
        return values
    return parse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", nargs="?", default="walker2d-coverage")
    parser.add_argument("--n-pairs", type=_numbers(int), default=[10_000])
    parser.add_argument("--weights", type=_numbers(float), default=[0.01, 0.1, 1.0])
    parser.add_argument("--work", metavar="DIR",
                        help="where the pools are made or reused (a sweep's folder of the same "
                             "task reuses its pools and its references; default the cache "
                             "folder)")
    parser.add_argument("--episodes", type=positive_int, default=100)
    parser.add_argument("--validation", action="store_true",
                        help="draw from search seed 1000 and score on validation episodes")
    args = parser.parse_args()
    if any(n < 1 for n in args.n_pairs):
        raise MixiocError("--n-pairs must be positive")
    squashed = default_config(args.task, ablation="squashed")
    plain = default_config(args.task)
    task = squashed.task
    work = Path(args.work) if args.work else default_cache_dir() / "bench" / task.slug
    seed, split = (1000, "validation") if args.validation else (0, "test")
    data = task.prepare(work, seeds=(seed,))
    test = data["pools"].test_optimal
    references = read_references(work / "references.json") if split == "test" else None
    if references is None:
        references = task.references(data, args.episodes, split)
    expert, random = references["expert"]["mean"], references["random"]["mean"]
    truth = mujoco.simulator_control_matrix(task, test.states, test.controls)
    print(f"{task.name}: demonstration seed {seed}, {test.n} held-out expert pairs (controls' "
          f"RMS {np.sqrt(np.mean(test.controls ** 2)):.3f}), {args.episodes} {split} episodes "
          f"(expert {expert:.0f}, random {random:.0f})")
    rows = []
    for n in args.n_pairs:
        for method, fraction in FRACTIONS.items():
            train = gym.draw(data["pools"].of(seed), n, fraction, seed, task.sampling)
            pairs = mixioc.METHODS[method].training_pairs(train)  # as the sweep learns them
            dynamics = fit_dynamics(pairs, seed, squashed.dynamics, task.periods)
            system = dynamics.as_system(task.control_cost, task.tau, task.control_bounds,
                                        dt=task.dt)
            if method == "bc":
                fits = [None]
                config = plain.fit_config(method)
            else:
                fits = [None, *args.weights]
                config = squashed.fit_config(method)
            for weight in fits:
                started = time.perf_counter()
                if weight is None:
                    model = mixioc.fit(system, train, method, seed=seed, config=config)
                else:
                    model = mixioc.fit(system, train, method, seed=seed, config=config,
                                       joint_dynamics=True, dynamics_weight=weight)
                seconds = time.perf_counter() - started
                learned = model.system.dynamics
                error = float(np.sqrt(np.mean((model.policy(test.states) - test.controls) ** 2)))
                next_error = float(np.mean(prediction_error(learned, test.states, test.controls,
                                                            test.next_states)))
                g_error = control_matrix_error(learned, truth, test.states)
                returns = gym.evaluate(task.env_id, gym.jax_policy(model.policy_fn()),
                                       args.episodes, task.first_seed(split))
                score = (returns.mean() - random) / (expert - random)
                label = mixioc.METHODS[method].display(fraction)
                fit = "separate" if weight is None else f"joint, beta {weight:g}"
                if method == "bc":
                    fit = "-"
                rows.append(f"| {n} | {label} | {fit} | {error:.3f} | {next_error:.2f} | "
                            f"{g_error:.2f} | {returns.mean():.0f} +- {returns.std():.0f} | "
                            f"{score:.2f} | {seconds:.0f} |")
                print(rows[-1], flush=True)
    print()
    print("| N | method | fit | policy error | next-state error | G error | return | "
          "normalised | fit s |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    try:
        main()
    except MixiocError as error:  # an unknown task, a damaged pool file: one line
        raise SystemExit(f"joint_dynamics: {error}") from None
