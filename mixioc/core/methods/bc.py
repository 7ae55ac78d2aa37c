"""Behaviour cloning: an MLP regressing the optimal controls on their states, plain (the
paper's kind of baseline) and tuned as practitioners tune it, and on every pair whatever its
label (the mixed-quality literature's BC-all)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.losses import behaviour_cloning_loss, positive_loss
from mixioc.core.methods.base import Method, Trainer, product_grid
from mixioc.core.value import MLPPolicy

VALIDATION_SHARE = 0.2
"""Tuned BC holds out this share of its pairs (the last ones) to stop on."""
MIN_VALIDATION = 5
"""Below this many held-out pairs there is nothing to stop on: tuned BC trains on all."""


def initial_policy(key, input_map, output_scale, system, config):
    return MLPPolicy(input_map, system.control_dim, output_scale, key, config.hidden,
                     config.bc_activations)


def cloning_loss(model, system, batch, settings):
    return behaviour_cloning_loss(model, batch)


def held_out_cloning_loss(model, system, batch, settings):
    """The cloning loss on the training pairs (D+ weights), and as its 'validation' part the
    same loss on the held-out pairs (the D- weights of `HeldOutCloning`), without gradient;
    with no held-out pair the training loss stands in."""
    residual = (batch.controls - jax.vmap(model)(batch.states)) / batch.control_scale
    loss = positive_loss(residual, batch.positive_weight)  # one forward pass serves both
    held = positive_loss(residual, batch.negative_weight)
    held = jnp.where(jnp.sum(batch.negative_weight) > 0, held, loss)
    return loss, {"validation": jax.lax.stop_gradient(held)}


BC_TRAINER = Trainer("bc", "policy", initial=initial_policy, loss=cloning_loss)
TUNED_BC_TRAINER = Trainer("bc-tuned", "policy", initial=initial_policy,
                           loss=held_out_cloning_loss, weight_decay=True, early_stopping=True)


@dataclasses.dataclass(frozen=True)
class HeldOutCloning(Method):
    """Behaviour cloning that holds out the last `VALIDATION_SHARE` of its optimal pairs (a
    contiguous stretch of time for consecutive pairs, the last episodes for pairs sorted by
    episode) as its second weight, to stop on."""

    def weights(self, demos: Demonstrations) -> tuple[np.ndarray, np.ndarray]:
        n = demos.n
        held = round(VALIDATION_SHARE * n)
        held = held if held >= MIN_VALIDATION else 0
        validation = np.zeros(n, np.float32)
        validation[n - held:] = 1.0  # an empty slice when none is held out
        return 1.0 - validation, validation


BC = Method(
    name="bc",
    label="BC",
    summary="an MLP regressing u on x over D+",
    trainer=BC_TRAINER,
    uses_suboptimal=False,
    labels=True,
    search_grid=product_grid(learning_rate=(1e-3, 3e-3, 1e-2)),
    plot_style=(0, (1, 1)),
)

BC_TUNED = HeldOutCloning(
    name="bc-tuned",
    label="BC (tuned)",
    summary="BC with inputs standardised, AdamW weight decay, and early stopping on the "
            "last 20% of its D+ pairs (the best step kept, unless keep_best is 0)",
    trainer=TUNED_BC_TRAINER,
    uses_suboptimal=False,
    labels=True,
    search_grid=product_grid(weight_decay=(1e-4, 1e-3, 1e-2), keep_best=(0.0, 1.0)),
    search_base="bc",
    plot_style=(0, (3, 1, 1, 1)),
)

BC_ALL = Method(
    name="bc-all",
    label="BC-all",
    summary="BC on every pair, labels ignored (the mixed-quality papers' BC-all baseline)",
    trainer=BC_TRAINER,
    uses_suboptimal=True,
    labels=False,
    search_grid=product_grid(learning_rate=(1e-3, 3e-3, 1e-2)),
    plot_style=(0, (1, 3)),
)
