"""From demonstrations and a task to fitted models, one path for `mixioc fit` and the sweeps'
blocks alike.

The system of a fit is chosen in one place (`fit_systems`): the task's known model; for a
method that never reads G (behaviour cloning), R, tau and the bounds with F = G = 0; else a
dynamic network learned from every transition of the fit's demonstrations, good and bad,
whichever method fits them. Where the states are observations an encoder is learned first,
from every frame, and the rest happens in its latent (no model is known there, and no
coordinate is periodic). `fit_model` runs that path for one fit and returns the model that
`mixioc fit` saves; a sweep's block (`mixioc.experiments.blocks`) runs it for many fits at
once, as vmapped programs.

A fit's settings, in the order they are resolved (each on top of the one before):
`FitConfig`'s defaults; for a recorded sweep protocol, `protocols.MEASURED_SETTINGS` (unless
it runs on the library's defaults); the task protocol's "fit" entry (a mini-batch size); the
recorded search choices for the method (`hyperparameters.json`); an ablation's changes (a
sweep) or the user's `--set` (`mixioc fit`); last, `FitConfig.resolved` fills what is still
None (the squashed policy, the joint fit) from the system and the method. One `FitConfig`
then reaches the loss.
"""

from __future__ import annotations

import numpy as np

from mixioc.core.config import FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import DynamicsConfig, fit_dynamics, fit_dynamics_many
from mixioc.core.encoder import EncoderConfig, encoded, fit_encoder
from mixioc.core.errors import MixiocError
from mixioc.core.fit import fit
from mixioc.core.methods import get_method
from mixioc.core.model import FittedModel
from mixioc.core.system import NominalSystem
from mixioc.core.trees import take
from mixioc.experiments.protocols import fit_defaults
from mixioc.tasks.base import Task


def fit_systems(task: Task, method, sets: list[Demonstrations], seeds: list[int],
                dynamics: DynamicsConfig | None = None, control_cost: np.ndarray | None = None,
                latent: bool = False, stacked: bool = True) -> tuple[list, list]:
    """The system each fit of `method` on `task` uses, one per demonstration set in `sets`
    (with its seed): the known model; for a method that never reads G, R, tau and the bounds
    (`Task.nominal_system`, or over the latent's states); else one dynamic network per set,
    learned from every transition of it (`dynamics` its settings), as a system with R, tau
    and the bounds. `control_cost` replaces the task's R (a model's own R cannot be
    replaced); in an encoder's `latent` no model is known and no coordinate is periodic.
    `stacked`: the networks as one vmapped program (`fit_dynamics_many`, a sweep's block)
    rather than one by one (`fit_dynamics`, `mixioc fit`): the two agree up to rounding.
    Returns (the systems, the dynamic networks learned, one per set; empty where none was)."""
    method = get_method(method)
    known = None if latent else task.system()
    if known is not None:
        if control_cost is not None:
            raise MixiocError(f"a control cost: {task.name} has a known model with its own R")
        return [known] * len(sets), []
    cost = task.control_cost if control_cost is None else control_cost
    periods = () if latent else task.periods
    if not method.trainer.reads_dynamics:
        nominal = (task.nominal_system() if control_cost is None and not latent else
                   NominalSystem(sets[0].state_dim, cost, task.tau, task.control_bounds,
                                 name=task.name, periods=periods))
        return [nominal] * len(sets), []
    config = dynamics or DynamicsConfig()
    if stacked:
        together = fit_dynamics_many(sets, seeds, config, periods)
        models = [take(together, i) for i in range(len(sets))]
    else:
        models = [fit_dynamics(d, seed=s, config=config, periods=periods)
                  for d, s in zip(sets, seeds, strict=True)]
    systems = [model.as_system(cost, task.tau, task.control_bounds, dt=task.dt, name=task.name)
               for model in models]
    return systems, models


def fit_model(task: Task, demos: Demonstrations, method, seed: int = 0,
              config: FitConfig | None = None, control_cost: np.ndarray | None = None,
              encoder: EncoderConfig | None = None, dynamics: DynamicsConfig | None = None,
              progress: bool = False) -> FittedModel:
    """One fit of `method` on `task`'s demonstrations `demos`, as `mixioc fit --env` makes it:
    with an `encoder` configuration, an encoder learned from every frame (the files need next
    states) and the demonstrations in its latent; the system chosen by `fit_systems` (one
    dynamic network, learned alone); then V (or the cloned policy) with `config` (default
    `protocols.fit_defaults(task, method)`, which the caller resolves beforehand). The model
    keeps the encoder, the task's name and its environment id."""
    method = get_method(method)
    config = fit_defaults(task, method) if config is None else config
    learned_encoder = None
    if encoder is not None:
        if demos.next_states is None:
            raise MixiocError("an encoder learns from frames and the next frames: the files "
                              "need next states (record them with transitions)")
        learned_encoder = fit_encoder(demos, seed=seed, config=encoder)
        demos = encoded(learned_encoder, demos)
    systems, _ = fit_systems(task, method, [demos], [seed], dynamics, control_cost,
                             latent=learned_encoder is not None, stacked=False)
    model = fit(systems[0], demos, method.name, seed=seed, config=config, progress=progress)
    model.encoder = learned_encoder
    model.metadata["task"] = task.name
    if getattr(task, "env_id", None):
        model.metadata["env_id"] = task.env_id
    return model
