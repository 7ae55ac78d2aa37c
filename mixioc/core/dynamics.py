"""The paper's dynamic network (Sec. IV-B): x_{t+1} ~ N(x_t + F(x_t) + G(x_t) u_t, Sigma(x_t)).

One MLP (two tanh layers of 64, as the paper) maps the normalised state to the passive
increment F (d_x), the control matrix G (d_x x d_u) and a diagonal log-variance (d_x); it is
trained by the Gaussian negative log-likelihood on every transition, optimal and sub-optimal.

Normalisation: states are standardised on the way in; targets (the increments x_{t+1} - x_t)
are standardised, and controls divided by their RMS, inside the likelihood, so the network
sees O(1) numbers on any system. A periodic state dimension (an angle, `periods`) enters as
(cos, sin), and its increment is taken the short way round the circle, so a step across the
wrap is a small one and not a jump of one period. The returned F, G and Sigma are in physical units.
The log-variance is squashed softly into [MIN_LOG_VARIANCE, MAX_LOG_VARIANCE] (normalised units,
as in PETS), so it can neither collapse onto a few training points nor explode.

`DynamicsModel.as_system` turns a fitted model into a `LearnedSystem` (F / dt, G / dt: the
continuous-time reading of one step), which plugs into `mixioc.fit` and the policy code exactly
as a known system does; the policy is then clip(R^-1 (G_nu(x) / dt)^T grad V(x)). A model file
of a fit on a learned system holds the network, so `mixioc.load` gives the same policy back.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_npz, read_npz
from mixioc.core.minibatch import minibatch_descent
from mixioc.core.programs import built_once
from mixioc.core.system import AbstractSystem, system_fields
from mixioc.core.trees import stack, stacked_by_size

MIN_LOG_VARIANCE = -8.0
MAX_LOG_VARIANCE = 2.0
FORMAT = "mixioc-dynamics"
VERSION = 1


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    """Settings of a dynamic network's fit (the paper's Sec. IV-B)."""

    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths (the paper: two layers of 64, tanh)."""
    learning_rate: float = 3e-3
    """AdamW's peak step size."""
    steps: int = 3000
    """Adam steps (cosine decay to 2% of the rate)."""
    batch_size: int = 256
    """Mini-batch size; data sets no larger are used whole at every step."""
    weight_decay: float = 1e-4
    """Decoupled weight decay (AdamW) on every parameter of the network."""

    def validate(self) -> None:
        """Refuse settings no fit can use, with one line."""
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise MixiocError(f"hidden must be positive widths, got {self.hidden}")
        for name in ("learning_rate", "weight_decay"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0 or (name == "learning_rate" and value == 0):
                raise MixiocError(f"{name} must be a finite positive number, got {value}")
        if int(self.steps) < 1 or int(self.batch_size) < 1:
            raise MixiocError("steps and batch_size must be at least 1")


class Transitions(NamedTuple):
    """(x_t, u_t, x_{t+1}) as float32 arrays, with a weight per row (0 for padding)."""

    states: jax.Array
    controls: jax.Array
    next_states: jax.Array
    weights: jax.Array


class Normaliser(eqx.Module):
    """Fixed standardisers of a data set (no gradient reaches them): states and increments
    x_{t+1} - x_t by mean and spread, controls by their RMS."""

    state_shift: jax.Array    # (d_x,)
    state_scale: jax.Array    # (d_x,)
    control_scale: jax.Array  # (d_u,)
    delta_shift: jax.Array    # (d_x,)
    delta_scale: jax.Array    # (d_x,)


def _soft_bound(raw):
    upper = MAX_LOG_VARIANCE - jax.nn.softplus(MAX_LOG_VARIANCE - raw)
    return MIN_LOG_VARIANCE + jax.nn.softplus(upper - MIN_LOG_VARIANCE)


class DynamicsModel(eqx.Module):
    """A fitted dynamic network. Call `increment(x)` for (F, G, log-variance) in physical
    units, `predict(x, u)` for the mean next state; both take one state (use vmap)."""

    net: eqx.nn.MLP
    normaliser: Normaliser
    state_dim: int = eqx.field(static=True)
    control_dim: int = eqx.field(static=True)
    periods: tuple[float, ...] = eqx.field(static=True, default=())
    """Per state dimension its period (0 for none); empty: none is periodic."""

    def _normalised(self, state):
        n = self.normaliser
        out = self.net(_features(state, n, self.periods))
        d_x, d_u = self.state_dim, self.control_dim
        f = out[:d_x]
        g = out[d_x:d_x + d_x * d_u].reshape(d_x, d_u)
        return f, g, _soft_bound(out[d_x + d_x * d_u:])

    def increment(self, state):
        """(F (d_x,), G (d_x, d_u), log Sigma (d_x,)): x_{t+1} - x_t ~ N(F + G u, Sigma)."""
        n = self.normaliser
        f, g, log_variance = self._normalised(state)
        return (n.delta_shift + n.delta_scale * f,
                n.delta_scale[:, None] * g / n.control_scale[None, :],
                log_variance + 2.0 * jnp.log(n.delta_scale))

    def drift(self, state):
        return self.increment(state)[0]

    def control_matrix(self, state):
        return self.increment(state)[1]

    def predict(self, state, control):
        """The mean next state x + F(x) + G(x) u."""
        f, g, _ = self.increment(state)
        return state + f + g @ control

    def negative_log_likelihood(self, data: Transitions):
        """Weighted mean Gaussian NLL per transition, in normalised units (constant dropped)."""
        n = self.normaliser

        def one(state, control, next_state):
            f, g, log_variance = self._normalised(state)
            target = (increment(state, next_state, self.periods) - n.delta_shift) / n.delta_scale
            mean = f + g @ (control / n.control_scale)
            return 0.5 * jnp.sum((target - mean) ** 2 * jnp.exp(-log_variance) + log_variance)

        losses = jax.vmap(one)(data.states, data.controls, data.next_states)
        losses = jnp.where(data.weights > 0, losses, 0.0)  # padding never reaches the loss
        return jnp.sum(data.weights * losses) / jnp.maximum(jnp.sum(data.weights), 1e-12)

    def as_system(self, control_cost, tau: float, control_bounds=None, dt: float = 1.0,
                  name: str | None = None) -> LearnedSystem:
        """The learned model as a continuous-time system (a `LearnedSystem`): F / dt, G / dt.

        dt only rescales V (the policy R^-1 G^T grad V is unchanged when G and V trade a
        factor); with the true step, F and G read as rates, as in the paper's continuous-time
        eq. 2. R is taken as given (per unit of control, not rescaled by dt).
        """
        return LearnedSystem(self, control_cost, tau, control_bounds, dt=dt, name=name)

    def describe(self) -> dict:
        """What a file needs, besides the arrays, to rebuild this model (see `from_arrays`)."""
        return dict(state_dim=self.state_dim, control_dim=self.control_dim,
                    hidden=[int(layer.out_features) for layer in self.net.layers[:-1]],
                    periods=list(self.periods))

    def arrays(self) -> list[np.ndarray]:
        """The model's arrays in Equinox's leaf order."""
        return [np.asarray(leaf) for leaf in
                jax.tree_util.tree_leaves(eqx.filter(self, eqx.is_array))]

    @classmethod
    def from_arrays(cls, description: dict, arrays: list[np.ndarray], where: str
                    ) -> DynamicsModel:
        """Rebuild a model from `describe()` and `arrays()`; anything malformed is refused
        with a `MixiocError` naming `where`."""
        try:
            template = _template(int(description["state_dim"]), int(description["control_dim"]),
                                 tuple(int(h) for h in description["hidden"]),
                                 check_periods(description.get("periods", ()),
                                               int(description["state_dim"])))
        except (KeyError, TypeError, ValueError, MixiocError):
            raise MixiocError(f"{where} has a malformed dynamics description") from None
        arrays_part, static = eqx.partition(template, eqx.is_array)
        leaves, structure = jax.tree_util.tree_flatten(arrays_part)
        if len(arrays) != len(leaves):
            raise MixiocError(f"{where} holds {len(arrays)} dynamics arrays, expected "
                              f"{len(leaves)}")
        loaded = []
        for array, leaf in zip(arrays, leaves, strict=True):
            if array is None or array.shape != leaf.shape or not np.all(np.isfinite(array)):
                raise MixiocError(f"{where} has a malformed or non-finite dynamics array")
            loaded.append(jnp.asarray(array, leaf.dtype))
        return eqx.combine(jax.tree_util.tree_unflatten(structure, loaded), static)

    def save(self, path) -> None:
        header = dict(format=FORMAT, version=VERSION, **self.describe())
        atomic_write_npz(path, header, {f"leaf{i}": a for i, a in enumerate(self.arrays())})

    @classmethod
    def load(cls, path) -> DynamicsModel:
        header, arrays = read_npz(path, FORMAT, VERSION, "dynamics model")
        count = sum(1 for name in arrays if name.startswith("leaf"))
        if set(arrays) != {f"leaf{i}" for i in range(count)}:
            raise MixiocError(f"dynamics model {path} does not match its header")
        return cls.from_arrays(header, [arrays[f"leaf{i}"] for i in range(count)],
                               f"dynamics model {path}")


class LearnedSystem(AbstractSystem):
    """A dynamic network read as a continuous-time system (final): F(x) = F_nu(x) / dt and
    G(x) = G_nu(x) / dt, with the R, tau and bounds given.

    The network is a pytree field, not a closure, so every learned system of one shape and
    one (R, bounds, dt) shares a compiled policy or fit, and a stack of them can be vmapped.
    """

    dynamics: DynamicsModel
    dt: float = eqx.field(static=True)

    def __init__(self, dynamics: DynamicsModel, control_cost, tau: float, control_bounds=None,
                 *, dt: float = 1.0, name: str | None = None):
        if not isinstance(dynamics, DynamicsModel):
            raise MixiocError("a LearnedSystem needs a fitted DynamicsModel")
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise MixiocError(f"dt must be a positive finite number, got {dt}")
        for field, value in system_fields(control_cost, tau, control_bounds, dynamics.state_dim,
                                          dynamics.periods or None).items():
            setattr(self, field, value)
        if self.control_dim != dynamics.control_dim:
            raise MixiocError(f"R is {self.control_dim} x {self.control_dim} but the dynamic "
                              f"network has d_u = {dynamics.control_dim}")
        self.name = name
        self.dynamics = dynamics
        self.dt = dt
        self.check_shapes()

    @property
    def learned(self) -> bool:
        return True

    def drift(self, state: jax.Array) -> jax.Array:
        return self.dynamics.drift(state) * (1.0 / self.dt)

    def control_matrix(self, state: jax.Array) -> jax.Array:
        return self.dynamics.control_matrix(state) * (1.0 / self.dt)


def check_periods(periods, state_dim: int) -> tuple[float, ...]:
    """Periods as a model keeps them: () when none is periodic, else one per dimension."""
    periods = tuple(float(p) for p in (periods or ()))
    if not periods or not any(periods):
        return ()
    if len(periods) != state_dim or any(not np.isfinite(p) or p < 0 for p in periods):
        raise MixiocError(f"periods must be {state_dim} non-negative numbers, got {periods}")
    return periods


def increment(state, next_state, periods=()):
    """x_{t+1} - x_t, a periodic dimension's taken into [-p/2, p/2) (the short way round)."""
    delta = next_state - state
    if not periods:
        return delta
    p = jnp.asarray(periods, delta.dtype)
    wrapped = jnp.mod(delta + p / 2, jnp.where(p > 0, p, 1.0)) - p / 2
    return jnp.where(p > 0, wrapped, delta)


def _features(state, normaliser, periods):
    """The network's input: standardised states, a periodic dimension as (cos, sin)."""
    scaled = (state - normaliser.state_shift) / normaliser.state_scale
    if not periods:
        return scaled
    angles = [2 * np.pi * state[i] / p for i, p in enumerate(periods) if p > 0]
    plain = [scaled[i] for i, p in enumerate(periods) if p == 0]
    return jnp.stack(plain + [jnp.cos(a) for a in angles] + [jnp.sin(a) for a in angles])


def _identity_normaliser(d_x, d_u):
    one = jnp.ones(d_x)
    return Normaliser(jnp.zeros(d_x), one, jnp.ones(d_u), jnp.zeros(d_x), one)


def _initial(key, d_x: int, d_u: int, hidden, normaliser, periods=()) -> DynamicsModel:
    if len(set(hidden)) != 1:
        raise MixiocError(f"hidden layers must share one width, got {hidden}")
    inputs = d_x + sum(1 for p in periods if p > 0)
    net = eqx.nn.MLP(inputs, d_x + d_x * d_u + d_x, int(hidden[0]), len(hidden),
                     activation=jnp.tanh, key=key)
    return DynamicsModel(net, normaliser, d_x, d_u, periods)


def _template(d_x, d_u, hidden, periods=()):
    return _initial(jax.random.key(0), d_x, d_u, hidden, _identity_normaliser(d_x, d_u),
                    periods)


def transitions_of(demos: Demonstrations) -> Transitions:
    """(x_t, u_t, x_{t+1}) of every pair, u_t the executed control where it was recorded."""
    if demos.next_states is None:
        raise MixiocError("the dynamic network needs next_states (x_{t+1} for every pair)")
    if demos.n == 0:
        raise MixiocError("no transitions to learn from")
    # The dynamics answer to the control that was executed; with injected noise that is not
    # the demonstrated (clean) control.
    executed = demos.controls if demos.executed_controls is None else demos.executed_controls
    return Transitions(jnp.asarray(demos.states, jnp.float32),
                       jnp.asarray(executed, jnp.float32),
                       jnp.asarray(demos.next_states, jnp.float32),
                       jnp.ones(demos.n, jnp.float32))


def make_normaliser(data: Transitions, periods=()) -> Normaliser:
    """Standardisers from the weighted rows (a scale never below 1e-6); increments of periodic
    dimensions the short way round."""
    w = np.asarray(data.weights, np.float64)[:, None]
    total = w.sum()

    def moments(values):
        values = np.asarray(values, np.float64)
        mean = (w * values).sum(0) / total
        std = np.sqrt((w * (values - mean) ** 2).sum(0) / total)
        return mean, np.maximum(std, 1e-6)

    state_mean, state_std = moments(data.states)
    delta_mean, delta_std = moments(increment(np.asarray(data.states), np.asarray(data.next_states),
                                              periods))
    control_rms = np.sqrt((w * np.asarray(data.controls, np.float64) ** 2).sum(0) / total)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Normaliser(f32(state_mean), f32(state_std), f32(np.maximum(control_rms, 1e-6)),
                      f32(delta_mean), f32(delta_std))


def make_train(state_dim: int, control_dim: int, config: DynamicsConfig, periods=()):
    """train(key, data, normaliser) -> (model, final loss); pure, jit-able and vmap-able over
    keys and over stacked (padded) data sets with their normalisers."""
    config.validate()
    periods = check_periods(periods, state_dim)
    schedule = optax.cosine_decay_schedule(config.learning_rate, config.steps, alpha=0.02)
    optimiser = optax.adamw(schedule, weight_decay=config.weight_decay)

    def train(key, data: Transitions, normaliser: Normaliser):
        init_key, sample_key = jax.random.split(key)
        model = _initial(init_key, state_dim, control_dim, config.hidden, normaliser, periods)
        params, static = eqx.partition(model.net, eqx.is_inexact_array)

        def loss_fn(p, batch):
            return eqx.tree_at(lambda m: m.net, model, eqx.combine(p, static)
                               ).negative_log_likelihood(batch)

        params, losses = minibatch_descent(loss_fn, params, optimiser, data, config.batch_size,
                                           sample_key, config.steps)
        final = eqx.tree_at(lambda m: m.net, model, eqx.combine(params, static))
        return final, jnp.mean(losses[-max(1, config.steps // 20):])

    return train


def compiled_train(state_dim: int, control_dim: int, config: DynamicsConfig, periods=()):
    """The jitted `make_train` for these sizes, settings and periods, built once per
    process."""
    periods = check_periods(periods, state_dim)
    return built_once("dynamics", (state_dim, control_dim, config, periods),
                      lambda: eqx.filter_jit(make_train(state_dim, control_dim, config,
                                                        periods)))


def fit_dynamics(demos: Demonstrations, seed: int = 0, config: DynamicsConfig | None = None,
                 periods=(), **overrides) -> DynamicsModel:
    """Fit the dynamic network to every transition of `demos` (labels ignored: the dynamics do
    not depend on the demonstrator's quality). `periods`: per state dimension its period, 0
    for none (e.g. (2 pi, 0) for a pendulum's angle and speed). `overrides` replace fields of
    `config`."""
    config = dataclasses.replace(config or DynamicsConfig(), **overrides)
    periods = check_periods(periods, demos.state_dim)
    data = transitions_of(demos)
    train = compiled_train(demos.state_dim, demos.control_dim, config, periods)
    model, loss = train(jax.random.key(seed), data, make_normaliser(data, periods))
    if not np.isfinite(float(loss)):
        raise MixiocError("the dynamics fit diverged (non-finite loss); lower learning_rate")
    return model


def stack_transitions(sets: list[Demonstrations], periods=()) -> tuple[Transitions, Normaliser]:
    """Pad data sets to one length (zero-weight rows last) and stack them, with each set's own
    normaliser, for a vmapped `make_train`."""
    if not sets:
        raise MixiocError("no data sets to stack")
    longest = max(d.n for d in sets)
    padded, normalisers = [], []
    for demos in sets:
        data = transitions_of(demos)
        normalisers.append(make_normaliser(data, periods))
        extra = longest - demos.n
        padded.append(jax.tree_util.tree_map(
            lambda a, extra=extra: jnp.concatenate([a, jnp.zeros((extra,) + a.shape[1:],
                                                                 a.dtype)]), data))

    return stack(padded), stack(normalisers)


def fit_dynamics_many(sets: list[Demonstrations], seeds: list[int],
                      config: DynamicsConfig | None = None, periods=()) -> DynamicsModel:
    """One dynamic network per data set, each set's fit one vmapped program with the other
    sets of its length (so that no set is padded and no fit reads another's data; its last
    digits can still differ from the same fit alone, as a batched program rounds:
    `benchmarks/probes/stack_rounding.py`); returns them stacked on a leading axis, in the order
    given (`mixioc.core.trees.take` picks one). `periods` as in `fit_dynamics`."""
    config = config or DynamicsConfig()
    if not sets or len(sets) != len(seeds):
        raise MixiocError("fit_dynamics_many needs one seed per data set, and a set")
    d_x, d_u = sets[0].state_dim, sets[0].control_dim
    periods = check_periods(periods, d_x)
    train = compiled_train(d_x, d_u, config, periods)

    def fit_group(members):
        data, normalisers = stack_transitions([sets[i] for i in members], periods)
        keys = jnp.stack([jax.random.key(seeds[i]) for i in members])
        models, losses = eqx.filter_vmap(train)(keys, data, normalisers)
        if not np.all(np.isfinite(np.asarray(losses))):
            raise MixiocError("a dynamics fit diverged (non-finite loss); lower learning_rate")
        return models

    return stacked_by_size([d.n for d in sets], fit_group)


def prediction_error(model: DynamicsModel, states, controls, next_states) -> np.ndarray:
    """||x_{t+1} - (x_t + F + G u_t)||_2 per transition (a periodic dimension's difference the
    short way round)."""
    predicted = jax.vmap(model.predict)(jnp.asarray(states, jnp.float32),
                                        jnp.asarray(controls, jnp.float32))
    miss = increment(np.asarray(predicted), np.asarray(next_states, np.float32), model.periods)
    return np.linalg.norm(np.asarray(miss), axis=-1)
