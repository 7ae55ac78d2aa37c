"""Do DWBC and ISW-BC find the expert among random controls on the LQ test, and what do their
settings do there?

The 3-state, 2-control LQ problem of the tests (controls boxed to +-3): 400 pairs of the
clipped Riccati policy (labelled optimal) and 400 uniformly random controls at states of the
same distribution (labelled sub-optimal, so unlabelled for DWBC and ISW-BC). Each method is
fitted at seeds 0-2 with 2000 steps of 256-pair mini-batches, and scored by its RMS policy
error at 500 fresh states; BC on the optimal pairs and BC on every pair bracket them.

    .venv/bin/python benchmarks/probes/weighted_lq.py

Prints the table (mean and per seed) and the CPU.
"""

from __future__ import annotations

import time

import numpy as np

import mixioc
from mixioc.experiments.records import cpu_model

BOUND = 3.0
ROWS = [
    ("BC, optimal pairs", "bc", {}),
    ("BC-all", "bc-all", {}),
    ("DWBC", "dwbc", {}),
    ("DWBC, no early stop", "dwbc", {"patience": 100}),
    ("ISW-BC (penalty 1)", "iswbc", {}),
    ("ISW-BC, penalty 0.1", "iswbc", {"iswbc_penalty": 0.1}),
    ("ISW-BC, penalty 0", "iswbc", {"iswbc_penalty": 0.0}),
]


def problem():
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-0.5, -1.0, -0.3]])
    b = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    r = np.diag([0.5, 1.0])
    _, gain = mixioc.discounted_lqr(a, b, np.eye(3), r, 5.0)
    system = mixioc.linear_system(a, b, r, 5.0, name=None,
                                  control_bounds=(-BOUND * np.ones(2), BOUND * np.ones(2)))
    rng = np.random.default_rng(0)
    states = rng.normal(size=(800, 3))
    controls = np.clip(-states @ gain.T, -BOUND, BOUND)
    controls[400:] = rng.uniform(-BOUND, BOUND, size=(400, 2))
    demos = mixioc.Demonstrations(states, controls, np.arange(800) < 400)
    test = rng.normal(size=(500, 3))
    return system, demos, test, np.clip(-test @ gain.T, -BOUND, BOUND)


def main() -> None:
    system, demos, test, truth = problem()
    print(f"LQ test, 400 optimal + 400 random pairs; CPU {cpu_model()}")
    print("| fit | RMS policy error, mean | per seed (0, 1, 2) | seconds a fit |")
    print("|---|---|---|---|")
    for label, method, changes in ROWS:
        pairs = demos.optimal_only() if label == "BC, optimal pairs" else demos
        errors, started = [], time.perf_counter()
        for seed in range(3):
            model = mixioc.fit(system, pairs, method, seed=seed, max_steps=2000, batch_size=256,
                               **changes)
            errors.append(float(np.sqrt(np.mean((model.policy(test) - truth) ** 2))))
        seconds = (time.perf_counter() - started) / 3
        print(f"| {label} | {np.mean(errors):.3f} | {' '.join(f'{e:.3f}' for e in errors)} | "
              f"{seconds:.1f} |", flush=True)


if __name__ == "__main__":
    main()
