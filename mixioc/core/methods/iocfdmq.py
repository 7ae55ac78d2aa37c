"""IOCfDMQ (eq. 14): a value network V fit so that the optimal pairs satisfy the HJB policy
(L+, eq. 9), the sub-optimal ones violate it by a margin (the hinge L-), with B = sum V^2.

Its trainer is shared by every method that fits the same network by the same loss and differs
only in which pairs count as D+ and D- (IOCfOD, label-blind IOCfOD): those weights come with the
batch, so all of them stack into one compiled program.
"""

from __future__ import annotations

from mixioc.core.losses import iocfdmq_loss
from mixioc.core.methods.base import Method, Trainer, product_grid
from mixioc.core.value import MLPValue


def initial_value(key, input_map, output_scale, system, config):
    """The paper's value network (2 x 64, tanh then cosh by default), untrained."""
    return MLPValue(input_map, output_scale, key, config.hidden, config.activations)


def value_loss(model, system, batch, settings):
    """Eq. 14 with the batch's D+ / D- weights (see `mixioc.core.losses.iocfdmq_loss`)."""
    return iocfdmq_loss(model, system, batch, settings.lambda_minus, settings.margin,
                        settings.lambda_value, settings.saturated,
                        settings.suboptimal_in_regulariser, settings.squashed)


VALUE_TRAINER = Trainer("value", "value", initial=initial_value, loss=value_loss)

IOCFDMQ = Method(
    name="iocfdmq",
    label="IOCfDMQ",
    summary="the paper's method: L+ on D+, hinge L- on D-, B",
    trainer=VALUE_TRAINER,
    uses_suboptimal=True,
    labels=True,
    search_grid=product_grid(lambda_minus=(0.1, 1.0, 10.0), margin=(0.1, 0.5, 2.0)),
    search_base="iocfod",  # the same network and optimiser: IOCfOD's learning rate and gain
    plot_style="-",
)
