"""The objective of eq. 14 as pure functions: L+ (eq. 9), the hinge L- and B = sum V^2.

Two departures from the paper, both documented and both switchable:

* Means instead of sums, and residuals in units of `control_scale` (the RMS demonstrated
  control), so that lambda^-, lambda and the margin epsilon keep their meaning across systems
  and data sizes. With c = control_scale and s the value's output scale this is the paper's
  eq. 14 up to an overall factor: lambda^-_paper = lambda^- n+ / n-, epsilon_paper = c^2 epsilon,
  lambda_paper = lambda n+ c^2 / (n s^2).
* With box bounds, `saturated=True` compares demonstrations with the *clipped* policy, which is
  what the HJB optimum is. A demonstrated control at a bound is violated only by a prediction
  that falls short of it; a prediction past the bound on the demonstration's side is exact.
  `saturated=False` is the paper's raw R^-1 G^T grad V.

With `squashed=True` (bounds needed) the policy is the barrier cost's squash
m + b tanh((phi - m) / b) instead of the clip (`mixioc.core.system`), and L+ is that squash's
*matching loss* (Helmbold, Kivinen and Warmuth, 1999): per coordinate the integral of
squash(s) - u over s from squash^-1(u) to phi. It is convex in phi, zero only at
squash^-1(u), its gradient is squash(phi) - u (no tanh' that vanishes near the bounds), it stays
finite for a demonstration at a bound, and near the box's centre it is 1/2 (u - phi)^2. L-
compares sub-optimal controls with the squashed policy, the control the closed loop applies.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from mixioc.core.errors import MixiocError
from mixioc.core.policy import batched_raw_policy
from mixioc.core.system import AbstractSystem, box_centre_half, negentropy, squash_into
from mixioc.core.value import AbstractValueModel

_AT_BOUND = 1e-4
"""A control within this fraction of the box width of a bound counts as at the bound."""


class Batch(eqx.Module):
    """Training pairs with per-pair weights; padding rows have both weights zero.

    states (n, d_x), controls (n, d_u), positive_weight (n,) for D+, negative_weight (n,) for
    D-, and control_scale, the scalar c that makes residuals unit-free. `columns`, when given,
    holds G(x_i)^T per pair, shape (n, d_u, d_x): the losses then take G from the data, not
    from the system, so one compiled fit serves many systems that share R and the bounds (the
    learned dynamics of `mixioc.core.dynamics`, one per data set).

    A joint fit (`FitConfig.joint_dynamics`, `mixioc.core.joint`) has no `columns`, since G
    moves with the dynamic network: it carries each pair's `transitions` (x_t, executed u_t,
    x_{t+1}) and the `dynamics` network it starts from instead.
    """

    states: jax.Array
    controls: jax.Array
    positive_weight: jax.Array
    negative_weight: jax.Array
    control_scale: jax.Array
    columns: jax.Array | None = None
    transitions: eqx.Module | None = None
    dynamics: eqx.Module | None = None

    def rows(self, index) -> Batch:
        """The pairs at `index` (a mini-batch): every per-pair array indexed, the scale and
        the starting dynamic network (parameters, not data) kept whole."""
        pick = lambda tree: jax.tree_util.tree_map(lambda a: a[index], tree)  # noqa: E731
        return Batch(pick(self.states), pick(self.controls), pick(self.positive_weight),
                     pick(self.negative_weight), self.control_scale, pick(self.columns),
                     pick(self.transitions), self.dynamics)

    def joined(self, other: Batch) -> Batch:
        """This batch's rows, then `other`'s (the same scale and starting network)."""
        def join(a, b):
            return jax.tree_util.tree_map(lambda x, y: jnp.concatenate([x, y]), a, b)

        return Batch(join(self.states, other.states), join(self.controls, other.controls),
                     join(self.positive_weight, other.positive_weight),
                     join(self.negative_weight, other.negative_weight), self.control_scale,
                     join(self.columns, other.columns),
                     join(self.transitions, other.transitions), self.dynamics)


def _bound_masks(controls, bounds):
    low, high = (jnp.asarray(b, controls.dtype) for b in bounds)
    tolerance = _AT_BOUND * (high - low)
    return controls >= high - tolerance, controls <= low + tolerance, low, high


def optimal_residual(predicted, controls, bounds=None, saturated: bool = True):
    """u - phi(x) per pair, shape (n, d_u); saturated form at the bounds (see module doc).

    Where the demonstration is at the upper bound the residual is max(high - phi, 0): zero once
    the raw policy reaches the bound, since clipping then gives exactly the demonstration. For
    interior demonstrations it is the raw difference, which keeps a gradient even when phi is
    beyond the box (the clipped difference would have none there).
    """
    residual = controls - predicted
    if bounds is None or not saturated:
        return residual
    at_high, at_low, low, high = _bound_masks(controls, bounds)
    residual = jnp.where(at_high, jnp.maximum(high - predicted, 0.0), residual)
    return jnp.where(at_low, jnp.minimum(low - predicted, 0.0), residual)


def suboptimal_distance(predicted, controls, bounds=None, saturated: bool = True):
    """||u - phi(x)||^2 per pair, shape (n,), in its saturated form at the bounds.

    An interior sub-optimal control is compared with the clipped policy, the control the closed
    loop applies. For a sub-optimal control at a bound, the closed-loop control equals it
    whenever the raw policy is past that bound. The per-coordinate distance is then signed:
    s = phi - low (or high - phi), contributing sign(s) s^2, so a policy stuck on the wrong
    side is pushed back across the bound instead of seeing a flat zero.
    """
    difference = controls - predicted
    if bounds is None or not saturated:
        return jnp.sum(difference**2, axis=-1)
    at_high, at_low, low, high = _bound_masks(controls, bounds)
    signed = jnp.where(at_high, high - predicted, jnp.where(at_low, predicted - low, difference))
    interior = (controls - jnp.clip(predicted, low, high)) ** 2  # what the closed loop applies
    per_coordinate = jnp.where(at_high | at_low, jnp.sign(signed) * signed**2, interior)
    return jnp.sum(per_coordinate, axis=-1)


def _log_cosh(z):
    return jnp.logaddexp(z, -z) - jnp.log(2.0).astype(z.dtype)


def matching_loss(predicted, controls, bounds):
    """The squash's matching loss per pair, shape (n,), doubled so that it is (u - phi)^2 to
    leading order at the box's centre (see the module doc).

    With t = (u - m) / b clipped to [-1, 1] and z = (phi - m) / b, per coordinate it is
    2 b^2 (log cosh z - t z + t atanh t + 1/2 log(1 - t^2)).
    """
    centre, half = box_centre_half(bounds, controls.dtype)
    target = jnp.clip((controls - centre) / half, -1.0, 1.0)
    z = (predicted - centre) / half
    per_coordinate = 2.0 * half**2 * (_log_cosh(z) - target * z + negentropy(target))
    return jnp.sum(per_coordinate, axis=-1)


def squashed_distance(predicted, controls, bounds):
    """||u - squash(phi)||^2 per pair, shape (n,): the squashed policy's L- distance."""
    return jnp.sum((controls - squash_into(predicted, bounds)) ** 2, axis=-1)


