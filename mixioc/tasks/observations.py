"""What a camera or a range sensor sees of the pendulum: observations made from its state by
the project's own batched JAX renderer, for the encoder's tasks (`pendulum-pixels`,
`pendulum-range`).

One frame carries no velocity, so an observation stacks two: the rod now and one step ago.
Under Pendulum-v1's semi-implicit step theta_t = theta_{t-1} + theta_dot_t dt exactly, so the
earlier frame's angle is theta - theta_dot dt, and an observation is a function of the state
alone (the first step of an episode included).

Images: the rod (length ROD_LENGTH of the canvas' half width, about three pixels wide, its
edges anti-aliased) drawn from the centre of a size x size grey canvas; theta = 0 points up.
Images with clutter (`pendulum-clutter`): the same rod, and beside it in every frame a disc
as bright as the rod at a place of its own, drawn anew for each frame (from the bits of the
frame's angle, so that an observation stays a function of the state). The disc carries
nothing of the state, and it covers about half as many pixels as the rod, so it pulls the
frame's mean position about a third of the way to itself: a scene the fixed moments cannot
summarise, for the learned keypoints.
Range readings: the distance from each of `RANGE_SENSORS` fixed points around the pivot to
the rod, as a range finder there would report it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.builtin import PENDULUM_DT
from mixioc.core.data import Demonstrations
from mixioc.core.encoder_config import EncoderConfig
from mixioc.core.errors import MixiocError
from mixioc.tasks.pendulum import PendulumTask

FRAMES = 2
"""Frames per observation: now and one step ago."""
ROD_LENGTH = 0.8
"""The rod's length, as a share of the canvas' half width (the pivot is at the centre)."""
RANGE_SENSORS = np.array([[math.cos(a), math.sin(a)] for a in
                          np.linspace(0.0, 2.0 * math.pi, 6, endpoint=False) + 0.3]) * 1.5
"""Six sensor positions on a circle of radius 1.5 rod lengths around the pivot, (6, 2)."""
CLUTTER_RADIUS = 0.2
"""The clutter's disc radius in rod lengths (2.5 pixels of a 32 x 32 canvas)."""
CLUTTER_REACH = 1.0
"""The disc's centre lies uniformly in the square of this half width (rod lengths)."""


def previous_angle(states: jax.Array) -> jax.Array:
    """The angle one step before, theta - theta_dot dt, states (..., 2) -> (...)."""
    return states[..., 0] - states[..., 1] * PENDULUM_DT


def _rod_distance(points: jax.Array, theta: jax.Array) -> jax.Array:
    """Distance from points (p, 2) to the rod from the origin to (sin theta, cos theta) (unit
    length), for angles (...): (..., p)."""
    tip = jnp.stack([jnp.sin(theta), jnp.cos(theta)], axis=-1)[..., None, :]  # (..., 1, 2)
    along = jnp.clip(jnp.sum(points * tip, axis=-1, keepdims=True), 0.0, 1.0)
    return jnp.linalg.norm(points - along * tip, axis=-1)


def _pixel_width(size: int) -> float:
    """One pixel's width in rod lengths."""
    return 2.0 / ROD_LENGTH / size


def _pixel_centres(size: int) -> jax.Array:
    """Pixel centres in rod lengths, x to the right and y up, row-major from the top."""
    half_width = 1.0 / ROD_LENGTH
    ticks = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(ticks, -ticks)
    return jnp.asarray(np.stack([x.ravel(), y.ravel()], axis=-1) * half_width, jnp.float32)


@partial(jax.jit, static_argnames="size")
def render_angles(theta: jax.Array, size: int = 32) -> jax.Array:
    """Frames of the rod at angles theta (...): (..., size, size) in [0, 1]."""
    pixel = _pixel_width(size)
    distance = _rod_distance(_pixel_centres(size), jnp.asarray(theta, jnp.float32))
    # Full intensity within one pixel of the rod's axis, fading to 0 over the next one.
    intensity = jnp.clip(2.0 - distance / pixel, 0.0, 1.0)
    return intensity.reshape(theta.shape + (size, size))


def _clutter_centres(theta: jax.Array) -> jax.Array:
    """The disc's centre in each frame, a pseudo-random draw keyed by the bits of the
    frame's angle theta (...): (..., 2) in rod lengths."""
    bits = jax.lax.bitcast_convert_type(jnp.asarray(theta, jnp.float32), jnp.uint32)

    def centre(word):
        return jax.random.uniform(jax.random.fold_in(jax.random.key(2026), word), (2,),
                                  minval=-CLUTTER_REACH, maxval=CLUTTER_REACH)

    return jax.vmap(centre)(bits.ravel()).reshape(theta.shape + (2,))


