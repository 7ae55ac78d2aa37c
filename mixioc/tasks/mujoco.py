"""MuJoCo Hopper-v5 and Walker2d-v5 (Sec. V-B): experts, batched evaluation, demonstrations.

The state x is gymnasium's observation (Hopper 11, Walker2d 17 numbers); the control u the
action, in [-1, 1]^d_u. Both tasks charge ctrl_cost_weight * ||u||^2 = 1e-3 ||u||^2 per step,
which is 1/2 u^T R u with R = 0.002 I: the R every fit on these tasks uses. The dynamics are
not given to the library; they are learned (`mixioc.core.dynamics`).

Experts are sbx CrossQ actors trained by `mixioc.tasks.train_expert` (optional extra
`experts`) and shipped as small npz files in `mixioc/tasks/experts/`; `load_expert` runs them
with this module's own JAX code, so demonstrations need neither sbx nor torch.

Evaluation steps many gymnasium environments side by side and evaluates the policy once per
step for all of them (one compiled call); episodes that have ended are held, not stepped.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.io import atomic_write_npz, read_npz

EXPERT_DIR = Path(__file__).with_name("experts")
EXPERT_FORMAT = "mixioc-expert-actor"
EXPERT_VERSION = 1
BATCH_RENORM_EPSILON = 1e-3
"""sbx's BatchRenorm epsilon; at evaluation it divides by sqrt(running var + epsilon)."""

TEST_SEED = 0
"""Test episodes reset with seeds TEST_SEED, TEST_SEED + 1, ...; nothing else uses them."""
VALIDATION_SEED = 100_000
"""Validation episodes (expert checkpoints, hyper-parameter choice)."""
DEMONSTRATION_SEED = 1_000_000
"""Episodes that make demonstrations start here (optimal) and at 2 * this (sub-optimal)."""


@dataclass(frozen=True)
class MujocoTask:
    name: str
    env_id: str
    state_dim: int
    control_dim: int
    ctrl_cost_weight: float = 1e-3
    episode_steps: int = 1000
    dt: float = 0.008
    """Seconds per environment step (frame_skip 4 x MuJoCo's 0.002)."""

    @property
    def control_cost(self) -> np.ndarray:
        """R with 1/2 u^T R u = ctrl_cost_weight ||u||^2."""
        return 2.0 * self.ctrl_cost_weight * np.eye(self.control_dim)

    def make_env(self, **kwargs):
        try:
            import gymnasium
        except ImportError:
            raise MixiocError("the MuJoCo tasks need gymnasium and mujoco: "
                              "pip install 'mixioc[mujoco]'") from None
        return gymnasium.make(self.env_id, **kwargs)


TASKS = {
    "hopper": MujocoTask("hopper", "Hopper-v5", state_dim=11, control_dim=3),
    "walker2d": MujocoTask("walker2d", "Walker2d-v5", state_dim=17, control_dim=6),
}


def get_task(name: str) -> MujocoTask:
    if name not in TASKS:
        raise MixiocError(f"unknown MuJoCo task {name!r}; choose from {sorted(TASKS)}")
    return TASKS[name]


# --- the expert actor ------------------------------------------------------------------------

class ExpertActor(eqx.Module):
    """sbx CrossQ's actor at evaluation: BatchRenorm (running statistics) before the first
    layer and after each hidden ReLU layer, then tanh of the Gaussian mean (its mode)."""

    weights: tuple
    biases: tuple
    norm_shift: tuple   # per BatchRenorm layer: running mean
    norm_scale: tuple   # per BatchRenorm layer: scale / sqrt(running var + eps)
    norm_bias: tuple

    def __call__(self, states: jax.Array) -> jax.Array:
        h = states
        layers = len(self.weights)
        for i in range(layers):
            h = (h - self.norm_shift[i]) * self.norm_scale[i] + self.norm_bias[i]
            h = h @ self.weights[i] + self.biases[i]
            if i < layers - 1:
                h = jax.nn.relu(h)
        return jnp.tanh(h)


