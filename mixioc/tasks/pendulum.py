"""The paper's pendulum task (Sec. V-A), simulated exactly as gymnasium's Pendulum-v1.

State [theta, theta_dot], theta from upright, wrapped to [-pi, pi); one control, the torque.
One step of length dt = 0.05 (gymnasium's semi-implicit Euler):

    theta_dot' = clip(theta_dot + (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt, -8, 8)
    theta'     = theta + theta_dot' dt,

with u clipped to [-2, 2] unless `bounded=False` (the speed clip stays). The reward is the
paper's, r = -(theta / pi)^2 - 0.1 theta_dot^2 - 0.001 u^2, on the state before the step and the
applied control, as gymnasium computes its own. The expert is the grid HJB solution of this
discrete problem (`mixioc.core.hjb`); it does not use gymnasium.

One concept: the pendulum task, its simulator, its expert, its demonstrations (the paper's
rollout and label-flip modes) and `PendulumTask`, which the paper's Fig. 1 reads together.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from functools import partial
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.builtin import PENDULUM_DT, pendulum_system
from mixioc.core.chain import episode_returns, policy_count
from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.hjb import HJBSolution, solve_hjb
from mixioc.core.io import default_cache_dir
from mixioc.tasks.base import Task

GRAVITY = 10.0
MASS = 1.0
LENGTH = 1.0
MAX_SPEED = 8.0
MAX_TORQUE = 2.0
STATE_BOX = ((-math.pi, math.pi), (-MAX_SPEED, MAX_SPEED))
"""Where the pendulum's state can be: theta wrapped to [-pi, pi), the speed clipped to +-8."""
EPISODE_STEPS = 200
"""Pendulum-v1 truncates episodes at 200 steps."""
UNBOUNDED_CONTROL_BOX = 30.0
"""Torque box the HJB solver searches for the unbounded pendulum. It does not bind: from
Pendulum-v1 starts the unbounded expert's largest torque is about 19 (and boxes of 30 and 60 give
the same return)."""

_EXPERT_SOLVER_SETTINGS = dict(control_levels=41, refine_iterations=16, evaluation_sweeps=200,
                               max_iterations=100, tolerance=1e-3, coarse_levels=2)
_EXPERT_CACHE_VERSION = 1
_SYSTEMS = {True: pendulum_system(bounded=True), False: pendulum_system(bounded=False)}


def wrap_angle(theta: jax.Array) -> jax.Array:
    """theta into [-pi, pi), as gymnasium's angle_normalize."""
    # Only out-of-range angles go through the shift by pi, which costs float32 digits near 0.
    inside = (theta >= -math.pi) & (theta < math.pi)
    return jnp.where(inside, theta, jnp.mod(theta + math.pi, 2.0 * math.pi) - math.pi)


def state_reward(states: jax.Array) -> jax.Array:
    """q(x) = -(theta / pi)^2 - 0.1 theta_dot^2, states (..., 2) -> (...)."""
    theta = wrap_angle(states[..., 0])
    return -((theta / math.pi) ** 2) - 0.1 * states[..., 1] ** 2


def reward(states: jax.Array, controls: jax.Array, bounded: bool = True) -> jax.Array:
    """The paper's per-step reward q(x) - 0.001 u^2 for the applied (clipped if bounded) control.

    states (..., 2), controls (..., 1) -> (...).
    """
    applied = _applied(controls, bounded)
    return state_reward(states) - 0.001 * applied[..., 0] ** 2


def _applied(controls: jax.Array, bounded: bool) -> jax.Array:
    return jnp.clip(controls, -MAX_TORQUE, MAX_TORQUE) if bounded else controls


def _step(states: jax.Array, controls: jax.Array, bounded: bool = True) -> jax.Array:
    theta, speed = states[..., 0], states[..., 1]
    torque = _applied(controls, bounded)[..., 0]
    acceleration = 3.0 * GRAVITY / (2.0 * LENGTH) * jnp.sin(theta) + 3.0 / (
        MASS * LENGTH**2) * torque
    new_speed = jnp.clip(speed + acceleration * PENDULUM_DT, -MAX_SPEED, MAX_SPEED)
    new_theta = wrap_angle(theta + new_speed * PENDULUM_DT)
    return jnp.stack([new_theta, new_speed], axis=-1)


@partial(jax.jit, static_argnames="bounded")
def step(states: jax.Array, controls: jax.Array, bounded: bool = True) -> jax.Array:
    """One Pendulum-v1 step: states (..., 2), controls (..., 1) -> next states (..., 2)."""
    return _step(jnp.asarray(states, jnp.float32), jnp.asarray(controls, jnp.float32), bounded)


