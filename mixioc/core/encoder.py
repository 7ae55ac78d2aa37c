"""An encoder from high-dimensional observations (images, range readings) to a latent state
z, where the paper's dynamic network and value network then work (Sec. I and IV: "for
high-dimensional observations ... an encoder to a low-dimensional latent space").

An observation is a stack of `frames` frames, newest first (one frame carries no velocity).
A frame encoder phi, one MLP shared by every frame, maps a frame to `frame_latent` numbers,
and the latent state is the newest frame's code followed by the differences of consecutive
codes,

    z = (phi(o_0), phi(o_0) - phi(o_1), ..., phi(o_{F-2}) - phi(o_{F-1})),

a position and finite-difference velocities in the code's coordinates, as a stack of
frames carries them. Images are average-pooled by `pool` before phi and, with `moments`,
phi also reads each frame's intensity-weighted mean position and second central moments:
the fixed form of a spatial soft-argmax (feature points), which moves smoothly with the pose
of one object on a plain background. The pendulum's image task reads the moments and the
frame's mean intensity alone (RESULTS, section 17): on a 4 x 4 thumbnail a pooled pixel turns
on and off as the rod crosses it, and the control's effect on z, a second difference of
codes, was lost in that. With `keypoints`, phi reads learned feature points instead: two
convolutions make a few maps of each frame and a spatial soft-argmax reads each map's
expected position (`FeaturePoints`, a deep spatial autoencoder's encoder), for scenes that
the fixed moments cannot summarise, where the pooled frames are then only what the decoder
rebuilds (RESULTS, section 18).

How it is trained, and why this way. phi is fit on the training pairs with a decoder
that rebuilds each standardised frame from its code (the reconstruction), a small
control-affine head that predicts the next frame's code from z_t and u_t (the prediction,
relative to the size of the codes' increments), and a small penalty on the code's size. Then
the decoder and the head are dropped, phi is frozen, and the paper's dynamic network and V are
fit on z as on any state.
- The reconstruction keeps the latent from collapsing: a code that loses the angle cannot
  rebuild the frame. The penalty fixes its scale, which reconstruction alone leaves free.
- The prediction shapes phi so that its codes move along the dynamics smoothly and
  control-affinely. Without it the control's effect on z, a second difference of codes, is
  lost in the codes' own jitter, and the dynamic network cannot learn G from z (RESULTS,
  section 9). It is measured relative to the increments, so scaling z alone cannot lower
  it. Where the frames hold something that no control moves (clutter), a code can still
  drop what it cannot predict down to a near constant, which no longer rebuilds the frames;
  `predict_frames` scores the prediction through the decoder on the next frame instead
  (RESULTS, section 18).
- Freezing phi before the paper's dynamic network is fit keeps the latent from drifting: that
  network's NLL, trained jointly, rewards shrinking z (a small latent is easy to predict),
  and a latent that moves while V is fit changes what grad V means.
- Sharing phi across frames makes the differences a velocity of one coordinate system.

One concept: the encoder, from its configuration and networks to the fit that trains them and
the encoding a fitted model applies; the fit and the encoding read the networks' internals.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mixioc.core.data import Demonstrations
from mixioc.core.encoder_config import MOMENTS, EncoderConfig  # noqa: F401 - their old home
from mixioc.core.errors import MixiocError
from mixioc.core.minibatch import minibatch_descent
from mixioc.core.programs import built_once
from mixioc.core.trees import stack, stacked_by_size, take

SHARPNESS = 10.0
"""The keypoints' soft-argmax starts at this inverse temperature."""


def _grid(height: int, width: int) -> tuple[jax.Array, jax.Array]:
    """Pixel centres (x, y) of a height x width grid, flattened row-major, from -1 to 1 with
    y up: the coordinates of the moments and the keypoints."""
    x, y = jnp.meshgrid((jnp.arange(width) + 0.5) / width * 2.0 - 1.0,
                        1.0 - (jnp.arange(height) + 0.5) / height * 2.0)
    return x.ravel(), y.ravel()


