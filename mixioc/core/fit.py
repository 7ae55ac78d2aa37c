"""Fitting: IOCfDMQ (eq. 14), IOCfOD with a network or SE kernels (eqs. 7-11), label-blind
IOCfOD and behaviour cloning.

A network fit is `make_train(system, config)(key, batch, input_map, output_scale, hyper)`: one
pure function, jit-compiled as a whole (a `lax.while_loop` of `lax.scan` chunks of Adam steps
that stops once the loss stops improving), so that seeds, hyper-parameter grids and different
data sets of one size are one `jax.vmap`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mixioc.core.data import Demonstrations, check_against_system
from mixioc.core.errors import MixiocError
from mixioc.core.losses import Batch, behaviour_cloning_loss, iocfdmq_loss
from mixioc.core.model import FittedModel
from mixioc.core.policy import control_columns
from mixioc.core.system import ControlAffineSystem
from mixioc.core.value import (
    ACTIVATIONS,
    InputMap,
    KernelValue,
    MLPPolicy,
    MLPValue,
    box_input_map,
    make_input_map,
)


class Method(NamedTuple):
    """How a method sees the demonstrations."""

    family: str
    """'value': V fit by eq. 14 (the value methods differ only in their batch weights);
    'kernel': the closed-form SE-kernel baseline; 'bc': behaviour cloning."""
    uses_suboptimal: bool
    """Whether D- pairs are in its training set at all."""
    labels: bool
    """Whether it reads the quality labels (False: every pair it sees counts as optimal)."""
    summary: str


METHODS = {
    "iocfdmq": Method("value", True, True, "the paper's method: L+ on D+, hinge L- on D-, B"),
    "iocfod": Method("value", False, True, "the same network and loss on D+ only"),
    "iocfod-kernel": Method("kernel", False, True, "SE kernels by least squares on D+ [16]"),
    "label-blind": Method("value", True, False, "the network on every pair as if optimal"),
    "bc": Method("bc", False, True, "an MLP regressing u on x over D+"),
}
"""The registry of methods."""

HYPER_PARAMETERS = ("learning_rate", "lambda_minus", "margin", "lambda_value", "output_gain")
"""The fields of FitConfig that a compiled fit takes as traced inputs (and so can vmap over)."""


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Everything a fit needs besides the system, the data and the seed."""

    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the value (or BC) network; the paper's is (64, 64)."""
    activations: tuple[str, ...] = ("tanh", "cosh")
    """One activation per hidden layer; the paper's value network uses tanh then cosh."""
    periodic_features: bool = True
    """Feed periodic state dimensions (system.periods) as (cos, sin); the paper feeds raw x."""
    saturated: bool = True
    """With bounds, match the clipped policy (see losses.py); False is the paper's raw form."""
    learning_rate: float = 3e-3
    """Adam's peak step size; a cosine schedule decays it to 2% over max_steps."""
    lambda_minus: float = 0.1
    """Weight of the hinge L- (eq. 14). Small by default: a flipped control -u* lies within the
    margin of u* wherever u* is near zero, and there the hinge pulls against the truth (on the
    LQ test 1.0 tripled the gain error); the pendulum searches chose 0.1 too."""
    margin: float = 1.0
    """epsilon, the hinge margin, in units of control_scale^2."""
    lambda_value: float = 1e-4
    """lambda, the weight of B = mean (V / output_scale)^2 (eq. 14)."""
    suboptimal_in_regulariser: bool = True
    """IOCfDMQ: B sums over D+ and D- (the paper's "entire training demonstrations"); False
    sums over D+ only (an ablation)."""
    suboptimal_in_normaliser: bool = True
    """IOCfDMQ: the input normalisation and scales come from all pairs; False: from D+ only (an
    ablation)."""
    state_box: tuple[tuple[float, float], ...] | None = None
    """Normalise the network's input by this box, one (low, high) per state dimension (shift
    its centre, divide by (high - low) / sqrt(12), the spread of a uniform on it), instead of
    by the training states' mean and spread; periodic dimensions enter as (cos, sin) either
    way. None (the default): from the data."""
    output_gain: float = 1.0
    """Multiplies the data-derived value scale s (see data_scales): larger lets the raw policy
    reach well past the control bounds, as a bang-bang optimum does."""
    max_steps: int = 2000
    """Most optimiser steps (on the pendulum 4000 did no better than 2000)."""
    batch_size: int | None = None
    """Pairs per optimiser step, drawn uniformly with replacement at each step; None (the
    default) uses every pair at every step. Fits on many thousands of pairs need it."""
    check_every: int = 100
    """Steps per compiled chunk; convergence is tested between chunks."""
    tolerance: float = 1e-3
    """A chunk counts as an improvement if it lowers the best mean loss by this fraction."""
    patience: int = 4
    """Stop after this many chunks in a row without improvement."""
    loss_floor: float = 1e-5
    """Stop once the mean loss (in control-scale units) is below this: a fit that good has
    nothing left to gain."""
    kernel_centers: int = 256
    """IOCfOD-kernel: most kernel centres, drawn from the optimal states."""
    kernel_width: float = 0.5
    """IOCfOD-kernel: sigma of eq. 8 in normalised-state units."""
    kernel_ridge: float = 1e-6
    """IOCfOD-kernel: ridge on alpha, relative to the mean diagonal of the normal equations."""
    bc_activations: tuple[str, ...] = ("tanh", "tanh")
    """Behaviour cloning's hidden activations."""

    def __post_init__(self):
        # A box given as lists (or read back from JSON) becomes tuples, so that configs stay
        # hashable; anything that does not convert is left for validate() to refuse.
        if self.state_box is not None:
            try:
                box = tuple((float(low), float(high)) for low, high in self.state_box)
            except (TypeError, ValueError):
                return
            object.__setattr__(self, "state_box", box)

    def replace(self, **changes) -> FitConfig:
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise MixiocError(f"unknown fit setting(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def hyper(self) -> dict[str, jax.Array]:
        return {name: jnp.float32(getattr(self, name)) for name in HYPER_PARAMETERS}

    def validate(self) -> None:
        positive = ["learning_rate", "margin", "kernel_width", "max_steps", "check_every",
                    "patience", "output_gain"]
        for name in positive:
            if not getattr(self, name) > 0:
                raise MixiocError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ["lambda_minus", "lambda_value", "kernel_ridge", "tolerance", "loss_floor"]:
            if not getattr(self, name) >= 0:
                raise MixiocError(f"{name} must be non-negative, got {getattr(self, name)}")
        if not 0 <= self.tolerance < 1:
            raise MixiocError(f"tolerance must be in [0, 1), got {self.tolerance}")
        if self.batch_size is not None and int(self.batch_size) < 1:
            raise MixiocError(f"batch_size must be None or at least 1, got {self.batch_size}")
        if self.state_box is not None:
            try:
                box = np.asarray(self.state_box, dtype=float)
            except (TypeError, ValueError):
                box = np.zeros((0,))
            if box.ndim != 2 or box.shape[1] != 2 or not np.all(np.isfinite(box)) or not np.all(
                    box[:, 1] > box[:, 0]):
                raise MixiocError(f"state_box must be one finite (low, high) with low < high per "
                                  f"state dimension, got {self.state_box}")
        if int(self.kernel_centers) < 1:
            raise MixiocError(f"kernel_centers must be at least 1, got {self.kernel_centers}")
        if not self.hidden or any(int(width) < 1 for width in self.hidden):
            raise MixiocError(f"hidden must be positive layer widths, got {self.hidden}")
        for name in ("activations", "bc_activations"):
            names = getattr(self, name)
            if len(names) != len(self.hidden):
                raise MixiocError(f"hidden {self.hidden} needs one of {name} per layer, "
                                  f"got {names}")
            unknown = [a for a in names if a not in ACTIVATIONS]
            if unknown:
                raise MixiocError(f"unknown activation(s) {unknown} in {name}; choose from "
                                  f"{', '.join(sorted(ACTIVATIONS))}")


# --- scales and batches ------------------------------------------------------------------------


def data_scales(system: ControlAffineSystem, states: np.ndarray, controls: np.ndarray,
                periodic_features: bool = True, state_box=None) -> tuple[InputMap, float, float]:
    """(input_map, control_scale c, value_scale s) from the training data (the input map from
    `state_box` instead, when one is given).

    c is the RMS demonstrated control. s makes an O(1) gradient of the network in normalised
    coordinates produce controls of size c: with M(x) = R^-1 G(x)^T diag(dz/dx), the policy is
    s M(x) grad_z net, so s = c / mean_x (||M(x)||_F / sqrt(d_u)).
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


def _method(method: str) -> Method:
    if method not in METHODS:
        raise MixiocError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    return METHODS[method]


def make_batch(system: ControlAffineSystem, demos: Demonstrations, method: str,
               control_scale: float) -> Batch:
    """The pairs, their per-pair weights (D+ and D-) as `method` sees them, and G(x)^T at
    each pair (so the compiled fit reads G from the batch, not from the system)."""
    spec = _method(method)
    optimal = demos.optimal.astype(np.float32) if spec.labels else np.ones(demos.n, np.float32)
    suboptimal = 1.0 - optimal if spec.uses_suboptimal else np.zeros(demos.n, np.float32)
    positive, negative = optimal, suboptimal
    states, controls = demos.states.astype(np.float32), demos.controls.astype(np.float32)
    states = jnp.asarray(states)
    # Eager, not jitted: a learned system's G closes over its weights, and a jit would compile
    # once per system.
    return Batch(states, jnp.asarray(controls), jnp.asarray(positive), jnp.asarray(negative),
                 jnp.float32(control_scale), control_columns(system, states))


def training_pairs(demos: Demonstrations, method: str) -> Demonstrations:
    """The pairs `method` trains on (and normalises by)."""
    if not _method(method).uses_suboptimal:
        return demos.optimal_only()
    if demos.n_optimal == 0:
        raise MixiocError("demonstrations have no optimal pairs")
    return demos


# --- the compiled fit -------------------------------------------------------------------------


def _optimise(loss_fn, params, rebuild, hyper, config: FitConfig, progress, batch: Batch,
              key):
    """Adam on `loss_fn(rebuild(params), batch, hyper) -> (loss, parts)` until converged or
    max_steps; with `config.batch_size`, each step sees that many pairs of `batch`, drawn
    with `key`.

    Returns (params, steps_taken, final_loss). The fit stops after `patience` chunks without
    a relative improvement of `tolerance` on the best chunk loss. A chunk whose loss turns
    non-finite is undone and ends the fit, so a diverging setting returns its last finite model.
    """
    optimiser = optax.scale_by_adam()
    opt_state = optimiser.init(params)
    total = config.max_steps

    rows = batch.states.shape[0]
    sampled = config.batch_size is not None and int(config.batch_size) < rows

    def step(carry, _):
        params, opt_state, count = carry
        seen = batch
        if sampled:
            index = jax.random.randint(jax.random.fold_in(key, count), (config.batch_size,), 0,
                                       rows)
            seen = jax.tree_util.tree_map(
                lambda a: a[index] if a.ndim and a.shape[0] == rows else a, batch)
        (loss, _), grads = jax.value_and_grad(
            lambda p: loss_fn(rebuild(p), seen, hyper), has_aux=True)(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        fraction = jnp.minimum(count / total, 1.0)
        rate = hyper["learning_rate"] * (0.02 + 0.98 * 0.5 * (1.0 + jnp.cos(jnp.pi * fraction)))
        params = jax.tree_util.tree_map(lambda p, u: p - rate * u, params, updates)
        return (params, opt_state, count + 1), loss

    def chunk(carry):
        params, opt_state, count, best, stale, last = carry
        (new_params, new_state, new_count), losses = jax.lax.scan(
            step, (params, opt_state, count), None, length=config.check_every)
        current = jnp.mean(losses[-max(1, config.check_every // 4):])
        finite = jnp.isfinite(current)

        def keep(new, old):
            return jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, old)

        if progress is not None:
            jax.debug.callback(progress, new_count, current)
        improved = current < best * (1.0 - config.tolerance)  # losses are non-negative
        stale = jnp.where(improved, 0, stale + 1)
        stale = jnp.where(finite, stale, config.patience)  # a diverged chunk ends the fit
        return (keep(new_params, params), keep(new_state, opt_state), new_count,
                jnp.where(improved & finite, current, best), stale,
                jnp.where(finite, current, last))

    def more(carry):
        _, _, count, best, stale, _ = carry
        return (count < total) & (stale < config.patience) & (best > config.loss_floor)

    start = (params, opt_state, jnp.int32(0), jnp.float32(jnp.inf), jnp.int32(0),
             jnp.float32(jnp.inf))
    params, _, count, _, _, last = jax.lax.while_loop(more, chunk, start)
    return params, count, last


def family(method: str) -> str:
    """'value', 'kernel' or 'bc' (see `Method.family`)."""
    return _method(method).family


def make_train(system: ControlAffineSystem, config: FitConfig, method: str = "iocfdmq",
               progress: Callable | None = None):
    """Return train(key, batch, input_map, output_scale, hyper) -> (model, steps, loss).

    Pure and jit-able; vmap it over keys (seeds), hyper dicts (a grid) or whole batches. The
    value methods share one train function: which pairs count as D+ and D- is in the batch.
    """
    if family(method) == "value":
        def initial(key, input_map, output_scale):
            return MLPValue(input_map, output_scale, key, config.hidden, config.activations)

        def loss_fn(model, batch, hyper):
            return iocfdmq_loss(model, system, batch, hyper["lambda_minus"], hyper["margin"],
                                hyper["lambda_value"], config.saturated,
                                config.suboptimal_in_regulariser)
    elif family(method) == "bc":
        def initial(key, input_map, output_scale):
            return MLPPolicy(input_map, system.control_dim, output_scale, key, config.hidden,
                             config.bc_activations)

        def loss_fn(model, batch, hyper):
            return behaviour_cloning_loss(model, batch)
    else:
        raise MixiocError(f"method {method!r} has no iterative fit; choose from "
                          "iocfdmq, iocfod, label-blind, bc")

    def train(key, batch: Batch, input_map: InputMap, output_scale, hyper):
        if family(method) == "value" and batch.columns is None:
            # The compiled fit is shared by systems with one training_signature: G must come
            # with the batch, never from the system this function was built with.
            raise MixiocError("the batch lacks G(x)^T (Batch.columns); build it with make_batch")
        model = initial(key, input_map, output_scale * hyper["output_gain"])
        # Only the network trains: the input map and the output scale are fixed normalisers.
        params, static = eqx.partition(model.net, eqx.is_inexact_array)

        def rebuild(p):
            return eqx.tree_at(lambda m: m.net, model, eqx.combine(p, static))

        # The sampling key is folded from the seed's key, which initialises the model as it
        # did before mini-batches existed.
        params, steps, loss = _optimise(loss_fn, params, rebuild, hyper, config, progress,
                                        batch, jax.random.fold_in(key, 0x5EED))
        return rebuild(params), steps, loss

    return train


@eqx.filter_jit
def _run(train, key, batch, input_map, output_scale, hyper):
    return train(key, batch, input_map, output_scale, hyper)


def _compiled_train(system, config, method):
    # One train function per (what training reads of the system, static config, family):
    # repeated fits, every value method, and every system with the same R, bounds and state
    # size reuse one compiled program. Training takes G from the batch (`Batch.columns`) and
    # never calls F or G, so systems that differ only there share it. Hyper-parameters are
    # traced, so they are not keyed.
    # state_box only shapes the input map, which `prepare` builds outside the compiled fit.
    static = config.replace(state_box=None, **{name: 0.0 for name in HYPER_PARAMETERS})
    cache_key = (system.training_signature, static, family(method))
    if cache_key not in _TRAIN_CACHE:
        _TRAIN_CACHE[cache_key] = make_train(system, static, method)
    return _TRAIN_CACHE[cache_key]


_TRAIN_CACHE: dict = {}


# --- the kernel baseline, in closed form ---------------------------------------------------------


def kernel_design(system: ControlAffineSystem, model: KernelValue, states) -> jax.Array:
    """Phi with phi(x_i) = Phi_i alpha: rows R^-1 G(x_i)^T grad_x k(x_i, c_j), shape
    (n, d_u, M) (eqs. 10, 11)."""
    return _kernel_design(system, model, jnp.asarray(states, jnp.float32))


@eqx.filter_jit
def _kernel_design(system, model, states):
    inverse = jnp.asarray(system.control_cost_inverse, jnp.float32)

    def rows(x):
        jacobian = jax.jacfwd(model.features)(x)  # (M, d_x)
        return inverse @ (system.control_matrix(x).T @ jacobian.T)

    return jax.vmap(rows)(states)


def fit_kernel(system: ControlAffineSystem, demos: Demonstrations, key, config: FitConfig,
               input_map: InputMap, control_scale: float) -> KernelValue:
    """IOCfOD [16]: regularised least squares for alpha over the optimal pairs (eq. 9).

    With bounds and `saturated`, pairs at a bound whose prediction already passes it are
    dropped and the solve repeated (a few rounds): they are satisfied by clipping.
    """
    states, controls = demos.states, demos.controls
    take = min(config.kernel_centers, len(states))
    chosen = np.asarray(jax.random.choice(key, len(states), (take,), replace=False))
    centers = jax.vmap(input_map)(jnp.asarray(states[np.sort(chosen)], jnp.float32))
    model = KernelValue(input_map, centers, jnp.zeros(take, jnp.float32), config.kernel_width)
    design = np.asarray(kernel_design(system, model, states), np.float64) / control_scale
    target = np.asarray(controls, np.float64) / control_scale
    use = np.ones(controls.shape, dtype=bool)
    rounds = 4 if (system.bounded and config.saturated) else 1
    for _ in range(rounds):
        a = design[use]  # (rows, M)
        normal = a.T @ a
        ridge = config.kernel_ridge * max(np.trace(normal) / take, 1e-12)
        alpha = np.linalg.solve(normal + ridge * np.eye(take), a.T @ target[use])
        if rounds == 1 or _ == rounds - 1:
            break
        predicted = np.einsum("nkm,m->nk", design, alpha) * control_scale
        low, high = system.control_bounds
        tolerance = 1e-4 * (high - low)
        satisfied = ((controls >= high - tolerance) & (predicted >= high)) | (
            (controls <= low + tolerance) & (predicted <= low))
        use = ~satisfied
    return eqx.tree_at(lambda m: m.alpha, model, jnp.asarray(alpha, jnp.float32))


# --- the one-call API ---------------------------------------------------------------------------


class Prepared(NamedTuple):
    """What a fit computes from the data before its compiled part."""

    pairs: Demonstrations
    """The pairs the method fits (all of them for iocfdmq and label-blind, else D+)."""
    batch: Batch
    input_map: InputMap
    control_scale: float
    output_scale: float
    """The value model's fixed output scale (the control scale for behaviour cloning)."""


def prepare(system: ControlAffineSystem, demos: Demonstrations, method: str,
            config: FitConfig) -> Prepared:
    """Check the inputs and compute the pairs, normalisers and weighted batch of one fit."""
    if not isinstance(system, ControlAffineSystem):
        raise MixiocError("system must be a mixioc.ControlAffineSystem")
    if not isinstance(demos, Demonstrations):
        raise MixiocError("demos must be mixioc.Demonstrations")
    _method(method)
    config.validate()
    check_against_system(demos, system.state_dim, system.control_dim)
    pairs = training_pairs(demos, method)
    normalising = pairs
    if METHODS[method].labels and pairs.n_suboptimal and not config.suboptimal_in_normaliser:
        normalising = demos.optimal_only()
    input_map, control_scale, value_scale = data_scales(
        system, normalising.states, normalising.controls, config.periodic_features,
        config.state_box)
    batch = make_batch(system, pairs, method, control_scale)
    output_scale = control_scale if family(method) == "bc" else value_scale
    return Prepared(pairs, batch, input_map, control_scale, output_scale)


def fit(system: ControlAffineSystem, demos: Demonstrations, method: str = "iocfdmq",
        seed: int = 0, config: FitConfig | None = None, **overrides) -> FittedModel:
    """Fit one model; `overrides` replace fields of `config` (default `FitConfig()`)."""
    config = (config or FitConfig()).replace(**overrides)
    ready = prepare(system, demos, method, config)
    key = jax.random.key(seed)
    started = time.perf_counter()
    if method == "iocfod-kernel":
        value = fit_kernel(system, ready.pairs, key, config, ready.input_map,
                           ready.control_scale)
        info = {"steps": 0}
        return FittedModel(method, system, value, None, config, _finish(info, started))
    train = _compiled_train(system, config, method)
    model, steps, loss = _run(train, key, ready.batch, ready.input_map,
                              jnp.float32(ready.output_scale), config.hyper())
    info = {"steps": int(steps), "loss": float(loss)}
    if family(method) == "bc":
        return FittedModel(method, system, None, model, config, _finish(info, started))
    return FittedModel(method, system, model, None, config, _finish(info, started))


def _finish(info, started):
    info["fit_seconds"] = time.perf_counter() - started
    return info


def fit_many(system: ControlAffineSystem, demos: Demonstrations, method: str = "iocfdmq",
             seeds=(0,), grid: dict[str, list[float]] | None = None,
             config: FitConfig | None = None) -> list[list[FittedModel]]:
    """Fit every (seed, grid point) in one vmapped, compiled program.

    `grid` maps names in HYPER_PARAMETERS to lists of equal length (zip them yourself for a
    product). Returns models[seed_index][grid_index].
    """
    config = config or FitConfig()
    if family(method) == "kernel":
        raise MixiocError("fit_many batches the network methods; call fit for iocfod-kernel")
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
    train = _compiled_train(system, config, method)
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    over_grid = jax.vmap(train, in_axes=(None, None, None, None, 0))
    over_seeds = jax.vmap(over_grid, in_axes=(0, None, None, None, None))
    started = time.perf_counter()
    models, steps, losses = eqx.filter_jit(over_seeds)(keys, ready.batch, ready.input_map,
                                                       jnp.float32(ready.output_scale), hyper)
    elapsed = (time.perf_counter() - started) / (len(seeds) * points)
    result = []
    for s in range(len(seeds)):
        row = []
        for g in range(points):
            one = jax.tree_util.tree_map(lambda a, s=s, g=g: a[s, g] if eqx.is_array(a) else a,
                                         models)
            chosen = config.replace(**{name: float(hyper[name][g]) for name in HYPER_PARAMETERS})
            info = {"steps": int(steps[s, g]), "loss": float(losses[s, g]),
                    "fit_seconds": elapsed}
            value, bc = (None, one) if family(method) == "bc" else (one, None)
            row.append(FittedModel(method, system, value, bc, chosen, info))
        result.append(row)
    return result


def policy_error(model: FittedModel, demos: Demonstrations) -> float:
    """RMS of u - policy(x) over the optimal pairs of `demos`, in control units: the held-out
    criterion for choosing hyper-parameters from data alone."""
    optimal = demos.optimal_only()
    predicted = model.policy(optimal.states)
    return float(np.sqrt(np.mean(np.sum((optimal.controls - predicted) ** 2, axis=-1))))
