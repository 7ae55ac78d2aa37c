"""Many fits of one method and one data size as one compiled program, and their evaluation as
one batched rollout. The sweeps are built from these two functions."""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.fit import (
    HYPER_PARAMETERS,
    FitConfig,
    _compiled_train,
    family,
    fit_kernel,
    prepare,
)
from mixioc.core.model import FittedModel
from mixioc.core.policy import batched_policy
from mixioc.core.system import ControlAffineSystem

_STACKED_RUNS: dict = {}


def _stack(trees):
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *trees)


def _stacked_run(train):
    if train not in _STACKED_RUNS:
        _STACKED_RUNS[train] = eqx.filter_jit(jax.vmap(train))
    return _STACKED_RUNS[train]


class StackedPolicy(eqx.Module):
    """F fitted policies of one kind, stacked on a leading axis; called on (F * E, d_x) states
    (E episodes per model, model-major) it returns (F * E, d_u) controls in one pass."""

    system: ControlAffineSystem | None
    """The system of every fit; None when the fits had systems of their own (learned
    dynamics), which this policy cannot evaluate: build the policy from the fits' models."""
    value_models: eqx.Module | None
    cloned: eqx.Module | None
    count: int = eqx.field(static=True)

    def __call__(self, states):
        if self.system is None:
            raise MixiocError("these fits have one system each; evaluate them with their own "
                              "systems (see mixioc.experiments.mujoco.LearnedPolicies)")
        grouped = states.reshape(self.count, -1, states.shape[-1])
        if self.cloned is not None:
            controls = jax.vmap(lambda net, x: self.system.clip(jax.vmap(net)(x)))(
                self.cloned, grouped)
        else:
            controls = jax.vmap(lambda v, x: batched_policy(self.system, v, x))(
                self.value_models, grouped)
        return controls.reshape(states.shape[0], -1)


def fit_stack(system, demos: list[Demonstrations], methods: list[str],
              seeds: list[int], configs: list[FitConfig]):
    """Fit methods[i] on demos[i] with seeds[i] and configs[i], all in one vmapped program.

    `system` is one `ControlAffineSystem` for every fit, or a list of one per fit (learned
    dynamics, one per data set) sharing R, the bounds and d_x. The methods must be of one
    family (`mixioc.core.fit.family`), the configs may differ only in the traced
    hyper-parameters, and every fit must have the same number of training pairs.
    Returns (StackedPolicy, list of per-fit info dicts); the policy holds the shared system,
    or None when the fits have systems of their own.
    """
    systems = list(system) if isinstance(system, (list, tuple)) else [system] * len(demos)
    if len({s.training_signature for s in systems}) != 1 or len(systems) != len(demos):
        raise MixiocError("one stack needs one system per fit, all with the same R, bounds "
                          "and state size")
    system = systems[0]
    shared = system if all(s is system for s in systems) else None
    started = time.perf_counter()
    kinds = {family(m) for m in methods}
    if len(kinds) != 1:
        raise MixiocError(f"one stack holds one family of methods, got {sorted(set(methods))}")
    kind = kinds.pop()
    statics = {c.replace(**{name: 0.0 for name in HYPER_PARAMETERS}) for c in configs}
    if kind != "kernel" and len(statics) != 1:
        raise MixiocError("configs of one stack may differ only in hyper-parameters")
    ready = [prepare(s, d, m, c)
             for s, d, m, c in zip(systems, demos, methods, configs, strict=True)]
    keys = [jax.random.key(s) for s in seeds]
    if kind == "kernel":
        models = [fit_kernel(s, r.pairs, k, c, r.input_map, r.control_scale)
                  for s, r, k, c in zip(systems, ready, keys, configs, strict=True)]
        stacked = StackedPolicy(shared, _stack(models), None, len(models))
        info = [{"steps": 0} for _ in models]
    else:
        if len({r.batch.states.shape for r in ready}) != 1:
            raise MixiocError("every fit of one stack needs the same number of training pairs")
        train = _compiled_train(system, configs[0], methods[0])
        models, steps, losses = _stacked_run(train)(
            jnp.stack(keys), _stack([r.batch for r in ready]),
            _stack([r.input_map for r in ready]),
            jnp.asarray([r.output_scale for r in ready], jnp.float32),
            _stack([c.hyper() for c in configs]))
        stacked = (StackedPolicy(shared, None, models, len(seeds)) if kind == "bc"
                   else StackedPolicy(shared, models, None, len(seeds)))
        info = [{"steps": int(s), "loss": float(v)} for s, v in zip(steps, losses, strict=True)]
    jax.block_until_ready(stacked)
    elapsed = (time.perf_counter() - started) / len(seeds)
    for item in info:
        item["fit_seconds"] = elapsed
    return stacked, info


def unstack(stacked: StackedPolicy, index: int, method: str, config: FitConfig,
            info: dict) -> FittedModel:
    """One fit of a stack as an ordinary `FittedModel` (to save, or to use alone)."""
    if stacked.system is None:
        raise MixiocError("these fits have one system each; rebuild a FittedModel from the "
                          "fit's own system")

    def pick(tree):
        return None if tree is None else jax.tree_util.tree_map(
            lambda a: a[index] if eqx.is_array(a) else a, tree)

    return FittedModel(method, stacked.system, pick(stacked.value_models),
                       pick(stacked.cloned), config, info)


def episode_returns(rewards: jax.Array, count: int) -> np.ndarray:
    """Per-model returns (count, E) from rollout rewards (count * E, T)."""
    return np.asarray(rewards.sum(axis=1)).reshape(count, -1)
