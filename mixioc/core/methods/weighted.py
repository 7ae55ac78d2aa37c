"""Discriminator-weighted behaviour cloning: DWBC and ISW-BC, the offline imitation methods a
practitioner with mixed-quality demonstrations would pick instead of inverse optimal control,
and the likelihood BC they both build on (`BC_LIKELIHOOD`: their policy on D+ alone).

Both train a tanh-Gaussian policy and a discriminator together (`TanhGaussianPolicy`), read
the labelled expert pairs as D_E (a pair's D+ weight) and every other pair as unlabelled, and
deploy the policy's mode. Written from the papers' objectives and their official code's
defaults (no code copied):

* **DWBC** (Xu, Zhan, Yin and Zhang, ICML 2022; `ryanxhr/DWBC`). A discriminator
  d(x, u, log pi(u|x)) in [0.1, 0.9] learns by positive-unlabelled learning, D_E the positives
  and the other pairs D_O the unlabelled:
  E_E[-log d] + E_O[-log(1 - d)] / eta + E_E[log(1 - d)]. The policy minimises
  alpha E_E[-log pi] - E_E[-log pi (eta / (d (1 - d)) + 1)] + E_O[-log pi (1 / (1 - d) - 1)],
  an other pair counting only where d >= 0.5. Defaults alpha = 7.5, eta = 0.5.
* **ISW-BC** (Li, Xu, Zhang, Zhang and Luo, NeurIPS 2023; `liziniu/ISWBC`). A discriminator
  c(x, u) separates D_E (label 1) from the union D_U of all pairs (label 0), with a gradient
  penalty E[(||grad c|| - 1)^2] at interpolated inputs (weight 1). The policy maximises
  E_U[w log pi] with the importance weight w = sigma(c) / (1 - sigma(c)) (the official v1
  form, bounded by its 1e-3 terms).

Each step draws `batch_size` pairs of D_E and as many of D_O (DWBC) or of D_U (ISW-BC), as
the official code draws its two batches (`mixioc.core.fit.stratified_rows`).

Departures from the official code, each because of what mixioc runs on or in:
* Both networks step together with one Adam and the fit's learning rate and schedule. The
  official DWBC updates its discriminator once per 100 policy steps of 500,000; at a CPU's
  budget (thousands of steps) that would leave it a few dozen updates.
* DWBC's discriminator takes (z, u, the normalised log densities) through one first layer
  where the official code has two of 128 units concatenated; our first layer contains theirs.
* The gradient penalty interpolates each row of a step's batch with the row half a batch away
  (a D_E pair with a D_U one) and with the next row, at coefficients spread evenly over
  (0, 1) within each half: the rows are random draws, so no extra key is needed. So both
  always step on mini-batches: with `batch_size` None, 256 pairs of each set (the official
  codes' size; `FitConfig.resolved`). It penalises grad c itself, where the official code
  takes log(1 / sigma(c) - 1) = -c (up to its 1e-3 terms).
* The log standard deviation has a soft floor at -5 and no ceiling, where both clip it to
  [-5, 2] (`mixioc.core.value.LOG_STD_MIN`).
* No weight decay (DWBC's policy uses 0.005): the tuned BC is where weight decay is searched.
* Inputs are normalised by every pair given (as DWBC's code does; ISW-BC's normalises by its
  imperfect set), not by D+ alone as the value methods are.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.methods.base import Method, Trainer, product_grid
from mixioc.core.system import box_centre_half
from mixioc.core.value import LOG_STD_MIN, TanhGaussianPolicy

HIDDEN = (256, 256)
"""Hidden widths of both networks (both official codes), ReLU."""
DISCRIMINATOR_BOUNDS = (0.1, 0.9)
"""DWBC's discriminator output is clipped to this range (the official code)."""
LOG_DENSITY_RANGE = (-20.0, 10.0)
"""DWBC's discriminator reads log pi per control dimension clipped to this range and mapped
to [0, 1] (the official code)."""
WEIGHT_EPS = 1e-3
"""ISW-BC's weight 1 / (1 / (sigma + eps) - 1 + eps) (the official code's v1)."""


def weighted_mean(values, weight):
    """sum(weight * values) / sum(weight); 0 where no pair has weight."""
    return jnp.sum(weight * values) / jnp.maximum(jnp.sum(weight), 1e-12)


def initial_policy(extra: bool):
    """The trainer's `initial`: a `TanhGaussianPolicy` in the system's control box (without
    one, a Gaussian in units of the demonstrated control's RMS), its discriminator reading
    `extra` log densities per control dimension (DWBC's) or none."""
    def initial(key, input_map, output_scale, system, config):
        d_u = system.control_dim
        if system.bounded:
            centre, half = box_centre_half(system.control_bounds, jnp.float32)
        else:
            centre, half = jnp.zeros(d_u), jnp.full(d_u, output_scale)
        return TanhGaussianPolicy(input_map, d_u, centre, half, key, HIDDEN, HIDDEN,
                                  extra=d_u if extra else 0, squash=system.bounded)

    return initial


