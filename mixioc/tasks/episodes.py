"""Gymnasium environments, and episodes stepped side by side in them.

The environment's observation is the state x and its action the control u. Episodes are
stepped side by side in as many environments as there are episodes, the policy called once per
step for all of them (one compiled call for a JAX policy); episodes that have ended are held,
not stepped. `record_episodes` runs a user's own policy (numpy in, numpy out) and returns its
transitions as demonstrations. Nothing here fits a model: the pools a sweep draws from live in
`mixioc.tasks.pools`, the task built on them in `mixioc.tasks.gym`.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import threading
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.tasks.stepping import stepper_for

TEST_SEED = 0
"""Test episodes reset with seeds TEST_SEED, TEST_SEED + 1, ...; nothing else uses them."""
VALIDATION_SEED = 100_000
"""Validation episodes (expert checkpoints, hyper-parameter choice)."""
SPLIT_SEEDS = {"test": TEST_SEED, "validation": VALIDATION_SEED}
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
