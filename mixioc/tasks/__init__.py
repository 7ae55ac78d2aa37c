"""Tasks: simulators, experts and demonstration generators for the paper's experiments."""

from mixioc.tasks.pendulum import (
    Rollout,
    default_cache_dir,
    evaluate,
    evaluate_random,
    make_demonstrations,
    rollout,
    sample_start_states,
    solve_expert,
    state_reward,
    step,
    zero_policy,
)

__all__ = [
    "Rollout",
    "default_cache_dir",
    "evaluate",
    "evaluate_random",
    "make_demonstrations",
    "rollout",
    "sample_start_states",
    "solve_expert",
    "state_reward",
    "step",
    "zero_policy",
]
