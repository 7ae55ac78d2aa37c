"""Fitting and scoring one block of a sweep (the cells of one N): a pure function of (config,
task data, cells).

One compiled program per trainer and training size; each draw's dynamic network (a task
without a model) and encoder (a task whose states are observations) is learned once, from
every transition of the draw, whichever method fits it.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mixioc.core.batched import fit_stack
from mixioc.core.chain import PolicyChain
from mixioc.core.config import FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.encoder import EncodedPolicy, encode, encoded, fit_encoders, probe_r2
from mixioc.core.methods import get_method
from mixioc.core.trees import stack, take
from mixioc.experiments.config import Cell, SweepConfig
from mixioc.experiments.dynamics_table import (
    control_matrix_error,
    dynamics_reference,
    dynamics_rows,
    tabled_networks,
)
from mixioc.experiments.fitting import fit_systems
from mixioc.tasks.base import Task


class BlockResult(NamedTuple):
    """What `run_block` measured, in the order of its cells."""

    cells: list[Cell]
    returns: np.ndarray
    """Per cell, the returns of each episode, (cells, episodes)."""
    fit_seconds: np.ndarray
    metrics: dict[str, np.ndarray]
    dynamics: tuple[dict, ...] = ()
    """The dynamics table's rows of the block's own dynamic networks (`run_block`)."""


def _demonstrations(task: Task, data, cells: list[Cell]) -> dict:
    """Each (fraction, N, seed) drawn once: methods of one mix and seed share their data."""
    drawn: dict = {}
    for cell in cells:
        key = (cell.fraction, cell.n_pairs, cell.seed)
        if key not in drawn:
            drawn[key] = task.demonstrations(data, cell.fraction, cell.n_pairs, cell.seed)
    return drawn


def _draws(cells: list[Cell], demos: list[Demonstrations]) -> tuple[dict, list[int]]:
    """The cells' distinct draws, {(fraction, N, seed): demonstrations} in first-seen order,
    and for each cell the position of its draw there: what is learned once per draw (a
    dynamic network, an encoder) is learned from these."""
    sets: dict = {}
    index = []
    for cell, d in zip(cells, demos, strict=True):
        key = (cell.fraction, cell.n_pairs, cell.seed)
        if key not in sets:
            sets[key] = d
        index.append(list(sets).index(key))
    return sets, index


def _systems(task: Task, config: SweepConfig, cells: list[Cell], demos: list[Demonstrations]):
    """The system of every fit of one trainer (`fitting.fit_systems`, which `mixioc fit`
    uses too): the known one, the nominal one (for methods that never read G), or, for a task
    without a model, one learned from every transition of each fit's draw, good and bad,
    whichever method fits it, all of a block's draws in one vmapped program. (An observed
    task has no known model and no periodic coordinate, so its latent needs no flag here.)
    Returns (one system shared by every fit, or one per fit; the learned dynamic networks by
    draw (fraction, N, seed), empty where none was learned)."""
    sets, index = _draws(cells, demos)
    systems, models = fit_systems(task, cells[0].method, list(sets.values()),
                                  [key[2] for key in sets], config.dynamics)
    if not models:  # known, or nominal: one system for every fit
        return systems[0], {}
    learned = dict(zip(sets, models, strict=True))
    return [systems[i] for i in index], learned


def _encoded(task: Task, cells: list[Cell], drawn: dict):
    """Each cell's demonstrations as its fits see them: as drawn, or, for a task whose
    states are observations, in the latent of an encoder learned from every frame of the
    cell's draw, whichever method fits it (one per draw, as the dynamics). Returns
    (demonstrations per cell, encoder per cell or None)."""
    demos = [drawn[(c.fraction, c.n_pairs, c.seed)] for c in cells]
    if task.encoder_config is None:
        return demos, None
    sets, index = _draws(cells, demos)
    stacked = fit_encoders(list(sets.values()), [key[2] for key in sets], task.encoder_config)
    encoders = [take(stacked, i) for i in range(len(sets))]
    latent: dict = {}  # a search repeats a cell at every grid point: encode its pairs once
    for i, d in zip(index, demos, strict=True):
        if i not in latent:
            latent[i] = encoded(encoders[i], d)
    return [latent[i] for i in index], [encoders[i] for i in index]


def fit_block(config: SweepConfig, data, cells: list[Cell], configs: list[FitConfig]):
    """Fit every cell (one N) with its config, one program per trainer. Returns (policies,
    the position in `cells` of each fit in the policies' order, fit seconds per fit, the
    dynamic networks learned on the way, by training set as `_systems` keys them). Cells may
    repeat (a search fits one cell at many grid points): each position is its own fit. On a
    task whose states are observations each policy is an `EncodedPolicy`."""
    task = config.task
    started = time.perf_counter()
    demos, encoders = _encoded(task, cells, _demonstrations(task, data, cells))
    encoding = time.perf_counter() - started
    by_trainer: dict = {}  # one program per trainer and number of training pairs (the
    for position, cell in enumerate(cells):  # user mixes' shares add pairs to N)
        method = get_method(cell.method)
        size = method.training_pairs(demos[position]).n if method.trainer.iterative else 0
        by_trainer.setdefault((method.trainer, size), []).append(position)
    policies, order, seconds, learned = [], [], [], {}
    for positions in by_trainer.values():
        group = [cells[i] for i in positions]
        started = time.perf_counter()
        systems, models = _systems(task, config, group, [demos[i] for i in positions])
        learned.update(models)
        learning = time.perf_counter() - started
        stacked, info = fit_stack(systems, [demos[i] for i in positions],
                                  [c.method for c in group], [c.seed for c in group],
                                  [configs[i] for i in positions])
        if encoders is not None:
            stacked = EncodedPolicy(stack([encoders[i] for i in positions]), stacked)
        policies.append(stacked)
        order += positions
        seconds += [item["fit_seconds"] + learning / len(group) + encoding / len(cells)
                    for item in info]
    return policies, order, np.asarray(seconds), learned


def probe_scores(policies, observations: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Per fit of `EncodedPolicy` stacks, a linear probe's R^2 from its encoder's latent to
    each target on held-out observations (`mixioc.core.encoder.probe_r2`): (fits, k)."""
    scores = []
    for policy in policies:
        for j in range(policy.count):
            scores.append(probe_r2(encode(take(policy.encoders, j), observations), targets))
    return np.asarray(scores)