def _step_bounded(state, control):
    return _step(state, control, True)


def _step_unbounded(state, control):
    return _step(state, control, False)


def sample_start_states(key: jax.Array, n: int) -> jax.Array:
    """Pendulum-v1's reset: theta ~ U[-pi, pi), theta_dot ~ U[-1, 1); shape (n, 2)."""
    low = jnp.array([-math.pi, -1.0], jnp.float32)
    return jax.random.uniform(key, (n, 2), jnp.float32, low, -low)


class Rollout(NamedTuple):
    """Batched episodes: states (n, T, 2) before each step, controls (n, T, 1) as applied,
    rewards (n, T)."""

    states: jax.Array
    controls: jax.Array
    rewards: jax.Array


@eqx.filter_jit
def _rollout(policy_fn, start_states, steps: int, bounded: bool) -> Rollout:
    def one_step(states, _):
        controls = _applied(policy_fn(states), bounded)
        rewards = reward(states, controls, bounded)
        return _step(states, controls, bounded), (states, controls, rewards)

    _, (states, controls, rewards) = jax.lax.scan(one_step, start_states, length=steps)
    return Rollout(jnp.swapaxes(states, 0, 1), jnp.swapaxes(controls, 0, 1), rewards.T)


def rollout(policy_fn, start_states: jax.Array, steps: int = EPISODE_STEPS,
            bounded: bool = True) -> Rollout:
    """Run all episodes at once in one compiled `lax.scan` over `steps`.

    Args:
        policy_fn: states (n, 2) -> controls (n, 1), JAX-traceable, called once per step on
            the whole batch (e.g. `HJBSolution.policy`).
        start_states: shape (n, 2).
        steps: episode length.
        bounded: clip the torque to [-2, 2].
    """
    start_states = jnp.asarray(start_states, jnp.float32)
    if start_states.ndim != 2 or start_states.shape[1] != 2 or start_states.shape[0] == 0:
        raise MixiocError(f"start_states must have shape (n, 2), n >= 1, got "
                          f"{start_states.shape}")
    if int(steps) != steps or steps < 1:
        raise MixiocError(f"steps must be a positive integer, got {steps}")
    return _rollout(policy_fn, start_states, int(steps), bool(bounded))


def evaluate(policy_fn, key: jax.Array, episodes: int = 100, bounded: bool = True,
             steps: int = EPISODE_STEPS) -> np.ndarray:
    """Undiscounted returns of `policy_fn` from Pendulum-v1's random starts, shape (episodes,)."""
    rewards = rollout(policy_fn, sample_start_states(key, episodes), steps, bounded).rewards
    return np.asarray(rewards.sum(axis=1))


@partial(jax.jit, static_argnames=("episodes", "bounded", "steps"))
def _random_returns(key, episodes: int, bounded: bool, steps: int):
    # The starts are those `evaluate` draws from the same key, so baselines share test states.
    start_key, torque_key = key, jax.random.fold_in(key, 1)
    torques = jax.random.uniform(torque_key, (steps, episodes, 1), jnp.float32, -MAX_TORQUE,
                                 MAX_TORQUE)

    def one_step(states, controls):
        return _step(states, controls, bounded), reward(states, controls, bounded)

    _, rewards = jax.lax.scan(one_step, sample_start_states(start_key, episodes), torques)
    return rewards.sum(axis=0)


def evaluate_random(key: jax.Array, episodes: int = 100, bounded: bool = True,
                    steps: int = EPISODE_STEPS) -> np.ndarray:
    """Returns of torques drawn i.i.d. from U[-2, 2] each step (gymnasium's action space), from
    the same start states as `evaluate(policy, key, episodes)`; shape (episodes,)."""
    return np.asarray(_random_returns(key, int(episodes), bool(bounded), int(steps)))


def zero_policy(states: jax.Array) -> jax.Array:
    """Zero torque, states (n, 2) -> (n, 1)."""
    return jnp.zeros(states.shape[:-1] + (1,), states.dtype)


# --- the expert --------------------------------------------------------------------------------

def _expert_settings(bounded: bool, grid: int) -> dict:
    box = MAX_TORQUE if bounded else UNBOUNDED_CONTROL_BOX
    return dict(task="pendulum", cache_version=_EXPERT_CACHE_VERSION, bounded=bool(bounded),
                counts=[int(grid), int(grid)], lows=[-math.pi, -MAX_SPEED],
                highs=[math.pi, MAX_SPEED], control_box=[-box, box], dt=PENDULUM_DT,
                **_EXPERT_SOLVER_SETTINGS)