@partial(jax.jit, static_argnames="size")
def render_cluttered_angles(theta: jax.Array, size: int = 32) -> jax.Array:
    """Frames of the rod at angles theta (...) with the clutter's disc: (..., size, size)."""
    theta = jnp.asarray(theta, jnp.float32)
    pixel = _pixel_width(size)
    centres = _clutter_centres(theta)[..., None, :]                   # (..., 1, 2)
    distance = jnp.linalg.norm(_pixel_centres(size) - centres, axis=-1)
    disc = jnp.clip((CLUTTER_RADIUS - distance) / pixel + 0.5, 0.0, 1.0)
    rod = render_angles(theta, size).reshape(disc.shape)
    return jnp.maximum(rod, disc).reshape(theta.shape + (size, size))


def _two_frames(draw, states: jax.Array, size: int) -> jax.Array:
    states = jnp.asarray(states, jnp.float32)
    frames = draw(jnp.stack([states[..., 0], previous_angle(states)], axis=-1), size)
    return frames.reshape(states.shape[:-1] + (FRAMES * size * size,))


@partial(jax.jit, static_argnames="size")
def render(states: jax.Array, size: int = 32) -> jax.Array:
    """Image observations of states (..., 2): (..., FRAMES * size * size), the frame now then
    the frame one step ago, each row-major."""
    return _two_frames(render_angles, states, size)


@partial(jax.jit, static_argnames="size")
def render_cluttered(states: jax.Array, size: int = 32) -> jax.Array:
    """`render`'s observations with the clutter's disc in every frame."""
    return _two_frames(render_cluttered_angles, states, size)


@jax.jit
def range_readings(states: jax.Array) -> jax.Array:
    """Range observations of states (..., 2): (..., FRAMES * 6), the distance from each sensor
    to the rod now, then one step ago, in rod lengths."""
    states = jnp.asarray(states, jnp.float32)
    angles = jnp.stack([states[..., 0], previous_angle(states)], axis=-1)
    readings = _rod_distance(jnp.asarray(RANGE_SENSORS, jnp.float32), angles)
    return readings.reshape(states.shape[:-1] + (FRAMES * len(RANGE_SENSORS),))


SENSORS = {"pixels": render, "clutter": render_cluttered, "range": range_readings}
"""Observation functions by name, states (..., 2) -> observations (..., d_o)."""
IMAGES = ("pixels", "clutter")
"""The sensors that see images."""


def observation_dim(sensor: str, size: int = 32) -> int:
    """d_o of a sensor's observations."""
    if sensor not in SENSORS:
        raise MixiocError(f"unknown sensor {sensor!r}; choose one of {sorted(SENSORS)}")
    return FRAMES * (size * size if sensor in IMAGES else len(RANGE_SENSORS))


def observe(sensor: str, states, size: int = 32) -> jax.Array:
    """The sensor's observations of states (..., 2)."""
    observation_dim(sensor, size)
    if jnp.shape(states)[-1:] != (2,):
        raise MixiocError(f"pendulum states must have shape (..., 2), got {jnp.shape(states)}")
    if sensor == "range":
        return range_readings(states)
    return SENSORS[sensor](states, size)


# --- the tasks ---------------------------------------------------------------------------------

LATER_ENCODER_FIELDS = {"keypoints": 0, "channels": 16, "predict_frames": False}
"""`EncoderConfig` fields added after the observed tasks' first sweeps, with their defaults."""

PROBE_TARGETS = ("cos", "sin", "speed")
"""What a latent's probe predicts: cos theta, sin theta and theta_dot."""


def probe_columns() -> tuple[str, ...]:
    """The results' columns of the probe's R^2, one per target."""
    return tuple(f"probe_{name}" for name in PROBE_TARGETS)


def true_state_features(states) -> np.ndarray:
    """(cos theta, sin theta, theta_dot) of states (n, 2): (n, 3)."""
    states = np.asarray(states, np.float64)
    return np.stack([np.cos(states[:, 0]), np.sin(states[:, 0]), states[:, 1]], axis=-1)


def default_encoder(sensor: str, size: int = 32) -> EncoderConfig:
    """The encoder of a sensor's task: for images, each frame's moments and its mean
    intensity (pooled to one pixel); range readings as they are; three numbers per frame
    code. Chosen on validation data (`benchmarks/probes/encoder_latent.py --configs all`, seeds 1000
    and 1001): the moments alone beat 4 x 4 thumbnails (pooling 8, the choice before them)
    with or without the moments beside, and 2 numbers per frame or other prediction
    weights. Images with clutter: 8 learned keypoints, the decoder rebuilding 8 x 8
    thumbnails, the prediction scored on the frames, whose latent read the angle best with
    products of those tried on one validation draw (`--scene clutter`); no encoder tried
    there gave IOC a working controller (RESULTS, section 18)."""
    observation_dim(sensor, size)
    if sensor == "pixels":
        return EncoderConfig(frame_shape=(size, size), frames=FRAMES, pool=size, moments=True)
    if sensor == "clutter":
        return EncoderConfig(frame_shape=(size, size), frames=FRAMES, pool=4, keypoints=8,
                             predict_frames=True)
    return EncoderConfig(frame_shape=(len(RANGE_SENSORS),), frames=FRAMES, pool=1)


