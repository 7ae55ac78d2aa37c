"""What one sweep block's fits cost per optimiser step, on a task's shapes.

A walker block at N >= 300 fits 25 dynamic networks and 25 value networks (IOCfDMQ at four
mixes and IOCfOD, five seeds), each stack one vmapped program. This times, warm (compiled
once first), a stack of `--fits` fits of each kind on synthetic pairs of the task's state and
control sizes, for a fixed number of steps (the stopping test disabled), and prints each
stack's first timed call (compilation included, except for the dynamic networks, whose
program has already run once to make the value fits' systems), a warm call, the milliseconds
per step and the pair-steps per second:

- the dynamic networks (the sweep's `DynamicsConfig`, its own mini-batch of 256);
- the value networks on a fixed G (the separate fit), mini-batches of 512 D+ pairs and 512
  others (`FitConfig.stratified_batches`, the default), and of 512 among all pairs as before;
- the value networks fitted jointly with their dynamic networks (`FitConfig.joint_dynamics`),
  both ways. Pair-steps count the rows a step reads (1024 stratified).

The data are random: the cost of a step does not depend on them, only on the sizes.

    .venv/bin/python benchmarks/fit_cost.py [--task walker2d|hopper] [--fits K] [--steps S]
        [--n-pairs N]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import mixioc
from mixioc.cli.common import positive_int
from mixioc.core.batched import fit_stack
from mixioc.core.dynamics import DynamicsConfig, fit_dynamics_many
from mixioc.core.trees import take

SHAPES = {"walker2d": (17, 6), "hopper": (11, 3)}
"""(d_x, d_u) of each task."""


def synthetic(d_x: int, d_u: int, n: int, seed: int, suboptimal: float) -> mixioc.Demonstrations:
    """n random pairs with next states, a `suboptimal` share of them labelled sub-optimal."""
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(n, d_x)).astype(np.float32)
    controls = np.tanh(rng.normal(size=(n, d_u))).astype(np.float32)
    next_states = states + 0.1 * rng.normal(size=(n, d_x)).astype(np.float32)
    optimal = rng.random(n) >= suboptimal
    return mixioc.Demonstrations(states, controls, optimal, next_states=next_states)


def timed(run) -> tuple[float, float]:
    """(first call's seconds, compile included; a warm call's)."""
    started = time.perf_counter()
    jax.block_until_ready(run())
    first = time.perf_counter() - started
    started = time.perf_counter()
    jax.block_until_ready(run())
    return first, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", choices=sorted(SHAPES), default="walker2d")
    parser.add_argument("--fits", type=positive_int, default=25)
    parser.add_argument("--steps", type=positive_int, default=400)
    parser.add_argument("--n-pairs", type=positive_int, default=10_000)
    args = parser.parse_args()
    d_x, d_u = SHAPES[args.task]
    sets = [synthetic(d_x, d_u, args.n_pairs, seed, 0.1) for seed in range(args.fits)]
    seeds = list(range(args.fits))
    dynamics_config = DynamicsConfig(steps=args.steps)
    fit = mixioc.FitConfig(batch_size=512, max_steps=args.steps, patience=10**6,
                           tolerance=0.0, loss_floor=0.0, squashed=True, joint_dynamics=False)
    plain = {"stratified_batches": False}
    bounds = (-np.ones(d_u), np.ones(d_u))

    def dynamics():
        return fit_dynamics_many(sets, seeds, dynamics_config)

    models = dynamics()
    systems = [take(models, i).as_system(np.eye(d_u), 1.0, bounds, dt=0.008)
               for i in range(args.fits)]

    def values(config):
        return lambda: fit_stack(systems, sets, ["iocfdmq"] * args.fits, seeds,
                                 [config] * args.fits)[0]

    joint = fit.replace(joint_dynamics=True)
    rows = [("dynamic networks", dynamics, 256),
            ("value networks, fixed G", values(fit), 1024),
            ("value networks, fixed G, unstratified", values(fit.replace(**plain)), 512),
            ("value networks, joint with G", values(joint), 1024),
            ("value networks, joint with G, unstratified", values(joint.replace(**plain)), 512)]
    print(f"{args.task} shapes (d_x {d_x}, d_u {d_u}), {args.fits} fits per stack, "
          f"{args.steps} steps, {args.n_pairs} pairs each; {jax.device_count()} CPU device, "
          f"jax {jax.__version__}")
    print("| stack | first call s | warm s | ms per step | pair-steps/s |")
    print("|---|---|---|---|---|")
    for name, run, batch in rows:
        first, warm = timed(run)
        per_step = warm / args.steps
        rate = args.fits * batch / per_step
        print(f"| {name} | {first:.1f} | {warm:.2f} | {1e3 * per_step:.2f} | {rate:,.0f} |")


if __name__ == "__main__":
    main()
