"""Any gymnasium environment with Box observation and action spaces, as a mixioc task.

Its dynamics are not known to mixioc: a method that needs G learns it from the demonstrations'
transitions with the paper's dynamic network. `GymTask` makes a sweep task of an environment
with an expert (the paper's protocol: optimal pairs from the expert's episodes, sub-optimal ones
the last pairs of random episodes that fell). The MuJoCo tasks (`mixioc.tasks.mujoco`: four
environments and their protocols' variants) are configured instances, and fill `SIMULATOR_G`.

The episode runner (`mixioc.tasks.episodes`) and the pools (`mixioc.tasks.pools`) were part of
this module; every public name it defined is imported here too, as the same object, so
`mixioc.tasks.gym.run_episodes` and the others keep working. To patch one (in a test or a
benchmark), patch it where it now lives.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from mixioc.core.chain import PolicyChain, policy_count
from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.tasks import actors
from mixioc.tasks.base import Task
from mixioc.tasks.episodes import (  # noqa: F401 - the names this module used to hold
    DEFAULT_STEPS,
    SPLIT_SEEDS,
    TEST_SEED,
    VALIDATION_SEED,
    EnvSpec,
    Episodes,
    as_jax_policy,
    check_environment,
    env_spec,
    environments,
    evaluate,
    flatten,
    jax_policy,
    load_function,
    make_env,
    record_episodes,
    run_episodes,
)
from mixioc.tasks.pools import (  # noqa: F401 - the same
    MAX_DEMONSTRATION_SEED,
    POOL_KINDS,
    POOL_SEEDS,
    POOL_STRIDE,
    POOL_VERSION,
    SEGMENT,
    DataPools,
    SeedPool,
    _load_pools,
    _save_pools,
    _split,
    draw,
    expert_pairs,
    fall_segments,
    pool_seeds,
)
from mixioc.tasks.stepping import available_cpus

SIMULATOR_G: dict[str, Callable] = {}
"""The hook for a simulator's own one-step G: per environment id, a function (task, states,
controls) -> dx_{t+1}/du, (n, d_x, d_u), against which a learned G is measured
(`GymTask.true_control_matrix`). `mixioc.tasks.mujoco` fills it for the MuJoCo environments
whose state their observation gives back; a user may add their own simulator's."""


