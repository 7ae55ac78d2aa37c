"""IOCfOD with squared-exponential kernels (eqs. 7-11), the baseline of [16]: V linear in its
coefficients alpha, fit to the optimal pairs by regularised least squares, in closed form."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.methods.base import Method, Trainer, product_grid
from mixioc.core.system import AbstractSystem
from mixioc.core.value import InputMap, KernelValue


def kernel_design(system: AbstractSystem, model: KernelValue, states) -> jax.Array:
    """Phi with phi(x_i) = Phi_i alpha: rows R^-1 G(x_i)^T grad_x k(x_i, c_j), shape
    (n, d_u, M) (eqs. 10, 11)."""
    return _kernel_design(system, model, jnp.asarray(states, jnp.float32))


@eqx.filter_jit
def _kernel_design(system, model, states):
    inverse = jnp.asarray(system.control_cost_inverse, jnp.float32)

    def rows(x):
        jacobian = jax.jacfwd(model.features)(x)  # (M, d_x)
        return inverse @ (system.control_matrix(x).T @ jacobian.T)

    return jax.vmap(rows)(states)


def fit_kernel(system: AbstractSystem, demos: Demonstrations, key, config,
               input_map: InputMap, control_scale: float) -> KernelValue:
    """Regularised least squares for alpha over the optimal pairs (eq. 9).

    With bounds and `saturated`, pairs at a bound whose prediction already passes it are
    dropped and the solve repeated (a few rounds): they are satisfied by clipping.
    """
    if config.squashed:
        raise MixiocError("the kernel baseline fits the clipped policy only; squashed applies "
                          "to the value network's methods")
    states, controls = demos.states, demos.controls
    take = min(config.kernel_centers, len(states))
    chosen = np.asarray(jax.random.choice(key, len(states), (take,), replace=False))
    centers = jax.vmap(input_map)(jnp.asarray(states[np.sort(chosen)], jnp.float32))
    model = KernelValue(input_map, centers, jnp.zeros(take, jnp.float32), config.kernel_width)
    design = np.asarray(kernel_design(system, model, states), np.float64) / control_scale
    target = np.asarray(controls, np.float64) / control_scale
    use = np.ones(controls.shape, dtype=bool)
    rounds = 4 if (system.bounded and config.saturated) else 1
    for round_ in range(rounds):
        a = design[use]  # (rows, M)
        normal = a.T @ a
        ridge = config.kernel_ridge * max(np.trace(normal) / take, 1e-12)
        alpha = np.linalg.solve(normal + ridge * np.eye(take), a.T @ target[use])
        if round_ == rounds - 1:
            break
        predicted = np.einsum("nkm,m->nk", design, alpha) * control_scale
        low, high = system.control_bounds
        tolerance = 1e-4 * (high - low)
        satisfied = ((controls >= high - tolerance) & (predicted >= high)) | (
            (controls <= low + tolerance) & (predicted <= low))
        use = ~satisfied
    return eqx.tree_at(lambda m: m.alpha, model, jnp.asarray(alpha, jnp.float32))


KERNEL_TRAINER = Trainer("kernel", "value", solve=fit_kernel)

IOCFOD_KERNEL = Method(
    name="iocfod-kernel",
    label="IOCfOD (kernel)",
    summary="SE kernels by least squares on D+ [16]",
    trainer=KERNEL_TRAINER,
    uses_suboptimal=False,
    labels=True,
    search_grid=product_grid(kernel_width=(0.25, 0.5, 1.0), kernel_ridge=(1e-6, 1e-3)),
    plot_style=":",
)
