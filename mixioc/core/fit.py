"""Fitting: every method of `mixioc.METHODS` on a system and its demonstrations.

A network fit is `make_train(system, config, method)(key, batch, input_map, output_scale,
hyper)`: one pure function, jit-compiled as a whole (a `lax.while_loop` of `lax.scan` chunks of
optax Adam steps that stops once the loss stops improving), so that seeds, hyper-parameter
grids and different data sets of one size are one `jax.vmap`. Which network and loss it trains
comes from the method's trainer (`mixioc.core.methods`); closed-form methods (the kernel
baseline) are solved directly.

One concept: the optimiser loop every network fit shares, and `fit` and `fit_many`, which
prepare its data and run it; what each method trains lives in `mixioc.core.methods`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from mixioc.core.config import HYPER_PARAMETERS, FitConfig
from mixioc.core.data import Demonstrations, check_against_system
from mixioc.core.errors import MixiocError
from mixioc.core.joint import check_joint, joint_batch, joint_loss, joint_parts
from mixioc.core.losses import Batch
from mixioc.core.methods import METHODS, Method, get_method
from mixioc.core.model import FittedModel
from mixioc.core.policy import control_columns
from mixioc.core.programs import built_once
from mixioc.core.system import AbstractSystem
from mixioc.core.trees import take
from mixioc.core.value import InputMap, box_input_map, make_input_map

__all__ = ["HYPER_PARAMETERS", "METHODS", "FitConfig", "Prepared", "TrainResult",
           "compiled_train", "cosine_schedule", "data_scales", "fit", "fit_many", "jit_train",
           "make_batch", "make_train", "policy_error", "prepare", "refined_system",
           "stratified_rows"]


# --- scales and batches ------------------------------------------------------------------------


def data_scales(system: AbstractSystem, states: np.ndarray, controls: np.ndarray,
                periodic_features: bool = True, state_box=None, value: bool = True
                ) -> tuple[InputMap, float, float | None]:
    """(input_map, control_scale c, value_scale s) from the training data (the input map from
    `state_box` instead, when one is given).

    c is the RMS demonstrated control. s makes an O(1) gradient of the network in normalised
    coordinates produce controls of size c: with M(x) = R^-1 G(x)^T diag(dz/dx), the policy is
    s M(x) grad_z net, so s = c / mean_x (||M(x)||_F / sqrt(d_u)). With `value=False` (a
    method that fits a policy directly) s is not needed and is None; G is then never read.
    """
    if state_box is None:
        input_map = make_input_map(states, system.periods, periodic_features)
    else:
        if len(state_box) != system.state_dim:
            raise MixiocError(f"state_box has {len(state_box)} (low, high) pairs for a "
                              f"{system.state_dim}-dimensional state")
        input_map = box_input_map(state_box, system.periods, periodic_features)
    control_scale = float(np.sqrt(np.mean(np.square(controls))))
    if not control_scale > 1e-12:
        control_scale = 1.0
    if not value:
        return input_map, control_scale, None
    gain = jnp.asarray(input_map.input_gain(), jnp.float32)
    inverse = jnp.asarray(system.control_cost_inverse, jnp.float32)

    def sensitivity(x):
        m = (inverse @ system.control_matrix(x).T) * gain[None, :]
        return jnp.sqrt(jnp.sum(m**2) / m.shape[0])

    sample = jnp.asarray(states[:: max(1, len(states) // 512)], jnp.float32)
    typical = float(jnp.mean(jax.vmap(sensitivity)(sample)))
    if not typical > 1e-12:
        raise MixiocError("G(x) is zero at every demonstrated state: controls cannot inform V")
    return input_map, control_scale, control_scale / typical


def make_batch(system: AbstractSystem, pairs: Demonstrations, method,
               control_scale: float, joint: bool = False) -> Batch:
    """The pairs, their per-pair weights (D+ and D-) as `method` sees them, and, for methods
    that read G, G(x)^T at each pair (so the compiled fit reads G from the batch, not from the
    system); with `joint` (a value method on a learned system), each pair's transition and
    the system's dynamic network instead (`mixioc.core.joint`)."""
    method = get_method(method)
    positive, negative = method.weights(pairs)
    states = jnp.asarray(pairs.states.astype(np.float32))
    controls = jnp.asarray(pairs.controls.astype(np.float32))
    if joint and method.trainer.reads_dynamics:
        return joint_batch(system, Batch(states, controls, jnp.asarray(positive),
                                         jnp.asarray(negative), jnp.float32(control_scale)),
                           pairs)
    # Eager, not jitted: a learned system's G closes over its weights, and a jit would compile
    # once per system.
    columns = control_columns(system, states) if method.trainer.reads_dynamics else None
    return Batch(states, controls, jnp.asarray(positive), jnp.asarray(negative),
                 jnp.float32(control_scale), columns)


