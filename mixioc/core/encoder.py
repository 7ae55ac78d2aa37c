"""An encoder from high-dimensional observations (images, range readings) to a latent state
z, where the paper's dynamic network and value network then work (Sec. I and IV: "for
high-dimensional observations ... an encoder to a low-dimensional latent space").

An observation is a stack of `frames` frames, newest first (one frame carries no velocity).
A frame encoder phi, one MLP shared by every frame, maps a frame to `frame_latent` numbers,
and the latent state is the newest frame's code followed by the differences of consecutive
codes,

    z = (phi(o_0), phi(o_0) - phi(o_1), ..., phi(o_{F-2}) - phi(o_{F-1})),

a position and finite-difference velocities in the code's coordinates, as a stack of
frames carries them. Images are average-pooled by `pool` before phi.

How it is trained, and why this way. phi is fit as an autoencoder on every frame of the
training set (a decoder, dropped afterwards, rebuilds each standardised frame from its code),
with a small penalty on the code's size; then it is frozen, and the dynamic network and V are
fit on z as on any state. The reconstruction is what keeps the latent from collapsing (a code
that loses the angle cannot rebuild the frame), and the penalty fixes its scale, which
reconstruction alone leaves free. Freezing phi before the dynamics are learned is what keeps it
from drifting: the dynamic network's NLL, trained jointly, rewards shrinking z (a small
latent is easy to predict), and a latent that moves while V is fit changes what grad V means.
Sharing phi across frames makes the differences a velocity of one coordinate system.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.trees import stack, take


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """An observation's layout and the encoder's fit."""

    frame_shape: tuple[int, ...] = (32, 32)
    """One frame's shape: (height, width) for images, (d,) for a vector of readings."""
    frames: int = 2
    """Frames per observation, newest first."""
    frame_latent: int = 3
    """Numbers per frame code; z has frames * frame_latent."""
    pool: int = 2
    """Average pooling of image frames before the frame encoder (1: none)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of the frame encoder and of its decoder."""
    learning_rate: float = 3e-3
    """Adam's peak step size (cosine decay to 5%)."""
    steps: int = 3000
    """Adam steps of the autoencoder."""
    batch_size: int = 128
    """Frames per step (a smaller set is used whole)."""
    code_penalty: float = 1e-3
    """Weight of the mean squared code, which fixes the latent's scale."""

    def __post_init__(self):
        # Lists from a user become tuples: the config is a static (hashed) part of a model.
        for name in ("frame_shape", "hidden"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))

    def validate(self) -> None:
        """Refuse settings no fit can use, with one line."""
        if not self.frame_shape or any(int(s) < 1 for s in self.frame_shape) or len(
                self.frame_shape) > 2:
            raise MixiocError(f"frame_shape must be (height, width) or (d,), got "
                              f"{self.frame_shape}")
        if self.frames < 1 or self.frame_latent < 1 or self.steps < 1 or self.batch_size < 1:
            raise MixiocError("frames, frame_latent, steps and batch_size must be at least 1")
        if self.pool < 1 or any(int(s) % self.pool for s in self.frame_shape) or (
                self.pool > 1 and len(self.frame_shape) != 2):
            raise MixiocError(f"pool {self.pool} must divide an image frame's sides "
                              f"{self.frame_shape} (and be 1 for vectors)")
        if not self.hidden or any(int(h) < 1 for h in self.hidden) or len(set(self.hidden)) != 1:
            raise MixiocError(f"hidden must be positive widths of one size, got {self.hidden}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0
                and np.isfinite(self.code_penalty) and self.code_penalty >= 0):
            raise MixiocError("learning_rate must be positive and code_penalty non-negative")

    @property
    def frame_dim(self) -> int:
        """Numbers per frame as observed."""
        return math.prod(int(s) for s in self.frame_shape)

    @property
    def observation_dim(self) -> int:
        """d_o: numbers per observation (the frames flattened, newest first)."""
        return self.frames * self.frame_dim

    @property
    def input_dim(self) -> int:
        """Numbers per frame after pooling."""
        return self.frame_dim // self.pool ** len(self.frame_shape)

    @property
    def latent_dim(self) -> int:
        """d_z."""
        return self.frames * self.frame_latent


