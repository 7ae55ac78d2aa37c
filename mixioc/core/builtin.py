"""Built-in systems, by name. A saved model records its system's name and is rebuilt from here."""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np

from mixioc.core.system import ControlAffineSystem

PENDULUM_DT = 0.05
"""gymnasium Pendulum-v1's time step."""
PENDULUM_GAMMA = 0.99
"""Per-step discount; tau follows from exp(-dt / tau) = gamma."""


@functools.cache
def pendulum_system(bounded: bool = True, gravity: float = 10.0, mass: float = 1.0,
                    length: float = 1.0) -> ControlAffineSystem:
    """The paper's pendulum (Sec. V-A): state [theta, theta_dot], theta from upright.

    theta_ddot = -(3 g / (2 l)) sin(theta + pi) + 3 / (m l^2) u, reward
    -(theta / pi)^2 - 0.1 theta_dot^2 - 0.001 u^2, so R = 0.002; torque in [-2, 2] if bounded.
    Cached: the same arguments give the same object, so compiled fits are reused.
    """
    gain = 3.0 / (mass * length**2)
    stiffness = 3.0 * gravity / (2.0 * length)

    def drift(x):
        return jnp.stack([x[1], -stiffness * jnp.sin(x[0] + math.pi)])

    def control_matrix(x):
        return jnp.array([[0.0], [gain]], dtype=x.dtype)

    tau = -PENDULUM_DT / math.log(PENDULUM_GAMMA)
    bounds = (np.array([-2.0]), np.array([2.0])) if bounded else None
    return ControlAffineSystem(
        drift, control_matrix, control_cost=[[0.002]], tau=tau, control_bounds=bounds,
        state_dim=2, name="pendulum" if bounded else "pendulum-unbounded",
        periods=(2.0 * math.pi, 0.0),
    )


SYSTEMS = {
    "pendulum": lambda: pendulum_system(bounded=True),
    "pendulum-unbounded": lambda: pendulum_system(bounded=False),
}
"""Registry of built-in systems: name -> factory of a `ControlAffineSystem`."""