def solve_expert(bounded: bool = True, grid: int = 201,
                 cache_dir: str | os.PathLike | None = None, use_cache: bool = True
                 ) -> HJBSolution:
    """The optimal policy of Sec. V-A: the HJB solution on a grid x grid mesh over
    theta in [-pi, pi) and theta_dot in [-8, 8], with the Pendulum-v1 step.

    Cached in `cache_dir` (default `default_cache_dir()`) under a name hashing every solver
    setting; an unreadable cache file is recomputed and overwritten.
    """
    if int(grid) != grid or grid < 2:
        raise MixiocError(f"grid must be an integer >= 2, got {grid}")
    settings = _expert_settings(bounded, grid)
    system = _SYSTEMS[bool(bounded)]
    step_fn = _step_bounded if bounded else _step_unbounded
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / (
        f"pendulum-expert-{digest}.npz")
    if use_cache and path.is_file():
        try:
            return HJBSolution.load(path, system, state_reward, step_fn)
        except MixiocError:
            pass  # a corrupt or foreign file: recompute below and overwrite it
    solver_settings = {k: settings[k] for k in _EXPERT_SOLVER_SETTINGS}
    box = settings["control_box"]
    solution = solve_hjb(system, state_reward, PENDULUM_DT, settings["lows"], settings["highs"],
                         settings["counts"], step=step_fn, control_box=(box[0], box[1]),
                         **solver_settings)
    if use_cache:
        solution.save(path)
    return solution


# --- demonstrations ----------------------------------------------------------------------------

class FlippedPolicy(eqx.Module):
    """u = -u*(x): the paper's sub-optimal demonstrator. A module rather than a closure, so
    every set of demonstrations reuses one compiled rollout instead of compiling its own."""

    expert: HJBSolution

    def __call__(self, states: jax.Array) -> jax.Array:
        return -self.expert.policy(states)


def _draw_pairs(key, policy_fn, n: int, episode_steps: int, episodes: int, bounded: bool,
                first_episode: int):
    """The first n (state, control) pairs of a random order of all (episode, step) cells of a
    pool of episodes (so a smaller n from the same key takes a subset of a larger one's)."""
    if episodes * episode_steps < n:
        raise MixiocError(f"a pool of {episodes} episodes of {episode_steps} steps holds fewer "
                          f"than the {n} pairs asked for")
    start_key, pick_key = jax.random.split(key)
    trajectories = rollout(policy_fn, sample_start_states(start_key, episodes), episode_steps,
                           bounded)
    order = jax.random.permutation(pick_key, episodes * episode_steps)
    cells = np.sort(np.asarray(order[:n]))
    episode, time = np.divmod(cells, episode_steps)
    states = np.asarray(trajectories.states)[episode, time]
    controls = np.asarray(trajectories.controls)[episode, time]
    return states, controls, episode + first_episode, episodes


