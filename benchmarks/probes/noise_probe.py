"""How much action noise does each shipped expert stand? The coverage protocol's levels.

For each task and noise level (a fraction of the action box's half-width), runs the expert
with Gaussian action noise on 10 episodes (reset seeds 500-509, no sweep or test seed) and
prints the mean episode length, how many fell and the mean return.

    .venv/bin/python benchmarks/probes/noise_probe.py [TASK ...]
"""

from __future__ import annotations

import sys

from mixioc.tasks import get_task, gym

LEVELS = {"inverted-pendulum": (0.1, 0.3, 0.5, 1.0),
          "inverted-double-pendulum": (0.1, 0.15, 0.2, 0.3, 0.5),
          "hopper": (0.1, 0.3, 1.0), "walker2d": (0.1, 0.3, 1.0)}
EPISODES = 10


def main(tasks) -> None:
    print("| task | noise | episode length | fell | return |")
    print("|---|---|---|---|---|")
    for name in tasks:
        task = get_task(name)
        expert = gym.jax_policy(task.load_expert())
        low, high = task.control_bounds
        for level in LEVELS.get(name, (0.1, 0.3, 1.0)):
            run = gym.run_episodes(task.env_id, expert, range(500, 500 + EPISODES),
                                   action_noise=level * (high - low) / 2)
            print(f"| {name} | {level:g} | {run.lengths.mean():.0f} | "
                  f"{run.terminated.sum()} of {EPISODES} | {run.returns.mean():.0f} |")


if __name__ == "__main__":
    main(sys.argv[1:] or list(LEVELS))