class FeaturePoints(eqx.Module):
    """Learned feature points of one image frame (a deep spatial autoencoder's encoder): a
    5 x 5 convolution of stride 2 and a 3 x 3 one make `keypoints` maps, and a spatial
    soft-argmax reads each as the expected (x, y) of its softmax over the pixels. A map
    that responds to one object gives that object's position, which moves smoothly with it,
    whatever else the frame shows.

    The convolutions are sums of shifted slices times a weight matrix: vmapped over a stack
    of fits, that is a batched matrix product, where a convolution with batched kernels
    becomes a grouped one, which XLA runs far slower on a CPU."""

    first: jax.Array
    """(channels, 25) and its bias (channels,)."""
    first_bias: jax.Array
    second: jax.Array
    """(keypoints, channels * 9) and its bias (keypoints,)."""
    second_bias: jax.Array
    sharpness: jax.Array
    """The soft-argmax's log inverse temperature (learned): the maps are multiplied by its
    exponential before their softmax."""
    gain: jax.Array
    """1 / the training frames' pixel spread (a constant)."""
    frame_shape: tuple[int, int] = eqx.field(static=True)

    def __init__(self, config: EncoderConfig, key, gain=1.0):
        keys = jax.random.split(key, 4)

        def uniform(k, shape, fan_in):  # as eqx.nn.Conv2d starts its weights
            bound = 1.0 / math.sqrt(fan_in)
            return jax.random.uniform(k, shape, minval=-bound, maxval=bound)

        c, m = config.channels, config.keypoints
        self.first, self.first_bias = uniform(keys[0], (c, 25), 25), uniform(keys[1], (c,), 25)
        self.second = uniform(keys[2], (m, c * 9), c * 9)
        self.second_bias = uniform(keys[3], (m,), c * 9)
        # Sharp from the start (a choice, not measured against a softer one): a near-uniform
        # softmax puts every point near the centre, where the points hardly move.
        self.sharpness = jnp.asarray(math.log(SHARPNESS), jnp.float32)
        self.gain = jnp.asarray(gain, jnp.float32)
        self.frame_shape = tuple(config.frame_shape)

    def __call__(self, frame: jax.Array) -> jax.Array:
        """A raw frame (frame_dim,) -> its keypoints (2 * keypoints,): every x, then every y,
        in the coordinates of the maps' own grid (a stride-2 map's pixel i, centred on frame
        pixel 2i, sits at frame pixel 2i + 0.5: a constant half-pixel offset, right and
        down, that phi's first layer absorbs)."""
        image = frame.reshape(1, *self.frame_shape) * jax.lax.stop_gradient(self.gain)
        hidden = jax.nn.elu(_convolve(image, self.first, 5, 2) + self.first_bias[:, None, None])
        maps = _convolve(hidden, self.second, 3, 1) + self.second_bias[:, None, None]
        count, height, width = maps.shape
        weights = jax.nn.softmax(jnp.exp(self.sharpness) * maps.reshape(count, height * width),
                                 axis=1)
        x, y = _grid(height, width)
        return jnp.concatenate([weights @ x, weights @ y])


