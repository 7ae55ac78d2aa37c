"""HJB expert for the pendulum: solve time, evaluation time, and reference returns.

    .venv/bin/python benchmarks/bench_hjb.py [--grid 201] [--episodes 100]

Prints one table. Solves bypass the on-disk cache so the times are real; "cold" is the first
solve in this process (tracing and compilation included), "warm" the same solve again.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from mixioc.tasks import pendulum


def timed(fn):
    start = time.perf_counter()
    result = jax.block_until_ready(fn())
    return result, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=201)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    key = jax.random.key(args.seed)
    print(f"devices: {jax.devices()}  grid {args.grid} x {args.grid}, "
          f"{args.episodes} episodes of {pendulum.EPISODE_STEPS} steps, seed {args.seed}")
    print(f"{'torque':<10} {'solve cold s':>12} {'solve warm s':>12} {'iters':>5} "
          f"{'eval cold s':>11} {'eval warm s':>11} {'expert':>15} {'zero':>15} {'random':>15}")
    for bounded in (True, False):
        def solve(bounded=bounded):
            return pendulum.solve_expert(bounded, args.grid, use_cache=False)

        expert, cold = timed(solve)
        expert, warm = timed(solve)
        returns, eval_cold = timed(lambda e=expert, b=bounded: pendulum.evaluate(
            e.policy, key, args.episodes, b))
        _, eval_warm = timed(lambda e=expert, b=bounded: pendulum.evaluate(
            e.policy, key, args.episodes, b))
        zero = pendulum.evaluate(pendulum.zero_policy, key, args.episodes, bounded)
        random = pendulum.evaluate_random(key, args.episodes, bounded)

        def cell(r):
            return f"{np.mean(r):7.1f} +- {np.std(r):4.1f}"

        label = "[-2, 2]" if bounded else "unbounded"
        print(f"{label:<10} {cold:12.2f} {warm:12.2f} {int(expert.iterations):5d} "
              f"{eval_cold:11.2f} {eval_warm:11.3f} {cell(returns):>15} {cell(zero):>15} "
              f"{cell(random):>15}")


if __name__ == "__main__":
    main()
