"""Does a fit depend on how many other fits share its vmapped program?

A sweep fits the encoders, dynamic networks and value fits of one block's seeds as one
vmapped program per stage. `--seeds 0-9` therefore puts seed 4 in a stack of ten where
`--seeds 0-4` puts it in a stack of five. No set is padded and no fit reads another's data,
but a batched program of another size may round its sums differently, and thousands of
optimiser steps can carry such last-digit differences far. This fits one set (by default
N = 800 at the 95/5 mix, seed 4) alone and in stacks of 5 and 10 of the sweep's seeds, and
prints how far apart the fitted functions are: the encoder's latent (pendulum-pixels) and
the dynamic network's G on the true state (pendulum-learned), relative to their largest
entry, on the set's own first 200 pairs.
With `--timing`, it also prints what fitting each encoder alone would cost: the ten sets'
encoders as one stack and one after another, each compiled first.

    .venv/bin/python benchmarks/probes/stack_rounding.py [--n-pairs N] [--fraction F] [--seed S]
                                                  [--timing]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import mixioc
from mixioc.core import encoder as enc
from mixioc.core.dynamics import fit_dynamics_many
from mixioc.core.trees import take
from mixioc.experiments.protocols import default_config

STACKS = (1, 5, 10)


def _members(seed: int, size: int) -> list[int]:
    """The sweep's seeds 0 .. size - 1 (the seed alone for 1); `seed` is among them."""
    return [seed] if size == 1 else list(range(size))


def _encoders(n_pairs, fraction, seed) -> dict[int, np.ndarray]:
    task = mixioc.get_task("pendulum-pixels")
    data = task.prepare(None)
    sets = {s: task.demonstrations(data, fraction, n_pairs, s) for s in range(max(STACKS))}
    observations = np.asarray(sets[seed].states[:200])
    latents = {}
    for size in STACKS:
        members = _members(seed, size)
        stacked = enc.fit_encoders([sets[s] for s in members], members, task.encoder_config)
        latents[size] = enc.encode(take(stacked, members.index(seed)), observations)
    return latents


def _dynamics(n_pairs, fraction, seed) -> dict[int, np.ndarray]:
    task = mixioc.get_task("pendulum-learned")
    config = default_config(task)
    data = task.prepare(None)
    sets = {s: task.demonstrations(data, fraction, n_pairs, s) for s in range(max(STACKS))}
    states = jax.numpy.asarray(sets[seed].states[:200])
    gains = {}
    for size in STACKS:
        members = _members(seed, size)
        stacked = fit_dynamics_many([sets[s] for s in members], members, config.dynamics,
                                    task.periods)
        model = take(stacked, members.index(seed))
        gains[size] = np.asarray(jax.vmap(model.control_matrix)(states))
    return gains


def _timing(n_pairs, fraction) -> None:
    """Ten encoders' fits as one stack against one after another, compiles excluded."""
    task = mixioc.get_task("pendulum-pixels")
    data = task.prepare(None)
    sets = [task.demonstrations(data, fraction, n_pairs, s) for s in range(max(STACKS))]
    config = task.encoder_config
    seeds = list(range(len(sets)))

    def stacked():
        jax.block_until_ready(enc.fit_encoders(sets, seeds, config))

    def alone():
        for demos, seed in zip(sets, seeds, strict=True):
            jax.block_until_ready(enc.fit_encoders([demos], [seed], config))

    print(f"\n{len(sets)} encoders at N = {n_pairs} (compiled first):\n")
    print("| how | seconds |")
    print("|---|---|")
    for name, run in (("one stack", stacked), ("one after another", alone)):
        if name == "one stack":
            run()
        else:
            enc.fit_encoders(sets[:1], seeds[:1], config)  # the one-set program
        started = time.perf_counter()
        run()
        print(f"| {name} | {time.perf_counter() - started:.1f} |", flush=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-pairs", type=int, default=800)
    parser.add_argument("--fraction", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--timing", action="store_true",
                        help="also time ten encoders' fits stacked and one at a time")
    args = parser.parse_args(argv)
    # Refused before any fit: the seed must sit in the smallest stack, 0 .. 4.
    if not 0 <= args.seed < min(s for s in STACKS if s > 1):
        parser.error(f"--seed must be 0-{min(s for s in STACKS if s > 1) - 1} (it must sit in "
                     f"every stack), got {args.seed}")
    if args.n_pairs < 1 or not 0.0 <= args.fraction < 1.0:
        parser.error(f"--n-pairs must be at least 1 and --fraction in [0, 1), got "
                     f"{args.n_pairs} and {args.fraction:g}")
    print(f"N = {args.n_pairs}, share {args.fraction:g}, seed {args.seed}: a fit in a stack of "
          f"k against the same fit alone (largest difference / largest entry)\n")
    print("| what | stack of 5 | stack of 10 | 10 against 5 | bit for bit (5, 10) |")
    print("|---|---|---|---|---|")
    for name, made in (("encoder latent (pendulum-pixels)", _encoders),
                       ("dynamic network's G (pendulum-learned)", _dynamics)):
        out = made(args.n_pairs, args.fraction, args.seed)
        apart = [_apart(out, a, b) for a, b in ((5, 1), (10, 1), (10, 5))]
        same = ", ".join(str(np.array_equal(out[k], out[1])) for k in (5, 10))
        print(f"| {name} | {' | '.join(apart)} | {same} |", flush=True)
    if args.timing:
        _timing(args.n_pairs, args.fraction)


def _apart(out: dict, a: int, b: int) -> str:
    """The largest difference of two fits' outputs over the lone fit's largest entry."""
    return f"{np.abs(out[a] - out[b]).max() / np.abs(out[1]).max():.3g}"


if __name__ == "__main__":
    main()
