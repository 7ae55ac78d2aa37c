"""The mixed data a user records (issue 30): a noisy expert's episodes labelled optimal, and on
top of them whole sub-optimal episodes, random-policy ones or a noisier expert's.

The paper's protocol (`GymTask`) makes a share f of N pairs by replacing N f of the expert's
pairs with the last pairs of falls, and runs IOCfOD and BC on N optimal pairs alone. A user
has no such choice: the good episodes they recorded are all they have, the bad ones come on
top, and every method is pointed at the same files. So here N counts the optimal pairs, a
share f adds round(N f / (1 - f)) sub-optimal pairs of whole episodes to the same N, and the
sweep runs IOCfOD at every share on IOCfDMQ's own draw (`SweepConfig.shared_draws`): its value
network reads D+ only, its dynamics every transition, so IOCfDMQ minus IOCfOD at a share is
what the labels add, and IOCfOD at a share minus IOCfOD at 0 is what the sub-optimal
transitions add through the dynamics. Fits run on the library's defaults (as `mixioc fit
--env` does), not on the settings the paper-protocol sweeps were recorded with.
"""

from __future__ import annotations

import dataclasses

from mixioc.core.errors import MixiocError
from mixioc.tasks.gym import GymTask
from mixioc.tasks.pools import draw

WHOLE_EPISODES = 100_000
"""A segment no episode reaches: every pair of an episode that fell is kept."""


@dataclasses.dataclass(frozen=True)
class MixedTask(GymTask):
    """A `GymTask` whose shares add sub-optimal episodes to a fixed set of optimal pairs (the
    module doc); its sub-optimal pools hold whole episodes that fell (`segment`)."""

    metrics = ("policy_error", "fit_g_error")
    """Beside the policy error at held-out expert states, each fit's own G (the joint fit's
    refined one) against the simulator's there (`dynamics_table.control_matrix_error`)."""

    @property
    def title(self) -> str:
        added = ("whole random episodes" if self.fall_noise is None
                 else f"whole episodes of the expert at noise {self.fall_noise:g}")
        return (f"{self.name}: learned dynamics, N pairs of the expert at noise "
                f"{self.coverage_noise:g} and {added} added")

    def demonstrations(self, data, fraction, n_pairs, seed):
        return draw(data["pools"].of(seed), n_pairs, fraction, seed, self.sampling, added=True)

    def check_pairs(self, data, needs) -> None:
        for seed, pool in data["pools"].seeds.items():
            for n, f in needs:
                n_sub = int(round(n * f / (1.0 - f)))
                if n > pool.optimal.n or n_sub > pool.suboptimal.n:
                    raise MixiocError(
                        f"{n} optimal pairs at {f:.0%} sub-optimal need {n_sub} sub-optimal "
                        f"pairs on top; the pools of seed {seed} hold {pool.optimal.n} and "
                        f"{pool.suboptimal.n} (raise expert_episodes / fall_episodes)")


def mixed_task(base: GymTask, name: str, noise: float, expert_episodes: int,
               fall_noise=None, fall_episodes: int = 400) -> MixedTask:
    """`base` with the coverage protocol's noisy expert (action `noise` of the half-width,
    labelled with its clean control) for the optimal pairs, and whole episodes that fell for
    the sub-optimal ones: random-policy episodes (`fall_noise` None), or the expert's driven
    with `fall_noise` of the half-width."""
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(GymTask)}
    fields.update(task_name=name, coverage_noise=noise, fall_noise=fall_noise,
                  expert_episodes=expert_episodes, fall_episodes=fall_episodes,
                  segment=WHOLE_EPISODES, settings_of=name, sweep=())
    return MixedTask(**fields)
