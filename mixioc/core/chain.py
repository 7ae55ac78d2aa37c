"""Many fits' policies called as one, and their returns: all that running episodes needs of
the fits (the tasks' batched rollouts import this, never the fitting code in
`mixioc.core.batched`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def episode_returns(rewards: jax.Array, count: int) -> np.ndarray:
    """Per-model returns (count, E) from rollout rewards (count * E, T)."""
    return np.asarray(rewards.sum(axis=1)).reshape(count, -1)


def policy_count(policy) -> int:
    """How many fits a policy holds: a `StackedPolicy`'s count, 1 for any other."""
    return getattr(policy, "count", 1)


class PolicyChain(eqx.Module):
    """Several stacks (or single policies) called as one policy: each takes its share of the
    states, in order (every fit sees the same number of states)."""

    stacks: tuple

    def __call__(self, states):
        per_model = states.shape[0] // sum(policy_count(p) for p in self.stacks)
        parts, start = [], 0
        for p in self.stacks:
            stop = start + policy_count(p) * per_model
            parts.append(p(states[start:stop]))
            start = stop
        return jnp.concatenate(parts)
