"""Value models V(x) (and the behaviour-cloning policy network), as small Equinox modules.

Scale. The paper's pendulum has R^-1 = 500, so the policy R^-1 G^T grad V is O(1) only when
grad V is O(1e-3): a network with default initialisation starts orders of magnitude off.
Every model here therefore reads a *normalised* state z = (x - shift) / scale (angles of periodic
dimensions enter as cos and sin) and multiplies its output by a fixed `output_scale`, chosen from
the data (see `mixioc.core.fit.data_scales`) so that O(1) gradients of the network in z give
controls of the demonstrated size. These normalisers are constants: gradients never reach them.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.errors import MixiocError

ACTIVATIONS = {
    "tanh": jnp.tanh,
    "cosh": jnp.cosh,
    "softplus": jax.nn.softplus,
    "silu": jax.nn.silu,
    "gelu": jax.nn.gelu,
    "relu": jax.nn.relu,
}
"""Hidden-layer activations by name. The paper's value network uses tanh then cosh."""


class InputMap(eqx.Module):
    """x (d_x,) -> z: (x - shift) / scale, with each periodic dimension as (cos, sin)."""

    shift: jax.Array
    scale: jax.Array
    periods: tuple[float, ...] = eqx.field(static=True)

    @property
    def feature_dim(self) -> int:
        return sum(2 if p > 0 else 1 for p in self.periods)

    def __call__(self, state: jax.Array) -> jax.Array:
        shift = jax.lax.stop_gradient(self.shift)
        scale = jax.lax.stop_gradient(self.scale)
        features = []
        for i, period in enumerate(self.periods):
            if period > 0:
                angle = state[i] * (2.0 * math.pi / period)
                features += [jnp.cos(angle), jnp.sin(angle)]
            else:
                features.append((state[i] - shift[i]) / scale[i])
        return jnp.stack(features)

    def batched(self, states: jax.Array, tangents: jax.Array):
        """z for a batch, and its forward-mode tangents: states (n, d_x), tangents (n, k, d_x)
        -> (z (n, d_z), dz (n, k, d_z)). One pass for all k directions."""
        shift = jax.lax.stop_gradient(self.shift)
        scale = jax.lax.stop_gradient(self.scale)
        features, derivatives = [], []
        for i, period in enumerate(self.periods):
            x, t = states[:, i], tangents[:, :, i]
            if period > 0:
                frequency = 2.0 * math.pi / period
                cos, sin = jnp.cos(frequency * x), jnp.sin(frequency * x)
                features += [cos, sin]
                derivatives += [-frequency * sin[:, None] * t, frequency * cos[:, None] * t]
            else:
                features.append((x - shift[i]) / scale[i])
                derivatives.append(t / scale[i])
        return jnp.stack(features, axis=-1), jnp.stack(derivatives, axis=-1)

    def input_gain(self) -> np.ndarray:
        """|dz/dx| per state dimension, for sizing the output scale."""
        scale = np.asarray(self.scale, dtype=np.float64)
        return np.array([2.0 * math.pi / p if p > 0 else 1.0 / s
                         for p, s in zip(self.periods, scale, strict=True)])


def make_input_map(states: np.ndarray, periods: tuple[float, ...],
                   periodic_features: bool = True) -> InputMap:
    """Normalise by the data's mean and standard deviation (floored, for constant dimensions)."""
    states = np.asarray(states, dtype=np.float64)
    shift = states.mean(axis=0)
    spread = states.std(axis=0)
    scale = np.where(spread > 1e-6 * (1.0 + np.abs(shift)), spread, 1.0)
    used = tuple(periods) if periodic_features else (0.0,) * states.shape[1]
    return InputMap(jnp.asarray(shift, jnp.float32), jnp.asarray(scale, jnp.float32), used)


def box_input_map(box, periods: tuple[float, ...], periodic_features: bool = True) -> InputMap:
    """Normalise by a known state box, one (low, high) per dimension: its centre and the spread
    of a uniform on it, (high - low) / sqrt(12), whatever states the data happen to hold."""
    box = np.asarray(box, dtype=np.float64)
    used = tuple(periods) if periodic_features else (0.0,) * len(box)
    return InputMap(jnp.asarray(box.mean(axis=1), jnp.float32),
                    jnp.asarray((box[:, 1] - box[:, 0]) / math.sqrt(12.0), jnp.float32), used)


