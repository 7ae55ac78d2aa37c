"""The paper's demonstrations on any gymnasium environment, and the pools a sweep draws from.

Every demonstration seed has pools of its own episodes (`pool_seeds`): the expert's (optimal
pairs) and the falls of random episodes (sub-optimal ones, the last `SEGMENT` pairs of each).
`draw` takes a training set of N pairs at a sub-optimal share from one seed's pools, with
common random numbers across shares. Pool files are kept in a sweep's folder, stamped with
what they were made from.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text
from mixioc.tasks.episodes import Episodes, flatten, run_episodes

POOL_SEEDS = {"optimal": 1_000_000_000, "suboptimal": 2_000_000_000,
              "test_optimal": 3_000_000_000, "test_suboptimal": 4_000_000_000}
"""Episodes that make demonstrations reset with seeds from these bases, one range per pool:
a demonstration seed s owns POOL_SEEDS[pool] + s * POOL_STRIDE + (0, 1, ...), so no two
demonstration seeds, and no demonstration and a test or validation episode, share an episode."""
POOL_STRIDE = 100_000
"""Episodes a pool of one demonstration seed may hold."""
MAX_DEMONSTRATION_SEED = (POOL_SEEDS["suboptimal"] - POOL_SEEDS["optimal"]) // POOL_STRIDE - 1
"""The largest demonstration seed whose episodes stay in their own range."""
SEGMENT = 5
"""Sub-optimal demonstrations keep the last SEGMENT pairs of each random episode that fell."""


# --- the paper's protocol on any environment -------------------------------------------------

def expert_pairs(env_id: str, policy, seeds, noise=0.0) -> Demonstrations:
    """Every (x_t, u_t, x_{t+1}) of the expert's episodes (one per seed), labelled optimal.

    With `noise` (a standard deviation, or one per control dimension) the environment is driven
    by the expert's control plus Gaussian noise, as in DART: the episodes wander off the
    expert's narrow path (and may fall), each visited state is labelled with the expert's own,
    clean control, and the executed one is kept as `executed_controls` for the dynamics."""
    episodes = run_episodes(env_id, policy, seeds, record=True, action_noise=noise)
    return flatten(episodes, np.asarray(list(seeds)), optimal=True)


def fall_segments(env_id: str, seeds, keep: int = SEGMENT, max_steps: int | None = None,
                  policy=None, noise=0.0) -> Demonstrations:
    """The last `keep` pairs of every episode that ended in a fall (terminated, not
    truncated), the final, fallen state included as the last x_{t+1}; labelled sub-optimal.
    The episodes are uniformly random (the paper's), or with `policy` that policy's plus
    Gaussian action noise `noise`, labelled with the executed (noisy) control that led to the
    fall. Episodes shorter than `keep` give all their pairs; episodes that survive to the time
    limit give none."""
    seeds = np.asarray(list(seeds))
    episodes = run_episodes(env_id, policy, seeds, max_steps, record=True, random_key=7,
                            action_noise=noise)
    fell = episodes.terminated
    who = "random" if policy is None else "noisy expert"
    if not fell.any():
        raise MixiocError(f"none of {len(seeds)} {who} episodes of {env_id} ended before the "
                          "time limit, so there are no falls to take sub-optimal pairs from")
    chosen = Episodes(*(None if a is None else a[fell] for a in episodes))
    chosen = chosen._replace(clean_controls=None)  # the executed control is the demonstrated
    return flatten(chosen, seeds[fell], optimal=False,
                   keep=lambda length: (max(0, length - keep), length))


@dataclasses.dataclass(frozen=True)
class SeedPool:
    """The pools one demonstration seed draws its training pairs from, from episodes no other
    seed uses."""

    optimal: Demonstrations
    suboptimal: Demonstrations


@dataclasses.dataclass(frozen=True)
class DataPools:
    """A gymnasium sweep's pools: one `SeedPool` per demonstration seed, and the held-out
    test pairs that no seed trains on."""

    seeds: dict[int, SeedPool]
    test_optimal: Demonstrations
    test_suboptimal: Demonstrations

    def of(self, seed: int) -> SeedPool:
        """The pool of demonstration seed `seed`."""
        if int(seed) not in self.seeds:
            raise MixiocError(f"no pool was made for demonstration seed {seed} (made for "
                              f"{sorted(self.seeds)}); pass it to prepare(seeds=...)")
        return self.seeds[int(seed)]


def pool_seeds(pool: str, seed: int, count: int) -> range:
    """The reset seeds of `count` episodes of a pool ('optimal', 'suboptimal',
    'test_optimal', 'test_suboptimal') for demonstration seed `seed` (0 for the test pools)."""
    if not 0 <= int(seed) <= MAX_DEMONSTRATION_SEED:
        raise MixiocError(f"demonstration seeds lie in [0, {MAX_DEMONSTRATION_SEED}], got {seed}")
    if not 1 <= int(count) <= POOL_STRIDE:
        raise MixiocError(f"a pool holds 1 to {POOL_STRIDE} episodes, got {count}")
    first = POOL_SEEDS[pool] + int(seed) * POOL_STRIDE
    return range(first, first + int(count))


def _split(n_pairs: int, fraction: float) -> tuple[int, int]:
    """(sub-optimal, optimal) pair counts of N pairs at a sub-optimal share."""
    n_sub = int(round(n_pairs * fraction))
    return n_sub, n_pairs - n_sub


def draw(pool: SeedPool, n_pairs: int, fraction: float, seed: int,
         sampling: str = "consecutive", added: bool = False) -> Demonstrations:
    """N pairs, round(N * fraction) of them sub-optimal, with common random numbers: at one
    (N, seed) every share starts from the same N optimal pairs, and a share f keeps the first
    N (1 - f) of them and adds N f sub-optimal ones, so IOCfOD's N optimal pairs (f = 0) hold
    every mix's optimal pairs, and a larger share's sub-optimal pairs hold a smaller one's.
    With `added` (the user mixes) every share keeps all N optimal pairs and adds
    round(N f / (1 - f)) sub-optimal ones, so that f is still their share of the pairs.

    The N optimal pairs, with `sampling="consecutive"` (the paper's setting, whose
    time-correlated expert pairs are what mixing is said to help), are N consecutive pairs of
    the expert's episodes (laid end to end) from a random start; with "uniform" they are drawn
    without replacement from the whole pool (in random order; a share keeps the first ones).
    Sub-optimal pairs come as whole fall segments in a random order, the last one trimmed to
    fit (keeping its fall).
    """
    n_sub, n_opt = _split(n_pairs, fraction)
    if added:
        n_sub, n_opt = int(round(n_pairs * fraction / (1.0 - fraction))), int(n_pairs)
    if n_opt == 0:
        raise MixiocError(f"N={n_pairs} at {fraction:.0%} sub-optimal leaves no optimal pair")
    if n_pairs > pool.optimal.n or n_sub > pool.suboptimal.n:
        raise MixiocError(f"N={n_pairs} at {fraction:.0%} sub-optimal needs {n_pairs} optimal "
                          f"(the draw every share starts from) and {n_sub} sub-optimal pairs; "
                          f"the pools hold {pool.optimal.n} and {pool.suboptimal.n} (raise "
                          f"expert_episodes / fall_episodes)")
    rng = np.random.default_rng([int(n_pairs), int(seed)])
    if sampling == "consecutive":
        start = int(rng.integers(0, pool.optimal.n - n_pairs + 1))
        optimal = pool.optimal.subset(np.arange(start, start + n_opt))
    elif sampling == "uniform":
        chosen = rng.permutation(pool.optimal.n)[:n_pairs]
        optimal = pool.optimal.subset(np.sort(chosen[:n_opt]))
    else:
        raise MixiocError(f"sampling must be 'consecutive' or 'uniform', not {sampling!r}")
    order = rng.permutation(np.unique(pool.suboptimal.episode_ids))
    if n_sub == 0:
        return optimal
    rows: list[int] = []
    for episode in order:
        segment = np.flatnonzero(pool.suboptimal.episode_ids == episode)
        rows.extend(segment[-(n_sub - len(rows)):])  # a segment cut to fit keeps its end
        if len(rows) >= n_sub:
            break
    suboptimal = pool.suboptimal.subset(np.asarray(rows))
    falls = sorted(int(e) for e in np.unique(suboptimal.episode_ids))
    executed = None  # with the coverage protocol the optimal pairs' executed controls differ
    if optimal.executed_controls is not None or suboptimal.executed_controls is not None:
        executed = np.concatenate([d.controls if d.executed_controls is None
                                   else d.executed_controls for d in (optimal, suboptimal)])
    return Demonstrations(
        np.concatenate([optimal.states, suboptimal.states]),
        np.concatenate([optimal.controls, suboptimal.controls]),
        np.concatenate([optimal.optimal, suboptimal.optimal]),
        episode_ids=np.concatenate([optimal.episode_ids, suboptimal.episode_ids]),
        next_states=np.concatenate([optimal.next_states, suboptimal.next_states]),
        metadata={"terminated_episodes": falls}, executed_controls=executed)


POOL_KINDS = ("optimal", "suboptimal")
"""The pools kept per demonstration seed, and the two kinds of held-out test pairs."""


def _load_pools(work: Path | None, name: str, digest: str) -> dict | None:
    """The pool files `work/pools-NAME/KIND.npz` of both kinds if their stamp says `digest`,
    else None."""
    if work is None:
        return None
    folder = work / f"pools-{name}"
    stamp = folder / "made.json"
    if not (stamp.is_file() and stamp.read_text().strip() == digest):
        return None
    try:
        return {kind: Demonstrations.load(folder / f"{kind}.npz") for kind in POOL_KINDS}
    except MixiocError:
        return None  # a damaged pool is remade


def _save_pools(work: Path | None, name: str, pools: dict, digest: str) -> None:
    if work is None:
        return
    folder = work / f"pools-{name}"
    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / "made.json"
    # The stamp goes first and comes back last: a crash in between leaves pools that are
    # remade, never a stamp over a mixture of old and new pool files.
    stamp.unlink(missing_ok=True)
    for kind, pool in pools.items():
        pool.save(folder / f"{kind}.npz")
    atomic_write_text(stamp, digest + "\n")


POOL_VERSION = 3
"""Bumped whenever the way pools are made changes, so old pool files are remade."""
