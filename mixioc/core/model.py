"""A fitted model: the policy, value and reward of one fit, batched, numpy in and numpy out."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core import policy as closed_form
from mixioc.core.builtin import SYSTEMS
from mixioc.core.config import FitConfig
from mixioc.core.dynamics import DynamicsModel, LearnedSystem
from mixioc.core.encoder import (
    EncodedPolicy,
    Encoder,
    EncoderConfig,
    check_observations,
    encode,
    encoder_skeleton,
)
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_npz, read_npz
from mixioc.core.system import AbstractSystem, NominalSystem
from mixioc.core.trees import stack
from mixioc.core.value import InputMap, KernelValue, MLPPolicy, MLPValue, TanhGaussianPolicy

FORMAT_NAME = "mixioc-model"
FORMAT_VERSION = 3
"""Version 2 added learned systems (the dynamic network in the file), the loss history and
free-form metadata, version 3 an encoder of observations; older files still load."""


class ModelPolicy(eqx.Module):
    """One fitted model's policy as a pytree callable on states (n, d_x) -> (n, d_u), so
    that compiled rollouts taking it are not recompiled per model."""

    system: AbstractSystem
    value: eqx.Module | None
    cloned: eqx.Module | None
    squashed: bool = eqx.field(static=True, default=False)

    def __call__(self, states):
        if self.cloned is not None:
            return self.system.clip(jax.vmap(self.cloned)(states))
        return closed_form.batched_policy(self.system, self.value, states, self.squashed)


@eqx.filter_jit
def _batched_policy(policy_fn, states):
    return policy_fn(states)


@eqx.filter_jit
def _batched_value(value, states):
    return jax.vmap(value)(states)


@eqx.filter_jit
def _batched_reward(system, value, squashed, states):
    return jax.vmap(lambda x: closed_form.reward(system, value, x, squashed))(states)


class FittedModel:
    """What `mixioc.fit` returns.

    Attributes:
        method: the method that produced it (a key of `mixioc.METHODS`).
        system: the system it was fit on (a `ControlAffineSystem`, or a `LearnedSystem` whose
            dynamic network the model file keeps).
        value_model: V (an `AbstractValueModel`), or None for a method that fits a policy.
        cloned_policy: the behaviour-cloning network, or None.
        config: the `FitConfig` used.
        info: facts of the fit: steps taken, final loss, fit_seconds.
        history: per chunk of `config.check_every` steps: `step`, `loss` and the loss's parts,
            each an array of shape (chunks,); None for a closed-form fit.
        metadata: free-form JSON facts: the box the training states span (`state_low`,
            `state_high`), the environment it was fitted for (`env_id`), ...
        encoder: for a fit on observations (images, range readings), the `Encoder` from an
            observation to the latent z that the system and V live in, or None. With one,
            `policy`, `value` and `reward` take observations (n, d_o), and `policy_fn()`
            maps observations to controls.
    """

    def __init__(self, method, system, value_model, cloned_policy, config, info,
                 history=None, metadata=None, encoder: Encoder | None = None):
        self.method = method
        self.system = system
        self.value_model = value_model
        self.cloned_policy = cloned_policy
        self.config = config
        self.info = dict(info)
        self.history = None if history is None else {k: np.asarray(v) for k, v in
                                                      history.items()}
        self.metadata = dict(metadata or {})
        self.encoder = encoder

    @property
    def encoder(self) -> Encoder | None:
        return self._encoder

    @encoder.setter
    def encoder(self, encoder: Encoder | None) -> None:
        """Attach the encoder whose latent the model was fit in (or None)."""
        if encoder is not None and encoder.config.latent_dim != self.system.state_dim:
            raise MixiocError(f"the encoder's latent has {encoder.config.latent_dim} numbers, "
                              f"the system's state {self.system.state_dim}")
        self._encoder = encoder

    def __repr__(self) -> str:
        return (f"FittedModel(method={self.method!r}, system={self.system.name!r}, "
                f"d_x={self.system.state_dim}, d_u={self.system.control_dim})")

    @property
    def squashed(self) -> bool:
        """Whether its policy squashes R^-1 G^T grad V into the box instead of clipping it
        (`FitConfig.squashed`; a cloned policy is always clipped)."""
        return bool(self.config.squashed and self.value_model is not None
                    and self.system.bounded)

    def _states(self, states) -> jax.Array:
        """States (n, d_x) (or one, (d_x,)) as a JAX array, and whether one was given; with
        an encoder, observations (n, d_o) encoded to z."""
        array = np.asarray(states, dtype=np.float32)
        single = array.ndim == 1
        if single:
            array = array[None]
        if self.encoder is not None:
            array = check_observations(array, self.encoder.config)
            return jnp.asarray(encode(self.encoder, array)), single
        if array.ndim != 2 or array.shape[1] != self.system.state_dim:
            raise MixiocError(f"states must have shape (n, {self.system.state_dim}), "
                              f"got {np.shape(states)}")
        if not np.all(np.isfinite(array)):
            raise MixiocError("states contain NaN or inf")
        return jnp.asarray(array), single

    def _needs_value(self, what: str):
        if self.value_model is None:
            raise MixiocError(f"a {self.method} model has no value function, so no {what}")

    def _latent_policy(self) -> ModelPolicy:
        return ModelPolicy(self.system, self.value_model, self.cloned_policy, self.squashed)

    def policy_fn(self):
        """The policy as a JAX function of a batch of states (n, d_x) -> (n, d_u), for
        compiled rollouts; with an encoder, of observations (n, d_o)."""
        if self.encoder is None:
            return self._latent_policy()
        return EncodedPolicy(stack([self.encoder]), self._latent_policy())

    def encode(self, observations) -> np.ndarray:
        """z of observations (n, d_o) (or one, (d_o,)), for a model with an encoder: (n, d_z)."""
        if self.encoder is None:
            raise MixiocError("this model has no encoder; its states are given directly")
        latent, single = self._states(observations)
        return np.asarray(latent[0] if single else latent)

    def policy(self, states) -> np.ndarray:
        """Controls, shape (n, d_u): clip(R^-1 G^T grad V) (eq. 5; squashed instead of clipped
        for a `squashed` fit), or the cloned policy."""
        array, single = self._states(states)
        out = np.asarray(_batched_policy(self._latent_policy(), array))
        return out[0] if single else out

    def value(self, states) -> np.ndarray:
        """V(x), shape (n,)."""
        self._needs_value("value")
        array, single = self._states(states)
        out = np.asarray(_batched_value(self.value_model, array))
        return out[0] if single else out

    def reward(self, states) -> np.ndarray:
        """The recovered state reward q(x), shape (n,) (eq. 6, bounded form with a box)."""
        self._needs_value("reward")
        array, single = self._states(states)
        out = np.asarray(_batched_reward(self.system, self.value_model, self.squashed, array))
        return out[0] if single else out

    # --- files ------------------------------------------------------------------------------

    def _network(self):
        return self.cloned_policy if self.value_model is None else self.value_model

    def save(self, path) -> None:
        """One npz file, written atomically. `mixioc.load` reads it back."""
        network = self._network()
        leaves = jax.tree_util.tree_leaves(eqx.filter(network, eqx.is_array))
        header = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "method": self.method,
            "config": dataclasses.asdict(self.config),
            "info": self.info,
            "system": _describe_system(self.system),
            "network": _describe_network(network),
            "metadata": self.metadata,
            "history": sorted(self.history) if self.history is not None else None,
            "encoder": None if self.encoder is None else dataclasses.asdict(
                self.encoder.config),
        }
        arrays = {f"leaf_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
        if isinstance(self.system, LearnedSystem):
            arrays.update({f"dynamics_leaf_{i}": a
                           for i, a in enumerate(self.system.dynamics.arrays())})
        for name, values in (self.history or {}).items():
            arrays[f"history_{name}"] = values
        if self.encoder is not None:
            arrays.update({f"encoder_leaf_{i}": np.asarray(a) for i, a in enumerate(
                jax.tree_util.tree_leaves(eqx.filter(self.encoder, eqx.is_array)))})
        atomic_write_npz(path, header, arrays)


POLICY_KINDS = ("mlp-policy", "tanh-gaussian-policy")
"""The saved network kinds that are policies (the rest are value models)."""


def _describe_system(system: AbstractSystem) -> dict:
    bounds = system.control_bounds
    described = {
        "kind": ("learned" if isinstance(system, LearnedSystem) else
                 "nominal" if isinstance(system, NominalSystem) else "given"),
        "name": system.name,
        "state_dim": system.state_dim,
        "control_dim": system.control_dim,
        "control_cost": system.control_cost.tolist(),
        "tau": system.tau,
        "control_bounds": None if bounds is None else [bounds[0].tolist(), bounds[1].tolist()],
        "periods": list(system.periods),
    }
    if isinstance(system, LearnedSystem):
        described.update(dt=system.dt, dynamics=system.dynamics.describe())
    return described


def _learned_system(saved: dict, arrays: dict, path) -> LearnedSystem:
    count = sum(1 for name in arrays if name.startswith("dynamics_leaf_"))
    leaves = [arrays.get(f"dynamics_leaf_{i}") for i in range(count)]
    dynamics = DynamicsModel.from_arrays(saved.get("dynamics") or {}, leaves,
                                         f"model file {path}")
    try:
        return LearnedSystem(dynamics, saved["control_cost"], saved["tau"],
                             saved["control_bounds"], dt=saved["dt"], name=saved.get("name"))
    except KeyError as missing:
        raise MixiocError(f"model file {path}: its learned system lacks {missing}") from None


def _describe_network(network) -> dict:
    periods = list(network.input_map.periods)
    if isinstance(network, MLPValue):
        return {"kind": "mlp-value", "periods": periods, "hidden": _hidden(network.net),
                "activations": list(network.net.activations)}
    if isinstance(network, MLPPolicy):
        return {"kind": "mlp-policy", "periods": periods, "hidden": _hidden(network.net),
                "activations": list(network.net.activations),
                "control_dim": network.net.layers[-1].out_features}
    if isinstance(network, TanhGaussianPolicy):
        return {"kind": "tanh-gaussian-policy", "periods": periods,
                "hidden": _hidden(network.net.actor),
                "discriminator_hidden": _hidden(network.net.discriminator),
                "extra": (network.net.discriminator.layers[0].in_features
                          - network.input_map.feature_dim - network.control_dim),
                "control_dim": network.control_dim, "squash": network.squash}
    if isinstance(network, KernelValue):
        return {"kind": "kernel-value", "periods": periods, "centers": list(network.centers.shape),
                "beta": network.beta}
    raise MixiocError(f"cannot save a {type(network).__name__}")


def _hidden(net) -> list[int]:
    return [layer.out_features for layer in net.layers[:-1]]


def _skeleton(description: dict, state_dim: int):
    periods = tuple(float(p) for p in description["periods"])
    if len(periods) != state_dim:
        raise MixiocError("model file's network does not match its system's state dimension")
    input_map = InputMap(jnp.zeros(state_dim), jnp.ones(state_dim), periods)
    key = jax.random.key(0)
    kind = description.get("kind")
    if kind == "mlp-value":
        return MLPValue(input_map, 1.0, key, tuple(description["hidden"]),
                        tuple(description["activations"]))
    if kind == "mlp-policy":
        return MLPPolicy(input_map, int(description["control_dim"]), 1.0, key,
                         tuple(description["hidden"]), tuple(description["activations"]))
    if kind == "tanh-gaussian-policy":
        d_u = int(description["control_dim"])
        return TanhGaussianPolicy(input_map, d_u, jnp.zeros(d_u), jnp.ones(d_u), key,
                                  tuple(description["hidden"]),
                                  tuple(description["discriminator_hidden"]),
                                  int(description["extra"]), bool(description["squash"]))
    if kind == "kernel-value":
        m, d = description["centers"]
        return KernelValue(input_map, jnp.zeros((m, d)), jnp.zeros(m), 1.0,
                           float(description["beta"]))
    raise MixiocError(f"model file has an unknown network kind {kind!r}")


def load(path, system: AbstractSystem | None = None) -> FittedModel:
    """Read a model written by `FittedModel.save`.

    A model of a built-in system (`mixioc.SYSTEMS`) rebuilds it, and a model fit on learned
    dynamics rebuilds them from the file (the same policy, bit for bit); for your own system
    pass `system=`, which must agree with the one saved (dimensions, R, tau, bounds).
    """
    header, arrays = read_npz(path, FORMAT_NAME, FORMAT_VERSION, what="model file")
    try:
        saved = header["system"]
        config = FitConfig(**{k: _tuples(v) for k, v in header["config"].items()})
        description = header["network"]
        method = header["method"]
        info = header.get("info", {})
        metadata = header.get("metadata") or {}
        history_names = header.get("history") or []
        if not isinstance(saved, dict) or not isinstance(description, dict) or not isinstance(
                metadata, dict):
            raise TypeError("system, network and metadata must be objects")
    except (KeyError, TypeError, AttributeError, MixiocError) as error:
        raise MixiocError(f"model file {path} has an incomplete header ({error})") from None
    history = None
    if history_names:
        missing = [n for n in history_names if f"history_{n}" not in arrays]
        if missing:
            raise MixiocError(f"model file {path} lacks its history arrays {missing}")
        history = {n: arrays.pop(f"history_{n}") for n in history_names}
    if saved.get("kind") == "learned" and system is None:
        system = _learned_system(saved, arrays, path)
    if saved.get("kind") == "nominal" and system is None:
        try:
            system = NominalSystem(saved["state_dim"], saved["control_cost"], saved["tau"],
                                   saved["control_bounds"], name=saved.get("name"),
                                   periods=saved.get("periods"))
        except KeyError as missing:
            raise MixiocError(f"model file {path}: its system lacks {missing}") from None
    encoder = _encoder(header.get("encoder"), arrays, path)
    arrays = {k: v for k, v in arrays.items()
              if not k.startswith(("dynamics_leaf_", "encoder_leaf_"))}
    if system is None:
        if saved.get("name") not in SYSTEMS:
            raise MixiocError(f"model file {path} was fit on a user-defined system "
                              f"({saved.get('name')!r}), not one of mixioc.SYSTEMS; load it "
                              "from Python with mixioc.load(path, system=...)")
        system = SYSTEMS[saved["name"]]()
    _check_same_system(system, saved, path)
    try:
        skeleton = _skeleton(description, system.state_dim)
    except (KeyError, TypeError, ValueError) as error:
        raise MixiocError(f"model file {path} describes a network mixioc cannot build "
                          f"({type(error).__name__}: {error})") from None
    dynamic, static = eqx.partition(skeleton, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    if len(arrays) != len(leaves):
        raise MixiocError(f"model file {path} holds {len(arrays)} arrays, expected {len(leaves)}")
    loaded = []
    for i, leaf in enumerate(leaves):
        array = arrays.get(f"leaf_{i}")
        if array is None or array.shape != leaf.shape:
            raise MixiocError(f"model file {path}: array {i} is missing or has the wrong shape")
        if not np.all(np.isfinite(array)):
            raise MixiocError(f"model file {path}: array {i} contains NaN or inf")
        loaded.append(jnp.asarray(array, leaf.dtype))
    network = eqx.combine(jax.tree_util.tree_unflatten(treedef, loaded), static)
    value, cloned = ((None, network) if description["kind"] in POLICY_KINDS
                     else (network, None))
    return FittedModel(method, system, value, cloned, config, info, history, metadata,
                       encoder)


def _encoder(described, arrays: dict, path) -> Encoder | None:
    """The file's encoder, or None for a model of states."""
    if described is None:
        return None
    try:
        skeleton = encoder_skeleton(EncoderConfig(**described))
    except (TypeError, ValueError, MixiocError) as error:
        raise MixiocError(f"model file {path} describes an encoder mixioc cannot build "
                          f"({error})") from None
    dynamic, static = eqx.partition(skeleton, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    loaded = []
    for i, leaf in enumerate(leaves):
        array = arrays.get(f"encoder_leaf_{i}")
        if array is None or array.shape != leaf.shape or not np.all(np.isfinite(array)):
            raise MixiocError(f"model file {path}: encoder array {i} is missing, has the "
                              "wrong shape or is not finite")
        loaded.append(jnp.asarray(array, leaf.dtype))
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, loaded), static)


def _check_same_system(system: AbstractSystem, saved: dict, path) -> None:
    problems = []
    if system.state_dim != saved.get("state_dim") or system.control_dim != saved.get(
            "control_dim"):
        problems.append("dimensions")
    elif not np.allclose(system.control_cost, np.asarray(saved.get("control_cost"))):
        problems.append("R")
    if not np.isclose(system.tau, saved.get("tau", np.nan)):
        problems.append("tau")
    bounds = system.control_bounds
    saved_bounds = saved.get("control_bounds")
    if (bounds is None) != (saved_bounds is None) or (
            bounds is not None and not np.allclose(np.asarray(bounds), np.asarray(saved_bounds))):
        problems.append("control bounds")
    if problems:
        raise MixiocError(f"model file {path} was fit on a system with other "
                          f"{', '.join(problems)} than the one given")


def _tuples(value):
    """JSON's lists back into the tuples a FitConfig holds (nested, as in state_box)."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value
