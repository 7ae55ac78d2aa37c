"""IOCfOD with the value network (the paper's baseline, on D+ only), and label-blind IOCfOD
(every pair treated as optimal): the IOCfDMQ trainer with other D+ / D- weights."""

from __future__ import annotations

from mixioc.core.methods.base import Method, product_grid
from mixioc.core.methods.iocfdmq import VALUE_TRAINER

_NETWORK_GRID = product_grid(learning_rate=(1e-3, 3e-3, 1e-2), output_gain=(1.0, 30.0, 1000.0))

IOCFOD = Method(
    name="iocfod",
    label="IOCfOD (net)",
    summary="the same network and loss on D+ only",
    trainer=VALUE_TRAINER,
    uses_suboptimal=False,
    labels=True,
    search_grid=_NETWORK_GRID,
    plot_style="--",
)

LABEL_BLIND = Method(
    name="label-blind",
    label="label-blind IOCfOD",
    summary="the network on every pair as if optimal",
    trainer=VALUE_TRAINER,
    uses_suboptimal=True,
    labels=False,
    search_grid=_NETWORK_GRID,
    plot_style="-.",
)
