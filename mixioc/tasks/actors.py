"""Expert actors: the sbx CrossQ actor format that mixioc ships and runs with its own JAX code
(so making demonstrations needs neither sbx nor torch), and where shipped actors live."""

from __future__ import annotations

import hashlib
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_npz, read_npz

EXPERT_DIR = Path(__file__).with_name("experts")
EXPERT_FORMAT = "mixioc-expert-actor"
EXPERT_VERSION = 1
BATCH_RENORM_EPSILON = 1e-3
"""sbx's BatchRenorm epsilon; at evaluation it divides by sqrt(running var + epsilon)."""


class ExpertActor(eqx.Module):
    """sbx CrossQ's actor at evaluation: BatchRenorm (running statistics) before the first
    layer and after each hidden ReLU layer, then tanh of the Gaussian mean (its mode), mapped
    from [-1, 1] onto the action box as stable-baselines3 does."""

    weights: tuple
    biases: tuple
    norm_shift: tuple   # per BatchRenorm layer: running mean
    norm_scale: tuple   # per BatchRenorm layer: scale / sqrt(running var + eps)
    norm_bias: tuple
    action_centre: jax.Array  # (high + low) / 2 of the action box
    action_half: jax.Array    # (high - low) / 2

    def __call__(self, states: jax.Array) -> jax.Array:
        h = states
        layers = len(self.weights)
        for i in range(layers):
            h = (h - self.norm_shift[i]) * self.norm_scale[i] + self.norm_bias[i]
            h = h @ self.weights[i] + self.biases[i]
            if i < layers - 1:
                h = jax.nn.relu(h)
        return self.action_centre + self.action_half * jnp.tanh(h)


def actor_arrays(params: dict, batch_stats: dict) -> dict[str, np.ndarray]:
    """Flatten an sbx CrossQ actor's flax `params` and `batch_stats` into named arrays.

    Dense_0 .. Dense_{k-1} are the hidden layers, Dense_k the mean head (the log-std head,
    Dense_{k+1}, is dropped: the deterministic action does not use it); BatchRenorm_i precedes
    Dense_i.
    """
    dense = sorted((k for k in params if k.startswith("Dense_")), key=lambda k: int(k[6:]))
    norms = sorted((k for k in params if k.startswith("BatchRenorm_")), key=lambda k: int(k[12:]))
    layers = len(norms)
    if len(dense) != layers + 1:
        raise MixiocError(f"unexpected actor layout: {dense} and {norms}")
    arrays = {}
    for i in range(layers):
        arrays[f"w{i}"] = np.asarray(params[dense[i]]["kernel"], np.float32)
        arrays[f"b{i}"] = np.asarray(params[dense[i]]["bias"], np.float32)
        arrays[f"norm_mean{i}"] = np.asarray(batch_stats[norms[i]]["mean"], np.float32)
        arrays[f"norm_var{i}"] = np.asarray(batch_stats[norms[i]]["var"], np.float32)
        arrays[f"norm_scale{i}"] = np.asarray(params[norms[i]]["scale"], np.float32)
        arrays[f"norm_bias{i}"] = np.asarray(params[norms[i]]["bias"], np.float32)
    return arrays


def action_box_arrays(low, high) -> dict[str, np.ndarray]:
    """The action box an actor's tanh output is mapped onto, as arrays of its file (files
    without them act on [-1, 1], as the first shipped experts do)."""
    return {"action_low": np.asarray(low, np.float32), "action_high": np.asarray(high, np.float32)}


def actor_from_arrays(arrays: dict[str, np.ndarray]) -> ExpertActor:
    layers = sum(1 for k in arrays if k[0] == "w" and k[1:].isdigit())
    if layers == 0:
        raise MixiocError("an expert file holds no layers")
    width = arrays[f"b{layers - 1}"].shape[-1]
    low = np.asarray(arrays.get("action_low", -np.ones(width)), np.float32)
    high = np.asarray(arrays.get("action_high", np.ones(width)), np.float32)
    scale = tuple(jnp.asarray(arrays[f"norm_scale{i}"]
                              / np.sqrt(arrays[f"norm_var{i}"] + BATCH_RENORM_EPSILON))
                  for i in range(layers))
    return ExpertActor(
        weights=tuple(jnp.asarray(arrays[f"w{i}"]) for i in range(layers)),
        biases=tuple(jnp.asarray(arrays[f"b{i}"]) for i in range(layers)),
        norm_shift=tuple(jnp.asarray(arrays[f"norm_mean{i}"]) for i in range(layers)),
        norm_scale=scale,
        norm_bias=tuple(jnp.asarray(arrays[f"norm_bias{i}"]) for i in range(layers)),
        action_centre=jnp.asarray((high + low) / 2.0), action_half=jnp.asarray((high - low) / 2.0))


def save_expert(path, arrays: dict[str, np.ndarray], header: dict) -> None:
    atomic_write_npz(path, dict(format=EXPERT_FORMAT, version=EXPERT_VERSION, **header), arrays)


def expert_path(name: str) -> Path:
    """Where the shipped expert of that name lives (mixioc/tasks/experts/NAME.npz)."""
    return EXPERT_DIR / f"{name}.npz"


def load_expert(name_or_path) -> tuple[ExpertActor, dict]:
    """The shipped expert of that name (e.g. 'hopper') or an expert file; returns (actor,
    header)."""
    path = Path(name_or_path)
    if path.suffix != ".npz":
        path = expert_path(str(name_or_path))
        if not path.is_file():
            shipped = sorted(p.stem for p in EXPERT_DIR.glob("*.npz"))
            raise MixiocError(f"no expert is shipped as {name_or_path!r} (shipped: "
                              f"{', '.join(shipped)}); train one: mixioc train-expert TASK")
    header, arrays = read_npz(path, EXPERT_FORMAT, EXPERT_VERSION, "expert file")
    try:
        actor = actor_from_arrays(arrays)
    except KeyError as missing:
        raise MixiocError(f"expert file {path} lacks the array {missing}") from None
    return actor, header


def expert_fingerprint(reference: str | None) -> str | None:
    """A digest of an expert, so that results and pools made with one expert are never mixed
    with another's: its file's bytes (an actor file, a shipped actor, or the .py file of a
    'FILE.py:NAME' function), else the reference itself (an importable 'MODULE:NAME')."""
    if reference is None:
        return None
    reference = str(reference)
    location, colon, _ = reference.rpartition(":")
    if reference.endswith(".npz"):
        path = Path(reference)
    elif colon and location.endswith(".py"):
        path = Path(location)
    elif colon:
        return reference  # an importable MODULE:NAME
    else:
        path = expert_path(reference)
    if path.is_file():
        return reference + ":" + hashlib.sha256(path.read_bytes()).hexdigest()
    return reference