def _convolve(image: jax.Array, weights: jax.Array, size: int, stride: int) -> jax.Array:
    """A size x size convolution of image (c, h, w) by weights (out, c * size^2), zero-padded
    to keep ceil(h / stride) x ceil(w / stride): a sum over the kernel's offsets of shifted,
    strided slices times a matrix (patches made by a convolution would cost c * size^2 times
    a kernel's work)."""
    c, h, w = image.shape
    pad = size // 2
    padded = jnp.pad(image, ((0, 0), (pad, pad), (pad, pad)))
    kernel = weights.reshape(weights.shape[0], c, size, size)
    out_h, out_w = -(-h // stride), -(-w // stride)
    total = 0.0
    for dy in range(size):
        for dx in range(size):
            window = padded[:, dy:dy + stride * out_h:stride, dx:dx + stride * out_w:stride]
            total = total + jnp.einsum("oc,cxy->oxy", kernel[:, :, dy, dx], window)
    return total


class Encoder(eqx.Module):
    """A fitted encoder (final): `encoder(o)` maps one observation (d_o,) to z (d_z,)."""

    frame_encoder: eqx.nn.MLP
    shift: jax.Array
    """Per pooled input, its mean over the training frames (a constant; with keypoints only
    the fit's decoder targets used it)."""
    scale: jax.Array
    """Per pooled input, its spread over the training frames (a constant, as `shift`)."""
    config: EncoderConfig = eqx.field(static=True)
    points: FeaturePoints | None = None
    """The learned keypoints phi reads, with `config.keypoints` (else None)."""

    def frames_of(self, observation: jax.Array) -> jax.Array:
        """The frames of one observation as phi reads them: their keypoints, or else pooled,
        with their moments where configured, and standardised; (frames, phi_dim)."""
        c = self.config
        frames = observation.reshape(c.frames, c.frame_dim)
        if self.points is not None:
            return jax.vmap(self.points)(frames)
        frames = frame_inputs(frames, c)
        return (frames - jax.lax.stop_gradient(self.shift)) / jax.lax.stop_gradient(self.scale)

    def codes(self, observation: jax.Array) -> jax.Array:
        """phi of each frame, (frames, frame_latent)."""
        return jax.vmap(self.frame_encoder)(self.frames_of(observation))

    def __call__(self, observation: jax.Array) -> jax.Array:
        codes = self.codes(observation)
        return jnp.concatenate([codes[0], (codes[:-1] - codes[1:]).ravel()])


def encoder_skeleton(config: EncoderConfig) -> Encoder:
    """An encoder of `config`'s shapes with placeholder arrays, for a file's arrays to fill."""
    config.validate()
    frame_encoder, _ = _networks(jax.random.key(0), config)
    points = FeaturePoints(config, jax.random.key(0)) if config.keypoints else None
    return Encoder(frame_encoder, jnp.zeros(config.input_dim), jnp.ones(config.input_dim),
                   config, points)


def pool_frames(frames: jax.Array, config: EncoderConfig) -> jax.Array:
    """Frames (m, frame_dim) average-pooled by `config.pool`: (m, frame_dim / pool^2)."""
    if config.pool == 1:
        return frames
    (h, w), p = config.frame_shape, config.pool
    return frames.reshape(-1, h // p, p, w // p, p).mean(axis=(2, 4)).reshape(
        -1, (h // p) * (w // p))


def frame_moments(frames: jax.Array, config: EncoderConfig) -> jax.Array:
    """Image frames (m, frame_dim) -> their MOMENTS moments (m, 5), intensity-weighted (a
    blank frame's are 0)."""
    x, y = _grid(*config.frame_shape)
    mass = jnp.maximum(jnp.sum(frames, axis=1), 1e-6)
    mx, my = frames @ x / mass, frames @ y / mass
    dx, dy = x - mx[:, None], y - my[:, None]
    second = [jnp.sum(frames * a * b, axis=1) / mass for a, b in ((dx, dx), (dx, dy), (dy, dy))]
    return jnp.stack([mx, my, *second], axis=1)


def frame_inputs(frames: jax.Array, config: EncoderConfig) -> jax.Array:
    """What the frame encoder reads of frames (m, frame_dim): the pooled frames, with their
    moments where `config.moments`; (m, input_dim), before standardising."""
    pooled = pool_frames(frames, config)
    if not config.moments:
        return pooled
    return jnp.concatenate([pooled, frame_moments(frames, config)], axis=1)


def _networks(key, config: EncoderConfig):
    encode_key, decode_key = jax.random.split(key)
    width, depth = int(config.hidden[0]), len(config.hidden)
    encoder = eqx.nn.MLP(config.phi_dim, config.frame_latent, width, depth,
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
    if config.moments and array.min() < 0:
        raise MixiocError(f"{what} must be non-negative intensities for the moments (the "
                          f"smallest is {array.min():.3g}); give raw images, not standardised")
    return array.astype(np.float32)


class EncoderData(NamedTuple):
    """One training set, a row per pair: its observation's frames (n, frames, frame_dim), the
    newest frame of its next observation (n, frame_dim), the executed control over its RMS
    (n, d_u), and a weight (n,) (0 for padding)."""

    frames: jax.Array
    next_frames: jax.Array
    controls: jax.Array
    weights: jax.Array
    raw_frames: jax.Array | None = None
    """During a fit with keypoints: the frames as observed, while `frames` are the decoder's
    targets (pooled, standardised)."""
    raw_next: jax.Array | None = None
    """With `raw_frames`: the next frames as observed."""


def encoder_data(demos: Demonstrations, config: EncoderConfig) -> EncoderData:
    """The rows of `demos` (states: observations (n, d_o), with next observations) as the
    encoder's fit reads them."""
    observations = check_observations(demos.states, config)
    if demos.next_states is None:
        raise MixiocError("the encoder learns from next observations too (next_states)")
    following = check_observations(demos.next_states, config, "next observations")
    executed = demos.controls if demos.executed_controls is None else demos.executed_controls
    rms = np.sqrt(np.mean(np.asarray(executed, np.float64) ** 2, axis=0))
    return EncoderData(
        jnp.asarray(observations.reshape(len(observations), config.frames, config.frame_dim)),
        jnp.asarray(following[:, :config.frame_dim]),
        jnp.asarray(executed / np.maximum(rms, 1e-6), jnp.float32),
        jnp.ones(len(observations), jnp.float32))


def training_frames(data: EncoderData) -> jax.Array:
    """Every frame a training set shows, (m, frame_dim): each observation's frames and the
    newest frame of each next observation."""
    return jnp.concatenate([data.frames.reshape(-1, data.frames.shape[-1]), data.next_frames])


def _standardiser(frames, config: EncoderConfig) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(shift, scale) of the pooled inputs over the training frames, and the keypoints'
    gain: 1 / the frames' pixel spread."""
    pooled = np.asarray(frame_inputs(jnp.asarray(frames), config), np.float64)
    mean, spread = pooled.mean(0), pooled.std(0)
    # Pixels that hardly vary (a canvas' corners) are not blown up to unit spread.
    floor = max(float(spread.mean()), 1e-6) * 0.1
    gain = 1.0 / max(float(np.std(np.asarray(frames, np.float64))), 1e-6)
    return (jnp.asarray(mean, jnp.float32), jnp.asarray(np.maximum(spread, floor), jnp.float32),
            jnp.asarray(gain, jnp.float32))


def _weighted_mean(values, weights):
    return jnp.sum(weights * values) / jnp.maximum(jnp.sum(weights), 1e-12)


def make_train(config: EncoderConfig, control_dim: int):
    """train(key, data, shift, scale, gain) -> (Encoder, final loss): the encoder's fit on
    one `EncoderData`, with `_standardiser`'s constants; pure, vmap-able over stacked sets.

    The loss per pair is the reconstruction of each of its frames (standardised, pooled),
    plus `prediction_weight` times the prediction of the next frame's code by a
    control-affine step in z,
        phi(o_{t+1}) ~ phi(o_t) + (phi(o_t) - phi(o_{t-1})) + a(z_t) + B(z_t) u_t,
    relative to the size of the codes' increments (so that shrinking the codes cannot lower
    it), or with `predict_frames` the decoder's image of that prediction against the next
    frame, plus `code_penalty` times the mean squared code. The head (a, B) is dropped after the
    fit; the paper's dynamic network is fit on the frozen z afterwards.
    """
    config.validate()
    optimiser = optax.adam(optax.cosine_decay_schedule(config.learning_rate, config.steps,
                                                       alpha=0.05))
    k = config.frame_latent

    def train(key, data: EncoderData, shift, scale, gain):
        init_key, head_key, sample_key = jax.random.split(key, 3)
        head = eqx.nn.MLP(config.latent_dim, k + k * control_dim, 64, 2, activation=jnp.tanh,
                          key=head_key)
        points = (FeaturePoints(config, jax.random.fold_in(init_key, 1), gain)
                  if config.keypoints else None)
        params, static = eqx.partition((*_networks(init_key, config), head, points),
                                       eqx.is_inexact_array)
        def standardised(frames):
            return (frame_inputs(frames, config) - shift) / scale

        def loss_fn(p, batch: EncoderData):
            encoder, decoder, head, points = eqx.combine(p, static)
            rows = batch.weights.shape[0]
            inputs, following = batch.frames, batch.next_frames
            if points is None:
                read, read_next = inputs, following
            else:
                read = jax.vmap(jax.vmap(points))(batch.raw_frames)
                read_next = jax.vmap(points)(batch.raw_next)
            codes = jax.vmap(jax.vmap(encoder))(read)            # (rows, frames, k)
            next_code = jax.vmap(encoder)(read_next)             # (rows, k)
            rebuilt = jax.vmap(jax.vmap(decoder))(codes)
            miss = (jnp.mean((rebuilt - inputs) ** 2, axis=(1, 2)) * config.frames
                    + jnp.mean((jax.vmap(decoder)(next_code) - following) ** 2, axis=1)) / (
                config.frames + 1)
            penalty = jnp.mean(codes ** 2, axis=(1, 2))
            loss = _weighted_mean(miss + config.code_penalty * penalty, batch.weights)
            if config.prediction_weight > 0:
                z = jnp.concatenate([codes[:, 0], (codes[:, :-1] - codes[:, 1:]).reshape(
                    rows, -1)], axis=1)
                out = jax.vmap(head)(z)
                velocity = codes[:, 0] - codes[:, 1] if config.frames > 1 else 0.0
                step = out[:, :k] + jnp.einsum("rkd,rd->rk", out[:, k:].reshape(
                    rows, k, control_dim), batch.controls)
                predicted = codes[:, 0] + velocity + step
                if config.predict_frames:
                    error = jnp.mean((jax.vmap(decoder)(predicted) - following) ** 2, axis=1)
                else:
                    size = jax.lax.stop_gradient(_weighted_mean(
                        jnp.sum((next_code - codes[:, 0]) ** 2, axis=1), batch.weights))
                    error = jnp.sum((next_code - predicted) ** 2, axis=1) / (size + 1e-12)
                loss = loss + config.prediction_weight * _weighted_mean(error, batch.weights)
            return loss

        # The frames as phi reads them (pooled, with their moments, standardised), made once:
        # they do not change during the fit, and making them costs more than phi itself.
        read = data._replace(
            frames=standardised(data.frames.reshape(-1, config.frame_dim)).reshape(
                data.weights.shape[0], config.frames, -1),
            next_frames=standardised(data.next_frames),
            raw_frames=data.frames if config.keypoints else None,
            raw_next=data.next_frames if config.keypoints else None)
        params, losses = minibatch_descent(loss_fn, params, optimiser, read, config.batch_size,
                                           sample_key, config.steps)
        encoder, _, _, points = eqx.combine(params, static)
        return Encoder(encoder, shift, scale, config, points), jnp.mean(
            losses[-max(1, config.steps // 20):])

    return train


def _compiled(config: EncoderConfig, control_dim: int):
    return built_once("encoder", (config, control_dim), lambda: eqx.filter_jit(
        eqx.filter_vmap(make_train(config, control_dim))))


def fit_encoders(sets: list[Demonstrations], seeds: list[int], config: EncoderConfig
                 ) -> Encoder:
    """One encoder per set of demonstrations (their states are observations, with next
    observations), each fit on its own set alone; sets of one size run as one vmapped
    program. Returns them stacked on a leading axis in the order given
    (`mixioc.core.trees.take` picks one). A program of another size rounds differently, and
    over a fit's steps that can move a latent by several percent: the same set and seed in
    a stack of five and of ten gave latents 8% apart (`benchmarks/probes/stack_rounding.py`)."""
    config.validate()
    if not sets or len(sets) != len(seeds):
        raise MixiocError("fit_encoders needs one seed per set, and a set")
    data = [encoder_data(d, config) for d in sets]

    def fit_group(members):
        standardisers = [_standardiser(training_frames(data[i]), config) for i in members]
        encoders, losses = _compiled(config, sets[0].control_dim)(
            jnp.stack([jax.random.key(seeds[i]) for i in members]),
            stack([data[i] for i in members]),
            *(jnp.stack([s[part] for s in standardisers]) for part in range(3)))
        if not np.all(np.isfinite(np.asarray(losses))):
            raise MixiocError("an encoder's fit diverged (non-finite loss); lower learning_rate")
        return encoders

    return stacked_by_size([d.n for d in sets], fit_group)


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