class ObservingPolicy(eqx.Module):
    """A policy on observations run on states: each state is first observed by the sensor."""

    policy: eqx.Module
    sensor: str = eqx.field(static=True)
    size: int = eqx.field(static=True)

    @property
    def count(self) -> int:
        return getattr(self.policy, "count", 1)

    def __call__(self, states):
        return self.policy(observe(self.sensor, states, self.size))


@dataclasses.dataclass(frozen=True)
class ObservedPendulumTask(PendulumTask):
    """The learned-dynamics pendulum seen through a sensor: the same pairs, seeds and test
    episodes as `pendulum-learned` (so `mixioc compare` pairs the two seed by seed), but each
    state is replaced by its observation (two frames), every fit first learns an encoder from
    its own training pairs, and F, G and V are learned on the encoder's latent z. It reads
    the known pendulum's recorded hyper-parameters (no search of its own yet)."""

    sensor: str = "pixels"
    """'pixels' (size x size images), 'clutter' (the same with a disc of clutter) or 'range'
    (six range readings)."""
    size: int = 32
    """Image side in pixels (images only)."""
    learned_dynamics: bool = True

    def __post_init__(self):
        super().__post_init__()
        observation_dim(self.sensor, self.size)
        self.encoder_config.validate()  # e.g. an image side the pooling does not divide
        if not self.learned_dynamics:
            raise MixiocError("an observed task learns its dynamics (learned_dynamics=True)")

    @property
    def name(self) -> str:
        return f"pendulum-{self.sensor}" + ("" if self.bounded else "-unbounded")

    @property
    def title(self) -> str:
        what = {"pixels": f"{self.size} x {self.size} images",
                "clutter": f"{self.size} x {self.size} images with clutter"}.get(
            self.sensor, f"{len(RANGE_SENSORS)} range readings")
        return f"Pendulum from {what} (two frames), learned encoder and dynamics"

    @property
    def encoder_config(self) -> EncoderConfig:
        return default_encoder(self.sensor, self.size)

    def fingerprint(self) -> str:
        """The encoder's settings, which live in code and not in the task's fields: a sweep
        folder made with others refuses to resume. Settings added later are left out at
        their defaults, so that folders made before them still resume."""
        settings = dataclasses.asdict(self.encoder_config)
        for name, default in LATER_ENCODER_FIELDS.items():
            if settings[name] == default:
                del settings[name]
        return json.dumps(settings, sort_keys=True)

    @property
    def state_dim(self) -> int:
        """The latent's size: what the systems and value networks see."""
        return self.encoder_config.latent_dim

    periods = ()

    @property
    def metrics(self) -> tuple[str, ...]:
        return ("policy_error",) + probe_columns()

    dynamics_metrics = ()

    def true_control_matrix(self, data, states, controls):
        return None

    def _observed(self, demos: Demonstrations) -> Demonstrations:
        next_states = None if demos.next_states is None else np.asarray(
            observe(self.sensor, demos.next_states, self.size))
        return dataclasses.replace(
            demos, states=np.asarray(observe(self.sensor, demos.states, self.size)),
            next_states=next_states, metadata={**demos.metadata, "sensor": self.sensor})

    def demonstrations(self, expert, fraction, n_pairs, seed) -> Demonstrations:
        return self._observed(super().demonstrations(expert, fraction, n_pairs, seed))

    def held_out(self, expert):
        optimal, suboptimal = super().held_out(expert)
        return self._observed(optimal), self._observed(suboptimal)

    def probe_targets(self, expert):
        """Every held-out pair's observation, expert and flipped episodes interleaved (so the
        probe's two halves see both), and its (cos theta, sin theta, theta_dot)."""
        optimal, suboptimal = PendulumTask.held_out(self, expert)
        states = np.stack([optimal.states, suboptimal.states], axis=1).reshape(-1, 2)
        return np.asarray(observe(self.sensor, states, self.size)), true_state_features(states)

    def evaluate(self, expert, policies, episodes, split="test", seed=None) -> np.ndarray:
        return super().evaluate(expert, [ObservingPolicy(p, self.sensor, self.size)
                                         for p in policies], episodes, split, seed)


PENDULUM_PIXELS = ObservedPendulumTask(sensor="pixels")
PENDULUM_RANGE = ObservedPendulumTask(sensor="range")
PENDULUM_CLUTTER = ObservedPendulumTask(sensor="clutter")
