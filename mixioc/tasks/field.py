"""The mixed-quality imitation literature's protocols on a gymnasium task (issue 32): a few
labelled expert episodes and a larger supplement of other episodes, which every method at one
seed sees as the same pairs.

At a sweep's N = K (here N counts the labelled episodes, not pairs) and share f, one seed's
draw is K clean expert episodes labelled optimal, and a supplement of `ratio` x K episodes,
of which round(ratio K f) are sub-optimal:

- `pool` (DemoDICE's and DWBC's second setting): the supplement's sub-optimal episodes are
  uniformly random ones, labelled sub-optimal, each counted as `random_length` pairs (whole
  random episodes in order, the last cut to fit, so that every seed's draw has one size);
  its other episodes are further clean expert episodes, unlabelled.
- `noisy-expert` (ISW-BC's, as its official code builds it): the supplement's sub-optimal
  episodes are clean expert episodes whose demonstrated controls are replaced by uniformly
  random ones (the states stay the expert's; the executed control, which the dynamics learn
  from, stays the expert's own), labelled sub-optimal; its other episodes are clean expert
  episodes, unlabelled. The official code's supplement is 5 such episodes and 10 clean ones
  per labelled one: `ratio` 15, f = 1/3.
- `subsampled` (GAIL's and ValueDICE's sparse expert data on top of `pool`): the pool's draw
  with every expert episode, labelled or not, kept at every `subsample`-th pair from a random
  offset; the random episodes stay whole. The pairs kept are real transitions, so the
  dynamics still learn from each.

Who reads which labels: IOCfDMQ's hinge reads the labelled sub-optimal pairs and skips the
unlabelled ones, which reach it through the dynamics only; IOCfOD's value network and BC read
the K labelled episodes alone (IOCfOD's dynamics every transition); DWBC's and ISW-BC's
discriminators read every pair not labelled optimal as unlabelled (they have no other
label); BC-all reads every pair as optimal. Each seed's episodes are its own: the expert
episodes E_0, E_1, ... of its pool (the first K labelled, the next ones the supplement's) and
its random episodes R_0, R_1, ...; a larger K's labelled episodes hold a smaller K's (the
subsampling offsets and the random controls are drawn per K).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.tasks.episodes import flatten, jax_policy, run_episodes
from mixioc.tasks.gym import GymTask
from mixioc.tasks.pools import SeedPool, expert_pairs, pool_seeds

PROTOCOLS = ("pool", "noisy-expert", "subsampled")
"""The field's protocols (the module doc)."""

SHARES = {"pool": 0.8, "noisy-expert": 1.0 / 3.0, "subsampled": 0.8}
"""Each protocol's default sub-optimal share of the supplement's episodes: four random
episodes in five for the pools (their pairs still 93% the expert's, since a random episode
falls within tens of steps), and ISW-BC's 5 of 15."""

RATIOS = {"pool": 10, "noisy-expert": 15, "subsampled": 10}
"""Supplement episodes per labelled one: the issue's ten times as many; ISW-BC's 5 + 10."""