def positive_loss(residual, weight):
    """L+ (eq. 9) as a weighted mean of ||u - phi(x)||^2 over D+."""
    return jnp.sum(weight * jnp.sum(residual**2, axis=-1)) / jnp.maximum(jnp.sum(weight), 1e-12)


def negative_loss(distance, weight, margin):
    """L- (the hinge before eq. 14): weighted mean of 1/2 [epsilon - ||u - phi(x)||^2]_+ over D-.

    Zero exactly when every sub-optimal pair is at least `margin` away from the policy.
    """
    hinge = 0.5 * jnp.maximum(margin - distance, 0.0)
    return jnp.sum(weight * hinge) / jnp.maximum(jnp.sum(weight), 1e-12)


def value_regulariser(values, weight):
    """B (before eq. 14): weighted mean of V^2 over all of D, fixing V's free constant."""
    return jnp.sum(weight * values**2) / jnp.maximum(jnp.sum(weight), 1e-12)


def iocfdmq_loss(value: AbstractValueModel, system: AbstractSystem, batch: Batch,
                 lambda_minus, margin, lambda_value, saturated: bool = True,
                 regularise_suboptimal: bool = True, squashed: bool = False):
    """Eq. 14: L+ + lambda^- L- + lambda B, in control-scale units. Returns (total, parts).

    B divides V by the model's fixed output scale when it has one, so that B measures the
    network's own output and lambda is unit-free. `squashed` (which needs bounds, and makes
    `saturated` moot) fits the squashed policy by its matching loss (see the module doc).
    """
    values, predicted = batched_raw_policy(system, value, batch.states, batch.columns)
    scale = batch.control_scale
    bounds = system.control_bounds if system.bounded else None
    if squashed and bounds is None:
        raise MixiocError("the squashed policy needs control bounds")
    if squashed:
        positive = jnp.sum(batch.positive_weight * matching_loss(
            predicted, batch.controls, bounds)) / jnp.maximum(jnp.sum(batch.positive_weight),
                                                              1e-12) / scale**2
        distance = squashed_distance(predicted, batch.controls, bounds) / scale**2
    else:
        residual = optimal_residual(predicted, batch.controls, bounds, saturated) / scale
        positive = positive_loss(residual, batch.positive_weight)
        distance = suboptimal_distance(predicted, batch.controls, bounds, saturated) / scale**2
    values = values / jax.lax.stop_gradient(getattr(value, "output_scale", 1.0))
    # B over every pair the fit is given (IOCfOD's D- too, which only its dynamics read
    # otherwise), or over D+ alone.
    everywhere = (jnp.ones_like(batch.positive_weight) if regularise_suboptimal
                  else batch.positive_weight)
    parts = {
        "positive": positive,
        "negative": negative_loss(distance, batch.negative_weight, margin),
        "regulariser": value_regulariser(values, everywhere),
    }
    total = parts["positive"] + lambda_minus * parts["negative"] + lambda_value * parts[
        "regulariser"]
    return total, parts


def behaviour_cloning_loss(policy_net, batch: Batch):
    """Weighted mean squared error of the cloned control over D+, in control-scale units."""
    predicted = jax.vmap(policy_net)(batch.states)
    residual = (batch.controls - predicted) / batch.control_scale
    return positive_loss(residual, batch.positive_weight), {}