def actor_arrays(params: dict, batch_stats: dict) -> dict[str, np.ndarray]:
    """Flatten an sbx CrossQ actor's flax `params` and `batch_stats` into named arrays.

    Dense_0 .. Dense_{k-1} are the hidden layers, Dense_k the mean head (the log-std head,
    Dense_{k+1}, is dropped: the deterministic action does not use it); BatchRenorm_i precedes
    Dense_i.
    """
    dense = sorted((k for k in params if k.startswith("Dense_")), key=lambda k: int(k[6:]))
    norms = sorted((k for k in params if k.startswith("BatchRenorm_")), key=lambda k: int(k[12:]))
    layers = len(norms)
    if len(dense) != layers + 1:
        raise MixiocError(f"unexpected actor layout: {dense} and {norms}")
    arrays = {}
    for i in range(layers):
        arrays[f"w{i}"] = np.asarray(params[dense[i]]["kernel"], np.float32)
        arrays[f"b{i}"] = np.asarray(params[dense[i]]["bias"], np.float32)
        arrays[f"norm_mean{i}"] = np.asarray(batch_stats[norms[i]]["mean"], np.float32)
        arrays[f"norm_var{i}"] = np.asarray(batch_stats[norms[i]]["var"], np.float32)
        arrays[f"norm_scale{i}"] = np.asarray(params[norms[i]]["scale"], np.float32)
        arrays[f"norm_bias{i}"] = np.asarray(params[norms[i]]["bias"], np.float32)
    return arrays


def actor_from_arrays(arrays: dict[str, np.ndarray]) -> ExpertActor:
    layers = sum(1 for k in arrays if k[0] == "w" and k[1:].isdigit())
    if layers == 0:
        raise MixiocError("an expert file holds no layers")
    scale = tuple(jnp.asarray(arrays[f"norm_scale{i}"]
                              / np.sqrt(arrays[f"norm_var{i}"] + BATCH_RENORM_EPSILON))
                  for i in range(layers))
    return ExpertActor(
        weights=tuple(jnp.asarray(arrays[f"w{i}"]) for i in range(layers)),
        biases=tuple(jnp.asarray(arrays[f"b{i}"]) for i in range(layers)),
        norm_shift=tuple(jnp.asarray(arrays[f"norm_mean{i}"]) for i in range(layers)),
        norm_scale=scale,
        norm_bias=tuple(jnp.asarray(arrays[f"norm_bias{i}"]) for i in range(layers)))


def save_expert(path, arrays: dict[str, np.ndarray], header: dict) -> None:
    atomic_write_npz(path, dict(format=EXPERT_FORMAT, version=EXPERT_VERSION, **header), arrays)


def expert_path(task: str) -> Path:
    return EXPERT_DIR / f"{get_task(task).name}.npz"


def load_expert(task_or_path) -> tuple[ExpertActor, dict]:
    """The shipped expert of a task (by name) or an expert file; returns (actor, header)."""
    path = Path(task_or_path)
    if str(task_or_path) in TASKS:
        path = expert_path(str(task_or_path))
        if not path.is_file():
            raise MixiocError(f"no expert is shipped for {task_or_path} ({path}); train one: "
                              f"mixioc train-expert {task_or_path}")
    header, arrays = read_npz(path, EXPERT_FORMAT, EXPERT_VERSION, "expert file")
    try:
        actor = actor_from_arrays(arrays)
    except KeyError as missing:
        raise MixiocError(f"expert file {path} lacks the array {missing}") from None
    return actor, header


# --- batched rollouts ------------------------------------------------------------------------

class Episodes(NamedTuple):
    """Episodes stepped side by side; per-step arrays are (episodes, steps, ...) with `lengths`
    valid steps each (the rest zero)."""

    returns: np.ndarray        # (E,)
    lengths: np.ndarray        # (E,) steps taken
    terminated: np.ndarray     # (E,) bool: ended in a fall, not by the time limit
    states: np.ndarray | None  # (E, T, d_x) x_t
    controls: np.ndarray | None
    next_states: np.ndarray | None