def likelihood(model: TanhGaussianPolicy, states, controls):
    """Per pair: the policy's negative log-likelihood up to constants, shifted to be
    non-negative (sum over controls of 1/2 ((y - m) / sd)^2 + log sd - log sd_min, with y the
    pre-squash control), and the log density per control dimension (`log_density`)."""
    mean, log_std = jax.vmap(model.heads)(states)
    y = jax.vmap(model.normalised)(controls)
    pre = jnp.arctanh(y) if model.squash else y
    scaled = (pre - mean) * jnp.exp(-log_std)
    nll = jnp.sum(0.5 * jnp.square(scaled) + log_std - LOG_STD_MIN, axis=-1)
    log_density = -0.5 * jnp.square(scaled) - log_std - 0.5 * math.log(2.0 * math.pi)
    if model.squash:
        log_density = log_density - jnp.log1p(-jnp.square(y))
    return nll, log_density


def dwbc_policy_weights(d, eta, alpha):
    """DWBC's weight on -log pi of an expert pair and of an other pair, given d (held
    fixed): alpha - 1 - eta / (d (1 - d)) and, where d >= 0.5, 1 / (1 - d) - 1, else 0."""
    expert = alpha - 1.0 - eta / (d * (1.0 - d))
    other = jnp.where(d >= 0.5, 1.0 / (1.0 - d) - 1.0, 0.0)
    return expert, other


def dwbc_loss(model, system, batch, settings):
    """DWBC's policy loss plus its discriminator's positive-unlabelled loss (the module doc),
    the D+ weights as D_E and the D- weights as D_O; parts 'policy', 'discriminator' and
    'cloning' (the policy's likelihood on D_E alone, what the stopping test reads)."""
    expert, other = batch.positive_weight, batch.negative_weight
    nll, log_density = likelihood(model, batch.states, batch.controls)
    low, high = LOG_DENSITY_RANGE
    feature = jax.lax.stop_gradient((jnp.clip(log_density, low, high) - low) / (high - low))
    logits = jax.vmap(model.discriminate)(batch.states, batch.controls, feature)
    d = jnp.clip(jax.nn.sigmoid(logits), *DISCRIMINATOR_BOUNDS)
    eta = settings.dwbc_eta
    discriminator = (weighted_mean(-jnp.log(d), expert)
                     + weighted_mean(-jnp.log1p(-d), other) / eta
                     + weighted_mean(jnp.log1p(-d), expert))
    on_expert, on_other = dwbc_policy_weights(jax.lax.stop_gradient(d), eta,
                                              settings.dwbc_alpha)
    policy = weighted_mean(on_expert * nll, expert) + weighted_mean(on_other * nll, other)
    return policy + discriminator, {"policy": policy, "discriminator": discriminator,
                                    "cloning": jax.lax.stop_gradient(
                                        weighted_mean(nll, expert))}


def iswbc_weight(logits):
    """ISW-BC's importance weight sigma / (1 - sigma), in the official code's bounded form."""
    p = jax.nn.sigmoid(logits)
    return 1.0 / (1.0 / (p + WEIGHT_EPS) - 1.0 + WEIGHT_EPS)


