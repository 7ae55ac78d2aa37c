"""The optimiser loop the dynamic network and the encoder share: a fixed number of steps in
one `lax.scan`, on the whole data set or on mini-batches drawn among its weighted rows."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax


def minibatch_descent(loss_fn: Callable, params, optimiser: optax.GradientTransformation,
                      data, batch_size: int, key: jax.Array, steps: int):
    """Minimise `loss_fn(params, batch)` for `steps` steps of `optimiser`.

    `data` is a NamedTuple of arrays with a leading row axis and a `weights` field (0 for
    padding rows, which come last). A set of at most `batch_size` rows is used whole at every
    step; a larger one gives each step `batch_size` rows drawn uniformly among its weighted
    ones. Pure, jit-able and vmap-able. Returns (params, the loss of every step).
    """
    count = jnp.sum(data.weights > 0)
    whole = data.weights.shape[0] <= batch_size

    def step(carry, step_key):
        params, opt_state = carry
        if whole:
            batch = data
        else:
            index = jax.random.randint(step_key, (batch_size,), 0, count)
            batch = jax.tree_util.tree_map(lambda a: a[index], data)
        loss, grads = jax.value_and_grad(loss_fn)(params, batch)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), loss

    (params, _), losses = jax.lax.scan(step, (params, optimiser.init(params)),
                                       jax.random.split(key, steps))
    return params, losses
