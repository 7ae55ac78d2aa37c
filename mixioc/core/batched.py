"""Many fits as one compiled program, and their policies as one batched function.

`fit_stack` fits methods of one trainer on data sets of one size (seeds, mixes, grid points,
each with its own system if the dynamics were learned per data set) in one vmapped program;
`StackedPolicy` evaluates all of them on a batch of states in one pass. Sweeps and searches
are built from these two.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp

from mixioc.core.config import FitConfig
from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.fit import compiled_train, prepare, refined_system
from mixioc.core.methods import get_method
from mixioc.core.model import ModelPolicy
from mixioc.core.programs import built_once
from mixioc.core.system import AbstractSystem
from mixioc.core.trees import stack


def _stacked_run(train, joint: bool = False):
    """The vmapped, compiled train function; a joint fit's batches carry dynamic networks,
    whose non-array fields (activations) `eqx.filter_vmap` passes through unmapped."""
    return built_once("stack", (train, joint), lambda: eqx.filter_jit(
        eqx.filter_vmap(train) if joint else jax.vmap(train)))


class StackedPolicy(eqx.Module):
    """`count` fitted policies of one trainer, stacked on a leading axis; called on
    (count * E, d_x) states (E per model, model-major) it returns (count * E, d_u) controls in
    one pass.

    `system` is the one system of every fit, or, with `per_fit`, a stack of systems (learned
    dynamics, one per fit) vmapped beside the models.
    """

    system: AbstractSystem
    value_models: eqx.Module | None
    cloned: eqx.Module | None
    count: int = eqx.field(static=True)
    per_fit: bool = eqx.field(static=True, default=False)
    squashed: bool = eqx.field(static=True, default=False)
    """The value models' policies squash into the box instead of clipping
    (`FitConfig.squashed`)."""

    def __call__(self, states):
        grouped = states.reshape(self.count, -1, states.shape[-1])
        controls = eqx.filter_vmap(
            lambda system, value, cloned, x: ModelPolicy(system, value, cloned,
                                                         self.squashed)(x),
            in_axes=(eqx.if_array(0) if self.per_fit else None, *[eqx.if_array(0)] * 3))(
            self.system, self.value_models, self.cloned, grouped)
        return controls.reshape(states.shape[0], -1)


def fit_stack(system, demos: list[Demonstrations], methods: list, seeds: list[int],
              configs: list[FitConfig]):
    """Fit methods[i] on demos[i] with seeds[i] and configs[i], all in one program.

    `system` is one system for every fit, or a list of one per fit (learned dynamics, one per
    data set) sharing R, the bounds and d_x. The methods must share one trainer; for an
    iterative trainer the configs may differ only in the traced hyper-parameters, and every
    fit must have the same number of training pairs. Returns (StackedPolicy, list of per-fit
    info dicts with steps, loss and fit_seconds).
    """
    several = isinstance(system, (list, tuple))
    systems = list(system) if several else [system] * len(demos)
    if len({s.training_signature for s in systems}) != 1 or len(systems) != len(demos):
        raise MixiocError("one stack needs one system per fit, all with the same R, bounds "
                          "and state size")
    methods = [get_method(m) for m in methods]
    configs = [c.resolved(s, m, d)
               for c, s, m, d in zip(configs, systems, methods, demos, strict=True)]
    trainers = {m.trainer for m in methods}
    if len(trainers) != 1:
        raise MixiocError(f"one stack holds one trainer's methods, got "
                          f"{sorted({m.name for m in methods})}")
    trainer = trainers.pop()
    per_fit = several and not all(s is systems[0] for s in systems)
    started = time.perf_counter()
    if trainer.iterative and len({c.static() for c in configs}) != 1:
        raise MixiocError("configs of one stack may differ only in hyper-parameters")
    ready = [prepare(s, d, m, c)
             for s, d, m, c in zip(systems, demos, methods, configs, strict=True)]
    keys = [jax.random.key(s) for s in seeds]
    refined = None
    if not trainer.iterative:
        models = [trainer.solve(s, r.pairs, k, c, r.input_map, r.control_scale)
                  for s, r, k, c in zip(systems, ready, keys, configs, strict=True)]
        info = [{"steps": 0} for _ in models]
        stacked_models = stack(models)
    else:
        if len({r.batch.states.shape for r in ready}) != 1:
            raise MixiocError("every fit of one stack needs the same number of training pairs")
        train = compiled_train(systems[0], configs[0], methods[0])
        result = _stacked_run(train, ready[0].batch.dynamics is not None)(
            jnp.stack(keys), stack([r.batch for r in ready]), stack([r.input_map for r in ready]),
            jnp.asarray([r.output_scale for r in ready], jnp.float32),
            stack([c.hyper() for c in configs]))
        stacked_models = result.model
        refined = result.dynamics
        info = [{"steps": int(s), "loss": float(v)}
                for s, v in zip(result.steps, result.loss, strict=True)]
    value, cloned = ((stacked_models, None) if trainer.produces == "value"
                     else (None, stacked_models))
    if refined is not None:  # a joint fit: each fit runs on its own refined network
        per_fit = True
    shared = refined_system(stack(systems), refined) if per_fit else systems[0]
    squashed = bool(configs[0].squashed and trainer.produces == "value"
                    and systems[0].bounded)
    stacked = StackedPolicy(shared, value, cloned, len(seeds), per_fit, squashed)
    jax.block_until_ready(stacked)
    elapsed = (time.perf_counter() - started) / len(seeds)
    for item in info:
        item["fit_seconds"] = elapsed
    return stacked, info
