"""Any gymnasium environment with Box observation and action spaces, as a mixioc task.

The environment's observation is the state x and its action the control u. Its dynamics are
not known to mixioc: a method that needs G learns it from the demonstrations' transitions with
the paper's dynamic network. Episodes are stepped side by side in as many environments as
there are episodes, the policy called once per step for all of them (one compiled call for a
JAX policy); episodes that have ended are held, not stepped.

`record_episodes` runs a user's own policy (numpy in, numpy out) and returns its transitions as
demonstrations; `GymTask` makes a sweep task of an environment with an expert (the paper's
protocol: optimal pairs from the expert's episodes, sub-optimal ones the last pairs of random
episodes that fell). The MuJoCo tasks (`mixioc.tasks.mujoco`) are two configured instances.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import importlib
import importlib.util
import json
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from mixioc.core.chain import PolicyChain, policy_count
from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_text
from mixioc.tasks import actors
from mixioc.tasks.base import Task
from mixioc.tasks.stepping import available_cpus, stepper_for

TEST_SEED = 0
"""Test episodes reset with seeds TEST_SEED, TEST_SEED + 1, ...; nothing else uses them."""
VALIDATION_SEED = 100_000
"""Validation episodes (expert checkpoints, hyper-parameter choice)."""
POOL_SEEDS = {"optimal": 1_000_000_000, "suboptimal": 2_000_000_000,
              "test_optimal": 3_000_000_000, "test_suboptimal": 4_000_000_000}
"""Episodes that make demonstrations reset with seeds from these bases, one range per pool:
a demonstration seed s owns POOL_SEEDS[pool] + s * POOL_STRIDE + (0, 1, ...), so no two
demonstration seeds, and no demonstration and a test or validation episode, share an episode."""
POOL_STRIDE = 100_000
"""Episodes a pool of one demonstration seed may hold."""
MAX_DEMONSTRATION_SEED = (POOL_SEEDS["suboptimal"] - POOL_SEEDS["optimal"]) // POOL_STRIDE - 1
"""The largest demonstration seed whose episodes stay in their own range."""
SPLIT_SEEDS = {"test": TEST_SEED, "validation": VALIDATION_SEED}
SEGMENT = 5
"""Sub-optimal demonstrations keep the last SEGMENT pairs of each random episode that fell."""
DEFAULT_STEPS = 1000
"""The episode length for an environment whose spec sets no time limit."""


# --- environments ----------------------------------------------------------------------------

def _gymnasium():
    try:
        import gymnasium
    except ImportError:
        raise MixiocError("gymnasium tasks need gymnasium: pip install 'mixioc[mujoco]'"
                          ) from None
    return gymnasium


def make_env(env_id: str, **kwargs):
    """gymnasium.make(env_id), with any failure as one `MixiocError` line."""
    gymnasium = _gymnasium()
    try:
        return gymnasium.make(env_id, **kwargs)
    except MixiocError:
        raise
    except Exception as error:  # noqa: BLE001 - gymnasium raises many kinds for a bad id
        raise MixiocError(f"cannot make gymnasium environment {env_id!r}: "
                          f"{type(error).__name__}: {error}") from None


class EnvSpec(NamedTuple):
    """What mixioc reads of an environment once."""

    env_id: str
    state_dim: int
    control_dim: int
    low: np.ndarray
    high: np.ndarray
    dt: float
    episode_steps: int


@functools.cache
def env_spec(env_id: str) -> EnvSpec:
    """The spaces, time step and episode length of `env_id`; refuses non-Box spaces."""
    gymnasium = _gymnasium()
    env = make_env(env_id, disable_env_checker=True)
    try:
        observation, action = env.observation_space, env.action_space
        for what, space in (("observation", observation), ("action", action)):
            if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
                raise MixiocError(f"{env_id}: its {what} space is {space}, not a Box of shape "
                                  f"(d,); mixioc needs vector states and controls")
        dt = float(getattr(env.unwrapped, "dt", 1.0) or 1.0)
        steps = env.spec.max_episode_steps if env.spec is not None else None
        return EnvSpec(env_id, int(observation.shape[0]), int(action.shape[0]),
                       np.asarray(action.low, np.float64), np.asarray(action.high, np.float64),
                       dt, int(steps or DEFAULT_STEPS))
    finally:
        env.close()


def check_environment(env_id: str, known=()) -> EnvSpec:
    """`env_spec(env_id)`, refusing an unknown id with the registered task names."""
    gymnasium = _gymnasium()
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except Exception as error:  # noqa: BLE001 - a user's module can fail in any way
            raise MixiocError(f"cannot import {module!r} for environment {env_id!r}: "
                              f"{type(error).__name__}: {error}") from None
    if name not in gymnasium.registry:
        tasks = f" or a task: {', '.join(known)}" if known else ""
        raise MixiocError(f"unknown environment {env_id!r}: give a gymnasium id (registered "
                          f"ones include Pendulum-v1, Hopper-v5){tasks}")
    return env_spec(env_id)


SIMULATOR_G: dict[str, Callable] = {}
"""The hook for a simulator's own one-step G: per environment id, a function (task, states,
controls) -> dx_{t+1}/du, (n, d_x, d_u), against which a learned G is measured
(`GymTask.true_control_matrix`). `mixioc.tasks.mujoco` fills it for the MuJoCo environments
whose state their observation gives back; a user may add their own simulator's."""