def policy_errors(policies, test: Demonstrations) -> np.ndarray:
    """Per fit, the RMS difference (over pairs and control dimensions) from the expert's
    controls at held-out expert states."""
    fits = sum(p.count for p in policies)
    states = jnp.asarray(np.tile(test.states, (fits, 1)), jnp.float32)
    controls = np.asarray(PolicyChain(tuple(policies))(states)).reshape(fits, test.n, -1)
    return np.sqrt(np.mean((controls - test.controls[None]) ** 2, axis=(1, 2)))


def fit_g_errors(policies, reference) -> np.ndarray:
    """Per fit, its own learned G (a joint fit's refined one) against the simulator's at the
    held-out expert states of `reference` (`dynamics_reference`), relative
    (`control_matrix_error`); NaN for a fit with no dynamic network of its own (BC) or where
    the simulator's G is not known."""
    errors = []
    for policy in policies:
        for j in range(policy.count):
            if reference is None or reference[1] is None or not getattr(policy, "per_fit",
                                                                         False):
                errors.append(float("nan"))
                continue
            model = take(policy.system, j).dynamics
            errors.append(control_matrix_error(model, reference[1], reference[0][0].states))
    return np.asarray(errors)


def run_block(config: SweepConfig, data, cells: list[Cell], split: str = "test",
              episodes: int | None = None, configs: list[FitConfig] | None = None,
              dynamics=None) -> BlockResult:
    """Fit and evaluate one block of cells: a pure function of (config, task data, cells).
    With `dynamics` (a `dynamics_reference`), also the dynamics table's rows of the dynamic
    networks the block learned (`tabled_networks`)."""
    if configs is None:
        configs = [config.fit_config(cell.method) for cell in cells]
    policies, order, seconds, learned = fit_block(config, data, cells, configs)
    tabled = []
    if dynamics is not None and split == "test":
        tabled = dynamics_rows(config.task, dynamics, tabled_networks(config, learned))
    returns = config.task.evaluate(data, policies, episodes or config.episodes, split)
    metrics = {}
    if "policy_error" in config.task.metrics and split == "test":  # held-out test pairs
        metrics["policy_error"] = policy_errors(policies, config.task.held_out(data)[0])
    if "fit_g_error" in config.task.metrics and split == "test":
        reference = dynamics if dynamics is not None else dynamics_reference(config, data)
        metrics["fit_g_error"] = fit_g_errors(policies, reference)
    probe = config.task.probe_targets(data) if split == "test" else None
    if probe is not None:
        scores = probe_scores(policies, *probe)
        names = [m for m in config.task.metrics if m.startswith("probe_")]
        metrics.update({name: column for name, column in zip(names, scores.T, strict=True)})
    # fit_block groups the cells by trainer; give the results back in the cells' order.
    rows = np.argsort(order)
    return BlockResult(list(cells), returns[rows], seconds[rows],
                       {name: values[rows] for name, values in metrics.items()}, tuple(tabled))