@dataclasses.dataclass(frozen=True)
class FieldTask(GymTask):
    """A `GymTask` run on one of the field's protocols (the module doc): N counts the
    labelled clean expert episodes K, the sweep's share the supplement's sub-optimal
    episodes."""

    kind: str = "pool"
    """'pool', 'noisy-expert' or 'subsampled'."""
    ratio: int = 10
    """Supplement episodes per labelled episode."""
    subsample: int = 20
    """`subsampled`: every expert episode keeps one pair in this many."""
    random_length: int = 20
    """Pairs a random episode counts for: the supplement's random episodes are whole ones, in
    order, until they hold this many pairs per episode named (the last one cut to fit,
    keeping its fall), so that every seed's draw has one size and the seeds' fits stack into
    one program (Hopper's and Walker2d's random episodes last 21 to 23 steps on average)."""

    metrics = ("policy_error", "fit_g_error")
    """Beside the policy error at held-out expert states, each fit's own G against the
    simulator's there (`dynamics_table.control_matrix_error`)."""

    def __post_init__(self):
        super().__post_init__()
        if self.kind not in PROTOCOLS:
            raise MixiocError(f"protocol must be one of {', '.join(PROTOCOLS)}, not "
                              f"{self.kind!r}")
        for name in ("ratio", "subsample", "random_length"):
            if int(getattr(self, name)) < 1:
                raise MixiocError(f"{name} must be a positive integer, got "
                                  f"{getattr(self, name)}")

    @property
    def title(self) -> str:
        what = {"pool": "a pool of expert and random episodes",
                "noisy-expert": "expert episodes, some with random controls",
                "subsampled": f"a pool, expert episodes kept one pair in {self.subsample}"}
        return (f"{self.name}: learned dynamics, N = K labelled expert episodes and "
                f"{self.ratio} K of {what[self.kind]}")

    # --- the pools -----------------------------------------------------------------------

    def _pool_digest(self, seed: int | None) -> str:
        # A seed's pools are clean expert episodes and whole random ones, whatever the
        # protocol: the protocols draw differently from the same episodes.
        return "field-" + super()._pool_digest(seed)

    def make_pool(self, expert, seed: int) -> SeedPool:
        """Seed `seed`'s `expert_episodes` clean expert episodes and `fall_episodes` whole
        uniformly random episodes, from its own reset seeds (`pool_seeds`)."""
        optimal = expert_pairs(self.env_id, jax_policy(expert),
                               pool_seeds("optimal", seed, self.expert_episodes))
        seeds = np.asarray(pool_seeds("suboptimal", seed, self.fall_episodes))
        random = run_episodes(self.env_id, None, seeds, record=True, random_key=7)
        return SeedPool(optimal, flatten(random, seeds, optimal=False))

    def needed(self, k: int, fraction: float) -> tuple[int, int]:
        """(expert episodes, random pairs) of the draw at K = `k` and share `fraction`: the K
        labelled and the supplement's expert episodes, and its random episodes' pairs."""
        supplement = self.ratio * int(k)
        bad = int(round(supplement * float(fraction)))
        if self.kind == "noisy-expert":
            return int(k) + supplement, 0
        return int(k) + supplement - bad, bad * self.random_length

    def check_pairs(self, data, needs) -> None:
        for seed, pool in data["pools"].seeds.items():
            for k, f in needs:
                _check(pool, self, int(k), float(f), f" of seed {seed}")

    # --- one seed's draw -----------------------------------------------------------------

    def demonstrations(self, data, fraction, n_pairs, seed) -> Demonstrations:
        return field_draw(data["pools"].of(seed), self, int(n_pairs), float(fraction),
                          int(seed))


def _episodes(pool: Demonstrations, ids) -> Demonstrations | None:
    """The pairs of the episodes `ids` of `pool`, or None for no episode."""
    if len(ids) == 0:
        return None
    return pool.subset(np.flatnonzero(np.isin(pool.episode_ids, np.asarray(ids))))


def _relabelled(task: FieldTask, episodes: Demonstrations | None, rng) -> Demonstrations | None:
    """`noisy-expert`'s sub-optimal pairs: the expert's states and transitions with uniformly
    random demonstrated controls; what was executed, which the dynamics learn from, stays."""
    if episodes is None:
        return None
    if task.control_bounds is None:
        raise MixiocError(f"{task.name}: noisy-expert draws its random controls from the "
                          "action box, and this environment's is unbounded")
    low, high = task.control_bounds
    executed = (episodes.controls if episodes.executed_controls is None
                else episodes.executed_controls)
    return Demonstrations(episodes.states, rng.uniform(low, high, size=episodes.controls.shape),
                          np.zeros(episodes.n, bool), episode_ids=episodes.episode_ids,
                          next_states=episodes.next_states, executed_controls=executed)