class AbstractValueModel(eqx.Module):
    """V(x) for one state (d_x,) -> scalar. The policy of eq. 5 is derived from it once, in
    `mixioc.core.policy`, for every concrete model."""

    @abc.abstractmethod
    def __call__(self, state: jax.Array) -> jax.Array:
        raise NotImplementedError

    def values_and_derivatives(self, states: jax.Array, directions: jax.Array):
        """V and its derivatives along k directions per state, by forward mode.

        states (n, d_x), directions (n, k, d_x) -> (V (n,), dV (n, k)). The policy needs only
        the d_u directions of G's columns, never the full gradient. This generic version
        vmaps `jax.jvp`; models override it with a batched pass.
        """
        def one(state, columns):
            value, derivatives = jax.vmap(lambda c: jax.jvp(self, (state,), (c,)))(columns)
            return value[0], derivatives

        return jax.vmap(one)(states, directions)


class _MLP(eqx.Module):
    layers: tuple[eqx.nn.Linear, ...]
    activations: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, in_size: int, hidden: tuple[int, ...], out_size: int,
                 activations: tuple[str, ...], key: jax.Array):
        if len(activations) != len(hidden):
            raise MixiocError(f"{len(hidden)} hidden layers need as many activations, "
                             f"got {activations}")
        unknown = [a for a in activations if a not in ACTIVATIONS]
        if unknown:
            raise MixiocError(f"unknown activation(s) {unknown}; choose from {sorted(ACTIVATIONS)}")
        sizes = (in_size, *hidden, out_size)
        keys = jax.random.split(key, len(sizes) - 1)
        self.layers = tuple(eqx.nn.Linear(a, b, key=k)
                            for a, b, k in zip(sizes[:-1], sizes[1:], keys, strict=True))
        self.activations = tuple(activations)

    def __call__(self, z: jax.Array) -> jax.Array:
        for layer, name in zip(self.layers[:-1], self.activations, strict=True):
            z = ACTIVATIONS[name](layer(z))
        return self.layers[-1](z)

    def batched_with_tangents(self, z: jax.Array, dz: jax.Array):
        """z (n, d_in), dz (n, k, d_in) -> (out (n, d_out), dout (n, k, d_out)), as plain
        matrix products: on a CPU this is several times faster than vmapping jvp."""
        for layer, name in zip(self.layers[:-1], self.activations, strict=True):
            pre = z @ layer.weight.T + layer.bias
            z, slope = jax.jvp(ACTIVATIONS[name], (pre,), (jnp.ones_like(pre),))
            dz = (dz @ layer.weight.T) * slope[:, None, :]
        last = self.layers[-1]
        return z @ last.weight.T + last.bias, dz @ last.weight.T

    def batched_with_gradient(self, z: jax.Array):
        """z (n, d_in) -> (out (n,), d out / dz (n, d_in)) for a one-output network: a forward
        pass and a backward one, as plain matrix products. For k directions this costs two
        passes where `batched_with_tangents` costs k + 1."""
        slopes = []
        for layer, name in zip(self.layers[:-1], self.activations, strict=True):
            pre = z @ layer.weight.T + layer.bias
            z, slope = jax.jvp(ACTIVATIONS[name], (pre,), (jnp.ones_like(pre),))
            slopes.append(slope)
        last = self.layers[-1]
        gradient = jnp.broadcast_to(last.weight[0], z.shape)
        for layer, slope in zip(self.layers[-2::-1], slopes[::-1], strict=True):
            gradient = (gradient * slope) @ layer.weight
        return z @ last.weight[0] + last.bias[0], gradient