@dataclasses.dataclass(frozen=True)
class GymTask(Task):
    """A gymnasium environment as a sweep task (the paper's Sec. V-B protocol).

    The expert's episodes give the optimal pairs, the last `segment` pairs of random episodes
    that fell give the sub-optimal ones; every demonstration seed has pools of its own
    episodes, and test pairs of both kinds come from episodes no seed uses. The dynamics are
    learned per data set.
    """

    env_id: str
    """A gymnasium id (or 'module:Env-v0', importing the module that registers it)."""
    task_name: str | None = None
    """Its name in tables and runs (default: the env id)."""
    expert: str | None = None
    """The expert: the name of an actor shipped in mixioc/tasks/experts, an expert actor
    file (.npz), or a JAX function 'FILE.py:NAME' / 'MODULE:NAME' mapping states (n, d_x) to
    controls (n, d_u). None: a task for recording and fitting only, not for sweeps."""
    cost: tuple[tuple[float, ...], ...] | None = None
    """R; default the identity (its scale is absorbed by V)."""
    discount_time: float | None = None
    """tau; default the time constant of a per-step discount of 0.99, -dt / log 0.99."""
    expert_episodes: int = 12
    """Expert episodes in each demonstration seed's optimal pool."""
    fall_episodes: int = 1200
    """Random episodes for each seed's sub-optimal pool (those that fall give `segment`
    pairs)."""
    test_pairs: int = 100
    """Held-out optimal and held-out sub-optimal pairs (policy error, dynamics error)."""
    sampling: str = "consecutive"
    """How optimal training pairs are drawn from the pool (see `draw`)."""
    segment: int = SEGMENT
    """Sub-optimal pairs kept from the end of each random episode that fell."""
    coverage_noise: float = 0.0
    """The coverage protocol (0: the paper's clean expert episodes): the optimal pools' expert
    episodes are driven with Gaussian action noise of this standard deviation, as a fraction
    of the action box's half-width (DART), each state labelled with the expert's clean
    control; the dynamics learn from the executed ones."""
    fall_noise: float | None = None
    """Where sub-optimal pairs come from: None, the last `segment` pairs of uniformly random
    episodes that fell (the paper's); a number, those of the expert's episodes driven with
    this much action noise (a fraction of the half-width) that fell, near the expert's path,
    labelled with the executed control."""
    settings_of: str | None = None
    """The task whose recorded search choices this one uses (default its own name): a
    protocol variant keeps its base task's hyper-parameters."""
    sweep: tuple[tuple[str, Any], ...] = ()
    """Changes to the full default sweep (`mixioc.experiments.task_protocols.sweep_protocol`),
    as (SweepConfig field, value) pairs:
    a task whose good episodes run long may take fewer test episodes, for example."""

    metrics = ("policy_error",)

    def __post_init__(self):
        if self.cost is not None:
            object.__setattr__(self, "cost", tuple(tuple(float(v) for v in row)
                                                   for row in np.atleast_2d(self.cost)))
        if self.sampling not in ("consecutive", "uniform"):
            raise MixiocError(f"sampling must be 'consecutive' or 'uniform', not "
                              f"{self.sampling!r}")
        for name in ("coverage_noise", "fall_noise"):
            value = getattr(self, name)
            if value is not None and (not np.isfinite(value) or value < 0):
                raise MixiocError(f"{name} must be a non-negative fraction of the action "
                                  f"box, got {value}")

    # --- what the environment says -------------------------------------------------------

    @property
    def spec(self) -> EnvSpec:
        return check_environment(self.env_id)

    @property
    def name(self) -> str:
        return self.task_name or self.env_id

    @property
    def title(self) -> str:
        if self.coverage_noise or self.fall_noise is not None:
            falls = ("random falls" if self.fall_noise is None
                     else f"falls at noise {self.fall_noise:g}")
            return (f"{self.name}: learned dynamics, coverage protocol (expert noise "
                    f"{self.coverage_noise:g}, {falls})")
        return f"{self.name}: learned dynamics"

    @property
    def state_dim(self) -> int:
        return self.spec.state_dim

    @property
    def control_dim(self) -> int:
        return self.spec.control_dim

    @property
    def control_cost(self) -> np.ndarray:
        if self.cost is None:
            return np.eye(self.control_dim)
        return np.array(self.cost)

    @property
    def control_bounds(self):
        spec = self.spec
        if np.all(np.isfinite(spec.low)) and np.all(np.isfinite(spec.high)):
            return spec.low.copy(), spec.high.copy()
        return None

    @property
    def dt(self) -> float:
        return self.spec.dt

    @property
    def tau(self) -> float:
        if self.discount_time is not None:
            return float(self.discount_time)
        return -self.dt / math.log(0.99)

    @property
    def episode_steps(self) -> int:
        return self.spec.episode_steps

    def make_env(self, **kwargs):
        return make_env(self.env_id, **kwargs)

    # --- the expert and the pools --------------------------------------------------------

    def load_expert(self) -> Callable:
        """The expert as a JAX function of states (n, d_x) -> controls (n, d_u)."""
        if self.expert is None:
            raise MixiocError(f"task {self.name} has no expert, so it cannot make the paper's "
                              "demonstrations; record your own with `mixioc record`")
        if ":" in self.expert and not self.expert.endswith(".npz"):
            return as_jax_policy(load_function(self.expert), self.state_dim, self.control_dim)
        return actors.load_expert(self.expert)[0]

    def _pool_digest(self, seed: int | None) -> str:
        """What a pool file was made from; `seed` None for the test pools."""
        sizes = ((self.test_pairs,) if seed is None
                 else (self.expert_episodes, self.fall_episodes))
        made = [POOL_VERSION, self.env_id, seed, sizes, self.segment,
                actors.expert_fingerprint(self.expert)]
        if seed is not None and (self.coverage_noise or self.fall_noise is not None):
            made.append(["coverage", self.coverage_noise, self.fall_noise])
        return hashlib.sha256(json.dumps(made).encode()).hexdigest()[:12]

    def _noise(self, fraction: float) -> np.ndarray:
        """A noise level as a fraction of the action box's half-width, in control units."""
        bounds = self.control_bounds
        if bounds is None:
            raise MixiocError(f"{self.name}: the coverage protocol scales its noise by the "
                              "action box, and this environment's is unbounded")
        return float(fraction) * (bounds[1] - bounds[0]) / 2.0

    def make_pool(self, expert, seed: int) -> SeedPool:
        """Demonstration seed `seed`'s optimal and sub-optimal pools, from its own episodes
        (`pool_seeds`): the expert's (with the coverage protocol's action noise), and the
        falls of random episodes (or of the noisy expert's, `fall_noise`)."""
        policy = jax_policy(expert)
        optimal = expert_pairs(self.env_id, policy,
                               pool_seeds("optimal", seed, self.expert_episodes),
                               noise=self._noise(self.coverage_noise) if self.coverage_noise
                               else 0.0)
        falls = pool_seeds("suboptimal", seed, self.fall_episodes)
        if self.fall_noise is None:
            suboptimal = fall_segments(self.env_id, falls, self.segment)
        else:
            suboptimal = fall_segments(self.env_id, falls, self.segment, policy=policy,
                                       noise=self._noise(self.fall_noise))
        return SeedPool(optimal, suboptimal)

    def make_test_pools(self, expert) -> tuple[Demonstrations, Demonstrations]:
        """Held-out optimal and sub-optimal pairs, from episodes no seed trains on."""
        env = self.env_id
        test_episodes = max(2, -(-self.test_pairs // 200) + 1)
        test_optimal = expert_pairs(env, jax_policy(expert),
                                    pool_seeds("test_optimal", 0, test_episodes))
        test_suboptimal = fall_segments(
            env, pool_seeds("test_suboptimal", 0, max(1, 4 * self.test_pairs // 5)),
            self.segment)
        rng = np.random.default_rng(0)

        def pick(d):
            return d.subset(np.sort(rng.choice(d.n, min(d.n, self.test_pairs), replace=False)))

        return pick(test_optimal), pick(test_suboptimal)

    def prepare(self, work: Path | None, progress: bool = False, seeds=()) -> dict:
        """The expert, the test pools and a pool per demonstration seed of `seeds`, read from
        `work` when made there for this task and expert, else made afresh (and kept there).

        Pools are made side by side on threads, one per CPU: each is its own episodes
        (`pool_seeds`), and an episode does not depend on which others run beside it, so
        the pools are the same as made one by one; the threads fill the time that one
        pool's policy calls leave its stepping threads idle. So an expert given as a Python
        function is called from several threads at once, and must be safe to (a pure
        function is). On an error or ^C no further pool starts; those being made finish
        and are kept, so a run started again reads them back."""
        expert = self.load_expert()
        seeds = sorted({int(s) for s in seeds})
        for s in seeds:
            pool_seeds("optimal", s, 1)  # refuses a seed outside the episode ranges
        work = None if work is None else Path(work)

        def test_pools() -> dict:
            return dict(zip(POOL_KINDS, self.make_test_pools(expert), strict=True))

        def seed_pools(s: int) -> dict:
            made = self.make_pool(expert, s)
            return {"optimal": made.optimal, "suboptimal": made.suboptimal}

        def pool(name: str, digest: str, make: Callable[[], dict]) -> dict:
            found = _load_pools(work, name, digest)
            if found is None:
                found = make()
                _save_pools(work, name, found, digest)
            return found

        jobs = {"test": (self._pool_digest(None), test_pools)}
        jobs.update({f"seed{s}": (self._pool_digest(s), functools.partial(seed_pools, s))
                     for s in seeds})
        bar = tqdm(total=len(seeds), desc=f"{self.name} pools", unit="seed",
                   disable=not progress)
        made: dict = {}
        with concurrent.futures.ThreadPoolExecutor(
                min(len(jobs), available_cpus()), thread_name_prefix="mixioc-pools") as threads:
            futures = {threads.submit(pool, name, *job): name for name, job in jobs.items()}
            try:
                for future in concurrent.futures.as_completed(futures):
                    name = futures[future]
                    made[name] = future.result()
                    if name != "test":
                        bar.update(1)
            finally:  # an error (or ^C) starts no further pool
                for future in futures:
                    future.cancel()
                bar.close()
        pools = {s: SeedPool(**made[f"seed{s}"]) for s in seeds}
        test = made["test"]
        return {"expert": expert, "pools": DataPools(pools, test["optimal"], test["suboptimal"])}

    def demonstrations(self, data, fraction, n_pairs, seed) -> Demonstrations:
        return draw(data["pools"].of(seed), n_pairs, fraction, seed, self.sampling)

    def first_seed(self, split: str = "test") -> int:
        self.check_split(split)
        return SPLIT_SEEDS[split]

    def references(self, data, episodes, split="test", seed=None) -> dict:
        self.check_split(split)
        seed = SPLIT_SEEDS[split] if seed is None else int(seed)
        expert = evaluate(self.env_id, jax_policy(self.expert_policy(data)), episodes, seed)
        random = evaluate(self.env_id, None, episodes, seed)
        return {name: {"mean": float(r.mean()), "std": float(r.std())}
                for name, r in (("expert", expert), ("random", random))}

    def evaluate(self, data, policies, episodes, split="test", seed=None) -> np.ndarray:
        """Every fit's episodes stepped side by side in one batched run."""
        self.check_split(split)
        fits = sum(policy_count(p) for p in policies)
        first = SPLIT_SEEDS[split] if seed is None else int(seed)
        seeds = [first + e for _ in range(fits) for e in range(episodes)]
        chain = jax_policy(PolicyChain(tuple(policies)))
        return run_episodes(self.env_id, chain, seeds).returns.reshape(fits, episodes)

    @property
    def dynamics_metrics(self) -> tuple[str, ...]:
        """The learned G's error where the simulator's G can be had (`SIMULATOR_G`)."""
        return ("g_error",) if self.env_id in SIMULATOR_G else ()

    def true_control_matrix(self, data, states, controls):
        if self.env_id not in SIMULATOR_G:
            return None
        return SIMULATOR_G[self.env_id](self, states, controls)

    def held_out(self, data):
        pools = data["pools"]
        return pools.test_optimal, pools.test_suboptimal

    def expert_policy(self, data):
        return data["expert"]

    def reference_data(self) -> dict:
        return {"expert": self.load_expert()}

    def has_expert(self) -> bool:
        return self.expert is not None

    def check_pairs(self, data, needs) -> None:
        for seed, pool in data["pools"].seeds.items():
            for n, f in needs:
                n_sub, n_opt = _split(n, f)
                if n > pool.optimal.n or n_sub > pool.suboptimal.n:
                    raise MixiocError(
                        f"N={n} at {f:.0%} sub-optimal needs {n} optimal (the draw every "
                        f"share starts from) and {n_sub} sub-optimal pairs; the pools of seed "
                        f"{seed} hold {pool.optimal.n} and {pool.suboptimal.n} (raise "
                        f"expert_episodes / fall_episodes)")

    def fingerprint(self) -> str:
        return actors.expert_fingerprint(self.expert) or ""

