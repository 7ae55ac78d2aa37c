"""The representability floor: how close can R^-1 G^T grad V come to an RL expert's actions?

An RL expert need not be of the form R^-1 G(x)^T grad V(x) for any V: read along G's columns
the policy must be a gradient. If that floor is high, no amount of data or tuning lets IOC
match BC. This fits, on one seed's 10^4 optimal pairs of a coverage task (the sweep's draw,
seed 0), IOCfOD with

- the value network at the paper's width (64, 64) for 2000 steps, and at (256, 256) for 2000
  and 6000 steps;
- G learned by the dynamic network (from the same pairs' executed controls), or the
  simulator's own one-step G (central differences at each pair's executed control);
- the clipped policy and the squashed one (`FitConfig.squashed`);

and BC at both widths, and prints each fit's policy error (RMS of u - policy(x) over pairs
and control dimensions, in control units, as the sweeps' tables) on 1000 of its training
pairs (in-distribution) and at the held-out expert states.

With the simulator's G the value scale is sized for that G (as `data_scales` sizes it for a
system's), so that both sources start alike.

    .venv/bin/python benchmarks/probes/representability.py [TASK] [--hyperparameters FILE]
        [--work DIR]   (default: hopper-coverage, the package's recorded choices)

The held-out states are the task's test pool of expert pairs; G there comes from the same
source as at training (the learned network, or the simulator's central differences). Pools
are made in (or reused from) `--work`, by default `$MIXIOC_CACHE/bench/TASK`.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mixioc
from mixioc.core.dynamics import fit_dynamics
from mixioc.core.errors import MixiocError
from mixioc.core.fit import compiled_train, jit_train, prepare
from mixioc.core.io import default_cache_dir
from mixioc.core.policy import batched_raw_policy
from mixioc.experiments.dynamics_table import control_matrix_error
from mixioc.experiments.protocols import check_record, default_config
from mixioc.tasks import gym, mujoco

N_PAIRS = 10_000
TRAINING_SAMPLE = 1000
SETTINGS = (((64, 64), 2000), ((256, 256), 2000), ((256, 256), 6000))
"""(value or BC network width, optimiser steps) of each fit."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", nargs="?", default="hopper-coverage")
    parser.add_argument("--hyperparameters", metavar="FILE")
    parser.add_argument("--work", metavar="DIR",
                        help="where the pools are made or reused (a sweep's folder of the same "
                             "task reuses its pools; default the cache folder)")
    args = parser.parse_args()
    if args.hyperparameters is not None:
        check_record(args.task, args.hyperparameters)
    config = default_config(args.task, hyperparameters=args.hyperparameters)
    task = config.task
    work = Path(args.work) if args.work else default_cache_dir() / "bench" / task.slug
    pools = task.prepare(work, seeds=(0,))["pools"]
    train = gym.draw(pools.of(0), N_PAIRS, 0.0, 0, task.sampling)
    test = pools.test_optimal
    executed = train.controls if train.executed_controls is None else train.executed_controls
    started = time.perf_counter()
    truth_train = mujoco.simulator_control_matrix(task, train.states, executed)
    truth_test = mujoco.simulator_control_matrix(task, test.states, test.controls)
    print(f"simulator G at {train.n + test.n} states: {time.perf_counter() - started:.0f} s")
    dynamics = fit_dynamics(train, config=config.dynamics, periods=task.periods)
    g_error = control_matrix_error(dynamics, truth_test, test.states)
    print(f"learned G at the held-out expert states: {g_error:.3f} off the simulator's "
          "(RMS of ||G_nu - G||_F relative to ||G||_F, as the dynamics tables)")
    system = dynamics.as_system(task.control_cost, task.tau, task.control_bounds, dt=task.dt)
    sample = np.random.default_rng(0).choice(train.n, TRAINING_SAMPLE, replace=False)
    sources = {
        "learned": (None, None),
        "simulator": (jnp.asarray(np.swapaxes(truth_train, 1, 2) / task.dt, jnp.float32),
                      jnp.asarray(np.swapaxes(truth_test, 1, 2) / task.dt, jnp.float32)),
    }
    rows = []
    for width, steps in SETTINGS:
        for squashed in (False, True):
            fit = config.fit_config("iocfod").replace(hidden=width, max_steps=steps,
                                                      squashed=squashed)
            for source, (train_columns, test_columns) in sources.items():
                value, seconds = _fit_value(system, train, fit, train_columns)
                errors = [_error(system, value, squashed, data.states, data.controls, columns)
                          for data, columns in (
                              (train.subset(sample), None if train_columns is None
                               else train_columns[sample]),
                              (test, test_columns))]
                rows.append(("IOCfOD", width, steps, source,
                             "squashed" if squashed else "clipped", *errors, seconds))
                print(_line(rows[-1]), flush=True)
        fit = config.fit_config("bc").replace(hidden=width, max_steps=steps)
        started = time.perf_counter()
        model = mixioc.fit(system, train, "bc", seed=0, config=fit)
        seconds = time.perf_counter() - started
        errors = [_rms(data.controls - model.policy(data.states))
                  for data in (train.subset(sample), test)]
        rows.append(("BC", width, steps, "-", "clipped", *errors, seconds))
        print(_line(rows[-1]), flush=True)
    print()
    print(f"{task.name}: {train.n} optimal pairs of seed 0, {test.n} held-out expert pairs; "
          f"the expert's controls' RMS is {_rms(test.controls):.3f}; the learned G is "
          f"{g_error:.3f} off the simulator's there")
    print("| method | width | steps | G | policy | training error | held-out error | fit s |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(_line(row))


def _fit_value(system, train, fit, columns):
    """IOCfOD's value network on `train`, with G^T per pair from `columns` (n, d_u, d_x) when
    given (else the learned system's), and the value scale sized for that G as
    `mixioc.core.fit.data_scales` sizes it for a system's."""
    ready = prepare(system, train, "iocfod", fit)
    output_scale = ready.output_scale
    batch = ready.batch
    if columns is not None:
        batch = eqx.tree_at(lambda b: b.columns, batch, columns)
        output_scale = ready.control_scale / _sensitivity(system, ready.input_map, columns)
    started = time.perf_counter()
    result = jit_train(compiled_train(system, fit, "iocfod"), jax.random.key(0), batch,
                       ready.input_map, jnp.float32(output_scale), fit.hyper())
    jax.block_until_ready(result.model)
    return result.model, time.perf_counter() - started


def _sensitivity(system, input_map, columns) -> float:
    """The mean over pairs of ||R^-1 G^T diag(dz/dx)||_F / sqrt(d_u)."""
    m = np.einsum("uv,nvx->nux", system.control_cost_inverse, np.asarray(columns)) * (
        input_map.input_gain()[None, None, :])
    return float(np.mean(np.sqrt(np.sum(m**2, axis=(1, 2)) / m.shape[1])))


def _error(system, value, squashed, states, controls, columns) -> float:
    states = jnp.asarray(states, jnp.float32)
    raw = batched_raw_policy(system, value, states, columns)[1]
    return _rms(controls - np.asarray(system.bound(raw, squashed)))


def _rms(residual) -> float:
    """RMS over pairs and control dimensions, as the sweeps' policy-error tables measure it
    (`mixioc.experiments.blocks.policy_errors`)."""
    return float(np.sqrt(np.mean(np.square(residual))))


def _line(row) -> str:
    method, width, steps, source, form, train_error, test_error, seconds = row
    return (f"| {method} | {width[0]}x{width[1]} | {steps} | {source} | {form} | "
            f"{train_error:.3f} | {test_error:.3f} | {seconds:.0f} |")


if __name__ == "__main__":
    try:
        main()
    except MixiocError as error:  # a record without the task's choices, an unknown task
        raise SystemExit(f"representability: {error}") from None