@eqx.filter_jit
def _call(policy_fn, states):
    return policy_fn(states)


def _numpy_policy(policy_fn: Callable) -> Callable:
    def evaluate(states: np.ndarray) -> np.ndarray:
        return np.asarray(_call(policy_fn, jnp.asarray(states, jnp.float32)), np.float64)

    return evaluate


_ENV_POOLS: dict[str, list] = {}


def _environments(task: MujocoTask, count: int) -> list:
    """`count` unwrapped environments of the task, made once per process and reused (making
    one costs milliseconds; evaluations step thousands side by side)."""
    pool = _ENV_POOLS.setdefault(task.name, [])
    while len(pool) < count:
        pool.append(task.make_env(disable_env_checker=True).unwrapped)
    return pool[:count]


def run_episodes(task: str | MujocoTask, policy_fn: Callable | None, seeds, max_steps: int | None
                 = None, record: bool = False, random_key: int | None = None,
                 action_noise: float = 0.0) -> Episodes:
    """Run one episode per seed, all side by side; the policy maps (E, d_x) -> (E, d_u) and is
    called once per step for every episode (ended ones included, so it compiles once).

    Episodes end when the task terminates (a fall) or after `max_steps` (default: the task's
    1000, gymnasium's time limit). `policy_fn=None` is the uniformly random policy; each
    episode draws its own actions from (random_key, its seed), so an episode does not depend
    on which others run beside it. `action_noise` adds Gaussian noise of that standard
    deviation to the policy's actions (drawn the same way). Actions are clipped to the box."""
    task = get_task(task) if isinstance(task, str) else task
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise MixiocError("no episodes to run")
    steps = task.episode_steps if max_steps is None else int(max_steps)
    envs = _environments(task, len(seeds))
    count = len(envs)
    observations = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)])
    low, high = envs[0].action_space.low, envs[0].action_space.high
    policy = None if policy_fn is None else _numpy_policy(policy_fn)
    rngs = [np.random.default_rng([0 if random_key is None else int(random_key), s])
            for s in seeds]
    returns = np.zeros(count)
    lengths = np.zeros(count, dtype=np.int64)
    terminated = np.zeros(count, dtype=bool)
    alive = np.ones(count, dtype=bool)
    if record:
        states = np.zeros((steps, count, task.state_dim))
        controls = np.zeros((steps, count, task.control_dim))
        next_states = np.zeros((steps, count, task.state_dim))
    for t in range(steps):
        live = np.flatnonzero(alive)
        if policy is None:
            actions = np.zeros((count, task.control_dim))
            for i in live:
                actions[i] = rngs[i].uniform(low, high)
        else:
            actions = policy(observations)
            if actions.shape != (count, task.control_dim) or not np.all(
                    np.isfinite(actions[live])):
                raise MixiocError(f"the policy returned {actions.shape} controls, or non-finite "
                                  f"ones; expected finite ({count}, {task.control_dim})")
            if action_noise > 0:
                for i in live:
                    actions[i] = actions[i] + action_noise * rngs[i].normal(size=task.control_dim)
        actions = np.clip(actions, low, high)
        if record:
            states[t, live], controls[t, live] = observations[live], actions[live]
        for i in live:
            observation, reward, fell, _, _ = envs[i].step(actions[i])
            returns[i] += reward
            observations[i] = observation
            if fell:
                alive[i] = False
                terminated[i] = True
        lengths[live] += 1
        if record:
            next_states[t, live] = observations[live]
        if not alive.any():
            break
    if not record:
        return Episodes(returns, lengths, terminated, None, None, None)
    used = int(lengths.max())
    swap = lambda a: np.ascontiguousarray(np.swapaxes(a[:used], 0, 1))  # noqa: E731
    return Episodes(returns, lengths, terminated, swap(states), swap(controls),
                    swap(next_states))