# --- the compiled fit -------------------------------------------------------------------------


def cosine_schedule(peak, total: int) -> Callable:
    """An optax schedule: `peak` decayed along a half cosine to 2% of it over `total` steps,
    then held. `peak` may be a traced value (a vmapped grid of learning rates)."""
    def schedule(count):
        fraction = jnp.minimum(count / total, 1.0)
        return peak * (0.02 + 0.98 * 0.5 * (1.0 + jnp.cos(jnp.pi * fraction)))

    return schedule


class TrainResult(NamedTuple):
    """What a compiled fit returns (each field gains leading axes under vmap)."""

    model: eqx.Module
    steps: jax.Array
    """Optimiser steps taken."""
    loss: jax.Array
    """Mean loss over the last quarter of the last chunk, in control-scale units."""
    history: dict
    """Per chunk of `check_every` steps, the mean loss and each of its parts over the chunk's
    last quarter, shape (chunks,) each; NaN after the fit stopped."""
    dynamics: eqx.Module | None = None
    """A joint fit's refined dynamic network's arrays (`FitConfig.joint_dynamics`; the network
    with None for its non-array fields, so that it vmaps; see `refined_system`), else None."""


def stratified_rows(batch: Batch, key, size: int, among: str = "other") -> Batch:
    """One step's mini-batch of a value fit: `size` rows drawn among D+ (the rows of positive
    weight) and, after them, `size` among the other rows (D-, and for IOCfOD the pairs that
    only its dynamics read), with their D+ weight zeroed; with no other rows, the second
    half is drawn among all rows. So the D+ half is the same rows, drawn by the same key, for
    every method given the same D+, whatever else it is given: the sub-optimal pairs take
    no place from the optimal ones, and with lambda_minus = 0 IOCfDMQ's steps are IOCfOD's
    (tests/test_mixed.py). With `among` 'union' (ISW-BC's expert and union batches) the
    second half is drawn among all rows and the first half's D- weight is zeroed too. Pure
    and vmappable: the counts are traced."""
    rows = batch.states.shape[0]
    plus = batch.positive_weight > 0
    order = jnp.argsort(~plus, stable=True)  # D+ rows first, each kind in its own order
    n_plus = jnp.sum(plus)
    n_other = rows - n_plus
    first = order[jax.random.randint(key, (size,), 0, n_plus)]
    other_key = jax.random.fold_in(key, 1)
    among_other = order[n_plus + jax.random.randint(other_key, (size,), 0,
                                                    jnp.maximum(n_other, 1))]
    anywhere = jax.random.randint(other_key, (size,), 0, rows)
    if among == "union":
        head = batch.rows(first)
        head = eqx.tree_at(lambda b: b.negative_weight, head,
                           jnp.zeros_like(head.negative_weight))
        half = batch.rows(anywhere)
        half = eqx.tree_at(lambda b: b.positive_weight, half,
                           jnp.zeros_like(half.positive_weight))
        return head.joined(half)
    second = jnp.where(n_other > 0, among_other, anywhere)
    half = batch.rows(second)
    half = eqx.tree_at(lambda b: b.positive_weight, half, jnp.zeros_like(half.positive_weight))
    return batch.rows(first).joined(half)