def make_demonstrations(expert: HJBSolution, key: jax.Array, n_pairs: int,
                        suboptimal_fraction: float, mode: str = "rollout",
                        episode_steps: int = EPISODE_STEPS, pool_episodes: int | None = None,
                        bounded: bool = True) -> Demonstrations:
    """Demonstrations of mixed quality for Sec. V-A.

    Optimal pairs (x, u*(x)) come from expert rollouts from Pendulum-v1 starts; the
    round(n_pairs * suboptimal_fraction) sub-optimal ones flip the optimal control, u = -u*(x)
    (the paper's choice), either
      - "rollout": along rollouts of the flipped policy, or
      - "label-flip": at states the expert visits (a separate pool of expert episodes).

    Each kind draws its pairs uniformly without replacement from all (episode, step) cells of
    its own pool of `pool_episodes` episodes of `episode_steps` steps (default
    max(10, ceil(2 n_pairs / episode_steps)) episodes, so a pool is at most half used and pairs
    spread over many starts). The draws are paired across shares (common random numbers): the
    pools depend on (key, n_pairs) only, and each kind takes the first pairs of one random
    order of its pool's cells, so at one key and N every share's optimal pairs are among the N
    that share 0 draws, and a larger share's sub-optimal pairs hold a smaller one's. Rows:
    optimal pairs first, then sub-optimal, each sorted by (episode, step); episode ids are
    unique across both pools. `next_states` is the simulator step from each pair. The result
    depends on (key, n_pairs, suboptimal_fraction) only.
    """
    if mode not in ("rollout", "label-flip"):
        raise MixiocError(f"mode must be 'rollout' or 'label-flip', got {mode!r}")
    if int(n_pairs) != n_pairs or n_pairs < 1:
        raise MixiocError(f"n_pairs must be a positive integer, got {n_pairs}")
    if not 0.0 <= suboptimal_fraction <= 1.0:
        raise MixiocError(f"suboptimal_fraction must be in [0, 1], got {suboptimal_fraction}")
    if int(episode_steps) != episode_steps or episode_steps < 1:
        raise MixiocError(f"episode_steps must be a positive integer, got {episode_steps}")
    n_pairs, episode_steps = int(n_pairs), int(episode_steps)
    pool_episodes = pool_episodes or max(10, math.ceil(2 * n_pairs / episode_steps))
    n_suboptimal = round(n_pairs * suboptimal_fraction)
    n_optimal = n_pairs - n_suboptimal
    optimal_key, suboptimal_key = jax.random.split(key)
    parts, first_episode = [], pool_episodes  # the sub-optimal pool's ids follow the optimal's
    if n_optimal:
        states, controls, ids, _ = _draw_pairs(optimal_key, expert.policy, n_optimal,
                                               episode_steps, pool_episodes, bounded, 0)
        parts.append((states, controls, ids, True))
    if n_suboptimal:
        flipped = FlippedPolicy(expert)
        if mode == "rollout":
            states, controls, ids, _ = _draw_pairs(suboptimal_key, flipped, n_suboptimal,
                                                   episode_steps, pool_episodes, bounded,
                                                   first_episode)
        else:
            states, _, ids, _ = _draw_pairs(suboptimal_key, expert.policy, n_suboptimal,
                                            episode_steps, pool_episodes, bounded, first_episode)
            controls = np.asarray(_applied(flipped(jnp.asarray(states)), bounded))
        parts.append((states, controls, ids, False))
    states = np.concatenate([p[0] for p in parts])
    controls = np.concatenate([p[1] for p in parts])
    return Demonstrations(
        states=states, controls=controls,
        optimal=np.concatenate([np.full(len(p[0]), p[3]) for p in parts]),
        episode_ids=np.concatenate([p[2] for p in parts]).astype(np.int64),
        next_states=np.asarray(step(states, controls, bounded)),
        metadata=dict(task="pendulum", mode=mode, bounded=bool(bounded),
                      suboptimal_fraction=float(suboptimal_fraction),
                      episode_steps=episode_steps),
    )


# --- the sweep task ----------------------------------------------------------------------------

TEST_KEY = 10_000
"""Seed of the test episodes' start states; no fit or search ever sees them."""
VALIDATION_KEY = 20_000
"""Seed of the validation start states used by the hyper-parameter search."""
SPLIT_KEYS = {"test": TEST_KEY, "validation": VALIDATION_KEY}
HELD_OUT_KEY = 30_000
"""Seed of the held-out pairs (policy error, dynamics error) of the learned-dynamics task: their
own expert and flipped episodes, from starts no demonstration, test or validation uses."""
HELD_OUT_PAIRS = 200
"""Held-out optimal pairs, and as many sub-optimal ones."""
_HELD_OUT: dict = {}


def step_control_matrix(states: jax.Array) -> jax.Array:
    """The simulator's one-step control matrix d x_{t+1} / d u at states (n, 2): (3 / (m l^2))
    (dt^2, dt) inside the torque and speed clips, the column a learned G_nu tries to be;
    (n, 2, 1)."""
    gain = 3.0 / (MASS * LENGTH**2)
    column = jnp.array([gain * PENDULUM_DT**2, gain * PENDULUM_DT], jnp.float32)
    return jnp.broadcast_to(column[:, None], states.shape[:-1] + (2, 1))


