"""Behaviour cloning: an MLP regressing the optimal controls on their states."""

from __future__ import annotations

from mixioc.core.losses import behaviour_cloning_loss
from mixioc.core.methods.base import Method, Trainer, product_grid
from mixioc.core.value import MLPPolicy


def initial_policy(key, input_map, output_scale, system, config):
    return MLPPolicy(input_map, system.control_dim, output_scale, key, config.hidden,
                     config.bc_activations)


def cloning_loss(model, system, batch, hyper, config):
    return behaviour_cloning_loss(model, batch)


BC_TRAINER = Trainer("bc", "policy", initial=initial_policy, loss=cloning_loss)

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