class MLPValue(AbstractValueModel):
    """V(x) = output_scale * MLP(z); the paper's network is two hidden layers of 64, tanh and
    cosh."""

    input_map: InputMap
    net: _MLP
    output_scale: jax.Array

    def __init__(self, input_map: InputMap, output_scale, key: jax.Array,
                 hidden: tuple[int, ...] = (64, 64),
                 activations: tuple[str, ...] = ("tanh", "cosh")):
        self.input_map = input_map
        self.net = _MLP(input_map.feature_dim, tuple(hidden), 1, tuple(activations), key)
        self.output_scale = jnp.asarray(output_scale, jnp.float32)

    def __call__(self, state: jax.Array) -> jax.Array:
        return jax.lax.stop_gradient(self.output_scale) * self.net(self.input_map(state))[0]

    def values_and_derivatives(self, states: jax.Array, directions: jax.Array):
        """One direction (a single control, as on the pendulums) by forward mode; several
        (the walkers' 3 and 6) from the gradient in z, whose cost does not grow with their
        number (`_MLP.batched_with_gradient`)."""
        scale = jax.lax.stop_gradient(self.output_scale)
        z, dz = self.input_map.batched(states, directions)
        if directions.shape[1] == 1:
            out, dout = self.net.batched_with_tangents(z, dz)
            return scale * out[:, 0], scale * dout[:, :, 0]
        out, gradient = self.net.batched_with_gradient(z)
        return scale * out, scale * jnp.einsum("nkd,nd->nk", dz, gradient)


class KernelValue(AbstractValueModel):
    """V(x) = sum_j beta exp(-||z - c_j||^2 / (2 sigma^2)) alpha_j  (eqs. 7, 8), in normalised
    coordinates z; the IOCfOD baseline of [16]. Linear in alpha, so it is fit in closed form."""

    input_map: InputMap
    centers: jax.Array
    """Kernel centres in z coordinates, shape (M, d_z)."""
    alpha: jax.Array
    """Coefficients, shape (M,)."""
    width: jax.Array
    """sigma of eq. 8, in z units (an array, so kernels of several widths stack)."""
    beta: float = eqx.field(static=True, default=1.0)

    def __init__(self, input_map: InputMap, centers, alpha, width, beta: float = 1.0):
        self.input_map = input_map
        self.centers = jnp.asarray(centers, jnp.float32)
        self.alpha = jnp.asarray(alpha, jnp.float32)
        self.width = jnp.asarray(width, jnp.float32)
        self.beta = float(beta)

    def features(self, state: jax.Array) -> jax.Array:
        """k_SE(z, c_j) for every centre, shape (M,)."""
        z = self.input_map(state)
        squared = jnp.sum((z - jax.lax.stop_gradient(self.centers)) ** 2, axis=-1)
        width = jax.lax.stop_gradient(self.width)
        return self.beta * jnp.exp(-squared / (2.0 * width**2))

    def __call__(self, state: jax.Array) -> jax.Array:
        return self.features(state) @ self.alpha


class MLPPolicy(eqx.Module):
    """Behaviour cloning: u = output_scale * MLP(z), clipped to the bounds by the caller."""

    input_map: InputMap
    net: _MLP
    output_scale: jax.Array

    def __init__(self, input_map: InputMap, control_dim: int, output_scale, key: jax.Array,
                 hidden: tuple[int, ...] = (64, 64),
                 activations: tuple[str, ...] = ("tanh", "tanh")):
        self.input_map = input_map
        self.net = _MLP(input_map.feature_dim, tuple(hidden), control_dim, tuple(activations),
                        key)
        self.output_scale = jnp.asarray(output_scale, jnp.float32)

    def __call__(self, state: jax.Array) -> jax.Array:
        return jax.lax.stop_gradient(self.output_scale) * self.net(self.input_map(state))


MEAN_RANGE = (-9.0, 9.0)
"""The pre-squash mean is clipped to this range (DWBC's official code; ISW-BC's uses +-7)."""
LOG_STD_MIN = -5.0
"""The log standard deviation's floor, reached smoothly (a softplus), with no ceiling. Both
official codes clip it to [-5, 2]. In development runs on the LQ test at the fits' default
learning rate, DWBC's fit with that clip stalled with its likelihood flat (policy error 0.64
on the mixed pairs, BC's 0.04), and with a smooth ceiling (a scaled tanh) it stalled at the
widest distribution (2.1 on the optimal pairs alone); with the soft floor alone it fits
(`benchmarks/probes/weighted_lq.py`: 0.065)."""
SQUASH_EPS = 1e-6
"""A demonstrated control is kept this far (in half widths) inside the box before atanh."""


