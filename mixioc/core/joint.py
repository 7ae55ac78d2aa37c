"""G shaped by both losses: the value network and the dynamic network fitted together.

The separate fit (`mixioc.core.dynamics`, then `mixioc.fit`) learns G by the dynamics' NLL
alone and then holds it fixed. Where the data pin G down only loosely (few transitions, a
narrow spread of executed controls), the G it settles on need not be one under which the
demonstrations are optimal for any V. A joint fit (`FitConfig.joint_dynamics`) starts from
that separate fit and minimises

    L_IOC(theta; G_nu) + beta * (NLL(nu) - NLL_min)

over the value network's parameters theta and the dynamic network's nu together, on
mini-batches of the same pairs (the method's training pairs, each with its transition). beta
(`FitConfig.dynamics_weight`) trades how far G may move from the data's likelihood for policy
matching: a large beta keeps the separately learned G; beta = 0 leaves G to the policy loss
alone, and V and G then need explain nothing of the dynamics. NLL_min = MIN_LOG_VARIANCE d_x / 2
is the NLL's lower bound (the soft bound on the log-variance), so the added term is
non-negative; the stopping test reads the IOC part alone, so that the likelihood's scale does
not decide when a fit has converged.

The fitted model's system is the refined dynamic network, so its policy, its reward (eq. 6)
and its file are those of the jointly fitted pair.
"""

from __future__ import annotations

import equinox as eqx

from mixioc.core.dynamics import MIN_LOG_VARIANCE, LearnedSystem, transitions_of
from mixioc.core.errors import MixiocError
from mixioc.core.losses import Batch
from mixioc.core.policy import control_columns

__all__ = ["check_joint", "joint_batch", "joint_loss", "joint_parts"]


def check_joint(system) -> None:
    """Refuse a joint fit on a system without a dynamic network to refine."""
    if not isinstance(system, LearnedSystem):
        raise MixiocError("joint_dynamics refines a learned system's dynamic network; this "
                          "system is given, not learned (fit_dynamics, then as_system)")


def joint_batch(system: LearnedSystem, batch: Batch, pairs) -> Batch:
    """`batch` as a joint fit reads it: no G^T (it moves with the network), each pair's
    transition, and the system's network to start from. `pairs` are the batch's
    demonstrations, with next states."""
    check_joint(system)
    return Batch(batch.states, batch.controls, batch.positive_weight, batch.negative_weight,
                 batch.control_scale, None, transitions_of(pairs), system.dynamics)


def joint_parts(value, system: LearnedSystem):
    """(trainable, rebuild): the two networks as one tree, and the function that makes
    (value model, system with that dynamic network) of it."""
    trainable = (value.net, system.dynamics.net)

    def rebuild(nets):
        value_net, dynamics_net = nets
        return (eqx.tree_at(lambda m: m.net, value, value_net),
                eqx.tree_at(lambda s: s.dynamics.net, system, dynamics_net))

    return trainable, rebuild


def joint_loss(trainer, value, system: LearnedSystem, batch: Batch, settings):
    """L_IOC under the system's current G, plus beta (NLL - NLL_min) (module doc). Returns
    (total, parts): the IOC loss's parts, 'ioc' (its total) and 'nll' (the raw NLL, in the
    dynamic network's normalised units)."""
    pairs = Batch(batch.states, batch.controls, batch.positive_weight, batch.negative_weight,
                  batch.control_scale, control_columns(system, batch.states))
    ioc, parts = trainer.loss(value, system, pairs, settings)
    nll = system.dynamics.negative_log_likelihood(batch.transitions)
    floor = 0.5 * MIN_LOG_VARIANCE * system.state_dim
    return ioc + settings.dynamics_weight * (nll - floor), {**parts, "ioc": ioc, "nll": nll}