def evaluate(task, policy_fn: Callable | None, episodes: int = 100, seed: int = TEST_SEED,
             max_steps: int | None = None) -> np.ndarray:
    """Undiscounted returns of `episodes` episodes reset with seeds seed, seed + 1, ..."""
    return run_episodes(task, policy_fn, range(seed, seed + episodes), max_steps).returns


# --- demonstrations (Sec. V-B) ---------------------------------------------------------------

SEGMENT = 5
"""Sub-optimal demonstrations keep the last SEGMENT pairs of each random episode that fell."""


def expert_pairs(task: str, actor, seeds) -> Demonstrations:
    """Every (x_t, u_t, x_{t+1}) of the expert's episodes (one per seed), labelled optimal."""
    episodes = run_episodes(task, actor, seeds, record=True)
    return _flatten(episodes, np.asarray(list(seeds)), optimal=True,
                    keep=lambda length: (0, length))


def fall_segments(task: str, seeds, keep: int = SEGMENT,
                  max_steps: int | None = None) -> Demonstrations:
    """The last `keep` pairs of every uniformly random episode that ended in a fall
    (terminated, not truncated), the final, fallen state included as the last x_{t+1};
    labelled sub-optimal. Episodes shorter than `keep` give all their pairs; episodes that
    survive to the time limit give none."""
    seeds = np.asarray(list(seeds))
    episodes = run_episodes(task, None, seeds, max_steps, record=True, random_key=7)
    fell = episodes.terminated

    def keep_rows(length):
        return max(0, length - keep), length

    if not fell.any():
        raise MixiocError(f"none of {len(seeds)} random episodes fell")
    chosen = Episodes(*(None if a is None else a[fell] for a in episodes))
    return _flatten(chosen, seeds[fell], optimal=False, keep=keep_rows)


def _flatten(episodes: Episodes, episode_ids, optimal: bool, keep) -> Demonstrations:
    states, controls, next_states, ids = [], [], [], []
    for i, length in enumerate(episodes.lengths):
        first, last = keep(int(length))
        states.append(episodes.states[i, first:last])
        controls.append(episodes.controls[i, first:last])
        next_states.append(episodes.next_states[i, first:last])
        ids.append(np.full(last - first, int(episode_ids[i])))
    if not states:
        raise MixiocError("no episodes to take pairs from")
    states = np.concatenate(states)
    return Demonstrations(states, np.concatenate(controls), np.full(len(states), optimal),
                          episode_ids=np.concatenate(ids),
                          next_states=np.concatenate(next_states))


def simulator_control_matrix(task: str, states, controls, eps: float = 0.05,
                             env=None) -> np.ndarray:
    """The simulator's own one-step control matrix dx_{t+1}/du at (x, u), by central
    differences of gymnasium's step, shape (n, d_x, d_u): what a learned G_nu(x) tries to be.

    The MuJoCo state is rebuilt from the observation (qpos[0], the forward position, is not
    observed; the dynamics do not depend on it). Observed speeds are clipped to +-10, so a
    state whose speed hits the clip is rebuilt inexactly; such states are rare on the experts'
    paths.
    """
    spec = get_task(task)
    if env is None:  # a pooled environment: it is reset before any rollout uses it
        env = _environments(spec, 1)[0]
        env.reset(seed=0)
    nq = env.model.nq
    states, controls = np.asarray(states, np.float64), np.asarray(controls, np.float64)
    out = np.zeros((len(states), spec.state_dim, spec.control_dim))
    for i, (x, u) in enumerate(zip(states, controls, strict=True)):
        qpos = np.concatenate([[0.0], x[:nq - 1]])
        qvel = x[nq - 1:]
        for j in range(spec.control_dim):
            ends = []
            for sign in (1.0, -1.0):
                env.set_state(qpos, qvel)
                pushed = u.copy()
                pushed[j] = pushed[j] + sign * eps
                ends.append(env.step(pushed)[0])
            out[i, :, j] = (ends[0] - ends[1]) / (2 * eps)
    return out
