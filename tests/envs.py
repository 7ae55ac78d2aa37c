"""A gymnasium environment that mixioc does not know, defined here: balancing an unstable
point mass, x'' = 4 x + 2 u, u in [-1, 1], dt = 0.05; an episode ends (a fall) once |x| > 1
and is cut after 100 steps. Reward 1 - x^2 - 0.01 u^2 per step, so staying up pays.

Importing this module registers it as ENV_ID. `expert` (JAX) and `numpy_expert` (numpy)
balance it with a clipped linear law; `push_right` is a poor demonstrator that falls."""

from __future__ import annotations

import gymnasium
import jax.numpy as jnp
import numpy as np

ENV_ID = "mixioc-test/Balance-v0"
DT = 0.05
GAINS = np.array([6.0, 2.5])
"""u = -(6 x + 2.5 v), clipped: it holds the mass up from every start the reset draws."""


class Balance(gymnasium.Env):
    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.dt = DT
        self.state = np.zeros(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.2, 0.2, size=2)
        return self.state.copy(), {}

    def step(self, action):
        u = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        x, v = self.state
        v = v + DT * (4.0 * x + 2.0 * u)
        x = x + DT * v
        self.state = np.array([x, v])
        reward = 1.0 - x**2 - 0.01 * u**2
        return self.state.copy(), reward, bool(abs(x) > 1.0), False, {}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point=Balance, max_episode_steps=100)


def expert(states):
    """The balancing law as a JAX function, states (n, 2) -> controls (n, 1)."""
    return jnp.clip(-(states @ jnp.asarray(GAINS, states.dtype))[:, None], -1.0, 1.0)


def numpy_expert(observations):
    """The same law on numpy arrays, as `mixioc record` calls a user's policy."""
    return np.clip(-(np.asarray(observations) @ GAINS)[:, None], -1.0, 1.0)


def push_right(observations):
    """Always full force to the right: the mass falls within a second."""
    return np.ones((len(observations), 1))


def wrong_shape(observations):
    return np.zeros((len(observations), 3))


def raises(observations):
    return 1 / 0