class Encoder(eqx.Module):
    """A fitted encoder (final): `encoder(o)` maps one observation (d_o,) to z (d_z,)."""

    frame_encoder: eqx.nn.MLP
    shift: jax.Array
    """Per pooled input, its mean over the training frames (a constant)."""
    scale: jax.Array
    """Per pooled input, its spread over the training frames (a constant)."""
    config: EncoderConfig = eqx.field(static=True)

    def frames_of(self, observation: jax.Array) -> jax.Array:
        """The standardised, pooled frames of one observation: (frames, input_dim)."""
        c = self.config
        frames = pool_frames(observation.reshape(c.frames, c.frame_dim), c)
        return (frames - jax.lax.stop_gradient(self.shift)) / jax.lax.stop_gradient(self.scale)

    def codes(self, observation: jax.Array) -> jax.Array:
        """phi of each frame, (frames, frame_latent)."""
        return jax.vmap(self.frame_encoder)(self.frames_of(observation))

    def __call__(self, observation: jax.Array) -> jax.Array:
        codes = self.codes(observation)
        return jnp.concatenate([codes[0], (codes[:-1] - codes[1:]).ravel()])


def pool_frames(frames: jax.Array, config: EncoderConfig) -> jax.Array:
    """Frames (m, frame_dim) average-pooled by `config.pool`: (m, input_dim)."""
    if config.pool == 1:
        return frames
    (h, w), p = config.frame_shape, config.pool
    return frames.reshape(-1, h // p, p, w // p, p).mean(axis=(2, 4)).reshape(
        -1, config.input_dim)


def _networks(key, config: EncoderConfig):
    encode_key, decode_key = jax.random.split(key)
    width, depth = int(config.hidden[0]), len(config.hidden)
    encoder = eqx.nn.MLP(config.input_dim, config.frame_latent, width, depth,
                         activation=jax.nn.elu, key=encode_key)
    decoder = eqx.nn.MLP(config.frame_latent, config.input_dim, width, depth,
                         activation=jax.nn.elu, key=decode_key)
    return encoder, decoder


def check_observations(observations, config: EncoderConfig, what: str = "observations"
                       ) -> np.ndarray:
    """observations (n, d_o) as float32, or one line on what is wrong with them."""
    array = np.asarray(observations)
    if array.ndim != 2 or array.shape[1] != config.observation_dim:
        raise MixiocError(
            f"{what} must have shape (n, {config.observation_dim}) ({config.frames} frames of "
            f"{tuple(config.frame_shape)}), got {array.shape}")
    if array.shape[0] == 0:
        raise MixiocError(f"no {what} to encode")
    if not np.all(np.isfinite(array)):
        raise MixiocError(f"{what} contain NaN or inf")
    return array.astype(np.float32)


def training_frames(demos: Demonstrations, config: EncoderConfig) -> np.ndarray:
    """Every frame the demonstrations show, (m, frame_dim): each observation's frames and the
    newest frame of each next observation."""
    observations = check_observations(demos.states, config)
    frames = [observations.reshape(-1, config.frame_dim)]
    if demos.next_states is not None:
        frames.append(check_observations(demos.next_states, config, "next observations")
                      [:, :config.frame_dim])
    return np.concatenate(frames)


def _standardiser(frames: np.ndarray, config: EncoderConfig) -> tuple[jax.Array, jax.Array]:
    pooled = np.asarray(pool_frames(jnp.asarray(frames), config), np.float64)
    mean, spread = pooled.mean(0), pooled.std(0)
    # Pixels that hardly vary (a canvas' corners) are not blown up to unit spread.
    floor = max(float(spread.mean()), 1e-6) * 0.1
    return jnp.asarray(mean, jnp.float32), jnp.asarray(np.maximum(spread, floor), jnp.float32)


