"""MuJoCo Hopper-v5 and Walker2d-v5 (Sec. V-B): two configured `GymTask`s with their shipped
sbx CrossQ experts (`mixioc.tasks.actors`), and the simulator's own control matrix, for
diagnosing a learned G.
"""

from __future__ import annotations

import numpy as np

from mixioc.tasks.gym import GymTask, env_spec, environments

TAU = 0.8
"""Discount time constant: exp(-dt / tau) = 0.99 per step at dt = 0.008 (the experts' gamma).
It enters neither the fit nor the policy, only a recovered reward."""
CTRL_COST_WEIGHT = 1e-3
"""Both tasks' control cost 1e-3 ||u||^2 = 1/2 u^T R u, so R = 0.002 I."""


def _mujoco_task(name: str, env_id: str, control_dim: int) -> GymTask:
    cost = tuple(tuple(2.0 * CTRL_COST_WEIGHT * (i == j) for j in range(control_dim))
                 for i in range(control_dim))
    return GymTask(env_id=env_id, task_name=name, expert=name, cost=cost, discount_time=TAU)


HOPPER = _mujoco_task("hopper", "Hopper-v5", 3)
WALKER2D = _mujoco_task("walker2d", "Walker2d-v5", 6)
MUJOCO_TASKS = {"hopper": HOPPER, "walker2d": WALKER2D}


def simulator_control_matrix(task: GymTask, states, controls, eps: float = 0.05,
                             env=None) -> np.ndarray:
    """The simulator's own one-step control matrix dx_{t+1}/du at (x, u), by central
    differences of gymnasium's step, shape (n, d_x, d_u): what a learned G_nu(x) tries to be.

    The MuJoCo state is rebuilt from the observation (qpos[0], the forward position, is not
    observed; the dynamics do not depend on it). Observed speeds are clipped to +-10, so a
    state whose speed hits the clip is rebuilt inexactly; such states are rare on the experts'
    paths.
    """
    spec = env_spec(task.env_id)
    if env is None:  # a pooled environment: it is reset before any rollout uses it
        env = environments(task.env_id, 1)[0]
        env.reset(seed=0)
    nq = env.model.nq
    states, controls = np.asarray(states, np.float64), np.asarray(controls, np.float64)
    out = np.zeros((len(states), spec.state_dim, spec.control_dim))
    for i, (x, u) in enumerate(zip(states, controls, strict=True)):
        qpos = np.concatenate([[0.0], x[:nq - 1]])
        qvel = x[nq - 1:]
        for j in range(spec.control_dim):
            ends = []
            for sign in (1.0, -1.0):
                env.set_state(qpos, qvel)
                pushed = u.copy()
                pushed[j] = pushed[j] + sign * eps
                ends.append(env.step(pushed)[0])
            out[i, :, j] = (ends[0] - ends[1]) / (2 * eps)
    return out