def _optimise(loss_fn, params, rebuild, hyper, config: FitConfig, progress, batch: Batch,
              key, weight_decay: bool = False, early_stopping: bool = False,
              criterion: str | None = None, stratified: str | None = None):
    """Adam (AdamW with `weight_decay`) on `loss_fn(rebuild(params), batch, hyper) ->
    (loss, parts)` until converged or max_steps; with `config.batch_size`, each step sees
    that many pairs of `batch`, drawn with `key` (with `stratified` 'other' or 'union', that
    many D+ pairs and as many others or as many of all: `stratified_rows`).

    Returns (params, steps_taken, final_loss, history). The fit stops after `patience` chunks
    without a relative improvement of `tolerance` on the best chunk loss. With
    `early_stopping` the parameters returned are those at the end of the chunk whose mean
    'validation' part (the loss on held-out pairs) was lowest (early stopping with the whole
    budget as its patience), or with hyper-parameter `keep_best` 0 the last ones. A chunk
    whose loss turns non-finite is undone and ends the fit, so a diverging setting returns its
    last finite model. `criterion` names a non-negative part of the loss that the stopping
    test (and the returned final loss) reads instead of the total, for a total that may be
    negative (a likelihood term).
    """
    total = config.max_steps
    decay = [optax.add_decayed_weights(hyper["weight_decay"])] if weight_decay else []
    optimiser = optax.chain(
        optax.scale_by_adam(), *decay,
        optax.scale_by_learning_rate(cosine_schedule(hyper["learning_rate"], total)))
    opt_state = optimiser.init(params)

    rows = batch.states.shape[0]
    sampled = config.batch_size is not None and int(config.batch_size) < rows
    chunks = -(-total // config.check_every)
    _, parts_shape = jax.eval_shape(lambda p: loss_fn(rebuild(p), batch, hyper), params)
    history = {name: jnp.full((chunks,), jnp.nan, jnp.float32)
               for name in ("loss", *parts_shape)}

    def step(carry, _):
        params, opt_state, count = carry
        seen = batch
        if sampled and stratified:
            seen = stratified_rows(batch, jax.random.fold_in(key, count), config.batch_size,
                                   stratified)
        elif sampled:
            index = jax.random.randint(jax.random.fold_in(key, count), (config.batch_size,), 0,
                                       rows)
            seen = batch.rows(index)
        (loss, parts), grads = jax.value_and_grad(
            lambda p: loss_fn(rebuild(p), seen, hyper), has_aux=True)(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, count + 1), (loss, parts)

    def chunk(carry, length: int):
        params, opt_state, count, best, stale, last, history, kept = carry
        (new_params, new_state, new_count), (losses, parts) = jax.lax.scan(
            step, (params, opt_state, count), None, length=length)
        tail = max(1, length // 4)
        current = jnp.mean((losses if criterion is None else parts[criterion])[-tail:])
        finite = jnp.isfinite(current) & jnp.isfinite(jnp.mean(losses[-tail:]))

        def keep(new, old):
            return jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, old)

        if progress is not None:
            jax.debug.callback(progress, new_count, current)
        index = count // config.check_every
        means = {"loss": jnp.mean(losses[-tail:]),
                 **{name: jnp.mean(v[-tail:]) for name, v in parts.items()}}
        history = {name: history[name].at[index].set(means[name]) for name in history}
        improved = current < best * (1.0 - config.tolerance)  # losses are non-negative
        stale = jnp.where(improved, 0, stale + 1)
        stale = jnp.where(finite, stale, config.patience)  # a diverged chunk ends the fit
        if early_stopping:  # the parameters where the held-out loss was lowest so far
            params_kept, lowest = kept
            lower = finite & ((means["validation"] < lowest) | (hyper["keep_best"] < 0.5))
            kept = (jax.tree_util.tree_map(lambda a, b: jnp.where(lower, a, b), new_params,
                                           params_kept),
                    jnp.where(lower, means["validation"], lowest))
        return (keep(new_params, params), keep(new_state, opt_state), new_count,
                jnp.where(improved & finite, current, best), stale,
                jnp.where(finite, current, last), history, kept)

    def more(carry, length: int):
        _, _, count, best, stale, _, _, _ = carry
        return (count + length <= total) & (stale < config.patience) & (
            best > config.loss_floor)

    start = (params, opt_state, jnp.int32(0), jnp.float32(jnp.inf), jnp.int32(0),
             jnp.float32(jnp.inf), history,
             (params, jnp.float32(jnp.inf)) if early_stopping else None)
    carry = jax.lax.while_loop(lambda c: more(c, config.check_every),
                               lambda c: chunk(c, config.check_every), start)
    remainder = total % config.check_every
    if remainder:  # a last, shorter chunk: the fit never takes more than max_steps steps
        carry = jax.lax.cond(more(carry, remainder), lambda c: chunk(c, remainder),
                             lambda c: c, carry)
    params, _, count, _, _, last, history, kept = carry
    return (kept[0] if early_stopping else params), count, last, history


def make_train(system: AbstractSystem, config: FitConfig, method="iocfdmq",
               progress: Callable | None = None):
    """Return train(key, batch, input_map, output_scale, hyper) -> `TrainResult`.

    Pure and jit-able; vmap it over keys (seeds), hyper dicts (a grid) or whole batches.
    Methods of one trainer share one train function: which pairs count as D+ and D- is in the
    batch. `progress(step, loss)`, if given, is called after every chunk of steps.
    """
    config = config.resolved(system, get_method(method))
    trainer = get_method(method).trainer
    if not trainer.iterative:
        iterative = [name for name, m in METHODS.items() if m.trainer.iterative]
        raise MixiocError(f"method {get_method(method).name!r} is solved in closed form, not "
                          f"trained; the iterative methods are {', '.join(iterative)}")
    joint = config.joint_dynamics and trainer.reads_dynamics
    if joint:
        check_joint(system)

    def train(key, batch: Batch, input_map: InputMap, output_scale, hyper) -> TrainResult:
        if joint and batch.dynamics is None:
            raise MixiocError("a joint fit's batch lacks its transitions and dynamic network; "
                              "build it with make_batch(..., joint=True)")
        if trainer.reads_dynamics and not joint and batch.columns is None:
            # The compiled fit is shared by systems with one training_signature: G must come
            # with the batch, never from the system this function was built with.
            raise MixiocError("the batch lacks G(x)^T (Batch.columns); build it with make_batch")
        model = trainer.initial(key, input_map, output_scale * hyper["output_gain"], system,
                                config)
        if joint:  # both networks train, from the batch's dynamic network
            start = eqx.tree_at(lambda s: s.dynamics, system, batch.dynamics)
            trainable, assemble = joint_parts(model, start)
        else:  # only the network trains: the input map and output scale are fixed normalisers
            trainable = model.net
            assemble = lambda net: eqx.tree_at(lambda m: m.net, model, net)  # noqa: E731
        params, static = eqx.partition(trainable, eqx.is_inexact_array)

        def rebuild(p):
            return assemble(eqx.combine(p, static))

        def loss_fn(candidate, seen, hyper):
            settings = config.traced(hyper)  # the one object the loss reads
            if joint:
                return joint_loss(trainer, *candidate, seen, settings)
            return trainer.loss(candidate, system, seen, settings)

        # The sampling key is folded from the seed's key, which initialises the model as it
        # did before mini-batches existed.
        params, steps, loss, history = _optimise(loss_fn, params, rebuild, hyper, config,
                                                 progress, batch,
                                                 jax.random.fold_in(key, 0x5EED),
                                                 trainer.weight_decay, trainer.early_stopping,
                                                 criterion="ioc" if joint else
                                                 trainer.criterion,
                                                 stratified=trainer.paired_batches or (
                                                     "other" if config.stratified_batches and
                                                     trainer.reads_dynamics else None))
        if joint:
            value, refined = rebuild(params)
            return TrainResult(value, steps, loss, history,
                               eqx.filter(refined.dynamics.net, eqx.is_inexact_array))
        return TrainResult(rebuild(params), steps, loss, history)

    return train


def compiled_train(system: AbstractSystem, config: FitConfig, method, progress: bool = False):
    """The train function of `make_train`, built once per (what training reads of the system,
    the static config, the trainer): repeated fits, every method of one trainer, and every
    system with the same R, bounds and state size reuse one compiled program. Training takes G
    from the batch (`Batch.columns`) and never calls F or G, so systems that differ only
    there share it. Hyper-parameters are traced, so they are not keyed. With `progress`, the
    program reports each chunk to the bar that `fit(..., progress=True)` shows."""
    config = config.resolved(system, get_method(method))
    trainer = get_method(method).trainer
    # A joint fit reads G / dt from the network it refines, so dt is part of what it reads.
    joint_dt = getattr(system, "dt", None) if config.joint_dynamics else None
    key = (system.training_signature, joint_dt, config.static(), trainer, bool(progress))
    return built_once("fit", key, lambda: make_train(system, config.static(), method,
                                                      _report_progress if progress else None))


@eqx.filter_jit
def jit_train(train, key, batch, input_map, output_scale, hyper) -> TrainResult:
    """One compiled call of a train function (the function itself is the cache key)."""
    return train(key, batch, input_map, output_scale, hyper)


_BARS: list = []
"""The progress bars of the fits running now; compiled fits report to the latest."""


def _report_progress(step, loss) -> None:
    if _BARS:
        bar = _BARS[-1]
        bar.set_postfix(loss=f"{float(loss):.3g}", refresh=False)
        bar.update(int(step) - bar.n)


@contextlib.contextmanager
def _progress_bar(total: int, description: str, enabled: bool):
    if not enabled:
        yield
        return
    bar = tqdm(total=total, desc=description, unit="step")
    _BARS.append(bar)
    try:
        yield
    finally:
        _BARS.remove(bar)
        bar.close()


# --- the one-call API ---------------------------------------------------------------------------


class Prepared(NamedTuple):
    """What a fit computes from the data before its compiled part."""

    pairs: Demonstrations
    """The pairs the fit is given (`Method.training_pairs`: all of them for the value
    network's methods, whose weights pick the pairs each loss reads, else D+)."""
    batch: Batch
    input_map: InputMap
    control_scale: float
    output_scale: float
    """The model's fixed output scale: the value scale, or the control scale for a method
    that fits a policy directly."""


def prepare(system: AbstractSystem, demos: Demonstrations, method,
            config: FitConfig) -> Prepared:
    """Check the inputs and compute the pairs, normalisers and weighted batch of one fit
    (`config` as `FitConfig.resolved` makes it for this system and method)."""
    if not isinstance(system, AbstractSystem):
        raise MixiocError("system must be a mixioc system (ControlAffineSystem or "
                          "LearnedSystem)")
    if not isinstance(demos, Demonstrations):
        raise MixiocError("demos must be mixioc.Demonstrations")
    method = get_method(method)
    config.validate()
    check_against_system(demos, system.state_dim, system.control_dim)
    if config.squashed and not system.bounded:
        raise MixiocError("squashed needs control bounds: without a box there is nothing to "
                          "squash into")
    pairs = method.training_pairs(demos)
    normalising = pairs  # label-blind reads no label, so every pair is its D+
    if (method.labels and pairs.n_suboptimal and not config.suboptimal_in_normaliser
            and not method.trainer.union_normaliser):
        normalising = pairs.optimal_only()
    reads_g = method.trainer.reads_dynamics
    joint = config.joint_dynamics and reads_g
    if joint and not method.trainer.iterative:
        raise MixiocError(f"joint_dynamics trains the value network by gradient; "
                          f"{method.name!r} is solved in closed form")
    if joint:
        check_joint(system)
    input_map, control_scale, value_scale = data_scales(
        system, normalising.states, normalising.controls, config.periodic_features,
        config.state_box, value=reads_g)
    batch = make_batch(system, pairs, method, control_scale, joint)
    output_scale = value_scale if method.trainer.produces == "value" else control_scale
    return Prepared(pairs, batch, input_map, control_scale, output_scale)


def _fitted(method: Method, system, network, config, info, history=None, metadata=None):
    value, cloned = (network, None) if method.trainer.produces == "value" else (None, network)
    return FittedModel(method.name, system, value, cloned, config, info, history=history,
                       metadata=metadata)


def _state_range(demos: Demonstrations) -> dict:
    """The box the training states span, kept with a model (for plots over the state box)."""
    return {"state_low": demos.states.min(axis=0).astype(float).tolist(),
            "state_high": demos.states.max(axis=0).astype(float).tolist()}


def fit(system: AbstractSystem, demos: Demonstrations, method="iocfdmq", seed: int = 0,
        config: FitConfig | None = None, progress: bool = False, **overrides) -> FittedModel:
    """Fit one model; `overrides` replace fields of `config` (default `FitConfig()`).

    With `progress`, a bar shows the optimiser's steps and loss. The model keeps its loss
    history (`FittedModel.history`) and the box its training states span.
    """
    method = get_method(method)
    config = (config or FitConfig()).replace(**overrides).resolved(system, method, demos)
    ready = prepare(system, demos, method, config)
    key = jax.random.key(seed)
    metadata = _state_range(ready.pairs)
    started = time.perf_counter()
    if not method.trainer.iterative:
        network = method.trainer.solve(system, ready.pairs, key, config, ready.input_map,
                                       ready.control_scale)
        info = {"steps": 0, "fit_seconds": time.perf_counter() - started}
        return _fitted(method, system, network, config, info, metadata=metadata)
    train = compiled_train(system, config, method, progress=progress)
    with _progress_bar(config.max_steps, f"fit {method.name}", progress):
        result = jax.block_until_ready(jit_train(
            train, key, ready.batch, ready.input_map, jnp.float32(ready.output_scale),
            config.hyper()))
    info = {"steps": int(result.steps), "loss": float(result.loss),
            "fit_seconds": time.perf_counter() - started}
    return _fitted(method, refined_system(system, result.dynamics), result.model, config, info,
                   _history(result.history, config), metadata)


def refined_system(system: AbstractSystem, arrays) -> AbstractSystem:
    """The system a fit's policy runs on: `system`, or, after a joint fit, `system` with its
    dynamic network's arrays replaced by the refined ones (`TrainResult.dynamics`; a stack
    of systems takes a stack of them)."""
    if arrays is None:
        return system
    _, static = eqx.partition(system.dynamics.net, eqx.is_inexact_array)
    return eqx.tree_at(lambda s: s.dynamics.net, system, eqx.combine(arrays, static))


def _history(history: dict, config: FitConfig) -> dict[str, np.ndarray]:
    """A fit's per-chunk history as numpy arrays, cut where the fit stopped, with the step at
    the end of each chunk."""
    arrays = {name: np.asarray(values) for name, values in history.items()}
    done = int(np.sum(np.isfinite(arrays["loss"])))
    out = {name: values[:done] for name, values in arrays.items()}
    out["step"] = np.minimum(np.arange(1, done + 1) * config.check_every,
                             config.max_steps).astype(np.int64)
    return out


def fit_many(system: AbstractSystem, demos: Demonstrations, method="iocfdmq",
             seeds=(0,), grid: dict[str, list[float]] | None = None,
             config: FitConfig | None = None) -> list[list[FittedModel]]:
    """Fit every (seed, grid point) in one vmapped, compiled program.

    `grid` maps names in HYPER_PARAMETERS to lists of equal length (zip them yourself for a
    product). Returns `models[seed_index][grid_index]`.
    """
    method = get_method(method)
    config = (config or FitConfig()).resolved(system, method, demos)
    if not method.trainer.iterative:
        raise MixiocError(f"fit_many batches the iterative methods; call fit for "
                          f"{method.name}")
    ready = prepare(system, demos, method, config)
    grid = dict(grid or {})
    unknown = set(grid) - set(HYPER_PARAMETERS)
    if unknown:
        raise MixiocError(f"grid may vary only {HYPER_PARAMETERS}, not {sorted(unknown)}")
    lengths = {len(v) for v in grid.values()} or {1}
    if len(lengths) != 1:
        raise MixiocError("every list in grid must have the same length")
    points = lengths.pop()
    for g in range(points):  # every grid point must be a valid setting on its own
        config.replace(**{name: float(values[g]) for name, values in grid.items()}).validate()
    hyper = {name: jnp.full((points,), getattr(config, name), jnp.float32)
             for name in HYPER_PARAMETERS}
    hyper.update({name: jnp.asarray(values, jnp.float32) for name, values in grid.items()})
    train = compiled_train(system, config, method)
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    over_grid = jax.vmap(train, in_axes=(None, None, None, None, 0))
    over_seeds = jax.vmap(over_grid, in_axes=(0, None, None, None, None))
    started = time.perf_counter()
    results = jax.block_until_ready(eqx.filter_jit(over_seeds)(
        keys, ready.batch, ready.input_map, jnp.float32(ready.output_scale), hyper))
    elapsed = (time.perf_counter() - started) / (len(seeds) * points)
    metadata = _state_range(ready.pairs)
    models = []
    for s in range(len(seeds)):
        row = []
        for g in range(points):
            one = take(take(results, s), g)
            chosen = config.replace(**{name: float(hyper[name][g]) for name in HYPER_PARAMETERS})
            info = {"steps": int(one.steps), "loss": float(one.loss), "fit_seconds": elapsed}
            row.append(_fitted(method, refined_system(system, one.dynamics), one.model, chosen,
                               info, _history(one.history, config), metadata))
        models.append(row)
    return models


def policy_error(model: FittedModel, demos: Demonstrations) -> float:
    """RMS of u - policy(x) over the optimal pairs of `demos` and the control's dimensions,
    in control units (the sweeps' `policy_error` column is the same): the held-out
    criterion for choosing hyper-parameters from data alone."""
    optimal = demos.optimal_only()
    predicted = model.policy(optimal.states)
    return float(np.sqrt(np.mean((optimal.controls - predicted) ** 2)))