_ENV_POOLS = threading.local()


def environments(env_id: str, count: int) -> list:
    """`count` unwrapped environments of `env_id`, made once per thread and reused (making
    one costs milliseconds; evaluations step thousands side by side). Per thread, so that
    blocks of a sweep run on threads side by side (`LocalExecutor`) never share one."""
    pools = _ENV_POOLS.__dict__.setdefault("pools", {})
    pool = pools.setdefault(env_id, [])
    while len(pool) < count:
        pool.append(make_env(env_id, disable_env_checker=True).unwrapped)
    return pool[:count]


# --- batched episodes ------------------------------------------------------------------------

class Episodes(NamedTuple):
    """Episodes stepped side by side; per-step arrays are (episodes, steps, ...) with `lengths`
    valid steps each (the rest zero)."""

    returns: np.ndarray        # (E,)
    lengths: np.ndarray        # (E,) steps taken
    terminated: np.ndarray     # (E,) bool: ended by the environment (a fall), not the limit
    states: np.ndarray | None  # (E, T, d_x) x_t
    controls: np.ndarray | None
    next_states: np.ndarray | None
    clean_controls: np.ndarray | None = None
    """With action noise: the policy's own controls, clipped to the box (else None)."""


@eqx.filter_jit
def _call(policy_fn, states):
    return policy_fn(states)


def as_jax_policy(function: Callable, state_dim: int, control_dim: int) -> Callable:
    """`function` (states (n, d_x) -> controls (n, d_u)) as a JAX function: itself if it
    traces, else (a numpy function) called back from JAX by `jax.pure_callback`."""
    try:
        jax.eval_shape(function, jax.ShapeDtypeStruct((1, state_dim), jnp.float32))
        return function
    except Exception:  # noqa: BLE001 - anything that does not trace is called from numpy
        pass

    def called(states):
        shape = jax.ShapeDtypeStruct(states.shape[:-1] + (control_dim,), jnp.float32)
        return jax.pure_callback(lambda x: np.asarray(function(np.asarray(x)), np.float32),
                                 shape, states, vmap_method="sequential")

    return called


def jax_policy(policy_fn: Callable) -> Callable:
    """A JAX policy (n, d_x) -> (n, d_u) as a numpy one, compiled once."""
    def evaluate(states: np.ndarray) -> np.ndarray:
        return np.asarray(_call(policy_fn, jnp.asarray(states, jnp.float32)), np.float64)

    return evaluate