def _thinned(demos: Demonstrations, every: int, rng) -> Demonstrations:
    """Each episode's pairs from a random offset in [0, every), one in `every`."""
    rows = []
    for episode in np.unique(demos.episode_ids):
        mine = np.flatnonzero(demos.episode_ids == episode)
        rows.append(mine[int(rng.integers(0, min(every, len(mine)))):: every])
    return demos.subset(np.concatenate(rows))


def _check(pool: SeedPool, task: FieldTask, k: int, fraction: float, whose: str = "") -> None:
    expert, pairs = task.needed(k, fraction)
    have = len(np.unique(pool.optimal.episode_ids)), pool.suboptimal.n
    if k < 1 or expert > have[0] or pairs > have[1]:
        raise MixiocError(f"{task.kind} at K={k} and {fraction:.0%} sub-optimal takes "
                          f"{expert} expert episodes and {pairs} random pairs; the pools{whose} "
                          f"hold {have[0]} and {have[1]} (raise expert_episodes / "
                          "fall_episodes)")


def _random_pairs(pool: Demonstrations, count: int) -> Demonstrations:
    """Whole episodes of `pool` in order until they hold `count` pairs, the last one cut to
    fit keeping its end (its fall)."""
    rows: list[int] = []
    for episode in np.unique(pool.episode_ids):
        mine = np.flatnonzero(pool.episode_ids == episode)
        rows.extend(mine[-(count - len(rows)):])
        if len(rows) >= count:
            break
    return pool.subset(np.asarray(rows))


def field_draw(pool: SeedPool, task: FieldTask, k: int, fraction: float,
               seed: int) -> Demonstrations:
    """One seed's pairs at K = `k` and share `fraction` (the module doc), in the order
    labelled, unlabelled, sub-optimal: a pure function of (the pool, the task's protocol, K,
    f, seed)."""
    _check(pool, task, k, fraction)
    expert_ids = np.unique(pool.optimal.episode_ids)
    rng = np.random.default_rng([k, seed, int(round(1000 * fraction))])
    supplement = task.ratio * k
    bad = int(round(supplement * fraction))
    labelled = _episodes(pool.optimal, expert_ids[:k])
    clean = _episodes(pool.optimal, expert_ids[k:k + supplement - bad])
    if task.kind == "noisy-expert":
        bad_pairs = _relabelled(task, _episodes(pool.optimal, expert_ids[
            k + supplement - bad:k + supplement]), rng)
    else:
        bad_pairs = (_random_pairs(pool.suboptimal, bad * task.random_length) if bad
                     else None)
        if task.kind == "subsampled":
            labelled = _thinned(labelled, task.subsample, rng)
            clean = None if clean is None else _thinned(clean, task.subsample, rng)
    if clean is not None:
        clean = dataclasses.replace(clean, optimal=np.zeros(clean.n, bool),
                                    unlabelled=np.ones(clean.n, bool))
    parts = [part for part in (labelled, clean, bad_pairs) if part is not None]
    metadata = {"protocol": task.kind, "K": k, "share": fraction,
                "labelled_episodes": expert_ids[:k].tolist()}
    return Demonstrations.concatenate(parts, metadata=metadata)


def field_task(base: GymTask, protocol: str, name: str | None = None,
               largest_k: int = 10) -> FieldTask:
    """`base` (its expert, R, tau) on a field `protocol`, its pools holding K up to
    `largest_k` at every share (`RATIOS`)."""
    if protocol not in PROTOCOLS:
        raise MixiocError(f"protocol must be one of {', '.join(PROTOCOLS)}, not {protocol!r}")
    ratio = RATIOS[protocol]
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(GymTask)}
    fields.update(task_name=name or f"{base.name}-{protocol}", kind=protocol, ratio=ratio,
                  expert_episodes=largest_k * (1 + ratio), fall_episodes=2 * largest_k * ratio,
                  coverage_noise=0.0, fall_noise=None, settings_of=name or
                  f"{base.name}-{protocol}", sweep=())
    return FieldTask(**fields)