@dataclasses.dataclass(frozen=True)
class PendulumTask(Task):
    """The paper's Sec. V-A task: the pendulum with its known model and the HJB expert;
    sub-optimal pairs flip the expert's control. With `learned_dynamics` the same
    demonstrations, seeds and test episodes, but F and G are learned from the pairs' next
    states by the dynamic network (the model-free ladder's first rung), and each fit's policy
    error and each dynamic network's G error are measured on held-out pairs."""

    bounded: bool = True
    """Torque in [-2, 2] as in gymnasium; False is the unbounded task."""
    mode: str = "rollout"
    """Sub-optimal pairs: 'rollout' of the flipped policy, or 'label-flip' at expert states."""
    expert_grid: int = 201
    """HJB grid points per dimension for the expert."""
    learned_dynamics: bool = False
    """Learn F and G from the demonstrations instead of using the known model."""

    def __post_init__(self):
        if self.mode not in ("rollout", "label-flip"):
            raise MixiocError(f"mode must be 'rollout' or 'label-flip', got {self.mode!r}")

    @property
    def name(self) -> str:
        return ("pendulum" if self.bounded else "pendulum-unbounded") + (
            "-learned" if self.learned_dynamics else "")

    @property
    def title(self) -> str:
        torque = "bounded" if self.bounded else "unbounded"
        model = ", learned dynamics" if self.learned_dynamics else ""
        return f"Pendulum ({torque} torque{model}), sub-optimal pairs by {self.mode}"

    state_dim = 2
    control_dim = 1
    dt = PENDULUM_DT
    episode_steps = EPISODE_STEPS
    periods = (2.0 * math.pi, 0.0)

    @property
    def metrics(self) -> tuple[str, ...]:
        return ("policy_error",) if self.learned_dynamics else ()

    @property
    def dynamics_metrics(self) -> tuple[str, ...]:
        return ("g_error",) if self.learned_dynamics else ()

    def draws(self) -> dict:
        """The known and the learned variant draw the same pairs and test episodes."""
        return dict(bounded=self.bounded, mode=self.mode, expert_grid=self.expert_grid)

    @property
    def control_cost(self) -> np.ndarray:
        return self._known.control_cost

    @property
    def control_bounds(self):
        return self._known.control_bounds

    @property
    def tau(self) -> float:
        return self._known.tau

    @property
    def _known(self):
        return _SYSTEMS[bool(self.bounded)]

    def system(self):
        return None if self.learned_dynamics else self._known

    def true_control_matrix(self, data, states, controls):
        return np.asarray(step_control_matrix(jnp.asarray(states, jnp.float32)))

    def held_out(self, expert: HJBSolution):
        """Learned dynamics: HELD_OUT_PAIRS expert pairs and as many sub-optimal (flipped)
        pairs, from their own episodes; None for the known model."""
        if not self.learned_dynamics:
            return None
        key = (self.bounded, self.mode, self.expert_grid)
        if key not in _HELD_OUT:
            draw = partial(make_demonstrations, expert, jax.random.key(HELD_OUT_KEY),
                           HELD_OUT_PAIRS, mode=self.mode, bounded=self.bounded)
            _HELD_OUT[key] = (draw(suboptimal_fraction=0.0), draw(suboptimal_fraction=1.0))
        return _HELD_OUT[key]

    def expert_policy(self, data: HJBSolution):
        return data.policy

    def prepare(self, work=None, progress: bool = False, seeds=()) -> HJBSolution:
        """The HJB expert (cached on disk after its first solve)."""
        return solve_expert(bounded=self.bounded, grid=self.expert_grid)

    def demonstrations(self, expert, fraction, n_pairs, seed) -> Demonstrations:
        if not 0.0 <= fraction <= 1.0:
            raise MixiocError(f"suboptimal fraction must be in [0, 1], got {fraction}")
        # The key leaves the share out, so that every share of one (N, seed) is paired.
        key = jax.random.fold_in(jax.random.key(seed), n_pairs)
        return make_demonstrations(expert, key, n_pairs, fraction, mode=self.mode,
                                   bounded=self.bounded)

    def first_seed(self, split: str = "test") -> int:
        self.check_split(split)
        return SPLIT_KEYS[split]

    def references(self, expert, episodes, split="test", seed=None) -> dict:
        """Expert, zero-torque and random returns on the split's start states (or those of
        the start key `seed`)."""
        self.check_split(split)
        start = jax.random.key(SPLIT_KEYS[split] if seed is None else seed)
        out = {}
        for name, returns in [
            ("expert", evaluate(expert.policy, start, episodes, self.bounded)),
            ("zero", evaluate(zero_policy, start, episodes, self.bounded)),
            ("random", evaluate_random(start, episodes, self.bounded)),
        ]:
            out[name] = {"mean": float(np.mean(returns)), "std": float(np.std(returns))}
        return out

    def evaluate(self, expert, policies, episodes, split="test", seed=None) -> np.ndarray:
        """Each stack's fits on the same start states, one batched rollout per stack."""
        self.check_split(split)
        key = jax.random.key(SPLIT_KEYS[split] if seed is None else seed)
        starts = np.asarray(sample_start_states(key, episodes))
        out = []
        for stacked in policies:
            count = policy_count(stacked)
            rewards = rollout(stacked, np.tile(starts, (count, 1)), bounded=self.bounded).rewards
            out.append(episode_returns(rewards, count))
        return np.concatenate(out)


PENDULUM = PendulumTask(bounded=True)
PENDULUM_UNBOUNDED = PendulumTask(bounded=False)
PENDULUM_LEARNED = PendulumTask(bounded=True, learned_dynamics=True)