def run_episodes(env_id: str, policy: Callable | None, seeds, max_steps: int | None = None,
                 record: bool = False, random_key: int | None = None,
                 action_noise=0.0, progress: bool = False, threads: int | None = None
                 ) -> Episodes:
    """Run one episode per seed, all side by side; `policy` maps numpy states (E, d_x) to
    controls (E, d_u) (wrap a JAX policy with `jax_policy`) and is called once per step for
    every episode, ended ones included.

    Episodes end when the environment terminates (a fall) or after `max_steps` (default the
    environment's time limit). `policy=None` is the uniformly random policy; each episode
    draws its own actions from (random_key, its seed), so an episode does not depend on which
    others run beside it. `action_noise` adds Gaussian noise of that standard deviation (a
    number, or one per control dimension) to the policy's actions (drawn the same way).
    Actions are clipped to the box. MuJoCo environments are stepped on `threads` threads
    (default: one per CPU this process may use), Hopper and Walker2d without gymnasium's
    per-step Python (`mixioc.tasks.stepping`); the episodes are the same either way."""
    spec = env_spec(env_id)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise MixiocError("no episodes to run")
    steps = spec.episode_steps if max_steps is None else int(max_steps)
    envs = environments(env_id, len(seeds))
    count = len(envs)
    stepper = stepper_for(envs, threads)
    observations = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
                            ).astype(np.float64)
    low, high = spec.low, spec.high
    d_x, d_u = spec.state_dim, spec.control_dim
    rngs = [np.random.default_rng([0 if random_key is None else int(random_key), s])
            for s in seeds]
    returns = np.zeros(count)
    lengths = np.zeros(count, dtype=np.int64)
    terminated = np.zeros(count, dtype=bool)
    alive = np.ones(count, dtype=bool)
    action_noise = np.asarray(action_noise, np.float64)
    noisy = policy is not None and bool(np.any(action_noise > 0))
    if record:
        states = np.zeros((steps, count, d_x))
        controls = np.zeros((steps, count, d_u))
        next_states = np.zeros((steps, count, d_x))
        clean = np.zeros((steps, count, d_u)) if noisy else None
    bar = tqdm(total=steps, desc=f"{env_id} episodes", unit="step", disable=not progress,
               leave=False)
    for t in range(steps):
        live = np.flatnonzero(alive)
        if policy is None:
            actions = np.zeros((count, d_u))
            for i in live:
                actions[i] = rngs[i].uniform(low, high)
        else:
            actions = _checked_actions(_called(policy, observations), count, d_u, live)
            if noisy:
                proposed = np.clip(actions, low, high)
                for i in live:
                    actions[i] = actions[i] + action_noise * rngs[i].normal(size=d_u)
        actions = np.clip(actions, low, high)
        if record:
            states[t, live], controls[t, live] = observations[live], actions[live]
            if noisy:
                clean[t, live] = proposed[live]
        stepper.step(live, actions, observations, returns, alive, terminated)
        lengths[live] += 1
        if record:
            next_states[t, live] = observations[live]
        bar.update(1)
        if not alive.any():
            break
    bar.close()
    if not record:
        return Episodes(returns, lengths, terminated, None, None, None)
    used = int(lengths.max())
    swap = lambda a: None if a is None else np.ascontiguousarray(  # noqa: E731
        np.swapaxes(a[:used], 0, 1))
    return Episodes(returns, lengths, terminated, swap(states), swap(controls),
                    swap(next_states), swap(clean))


def _called(policy: Callable, observations: np.ndarray):
    """The policy's controls; anything it raises becomes one `MixiocError` line."""
    try:
        return policy(observations.copy())
    except MixiocError:
        raise
    except Exception as error:  # noqa: BLE001 - a user's policy can fail in any way
        raise MixiocError(f"the policy raised {type(error).__name__}: {error}") from None


def _checked_actions(actions, count: int, d_u: int, live) -> np.ndarray:
    try:
        actions = np.array(actions, dtype=np.float64)
    except (TypeError, ValueError):
        raise MixiocError(f"the policy returned {type(actions).__name__}, not an array of "
                          f"controls ({count}, {d_u})") from None
    if actions.shape != (count, d_u) or not np.all(np.isfinite(actions[live])):
        raise MixiocError(f"the policy returned controls of shape {actions.shape}, or "
                          f"non-finite ones; expected finite ({count}, {d_u})")
    return actions


def evaluate(env_id: str, policy: Callable | None, episodes: int = 100, seed: int = TEST_SEED,
             max_steps: int | None = None) -> np.ndarray:
    """Undiscounted returns of `episodes` episodes reset with seeds seed, seed + 1, ..."""
    return run_episodes(env_id, policy, range(seed, seed + episodes), max_steps).returns


