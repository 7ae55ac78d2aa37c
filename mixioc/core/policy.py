"""The closed form of the HJB equation, written once against the abstract interfaces.

    phi(x) = R^-1 G(x)^T grad V(x)                                    (eq. 5)
    q(x)   = V(x) / tau - grad V^T F - 1/2 grad V^T G R^-1 G^T grad V  (eq. 6)

With box bounds (diagonal R) the optimal control is clip(phi(x)) and eq. 6 becomes
q(x) = V / tau - grad V^T F - max_{u in box} (-1/2 u^T R u + grad V^T G u).

`squashed=True` reads the control cost as the barrier cost of
`AbstractSystem.hamiltonian_control_part` instead: the optimal control is then
m + b tanh((phi(x) - m) / b) (the box's centre m and half width b), smooth everywhere.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mixioc.core.system import AbstractSystem
from mixioc.core.value import AbstractValueModel


def control_gradient(system: AbstractSystem, value: AbstractValueModel,
                     state: jax.Array) -> jax.Array:
    """G(x)^T grad V(x), shape (d_u,), by d_u forward-mode products instead of a full gradient:
    each entry is the derivative of V along one column of G."""
    columns = system.control_matrix(state).T  # (d_u, d_x)
    return jax.vmap(lambda column: jax.jvp(value, (state,), (column,))[1])(columns)


def raw_policy(system: AbstractSystem, value: AbstractValueModel,
               state: jax.Array) -> jax.Array:
    """R^-1 G(x)^T grad V(x) for one state (eq. 5), ignoring bounds."""
    inverse = jnp.asarray(system.control_cost_inverse, state.dtype)
    return inverse @ control_gradient(system, value, state)


def control_columns(system: AbstractSystem, states: jax.Array) -> jax.Array:
    """G(x)^T for a batch of states (n, d_x): shape (n, d_u, d_x)."""
    return jnp.swapaxes(jax.vmap(system.control_matrix)(states), 1, 2)


def batched_raw_policy(system: AbstractSystem, value: AbstractValueModel,
                       states: jax.Array, columns: jax.Array | None = None):
    """(V (n,), R^-1 G^T grad V (n, d_u)) for a batch of states (n, d_x), in one batched pass
    along the d_u columns of G (see `AbstractValueModel.values_and_derivatives`).

    `columns` (n, d_u, d_x) are G(x)^T at the states when known (default: from the system)."""
    if columns is None:
        columns = control_columns(system, states)
    values, derivatives = value.values_and_derivatives(states, columns)
    inverse = jnp.asarray(system.control_cost_inverse, states.dtype)
    return values, derivatives @ inverse.T


def batched_policy(system: AbstractSystem, value: AbstractValueModel, states: jax.Array,
                   squashed: bool = False):
    """The HJB-optimal controls (n, d_u) for states (n, d_x): eq. 5, clipped to the box (or
    squashed into it, with `squashed`)."""
    return system.bound(batched_raw_policy(system, value, states)[1], squashed)


def policy(system: AbstractSystem, value: AbstractValueModel, state: jax.Array,
           squashed: bool = False):
    """The HJB-optimal control for one state: eq. 5, clipped to the box when there is one
    (or squashed into it, with `squashed`)."""
    return system.bound(raw_policy(system, value, state), squashed)


def reward(system: AbstractSystem, value: AbstractValueModel, state: jax.Array,
           squashed: bool = False):
    """The state reward q(x) recovered from V (eq. 6; its bounded form with a box).

    Policy matching determines G^T grad V only, so q is known up to what V leaves free: a
    constant (fixed here by the B regulariser) and, where G is rank-deficient, any function
    constant along the columns of G.
    """
    v, gradient = jax.value_and_grad(value)(state)
    control_part, _ = system.hamiltonian_control_part(gradient, state, squashed)
    return v / system.tau - gradient @ system.drift(state) - control_part