class TanhGaussianPolicy(eqx.Module):
    """A stochastic policy with a discriminator beside it, for the discriminator-weighted
    cloning methods (DWBC, ISW-BC: `mixioc.core.methods.weighted`).

    The actor maps z to a mean m and a log standard deviation s per control; with a box
    (`squash`) a control is u = c + h tanh(y), y ~ N(m, e^s) (the box's centre c and half width
    h), as in both methods' official code; without one u = c + h y, with h the demonstrated
    control's RMS. Deployed, the policy is its mode c + h tanh(m). The discriminator maps
    (z, the normalised control (u - c) / h, `extra` more inputs) to one logit. Both networks
    sit in `net`, the part a fit trains.
    """

    input_map: InputMap
    net: eqx.Module
    centre: jax.Array
    half: jax.Array
    squash: bool = eqx.field(static=True)

    def __init__(self, input_map: InputMap, control_dim: int, centre, half, key: jax.Array,
                 hidden: tuple[int, ...], discriminator_hidden: tuple[int, ...],
                 extra: int = 0, squash: bool = True):
        actor_key, discriminator_key = jax.random.split(key)
        relu = ("relu",)
        self.input_map = input_map
        self.net = _ActorDiscriminator(
            _MLP(input_map.feature_dim, tuple(hidden), 2 * control_dim,
                 relu * len(hidden), actor_key),
            _MLP(input_map.feature_dim + control_dim + extra, tuple(discriminator_hidden), 1,
                 relu * len(discriminator_hidden), discriminator_key))
        self.centre = jnp.broadcast_to(jnp.asarray(centre, jnp.float32), (control_dim,))
        self.half = jnp.broadcast_to(jnp.asarray(half, jnp.float32), (control_dim,))
        self.squash = bool(squash)

    @property
    def control_dim(self) -> int:
        return self.centre.shape[0]

    def heads(self, state: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(mean, log std) of the pre-squash Gaussian at one state: the mean clipped, the log
        std above `LOG_STD_MIN`."""
        out = self.net.actor(self.input_map(state))
        d_u = self.control_dim
        log_std = LOG_STD_MIN + jax.nn.softplus(out[d_u:] - LOG_STD_MIN)
        return jnp.clip(out[:d_u], *MEAN_RANGE), log_std

    def normalised(self, control: jax.Array) -> jax.Array:
        """(u - c) / h, kept inside (-1, 1) with a box."""
        y = (control - jax.lax.stop_gradient(self.centre)) / jax.lax.stop_gradient(self.half)
        return jnp.clip(y, -1.0 + SQUASH_EPS, 1.0 - SQUASH_EPS) if self.squash else y

    def log_density(self, state: jax.Array, control: jax.Array) -> jax.Array:
        """log pi(u | x) per control dimension, (d_u,), in normalised control units (the
        constant -log h left out): the Gaussian's log density at atanh((u - c) / h) less
        log(1 - ((u - c) / h)^2), the tanh's Jacobian."""
        mean, log_std = self.heads(state)
        y = self.normalised(control)
        pre = jnp.arctanh(y) if self.squash else y
        gaussian = (-0.5 * jnp.square((pre - mean) * jnp.exp(-log_std)) - log_std
                    - 0.5 * math.log(2.0 * math.pi))
        return gaussian - jnp.log1p(-jnp.square(y)) if self.squash else gaussian

    def discriminate(self, state: jax.Array, control: jax.Array,
                     extra: jax.Array | None = None) -> jax.Array:
        """The discriminator's logit for one pair (with `extra` inputs, DWBC's)."""
        parts = [self.input_map(state), self.normalised(control)]
        if extra is not None:
            parts.append(extra)
        return self.net.discriminator(jnp.concatenate(parts))[0]

    def __call__(self, state: jax.Array) -> jax.Array:
        mean, _ = self.heads(state)
        mode = jnp.tanh(mean) if self.squash else mean
        return jax.lax.stop_gradient(self.centre) + jax.lax.stop_gradient(self.half) * mode


class _ActorDiscriminator(eqx.Module):
    actor: _MLP
    discriminator: _MLP