def flatten(episodes: Episodes, episode_ids, optimal: bool, keep=None,
            metadata: dict | None = None) -> Demonstrations:
    """The recorded pairs of `episodes` as demonstrations; `keep(length) -> (first, last)`
    chooses each episode's rows (default all). With clean controls (action noise) those are
    the demonstrated controls, and the noisy ones that were executed are kept beside them."""
    rows = {"states": [], "controls": [], "next_states": [], "clean": [], "ids": []}
    for i, length in enumerate(episodes.lengths):
        first, last = (0, int(length)) if keep is None else keep(int(length))
        rows["states"].append(episodes.states[i, first:last])
        rows["controls"].append(episodes.controls[i, first:last])
        rows["next_states"].append(episodes.next_states[i, first:last])
        if episodes.clean_controls is not None:
            rows["clean"].append(episodes.clean_controls[i, first:last])
        rows["ids"].append(np.full(last - first, int(episode_ids[i])))
    if not rows["states"]:
        raise MixiocError("no episodes to take pairs from")
    states = np.concatenate(rows["states"])
    executed = np.concatenate(rows["controls"])
    clean = np.concatenate(rows["clean"]) if rows["clean"] else None
    return Demonstrations(states, executed if clean is None else clean,
                          np.full(len(states), optimal), episode_ids=np.concatenate(rows["ids"]),
                          next_states=np.concatenate(rows["next_states"]),
                          metadata=metadata or {},
                          executed_controls=None if clean is None else executed)


# --- a user's own policy ---------------------------------------------------------------------

def load_function(reference: str) -> Callable:
    """A function named 'path/to/file.py:name' or 'package.module:name'."""
    location, colon, name = str(reference).rpartition(":")
    if not colon or not location or not name:
        raise MixiocError(f"a function is given as FILE.py:NAME or MODULE:NAME, got "
                          f"{reference!r}")
    try:
        if location.endswith(".py"):
            path = Path(location)
            if not path.is_file():
                raise MixiocError(f"policy file {path} does not exist")
            spec = importlib.util.spec_from_file_location(f"_mixioc_user_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(location)
    except MixiocError:
        raise
    except Exception as error:  # noqa: BLE001 - a user's file can fail in any way
        raise MixiocError(f"cannot load {location}: {type(error).__name__}: {error}") from None
    function = getattr(module, name, None)
    if not callable(function):
        raise MixiocError(f"{location} has no function {name!r}")
    return function


def record_episodes(env_id: str, policy: Callable, episodes: int, seed: int = 0,
                    optimal: bool = True, noise: float = 0.0,
                    max_steps: int | None = None, progress: bool = False) -> Demonstrations:
    """Run `policy` (numpy states (n, d_x) -> controls (n, d_u)) for `episodes` episodes
    reset with seeds seed, seed + 1, ... and return every transition, labelled `optimal`.

    With `noise`, the environment is driven by the policy's control plus Gaussian noise of
    that standard deviation (clipped to the action box). An optimal pair's demonstrated
    control is the policy's own (clipped to the box: DART's labelling), with the executed one
    kept as `executed_controls`; a sub-optimal pair's is the executed one, what was done (as
    the sweeps' noisy falls are labelled), since the hinge L- reads it as the control to
    stay away from.
    Episode ids are the reset seeds; the episodes that terminated are listed in
    `metadata["terminated_episodes"]`.
    """
    if int(episodes) < 1:
        raise MixiocError(f"episodes must be at least 1, got {episodes}")
    if not np.isfinite(noise) or noise < 0:
        raise MixiocError(f"noise must be a non-negative standard deviation, got {noise}")
    seeds = np.arange(int(seed), int(seed) + int(episodes))
    run = run_episodes(env_id, policy, seeds, max_steps=max_steps, record=True,
                       random_key=int(seed), action_noise=float(noise), progress=progress)
    if not optimal:  # the executed control is the demonstrated one
        run = run._replace(clean_controls=None)
    metadata = {"env_id": env_id, "label": "optimal" if optimal else "suboptimal",
                "noise": float(noise), "seed": int(seed), "episodes": int(episodes),
                "returns": run.returns.tolist(),
                "terminated_episodes": seeds[run.terminated].tolist()}
    return flatten(run, seeds, optimal, metadata=metadata)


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

