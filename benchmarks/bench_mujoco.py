"""Benchmark the MuJoCo half: the dynamic-network fit, batched evaluation, the reproductions.

Prints wall time of: one dynamic-network fit on 10^4 Hopper transitions (compile included, then
warm), 100 expert episodes of each task stepped side by side (and their env steps per second),
by gymnasium's own step and by mixioc's (`mixioc.tasks.stepping`), each on one thread and on
one per CPU, and `mixioc reproduce TASK --quick` (each in a fresh process
and folder, JAX compile cache cold). `--full` adds the full reproduction of each task (long:
run it alone); `--episodes` stops after the episodes.

    .venv/bin/python benchmarks/bench_mujoco.py [--full | --episodes]
"""

from __future__ import annotations

import itertools
import os
import sys
import tempfile
import time

import jax
import numpy as np
from bench_pendulum import MIXIOC, timed  # the sibling script: run from this folder's parent

from mixioc.core.dynamics import fit_dynamics
from mixioc.tasks import actors, get_task, pools, stepping
from mixioc.tasks import episodes as runner


def main() -> None:
    rows = []
    actor, _ = actors.load_expert("hopper")
    seeds = pools.pool_seeds("optimal", 0, 12)
    pairs = pools.expert_pairs("Hopper-v5", runner.jax_policy(actor), seeds)
    pairs = pairs.subset(np.arange(min(10_000, pairs.n)))
    for which in ("cold: compile included", "warm"):
        started = time.perf_counter()
        jax.block_until_ready(fit_dynamics(pairs))
        rows.append((f"dynamic network fit, {pairs.n} Hopper transitions ({which})",
                     time.perf_counter() - started, ""))
    threads = stepping.available_cpus()
    steppers = {"gymnasium's step": stepping.GymStepper, "mixioc's": stepping.stepper_for}
    for task in ("hopper", "walker2d"):
        actor, _ = actors.load_expert(task)
        policy = runner.jax_policy(actor)
        policy(np.zeros((100, get_task(task).state_dim)))  # compiled before the clock starts
        runner.environments(get_task(task).env_id, 100)  # made before it too
        first = None
        # side by side in one run, so that the ratios are of one machine's spell
        for (name, stepper), count in itertools.product(steppers.items(),
                                                         sorted({1, threads})):
            runner.stepper_for = stepper
            try:
                started = time.perf_counter()
                episodes = runner.run_episodes(get_task(task).env_id, policy,
                                               range(runner.TEST_SEED, 100), threads=count)
                seconds = time.perf_counter() - started
            finally:
                runner.stepper_for = stepping.stepper_for
            first = first or seconds
            rows.append((f"{task}: 100 expert episodes, {name}, {count} thread(s)", seconds,
                         f"{episodes.lengths.sum() / seconds:.0f} env steps/s, "
                         f"{first / seconds:.2f}x the first"))
    if "--episodes" in sys.argv:
        runs = []
    else:
        runs = [("quick", ["--quick"])] + ([("full", [])] if "--full" in sys.argv else [])
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, MIXIOC_CACHE=cache)
        for name, flags in runs:
            for task in ("hopper", "walker2d"):
                with tempfile.TemporaryDirectory() as out_dir:
                    seconds = timed([MIXIOC, "reproduce", task, *flags, "--out", out_dir,
                                     "--no-progress"], env)
                rows.append((f"reproduce {task} {name} (cold compile cache)", seconds, ""))
    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'seconds':>8}  note")
    print("-" * (width + 30))
    for what, seconds, note in rows:
        print(f"{what:<{width}}  {seconds:>8.1f}  {note}")
    print(f"\nmachine: {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
