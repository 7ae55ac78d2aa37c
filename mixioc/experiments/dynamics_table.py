"""The dynamics table: the dynamic network's next-state error on held-out optimal and
sub-optimal pairs per (training mix, N, seed), the paper's Fig. 2a, and the learned G against
the simulator's where the task knows it.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from mixioc.core.dynamics import fit_dynamics_many, prediction_error
from mixioc.core.trees import take
from mixioc.experiments.config import SweepConfig, share_key
from mixioc.experiments.records import ResultTable
from mixioc.experiments.task_protocols import outputs
from mixioc.tasks.base import Task

DYNAMICS_COLUMNS = ("task", "suboptimal_fraction", "n_pairs", "seed", "error_optimal",
                    "error_suboptimal")


def dynamics_key(row) -> tuple:
    """A dynamics row's cell, (share, N, seed), as the table keys it."""
    return (share_key(row["suboptimal_fraction"]), int(row["n_pairs"]), int(row["seed"]))


def control_matrix_error(model, true_g: np.ndarray, states) -> float:
    """The learned one-step G_nu against the simulator's at `states`: the RMS over states of
    ||G_nu - G||_F, relative to the RMS of ||G||_F."""
    learned = np.asarray(jax.vmap(model.control_matrix)(jnp.asarray(states, jnp.float32)))
    miss = np.sum((learned - true_g) ** 2, axis=(1, 2)).mean()
    return float(np.sqrt(miss / np.sum(true_g ** 2, axis=(1, 2)).mean()))


def dynamics_columns(task: Task) -> tuple[str, ...]:
    """The dynamics table's columns: the cell, the next-state errors, the task's extras."""
    return DYNAMICS_COLUMNS + tuple(task.dynamics_metrics)


def dynamics_reference(config: SweepConfig, data):
    """What the dynamics table measures the dynamic networks against: (the held-out optimal and
    sub-optimal pairs, the true G at the optimal ones' states or None), or None where the
    sweep keeps no dynamics table."""
    task = config.task
    # An observed task's dynamics live in each fit's own latent: no common table of them.
    if task.system() is not None or not config.dynamics_fractions or (
            task.encoder_config is not None):
        return None
    held_out = task.held_out(data)
    if held_out is None:
        return None
    true_g = None
    if "g_error" in task.dynamics_metrics:
        true_g = task.true_control_matrix(data, held_out[0].states, held_out[0].controls)
    return held_out, true_g


def dynamics_rows(task: Task, reference, measured) -> list[dict]:
    """The dynamics table's rows for `measured`, ((fraction, N, seed, dynamic network), ...),
    against `reference` (`dynamics_reference`)."""
    held_out, true_g = reference
    rows = []
    for f, n, s, model in measured:
        errors = [float(prediction_error(model, t.states, t.controls, t.next_states).mean())
                  for t in held_out]
        row = {"task": task.name, "suboptimal_fraction": f"{f:.2f}", "n_pairs": n,
               "seed": s, "error_optimal": f"{errors[0]:.6f}",
               "error_suboptimal": f"{errors[1]:.6f}"}
        if true_g is not None:
            row["g_error"] = f"{control_matrix_error(model, true_g, held_out[0].states):.6f}"
        rows.append(row)
    return rows


def tabled_networks(config: SweepConfig, learned: dict) -> list[tuple]:
    """Of the dynamic networks a block learned (`blocks._systems`' keys), those the dynamics table
    measures, as (fraction, N, seed, network): a training set of one of its shares (exactly:
    0.126 is not the table's 0.13, though both are written 0.13) at one of its N. Each set
    is a whole draw, the table's draw at that share, so the table need not fit it again. The
    rows equal those `run_dynamics` would fit where a vmapped fit's digits do not depend on
    how many fits run beside it, as measured on this
    project's CPU (tests/test_experiments.py); that is not guaranteed on every backend."""
    shares = {float(f) for f in config.dynamics_fractions}
    chosen: dict = {}
    for (f, n, s), model in learned.items():
        if n in config.n_pairs and float(f) in shares:
            chosen.setdefault((share_key(f), n, s), (f, n, s, model))
    return list(chosen.values())


def open_table(task: Task, out: Path) -> ResultTable:
    """A sweep folder's dynamics table, as it stands (rows already measured are kept)."""
    return ResultTable(out / outputs(task)["dynamics"], dynamics_columns(task), dynamics_key)


def run_dynamics(config: SweepConfig, data, out: Path, progress: bool = True,
                 reference=None, table: ResultTable | None = None) -> list[dict]:
    """The dynamic network's next-state error on held-out optimal and sub-optimal pairs,
    per (N, training mix, seed) (the paper's Fig. 2a), and where the task knows the true G
    (`dynamics_metrics` 'g_error'), the learned G's relative error at the held-out expert
    states; resumable like the returns. Every row is made by `dynamics_rows`: `run_sweep`
    adds those of the blocks' own networks to the table (`table`, opened once by
    `open_table`), and this fits the networks of the rows still missing (`reference`: a
    `dynamics_reference` already made)."""
    task = config.task
    reference = reference or dynamics_reference(config, data)
    if reference is None:
        return []
    table = table if table is not None else open_table(task, out)
    bar = tqdm(total=len(config.n_pairs), desc=f"{task.name} dynamics", unit="N",
               disable=not progress)
    for n in config.n_pairs:
        cells = [(f, s) for f in config.dynamics_fractions for s in config.seeds
                 if (share_key(f), n, s) not in table.done]
        if cells:
            sets = [task.demonstrations(data, f, n, s) for f, s in cells]
            models = fit_dynamics_many(sets, [s for _, s in cells], config.dynamics, task.periods)
            table.add(dynamics_rows(task, reference, [(f, n, s, take(models, i))
                                                      for i, (f, s) in enumerate(cells)]))
        bar.update(1)
    bar.close()
    return sorted(table.rows, key=dynamics_key)