def make_train(config: EncoderConfig):
    """train(key, frames, weights, shift, scale) -> (Encoder, final loss): the autoencoder's
    fit on frames (m, frame_dim) with a weight per row (0 for padding); pure, vmap-able."""
    config.validate()
    optimiser = optax.adam(optax.cosine_decay_schedule(config.learning_rate, config.steps,
                                                       alpha=0.05))

    def train(key, frames, weights, shift, scale):
        init_key, sample_key = jax.random.split(key)
        networks = _networks(init_key, config)
        params, static = eqx.partition(networks, eqx.is_inexact_array)
        inputs = (pool_frames(frames, config) - shift) / scale
        count = jnp.sum(weights > 0)
        whole = frames.shape[0] <= config.batch_size

        def loss_fn(p, rows, w):
            encoder, decoder = eqx.combine(p, static)
            codes = jax.vmap(encoder)(rows)
            miss = jnp.mean((jax.vmap(decoder)(codes) - rows) ** 2, axis=1)
            per_row = miss + config.code_penalty * jnp.mean(codes ** 2, axis=1)
            return jnp.sum(w * per_row) / jnp.maximum(jnp.sum(w), 1e-12)

        def step(carry, step_key):
            params, opt_state = carry
            if whole:
                rows, w = inputs, weights
            else:  # padding rows are last: draw among the first `count`
                index = jax.random.randint(step_key, (config.batch_size,), 0, count)
                rows, w = inputs[index], weights[index]
            loss, grads = jax.value_and_grad(loss_fn)(params, rows, w)
            updates, opt_state = optimiser.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, _), losses = jax.lax.scan(step, (params, optimiser.init(params)),
                                           jax.random.split(sample_key, config.steps))
        encoder, _ = eqx.combine(params, static)
        return Encoder(encoder, shift, scale, config), jnp.mean(
            losses[-max(1, config.steps // 20):])

    return train


_TRAIN_CACHE: dict = {}


def _compiled(config: EncoderConfig):
    if config not in _TRAIN_CACHE:
        _TRAIN_CACHE[config] = eqx.filter_jit(eqx.filter_vmap(make_train(config)))
    return _TRAIN_CACHE[config]


def fit_encoders(sets: list[Demonstrations], seeds: list[int], config: EncoderConfig
                 ) -> Encoder:
    """One encoder per set of demonstrations (their states are observations), each fit on
    its set's frames alone; sets of one size run as one vmapped program. Returns them stacked
    on a leading axis in the order given (`mixioc.core.trees.take` picks one)."""
    config.validate()
    if not sets or len(sets) != len(seeds):
        raise MixiocError("fit_encoders needs one seed per set, and a set")
    frames = [training_frames(d, config) for d in sets]
    by_length: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        by_length.setdefault(len(f), []).append(i)
    fitted: dict[int, Encoder] = {}
    for members in by_length.values():
        standardisers = [_standardiser(frames[i], config) for i in members]
        encoders, losses = _compiled(config)(
            jnp.stack([jax.random.key(seeds[i]) for i in members]),
            jnp.stack([frames[i] for i in members]),
            jnp.ones((len(members), len(frames[members[0]])), jnp.float32),
            jnp.stack([s[0] for s in standardisers]), jnp.stack([s[1] for s in standardisers]))
        if not np.all(np.isfinite(np.asarray(losses))):
            raise MixiocError("an encoder's fit diverged (non-finite loss); lower learning_rate")
        fitted.update({i: take(encoders, j) for j, i in enumerate(members)})
    if len(by_length) == 1:
        return encoders
    return stack([fitted[i] for i in range(len(sets))])


def fit_encoder(demos: Demonstrations, seed: int = 0, config: EncoderConfig | None = None,
                **overrides) -> Encoder:
    """Fit one encoder to the frames of `demos` (whose states are observations (n, d_o));
    `overrides` replace fields of `config`."""
    config = dataclasses.replace(config or EncoderConfig(), **overrides)
    return take(fit_encoders([demos], [seed], config), 0)


@eqx.filter_jit
def _encode(encoder: Encoder, observations):
    return jax.vmap(encoder)(observations)


def encode(encoder: Encoder, observations) -> np.ndarray:
    """z of observations (n, d_o): (n, d_z)."""
    return np.asarray(_encode(encoder, jnp.asarray(
        check_observations(observations, encoder.config))))


def encoded(encoder: Encoder, demos: Demonstrations) -> Demonstrations:
    """The demonstrations with each observation (and next observation) replaced by its z."""
    next_states = None if demos.next_states is None else encode(encoder, demos.next_states)
    return dataclasses.replace(demos, states=encode(encoder, demos.states),
                               next_states=next_states)


class EncodedPolicy(eqx.Module):
    """Fits of a stack run on observations: each fit's own encoder maps its share of the
    observations (count * E, d_o), model-major, to z, and the stack's policy maps z to
    controls. `count` is the stack's."""

    encoders: Encoder
    """One per fit of `policy`, stacked on a leading axis (a single fit's too:
    `mixioc.core.trees.stack([encoder])`)."""
    policy: eqx.Module

    @property
    def count(self) -> int:
        return getattr(self.policy, "count", 1)

    def __call__(self, observations):
        grouped = observations.reshape(self.count, -1, observations.shape[-1])
        latents = eqx.filter_vmap(lambda e, o: jax.vmap(e)(o))(self.encoders, grouped)
        return self.policy(latents.reshape(observations.shape[0], -1))


def probe_r2(latents: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """A linear probe's R^2 per target: least squares from z (with a constant) to targets
    (n, k), fit on the first half of the rows and scored on the second; (k,)."""
    latents, targets = np.asarray(latents, np.float64), np.asarray(targets, np.float64)
    half = len(latents) // 2
    if half < latents.shape[1] + 1:
        raise MixiocError(f"a probe of {latents.shape[1]} latents needs at least "
                          f"{2 * (latents.shape[1] + 1)} rows, got {len(latents)}")
    design = np.c_[latents, np.ones(len(latents))]
    coefficients = np.linalg.lstsq(design[:half], targets[:half], rcond=None)[0]
    miss = targets[half:] - design[half:] @ coefficients
    return 1.0 - miss.var(axis=0) / np.maximum(targets[half:].var(axis=0), 1e-12)
