"""Where a MuJoCo test episode's time goes: gymnasium's step against the bare physics under it.

A sweep's test episodes are stepped one environment at a time in Python. Batching them (for
example with `mujoco.rollout`) removes only the wrapper's share of a step; the physics share
can at best be spread over the machine's cores. This prints both shares per environment, so
that the choice between batching and fewer test episodes is made on numbers.

    .venv/bin/python benchmarks/mujoco_step_cost.py [ENV_ID ...]
        (default: Hopper-v5 Walker2d-v5 InvertedPendulum-v5 InvertedDoublePendulum-v5)

Each environment steps STEPS times with small random actions (reset on a fall); the bare
physics is `mujoco.mj_step` frame_skip times on the same model and data, replaying the same
actions and resets.
"""

from __future__ import annotations

import sys
import time

import gymnasium as gym
import mujoco
import numpy as np

STEPS = 3000
ENVS = ("Hopper-v5", "Walker2d-v5", "InvertedPendulum-v5", "InvertedDoublePendulum-v5")


def step_costs(env_id: str, steps: int = STEPS) -> tuple[float, float]:
    """(gymnasium step, bare physics) in microseconds per control step, on one trajectory:
    the bare loop replays the gymnasium loop's actions and resets, so both step the same
    states; resets are not timed."""
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(steps, len(low))) * 0.1
    resets, wrapped = [], 0.0
    env.reset(seed=0)
    for i in range(steps):
        started = time.perf_counter()
        _, _, fell, cut, _ = env.step(actions[i])
        wrapped += time.perf_counter() - started
        if fell or cut:
            resets.append(i)
            env.reset(seed=i)
    model, data = env.unwrapped.model, env.unwrapped.data
    skip = env.unwrapped.frame_skip
    bare, due = 0.0, set(resets)
    env.reset(seed=0)
    for i in range(steps):
        started = time.perf_counter()
        data.ctrl[:] = actions[i]
        for _ in range(skip):
            mujoco.mj_step(model, data)
        bare += time.perf_counter() - started
        if i in due:
            env.reset(seed=i)
    env.close()
    return 1e6 * wrapped / steps, 1e6 * bare / steps


def main(env_ids=ENVS) -> None:
    print("| environment | gymnasium step (us) | bare physics (us) | physics share |")
    print("|---|---|---|---|")
    for env_id in env_ids:
        wrapped, bare = step_costs(env_id)
        print(f"| {env_id} | {wrapped:.1f} | {bare:.1f} | {bare / wrapped:.2f} |")


if __name__ == "__main__":
    main(tuple(sys.argv[1:]) or ENVS)
