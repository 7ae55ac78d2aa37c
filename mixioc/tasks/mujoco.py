"""MuJoCo tasks as configured `GymTask`s with shipped sbx CrossQ experts (`mixioc.tasks.actors`):
the paper's Hopper-v5 and Walker2d-v5 (Sec. V-B), and the model-free ladder's lower rungs,
InvertedPendulum-v5 and InvertedDoublePendulum-v5; and the simulator's own control matrix, for
diagnosing a learned G.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mixioc.core.errors import MixiocError
from mixioc.tasks.episodes import env_spec, environments
from mixioc.tasks.field import PROTOCOLS, field_task
from mixioc.tasks.gym import SIMULATOR_G, GymTask
from mixioc.tasks.mixes import mixed_task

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
# Both balancing tasks reward +1 per step alive and charge nothing for the control, so R is
# the default identity (its scale is absorbed by V) and tau the default 0.99 per step. An
# episode ends when the pole falls, so the paper's sub-optimal pairs (the last pairs of random
# episodes that fell) apply unchanged. Their sweep: N on a log grid to 10^4, the 5/10/30%
# mixes, and 20 test episodes instead of 100 (a balancing policy's episodes run all 1000
# steps, each stepped in Python).
LADDER_SWEEP = (("n_pairs", (40, 100, 300)), ("extended_pairs", (1000, 3000, 10000)),
                ("suboptimal_fractions", (0.05, 0.1, 0.3)),
                ("dynamics_fractions", (0.0, 0.1, 0.3)), ("episodes", 20),
                ("methods", ("iocfdmq", "iocfod", "bc", "bc-tuned")))
INVERTED_PENDULUM = GymTask(env_id="InvertedPendulum-v5", task_name="inverted-pendulum",
                            expert="inverted-pendulum", sweep=LADDER_SWEEP)
INVERTED_DOUBLE_PENDULUM = GymTask(env_id="InvertedDoublePendulum-v5",
                                   task_name="inverted-double-pendulum",
                                   expert="inverted-double-pendulum", sweep=LADDER_SWEEP)
# The coverage protocol (issue 12): the expert driven with action noise (a fraction of the
# action box's half-width) labelled with its clean control, and sub-optimal pairs from the
# falls of the expert driven with more noise, near its path. The levels are read off 10
# probe episodes (`benchmarks/probes/noise_probe.py`): the balancing experts keep the pole up at
# their coverage noise (InvertedPendulum: all 1000 steps at 0.3, 127 steps at 0.5; IDP: all
# at 0.15, 232 steps at 0.2) and fall at their fall noise; Hopper at 0.3 falls after about
# 380 steps, Walker2d survives it. The pools hold N = 10^4 optimal pairs and the largest
# mix's falls: IDP's noisy episodes fall now and then (12 episodes gave 9,467 pairs), and
# Hopper's 50% mix at 10^4 needs 1,000 falls.
COVERAGE = {"inverted-pendulum": (INVERTED_PENDULUM, 0.3, 0.5, 12, 800),
            "inverted-double-pendulum": (INVERTED_DOUBLE_PENDULUM, 0.15, 0.3, 16, 800),
            "hopper": (HOPPER, 0.3, 1.0, 40, 1200), "walker2d": (WALKER2D, 0.3, 1.0, 40, 1200)}
COVERAGE_TASKS = [dataclasses.replace(
    task, task_name=f"{name}-coverage", coverage_noise=noise, fall_noise=falls,
    expert_episodes=episodes, fall_episodes=fall_episodes, settings_of=name,
    sweep=task.sweep or (("methods", ("iocfdmq", "iocfod", "bc", "bc-tuned")),))
    for name, (task, noise, falls, episodes, fall_episodes) in COVERAGE.items()]
# The user mixes (issue 30, `mixioc.tasks.mixes`): the coverage protocol's noisy expert
# labelled optimal, and on top whole random-policy episodes (`-mixed`) or whole episodes of
# the expert at its fall noise (`-mixed-noisy`). The expert episodes hold the largest N
# (3000 pairs: Hopper's noisy episodes run about 320 steps, Walker2d's mostly all 1000;
# InvertedDoublePendulum's at noise 0.15 often fall, and five of them held 2334 pairs at
# seed 1, so it keeps 16, as its coverage protocol does).
MIXED = {"hopper": (HOPPER, 0.3, 1.0, 14), "walker2d": (WALKER2D, 0.3, 1.0, 5),
         "inverted-double-pendulum": (INVERTED_DOUBLE_PENDULUM, 0.15, 0.3, 16)}
MIXED_TASKS = [mixed_task(task, f"{name}-mixed{suffix}", noise, episodes, falls,
                          fall_episodes=800 if name.startswith("inverted") else 400)
               for name, (task, noise, fall, episodes) in MIXED.items()
               for suffix, falls in (("", None), ("-noisy", fall))]
# The field's protocols (issue 32, `mixioc.tasks.field`): `hopper-pool`,
# `walker2d-noisy-expert`, ... (`mixioc reproduce hopper --protocol pool`).
FIELD_TASKS = [field_task(task, protocol) for task in (HOPPER, WALKER2D)
               for protocol in PROTOCOLS]
MUJOCO_TASKS = {task.name: task for task in (HOPPER, WALKER2D, INVERTED_PENDULUM,
                                             INVERTED_DOUBLE_PENDULUM, *COVERAGE_TASKS,
                                             *MIXED_TASKS, *FIELD_TASKS)}


def _walker_state(x, nq):
    # qpos[0], the forward position, is not observed; the dynamics do not depend on it.
    return np.concatenate([[0.0], x[:nq - 1]]), x[nq - 1:]


def _double_pendulum_state(x, nq):
    # [cart, sin th1, sin th2, cos th1, cos th2, speeds (3), a constraint force]
    return np.concatenate([x[:1], np.arctan2(x[1:3], x[3:5])]), x[5:8]


MUJOCO_STATES = {
    "Hopper-v5": _walker_state, "Walker2d-v5": _walker_state,
    "InvertedPendulum-v5": lambda x, nq: (x[:nq], x[nq:]),
    "InvertedDoublePendulum-v5": _double_pendulum_state,
}
"""Per environment, how its MuJoCo (qpos, qvel) is rebuilt from an observation x."""


def simulator_control_matrix(task: GymTask, states, controls, eps: float = 0.05,
                             env=None) -> np.ndarray:
    """The simulator's own one-step control matrix dx_{t+1}/du at (x, u), by central
    differences of gymnasium's step, shape (n, d_x, d_u): what a learned G_nu(x) tries to be.

    The MuJoCo state is rebuilt from the observation (`MUJOCO_STATES`). Observed speeds are
    clipped to +-10, so a state whose speed hits the clip is rebuilt inexactly; such states
    are rare on the experts' paths.
    """
    spec = env_spec(task.env_id)
    if task.env_id not in MUJOCO_STATES:
        raise MixiocError(f"no rebuild of the MuJoCo state from {task.env_id}'s observations "
                          f"(known: {', '.join(MUJOCO_STATES)})")
    rebuild = MUJOCO_STATES[task.env_id]
    if env is None:  # a pooled environment: it is reset before any rollout uses it
        env = environments(task.env_id, 1)[0]
        env.reset(seed=0)
    nq = env.model.nq
    states, controls = np.asarray(states, np.float64), np.asarray(controls, np.float64)
    out = np.zeros((len(states), spec.state_dim, spec.control_dim))
    for i, (x, u) in enumerate(zip(states, controls, strict=True)):
        qpos, qvel = rebuild(x, nq)
        for j in range(spec.control_dim):
            ends = []
            for sign in (1.0, -1.0):
                env.set_state(qpos, qvel)
                pushed = u.copy()
                pushed[j] = pushed[j] + sign * eps
                ends.append(env.step(pushed)[0])
            out[i, :, j] = (ends[0] - ends[1]) / (2 * eps)
    return out


SIMULATOR_G.update(dict.fromkeys(MUJOCO_STATES, simulator_control_matrix))