def gradient_penalty(discriminator, inputs, present):
    """mean (||grad c|| - 1)^2 at interpolations of each row with the row half a batch away
    and with the next row, over pairs of rows that both hold a pair (`present`). In a paired
    batch [D_E; D_U] the first mix joins each expert row with a union row; its coefficients
    run evenly over (0, 1) within each half, so that the points cover the whole segment
    between the two from either end (as the official uniform draw does)."""
    n = inputs.shape[0]
    index = jnp.arange(n)
    t = ((index + 0.5) / n)[:, None]
    within = (((2 * index) % n + 0.5) / n)[:, None]
    half, nxt = jnp.roll(inputs, -(n // 2), axis=0), jnp.roll(inputs, 1, axis=0)
    mixed = jnp.concatenate([within * inputs + (1 - within) * half,
                             (1 - t) * inputs + t * nxt])
    both = jnp.concatenate([present * jnp.roll(present, -(n // 2)),
                            present * jnp.roll(present, 1)])
    grads = jax.vmap(jax.grad(lambda x: discriminator(x)[0]))(mixed)
    norm = jnp.sqrt(jnp.sum(jnp.square(grads), axis=-1) + 1e-12)
    return weighted_mean(jnp.square(norm - 1.0), both)


def iswbc_loss(model, system, batch, settings):
    """ISW-BC's weighted likelihood on the union plus its discriminator's loss and gradient
    penalty (the module doc), the D+ weights as D_E and the D- weights as D_U; parts
    'policy', 'discriminator', 'penalty' and 'cloning'."""
    expert, union = batch.positive_weight, batch.negative_weight
    nll, _ = likelihood(model, batch.states, batch.controls)
    inputs = jax.vmap(lambda x, u: jnp.concatenate([model.input_map(x), model.normalised(u)]))(
        batch.states, batch.controls)
    logits = jax.vmap(model.net.discriminator)(inputs)[:, 0]
    discriminator = (weighted_mean(jax.nn.softplus(-logits), expert)
                     + weighted_mean(jax.nn.softplus(logits), union))
    present = ((expert + union) > 0).astype(inputs.dtype)
    penalty = gradient_penalty(model.net.discriminator, inputs, present)
    weight = jax.lax.stop_gradient(iswbc_weight(logits))
    policy = weighted_mean(weight * nll, union)
    total = policy + discriminator + settings.iswbc_penalty * penalty
    return total, {"policy": policy, "discriminator": discriminator, "penalty": penalty,
                   "cloning": jax.lax.stop_gradient(weighted_mean(nll, expert))}


def likelihood_cloning_loss(model, system, batch, settings):
    """Behaviour cloning by likelihood: the tanh-Gaussian policy's shifted negative
    log-likelihood (`likelihood`) on D+ alone, what DWBC and ISW-BC weight; part 'cloning'."""
    nll, _ = likelihood(model, batch.states, batch.controls)
    loss = weighted_mean(nll, batch.positive_weight)
    return loss, {"cloning": jax.lax.stop_gradient(loss)}


LIKELIHOOD_TRAINER = Trainer("bc-likelihood", "policy", initial=initial_policy(extra=False),
                             loss=likelihood_cloning_loss, criterion="cloning")

DWBC_TRAINER = Trainer("dwbc", "policy", initial=initial_policy(extra=True), loss=dwbc_loss,
                       paired_batches="other", criterion="cloning", union_normaliser=True)
ISWBC_TRAINER = Trainer("iswbc", "policy", initial=initial_policy(extra=False),
                        loss=iswbc_loss, paired_batches="union", criterion="cloning",
                        union_normaliser=True)


@dataclasses.dataclass(frozen=True)
class Discriminated(Method):
    """A method that reads D+ as its expert set and the rest as unlabelled: its second weight
    is every pair not labelled optimal (DWBC's D_O: the labelled sub-optimal and the
    unlabelled alike), or with `union` every pair, D+ included (ISW-BC's D_U)."""

    union: bool = False

    def weights(self, demos: Demonstrations) -> tuple[np.ndarray, np.ndarray]:
        expert = demos.optimal.astype(np.float32)
        return expert, np.ones(demos.n, np.float32) if self.union else 1.0 - expert


SEARCH = product_grid(learning_rate=(3e-4, 1e-3, 3e-3))
"""Each searches three learning rates, as BC does (the official codes use 1e-4 and 3e-4 over
500,000 and 1,000,000 steps; ours are thousands)."""

DWBC = Discriminated(
    name="dwbc",
    label="DWBC",
    summary="a tanh-Gaussian policy by BC weighted with a positive-unlabelled discriminator "
            "(D+ the positives, the other pairs unlabelled; Xu et al. 2022)",
    trainer=DWBC_TRAINER,
    uses_suboptimal=True,
    labels=True,
    search_grid=SEARCH,
    plot_style=(0, (5, 2)),
)

BC_LIKELIHOOD = Method(
    name="bc-likelihood",
    label="BC (likelihood)",
    summary="a tanh-Gaussian policy (two layers of 256) by maximum likelihood on D+: the "
            "policy and loss DWBC and ISW-BC weight, without their discriminators",
    trainer=LIKELIHOOD_TRAINER,
    uses_suboptimal=False,
    labels=True,
    search_grid=SEARCH,
    plot_style=(0, (2, 1)),
)
"""Where DWBC's lead over `bc` comes from its policy rather than its discriminator, this is
the baseline that tells: the same network and likelihood on the expert pairs alone."""

ISWBC = Discriminated(
    name="iswbc",
    label="ISW-BC",
    summary="a tanh-Gaussian policy by BC on every pair, importance-weighted by a "
            "discriminator of D+ against all pairs (Li et al. 2023)",
    trainer=ISWBC_TRAINER,
    uses_suboptimal=True,
    labels=True,
    search_grid=SEARCH,
    plot_style=(0, (5, 1, 1, 1)),
    union=True,
)
