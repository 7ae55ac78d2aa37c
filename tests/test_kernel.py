import jax
import jax.numpy as jnp
import numpy as np

import mixioc
from mixioc.core.config import FitConfig
from mixioc.core.methods import fit_kernel
from mixioc.core.value import make_input_map


def test_kernel_least_squares_recovers_generating_coefficients(lq_problem):
    system = lq_problem["system"]
    rng = np.random.default_rng(0)
    states = rng.uniform(-2, 2, size=(400, 3))
    input_map = make_input_map(states, system.periods)
    config = FitConfig(kernel_centers=30, kernel_width=1.0, kernel_ridge=1e-12)
    # Draw the same centres fit_kernel will draw, and a known alpha on them.
    key = jax.random.key(5)
    chosen = np.sort(np.asarray(jax.random.choice(key, 400, (30,), replace=False)))
    centers = jax.vmap(input_map)(jnp.asarray(states[chosen], jnp.float32))
    alpha = jnp.asarray(rng.normal(size=30), jnp.float32)
    truth = mixioc.KernelValue(input_map, centers, alpha, 1.0)
    controls = np.asarray(jax.vmap(lambda x: mixioc.raw_policy(system, truth, x))(
        jnp.asarray(states, jnp.float32)))
    demos = mixioc.Demonstrations(states, controls, np.ones(400, bool))
    fitted = fit_kernel(system, demos, key, config, input_map, float(np.sqrt(np.mean(controls**2))))
    np.testing.assert_allclose(fitted.alpha, alpha, rtol=2e-3, atol=2e-3)
