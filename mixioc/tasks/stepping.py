"""How `run_episodes` steps its environments: one `step` per step for every live episode.

Much of a MuJoCo task's sweep was spent here (two thirds of a profiled Walker2d sweep): its
evaluation at one N steps 2,500 episodes of 1,000 steps each. Two things make it faster
without changing one bit of the episodes:

- **Threads.** MuJoCo's `mj_step` releases Python's lock, and each environment has its own
  `MjData`, so the live environments are stepped in slices on a few threads (one per CPU).
  A pure-Python environment holds the lock throughout, and is stepped on the calling thread.
- **No per-step Python of gymnasium's for Hopper-v5 and Walker2d-v5.** Their `step` is
  `mj_step` plus a few lines of Python (observation, reward, health) that took a third of a
  Walker2d step's time in a sweep's profile. `LocomotionStepper` calls `mj_step` itself
  and computes those lines for every live environment at once with numpy, from the
  environment's own settings (reward weights, health ranges). `tests/test_mujoco.py` holds
  it to gymnasium's own `step`, bit for bit.

Each environment is stepped by exactly one thread with its own action, and each thread
writes only its environments' rows, so the episodes do not depend on the thread count.
"""

from __future__ import annotations

import concurrent.futures
import functools
import os

import numpy as np

from mixioc.core.errors import MixiocError

__all__ = ["GymStepper", "LocomotionStepper", "available_cpus", "stepper_for"]


def available_cpus() -> int:
    """The CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _releases_gil(env) -> bool:
    """Whether stepping `env` spends its time where Python's lock is released: a MuJoCo
    environment's `mj_step` does, a pure-Python one does not (threads would only add
    overhead there, or race if it shares state)."""
    return type(getattr(env, "data", None)).__name__ == "MjData"


@functools.cache
def _thread_pool(threads: int) -> concurrent.futures.ThreadPoolExecutor:
    return concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="mixioc-env")


class GymStepper:
    """Each live environment's own `step`, in slices on `threads` threads where the
    environments release Python's lock."""

    def __init__(self, envs: list, threads: int | None = None):
        wanted = available_cpus() if threads is None else int(threads)
        if wanted < 1:
            raise MixiocError(f"threads must be at least 1, got {threads}")
        self.envs = envs
        self.threads = wanted if envs and _releases_gil(envs[0]) else 1

    def _in_slices(self, live, work) -> None:
        """`work(indices)` for every live environment, in one slice per thread."""
        if self.threads == 1 or len(live) < 2 * self.threads:
            work(live)
            return
        list(_thread_pool(self.threads).map(work, np.array_split(live, self.threads)))

    def step(self, live, actions, observations, returns, alive, terminated) -> None:
        """Step every environment in `live` once with its row of `actions`; write its
        observation, add its reward, and mark it ended (and `terminated`, for a fall)."""
        def work(indices):
            for i in indices:
                observation, reward, fell, cut, _ = self.envs[i].step(actions[i])
                returns[i] += reward
                observations[i] = observation
                if fell or cut:  # cut: the environment truncated the episode itself
                    alive[i] = False
                    terminated[i] = fell

        self._in_slices(live, work)


_LOCOMOTION = {"gymnasium.envs.mujoco.hopper_v5": "HopperEnv",
               "gymnasium.envs.mujoco.walker2d_v5": "Walker2dEnv"}
"""The environments whose `step` `LocomotionStepper` computes: module and class, exactly
(a subclass may step differently)."""


class LocomotionStepper(GymStepper):
    """Hopper-v5 and Walker2d-v5 stepped as their `step` does, with the Python after
    `mj_step` done for all live environments at once:

    - x_velocity = (x after - x before) / dt;
    - healthy: z and the torso angle inside their ranges (Hopper: and every entry of
      (qpos, qvel) past the first two inside its range);
    - reward = (w_forward x_velocity + healthy w_healthy) - w_ctrl sum(u^2);
    - observation = (qpos without x, clip(qvel, -10, 10)); a fall: not healthy.

    `mj_rnePostConstraint`, which gymnasium calls after each step, is left out: it fills
    force fields (cacc, cfrc) that neither the next step, the observation nor the reward reads.
    """

    def __init__(self, envs: list, threads: int | None = None):
        super().__init__(envs, threads)
        env = envs[0]
        self.hopper = type(env).__name__ == "HopperEnv"
        self.frame_skip, self.dt = int(env.frame_skip), env.dt
        self.forward, self.healthy_reward = env._forward_reward_weight, env._healthy_reward
        self.ctrl_weight = env._ctrl_cost_weight
        self.z_range, self.angle_range = env._healthy_z_range, env._healthy_angle_range
        self.state_range = env._healthy_state_range if self.hopper else None
        self.terminate = bool(env._terminate_when_unhealthy)
        self.skip_x = bool(env._exclude_current_positions_from_observation)
        nq, nv = env.model.nq, env.model.nv
        self.before = np.zeros(len(envs))
        self.qpos, self.qvel = np.zeros((len(envs), nq)), np.zeros((len(envs), nv))

    @staticmethod
    def fits(envs: list) -> bool:
        """Whether these environments are unmodified Hopper-v5 or Walker2d-v5 ones."""
        kind = type(envs[0]) if envs else None
        return kind is not None and _LOCOMOTION.get(kind.__module__) == kind.__name__ and all(
            type(env) is kind for env in envs)

    def step(self, live, actions, observations, returns, alive, terminated) -> None:
        import mujoco

        def work(indices):
            for i in indices:
                env = self.envs[i]
                data = env.data
                self.before[i] = data.qpos[0]
                data.ctrl[:] = actions[i]
                mujoco.mj_step(env.model, data, nstep=self.frame_skip)
                self.qpos[i], self.qvel[i] = data.qpos, data.qvel

        self._in_slices(live, work)
        qpos, qvel = self.qpos[live], self.qvel[live]
        x_velocity = (qpos[:, 0] - self.before[live]) / self.dt
        z, angle = qpos[:, 1], qpos[:, 2]
        healthy = ((self.z_range[0] < z) & (z < self.z_range[1])
                   & (self.angle_range[0] < angle) & (angle < self.angle_range[1]))
        if self.state_range is not None:
            state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
            healthy &= np.all((self.state_range[0] < state) & (state < self.state_range[1]),
                              axis=1)
        rewards = self.forward * x_velocity + healthy * self.healthy_reward
        controls = actions[live]
        returns[live] += rewards - self.ctrl_weight * np.sum(np.square(controls), axis=1)
        position = qpos[:, 1:] if self.skip_x else qpos
        observations[live] = np.concatenate([position, np.clip(qvel, -10, 10)], axis=1)
        fell = live[~healthy] if self.terminate else live[:0]
        alive[fell] = False
        terminated[fell] = True


def stepper_for(envs: list, threads: int | None = None) -> GymStepper:
    """The stepper for these environments: `LocomotionStepper` for Hopper-v5 and
    Walker2d-v5, else each environment's own `step` (`GymStepper`)."""
    if LocomotionStepper.fits(envs):
        return LocomotionStepper(envs, threads)
    return GymStepper(envs, threads)
