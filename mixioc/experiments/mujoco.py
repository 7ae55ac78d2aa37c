"""The paper's Fig. 2 on MuJoCo Hopper and Walker2d, with learned dynamics.

Fig. 2a: the dynamic network's next-state error on held-out optimal and held-out sub-optimal
pairs, against N, for 0/10/30/50% sub-optimal training pairs.
Fig. 2b: average return of IOCfDMQ (5/10/30/50% sub-optimal) against IOCfOD (the same value
network, optimal pairs only), each fitted on dynamics learned from its own training pairs,
with behaviour cloning beside them; N from the paper's 40..120 and far beyond.

Data: optimal pairs from the shipped expert's episodes, sub-optimal pairs the last 5 pairs of
random episodes that fell (`mixioc.tasks.mujoco`). Pools of both are made once per output
folder (pools.npz); every (N, mix, seed) draws its pairs from them, the test pairs and episodes
come from seeds nothing else uses. Results are written after every group of fits, so an
interrupted run resumes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from mixioc.core.data import Demonstrations
from mixioc.core.dynamics import (
    DynamicsConfig,
    DynamicsModel,
    compiled_train,
    prediction_error,
    stack_transitions,
)
from mixioc.core.errors import MixiocError
from mixioc.core.fit import FitConfig, family
from mixioc.core.io import atomic_write_text
from mixioc.experiments.batched import fit_stack
from mixioc.experiments.records import claim, read_rows, write_rows
from mixioc.tasks import mujoco

DYNAMICS_COLUMNS = ("task", "suboptimal_fraction", "n_pairs", "seed", "error_optimal",
                    "error_suboptimal")
RETURN_COLUMNS = ("method", "suboptimal_fraction", "n_pairs", "seed", "average_return",
                  "normalized_score", "policy_error", "fit_seconds")
"""policy_error: RMS difference from the expert's controls on the held-out optimal pairs, the
fit's error where the expert goes (returns also depend on where the policy itself goes)."""
TAU = 0.8
"""Discount time constant: exp(-dt / tau) = 0.99 per step at dt = 0.008 (the experts' gamma).
It enters neither the fit nor the policy, only a recovered reward."""


@dataclasses.dataclass(frozen=True)
class MujocoConfig:
    task: str = "hopper"
    n_pairs: tuple[int, ...] = (40, 60, 80, 100, 120)
    """The paper's N for Fig. 2a and 2b."""
    extended_pairs: tuple[int, ...] = (300, 1000, 3000, 10000)
    """Further N for Fig. 2b only, to see where each method reaches the expert, if it does."""
    dynamics_fractions: tuple[float, ...] = (0.0, 0.1, 0.3, 0.5)
    return_fractions: tuple[float, ...] = (0.05, 0.1, 0.3, 0.5)
    methods: tuple[str, ...] = ("iocfdmq", "iocfod", "bc")
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    episodes: int = 100
    """Test episodes per fit (and for the expert and random references)."""
    test_pairs: int = 100
    """Held-out optimal and held-out sub-optimal pairs for Fig. 2a."""
    expert_episodes: int = 12
    """Expert episodes in the optimal pool (up to 1000 pairs each)."""
    fall_episodes: int = 1200
    """Random episodes for the sub-optimal pool (most fall, giving 5 pairs each)."""
    sampling: str = "consecutive"
    """How optimal training pairs are drawn from the expert's episodes (see `draw`)."""
    dynamics: DynamicsConfig = DynamicsConfig()
    fit_overrides: tuple[tuple[str, float], ...] = (("batch_size", 512),)
    """FitConfig fields for every value and BC fit, as (name, value) pairs."""
    method_overrides: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    """Per method, further FitConfig fields (the search's choices), applied last."""

    def fit_config(self, method: str | None = None) -> FitConfig:
        chosen = dict(dict(self.method_overrides).get(method, ()))
        return FitConfig().replace(**dict(self.fit_overrides)).replace(**chosen)

    def digest(self) -> str:
        text = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)
        expert = mujoco.expert_path(self.task)
        if expert.is_file():
            text += hashlib.sha256(expert.read_bytes()).hexdigest()
        for method in self.methods:
            text += json.dumps(dataclasses.asdict(self.fit_config(method)), sort_keys=True,
                               default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def validate(self) -> None:
        mujoco.get_task(self.task)
        if not self.seeds or not self.n_pairs or self.episodes < 1:
            raise MixiocError("a MuJoCo sweep needs seeds, pair counts and episodes")
        for f in self.dynamics_fractions + self.return_fractions:
            if not 0.0 <= f < 1.0:
                raise MixiocError(f"sub-optimal fractions must lie in [0, 1), got {f}")
        unknown = set(self.methods) - {"iocfdmq", "iocfod", "bc", "label-blind"}
        if unknown:
            raise MixiocError(f"the MuJoCo sweep runs iocfdmq, iocfod, label-blind and bc, "
                              f"not {sorted(unknown)}")
        if self.sampling not in ("consecutive", "uniform"):
            raise MixiocError(f"sampling must be 'consecutive' or 'uniform', not "
                              f"{self.sampling!r}")
        for method in self.methods:
            self.fit_config(method).validate()
        self.dynamics.validate()


CHOSEN_HYPERPARAMETERS = Path(__file__).with_name("mujoco_hyperparameters.json")
"""Per task, the settings `search` chose on validation episodes; read by `default_config`."""


def chosen_hyper(task: str, path=CHOSEN_HYPERPARAMETERS) -> tuple:
    """The recorded choices for `task` as MujocoConfig.method_overrides (empty if none)."""
    path = Path(path)
    if not path.is_file():
        return ()
    try:
        chosen = json.loads(path.read_text()).get(task, {}).get("chosen", {})
    except (OSError, json.JSONDecodeError, AttributeError):
        raise MixiocError(f"{path} is unreadable; run `mixioc search {task}` again") from None
    return tuple((method, tuple(sorted(settings.items())))
                 for method, settings in sorted(chosen.items()))


def default_config(task: str, quick: bool = False) -> MujocoConfig:
    hyper = chosen_hyper(task)
    if quick:
        return MujocoConfig(task=task, n_pairs=(40, 120), extended_pairs=(1000,),
                            dynamics_fractions=(0.0, 0.3), return_fractions=(0.1, 0.3),
                            seeds=(0, 1), episodes=10, expert_episodes=4, fall_episodes=500,
                            method_overrides=hyper)
    return MujocoConfig(task=task, method_overrides=hyper)


# --- data ------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class DataPools:
    optimal: Demonstrations
    suboptimal: Demonstrations
    test_optimal: Demonstrations
    test_suboptimal: Demonstrations


def make_pools(config: MujocoConfig, actor) -> DataPools:
    """Optimal and sub-optimal pools and test sets, each from its own episode seeds."""
    task, base = config.task, mujoco.DEMONSTRATION_SEED
    optimal = mujoco.expert_pairs(task, actor, range(base, base + config.expert_episodes))
    suboptimal = mujoco.fall_segments(task, range(2 * base, 2 * base + config.fall_episodes))
    test_episodes = max(2, -(-config.test_pairs // 200) + 1)
    test_optimal = mujoco.expert_pairs(task, actor, range(base + 50_000,
                                                          base + 50_000 + test_episodes))
    test_suboptimal = mujoco.fall_segments(
        task, range(2 * base + 500_000, 2 * base + 500_000 + 4 * config.test_pairs // 5))
    rng = np.random.default_rng(0)
    pick = lambda d: d.subset(np.sort(rng.choice(d.n, min(d.n, config.test_pairs),  # noqa: E731
                                                 replace=False)))
    return DataPools(optimal, suboptimal, pick(test_optimal), pick(test_suboptimal))


POOL_VERSION = 2
"""Bumped whenever the way pools are made changes, so old pool files are remade."""


def _pools_digest(config: MujocoConfig) -> str:
    expert = mujoco.expert_path(config.task)
    text = json.dumps([POOL_VERSION, config.task, config.expert_episodes, config.fall_episodes,
                       config.test_pairs, mujoco.SEGMENT,
                       hashlib.sha256(expert.read_bytes()).hexdigest() if expert.is_file()
                       else None])
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def load_or_make_pools(config: MujocoConfig, out: Path, actor) -> DataPools:
    """The pools in `out`, made afresh when missing, damaged, or made for another expert or
    other pool settings."""
    names = ("optimal", "suboptimal", "test_optimal", "test_suboptimal")
    paths = {name: out / f"pool_{name}.npz" for name in names}
    stamp = out / "pools.json"
    digest = _pools_digest(config)
    fresh = stamp.is_file() and stamp.read_text().strip() == digest
    if fresh and all(p.is_file() for p in paths.values()):
        try:
            return DataPools(**{name: Demonstrations.load(p) for name, p in paths.items()})
        except MixiocError:
            pass  # a damaged pool is remade
    pools = make_pools(config, actor)
    for name, path in paths.items():
        getattr(pools, name).save(path)
    atomic_write_text(stamp, digest + "\n")
    return pools


def _split(n_pairs: int, fraction: float) -> tuple[int, int]:
    """(sub-optimal, optimal) pair counts of N pairs at a sub-optimal share."""
    n_sub = int(round(n_pairs * fraction))
    return n_sub, n_pairs - n_sub


def check_pools(config: MujocoConfig, pools: DataPools) -> None:
    """Refuse, before any fit, a sweep that asks the pools for more pairs than they hold."""
    needs = [(n, f) for n in config.n_pairs for f in config.dynamics_fractions]
    needs += [(n, f) for n in set(config.n_pairs) | set(config.extended_pairs)
              for f in (0.0,) + config.return_fractions]
    for n, f in needs:
        n_sub, n_opt = _split(n, f)
        if n_opt > pools.optimal.n or n_sub > pools.suboptimal.n:
            raise MixiocError(f"N={n} at {f:.0%} sub-optimal needs {n_opt} optimal and {n_sub} "
                              f"sub-optimal pairs; the pools hold {pools.optimal.n} and "
                              f"{pools.suboptimal.n} (raise expert_episodes / fall_episodes)")


def draw(pools: DataPools, n_pairs: int, fraction: float, seed: int,
         sampling: str = "consecutive") -> Demonstrations:
    """N pairs, round(N * fraction) of them sub-optimal.

    Sub-optimal pairs come as whole 5-pair fall segments (the last one trimmed to fit), in
    random order. Optimal pairs, with `sampling="consecutive"` (the paper's setting, whose
    time-correlated expert pairs are what mixing is said to help), are N(1 - fraction)
    consecutive pairs of the expert's episodes (laid end to end) from a random start; with
    "uniform" they are
    drawn without replacement from the whole pool.
    """
    n_sub, n_opt = _split(n_pairs, fraction)
    if n_opt == 0:
        raise MixiocError(f"N={n_pairs} at {fraction:.0%} sub-optimal leaves no optimal pair")
    if n_opt > pools.optimal.n or n_sub > pools.suboptimal.n:
        raise MixiocError(f"N={n_pairs} at {fraction:.0%} sub-optimal needs {n_opt} optimal and "
                          f"{n_sub} sub-optimal pairs; the pools hold {pools.optimal.n} and "
                          f"{pools.suboptimal.n} (raise expert_episodes / fall_episodes)")
    rng = np.random.default_rng([int(n_pairs), int(round(fraction * 1000)), int(seed)])
    if sampling == "consecutive":
        start = int(rng.integers(0, pools.optimal.n - n_opt + 1))
        optimal = pools.optimal.subset(np.arange(start, start + n_opt))
    elif sampling == "uniform":
        optimal = pools.optimal.subset(np.sort(rng.choice(pools.optimal.n, n_opt,
                                                          replace=False)))
    else:
        raise MixiocError(f"sampling must be 'consecutive' or 'uniform', not {sampling!r}")
    if n_sub == 0:
        return optimal
    episodes = np.unique(pools.suboptimal.episode_ids)
    rows: list[int] = []
    for episode in rng.permutation(episodes):
        segment = np.flatnonzero(pools.suboptimal.episode_ids == episode)
        # a segment cut to fit keeps its end: the fall is the most informative pair
        rows.extend(segment[-(n_sub - len(rows)):])
        if len(rows) >= n_sub:
            break
    suboptimal = pools.suboptimal.subset(np.asarray(rows))
    falls = sorted(int(e) for e in np.unique(suboptimal.episode_ids))
    return Demonstrations(
        np.concatenate([optimal.states, suboptimal.states]),
        np.concatenate([optimal.controls, suboptimal.controls]),
        np.concatenate([optimal.optimal, suboptimal.optimal]),
        episode_ids=np.concatenate([optimal.episode_ids, suboptimal.episode_ids]),
        next_states=np.concatenate([optimal.next_states, suboptimal.next_states]),
        metadata={"terminated_episodes": falls})


def fit_dynamics_many(sets: list[Demonstrations], seeds: list[int],
                      config: DynamicsConfig) -> DynamicsModel:
    """One dynamic network per data set, all in one vmapped program; returns them stacked."""
    data, normalisers = stack_transitions(sets)
    d_x, d_u = sets[0].state_dim, sets[0].control_dim
    train = compiled_train(d_x, d_u, config)
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    models, losses = eqx.filter_vmap(train)(keys, data, normalisers)
    if not np.all(np.isfinite(np.asarray(losses))):
        raise MixiocError("a dynamics fit diverged (non-finite loss)")
    return models


def _pick(stacked, index: int):
    return jax.tree_util.tree_map(lambda a: a[index] if eqx.is_array(a) else a, stacked)


# --- Fig. 2a ---------------------------------------------------------------------------------

def run_dynamics(config: MujocoConfig, pools: DataPools, out: Path, progress: bool) -> list:
    path = out / "dynamics.csv"
    rows = read_rows(path, DYNAMICS_COLUMNS)
    done = {(r["suboptimal_fraction"], int(r["n_pairs"]), int(r["seed"])) for r in rows}
    bar = tqdm(total=len(config.n_pairs), desc=f"{config.task} Fig. 2a dynamics", unit="N",
               disable=not progress)
    for n in config.n_pairs:
        cells = [(f, s) for f in config.dynamics_fractions for s in config.seeds
                 if (f"{f:.2f}", n, s) not in done]
        if cells:
            sets = [draw(pools, n, f, s, config.sampling) for f, s in cells]
            models = fit_dynamics_many(sets, [s for _, s in cells], config.dynamics)
            for i, (f, s) in enumerate(cells):
                model = _pick(models, i)
                errors = [float(prediction_error(model, t.states, t.controls,
                                                 t.next_states).mean())
                          for t in (pools.test_optimal, pools.test_suboptimal)]
                rows.append({"task": config.task, "suboptimal_fraction": f"{f:.2f}",
                             "n_pairs": n, "seed": s, "error_optimal": f"{errors[0]:.6f}",
                             "error_suboptimal": f"{errors[1]:.6f}"})
            write_rows(path, rows, DYNAMICS_COLUMNS, _dynamics_order)
        bar.update(1)
    bar.close()
    return rows


def _dynamics_order(row):
    return (float(row["suboptimal_fraction"]), int(row["n_pairs"]), int(row["seed"]))


# --- Fig. 2b ---------------------------------------------------------------------------------

class LearnedPolicies(eqx.Module):
    """F fitted policies stacked on a leading axis, each clip(R^-1 G_nu(x)^T grad V(x) / dt)
    with its own learned G_nu (or a cloned policy); called on (F * E, d_x) states, model-major,
    it returns (F * E, d_u) in one pass."""

    values: eqx.Module | None
    dynamics: eqx.Module | None
    cloned: eqx.Module | None
    gain: jax.Array       # R^-1 / dt, (d_u, d_u)
    low: jax.Array
    high: jax.Array
    count: int = eqx.field(static=True)

    def __call__(self, states):
        grouped = states.reshape(self.count, -1, states.shape[-1])
        if self.cloned is not None:
            controls = eqx.filter_vmap(lambda net, x: jax.vmap(net)(x))(self.cloned, grouped)
        else:
            def one(value, dynamics, x):
                columns = jnp.swapaxes(jax.vmap(dynamics.control_matrix)(x), 1, 2)
                return value.values_and_derivatives(x, columns)[1] @ self.gain.T

            controls = eqx.filter_vmap(one)(self.values, self.dynamics, grouped)
        return jnp.clip(controls, self.low, self.high).reshape(states.shape[0], -1)


class PolicyChain(eqx.Module):
    """Several stacks called as one policy: each takes its share of the states, in order."""

    stacks: tuple

    def __call__(self, states):
        per_model = states.shape[0] // sum(p.count for p in self.stacks)
        parts, start = [], 0
        for p in self.stacks:
            stop = start + p.count * per_model
            parts.append(p(states[start:stop]))
            start = stop
        return jnp.concatenate(parts)


def references(config: MujocoConfig, actor) -> dict:
    expert = mujoco.evaluate(config.task, actor, config.episodes)
    random = mujoco.evaluate(config.task, None, config.episodes)
    return {name: {"mean": float(r.mean()), "std": float(r.std())}
            for name, r in (("expert", expert), ("random", random))}


def _fits_of(config: MujocoConfig):
    """(method, fraction) fits of one (N, seed), in stacking order."""
    fits = []
    for method in config.methods:
        if method in ("iocfdmq", "label-blind"):
            fits += [(method, f) for f in config.return_fractions]
        else:
            fits.append((method, 0.0))
    return fits


def run_returns(config: MujocoConfig, pools: DataPools, refs: dict, out: Path,
                progress: bool, episode_seed: int = mujoco.TEST_SEED) -> list:
    path = out / "returns.csv"
    rows = read_rows(path, RETURN_COLUMNS)
    done = {(r["method"], r["suboptimal_fraction"], int(r["n_pairs"]), int(r["seed"]))
            for r in rows}
    task = mujoco.get_task(config.task)
    spread = refs["expert"]["mean"] - refs["random"]["mean"]
    all_n = tuple(sorted(set(config.n_pairs) | set(config.extended_pairs)))
    bar = tqdm(total=len(all_n), desc=f"{config.task} Fig. 2b returns", unit="N",
               disable=not progress)
    for n in all_n:
        cells = [(m, f, s) for s in config.seeds for m, f in _fits_of(config)
                 if (m, f"{f:.2f}", n, s) not in done]
        if not cells:
            bar.update(1)
            continue
        bar.set_postfix_str(f"N={n}")
        started = time.perf_counter()
        cells = [(m, f, s, config.fit_config(m)) for m, f, s in cells]
        policies, order = _fit_group(config, pools, task, n, cells)
        fit_seconds = (time.perf_counter() - started) / len(cells)
        returns = _evaluate_group(task, policies, len(order), config.episodes, episode_seed)
        errors = _policy_errors(policies, len(order), pools.test_optimal)
        for (method, fraction, seed, _), value, error in zip(order, returns, errors,
                                                             strict=True):
            rows.append({"method": method, "suboptimal_fraction": f"{fraction:.2f}",
                         "n_pairs": n, "seed": seed, "average_return": f"{value:.2f}",
                         "normalized_score": f"{(value - refs['random']['mean']) / spread:.4f}",
                         "policy_error": f"{error:.4f}", "fit_seconds": f"{fit_seconds:.3f}"})
        write_rows(path, rows, RETURN_COLUMNS, _return_order)
        bar.update(1)
    bar.close()
    return rows


def _return_order(row):
    return (row["method"], float(row["suboptimal_fraction"]), int(row["n_pairs"]),
            int(row["seed"]))


def _evaluate_group(task, policies, fits: int, episodes: int, episode_seed: int) -> np.ndarray:
    """Average return per fit, every fit's episodes stepped side by side."""
    seeds = [episode_seed + e for _ in range(fits) for e in range(episodes)]
    returns = mujoco.run_episodes(task, PolicyChain(tuple(policies)), seeds).returns
    return returns.reshape(fits, episodes).mean(axis=1)


def _policy_errors(policies, fits: int, test: Demonstrations) -> np.ndarray:
    """Per fit, the RMS difference from the expert's controls at held-out expert states."""
    states = jnp.asarray(np.tile(test.states, (fits, 1)), jnp.float32)
    controls = np.asarray(PolicyChain(tuple(policies))(states)).reshape(fits, test.n, -1)
    return np.sqrt(np.mean((controls - test.controls[None]) ** 2, axis=(1, 2)))


def _fit_group(config, pools, task, n, cells):
    """Fit every cell (method, fraction, seed, FitConfig) of one N: dynamics per data set
    (vmapped), then the value fits as one stack and the cloned policies as another.
    Returns (policies, cells in their order)."""
    sets = [draw(pools, n, f, s, config.sampling) for _, f, s, _ in cells]
    value_cells = [i for i, cell in enumerate(cells) if family(cell[0]) == "value"]
    bc_cells = [i for i, cell in enumerate(cells) if family(cell[0]) == "bc"]
    gain = jnp.asarray(np.linalg.inv(task.control_cost) / task.dt, jnp.float32)
    low, high = -jnp.ones(task.control_dim), jnp.ones(task.control_dim)
    policies, order = [], []
    if value_cells:
        # The dynamics a method sees are learned from its own training pairs (IOCfOD: the
        # optimal ones only), as the method would be given them.
        training = [sets[i] if cells[i][0] != "iocfod" else sets[i].optimal_only()
                    for i in value_cells]
        dynamics = fit_dynamics_many(training, [cells[i][2] for i in value_cells],
                                     config.dynamics)
        systems = [_pick(dynamics, j).as_system(task.control_cost, TAU, (-1.0, 1.0),
                                                dt=task.dt)
                   for j in range(len(value_cells))]
        stacked, _ = fit_stack(systems, [sets[i] for i in value_cells],
                               [cells[i][0] for i in value_cells],
                               [cells[i][2] for i in value_cells],
                               [cells[i][3] for i in value_cells])
        policies.append(LearnedPolicies(stacked.value_models, dynamics, None, gain, low, high,
                                        len(value_cells)))
        order += [cells[i] for i in value_cells]
    if bc_cells:
        placeholder = _placeholder_system(task)
        stacked, _ = fit_stack(placeholder, [sets[i] for i in bc_cells], ["bc"] * len(bc_cells),
                               [cells[i][2] for i in bc_cells], [cells[i][3] for i in bc_cells])
        policies.append(LearnedPolicies(None, None, stacked.cloned, gain, low, high,
                                        len(bc_cells)))
        order += [cells[i] for i in bc_cells]
    return policies, order


def _placeholder_system(task):
    """Behaviour cloning never reads the dynamics; fit_stack still wants a system for R and
    the bounds."""
    from mixioc.core.system import ControlAffineSystem

    d_x, d_u = task.state_dim, task.control_dim
    return ControlAffineSystem(lambda x: jnp.zeros(d_x), lambda x: jnp.ones((d_x, d_u)),
                               task.control_cost, TAU, (-1.0, 1.0), state_dim=d_x)


# --- the whole reproduction ------------------------------------------------------------------

def run(config: MujocoConfig, out_dir, progress: bool = True) -> dict:
    """Fig. 2a and 2b into `out_dir` (resuming what is there); returns the summary."""
    config.validate()
    out = Path(out_dir)
    claim(out, config.digest(), {"config": dataclasses.asdict(config)})
    actor, header = mujoco.load_expert(config.task)
    pools = load_or_make_pools(config, out, actor)
    check_pools(config, pools)
    refs_path = out / "references.json"
    if refs_path.is_file():
        refs = json.loads(refs_path.read_text())
    else:
        refs = references(config, actor)
        atomic_write_text(refs_path, json.dumps(refs, indent=2))
    dynamics_rows = run_dynamics(config, pools, out, progress)
    return_rows = run_returns(config, pools, refs, out, progress)
    summary = summarise(config, refs, dynamics_rows, return_rows)
    summary["control_rms"] = float(np.sqrt(np.mean(pools.test_optimal.controls ** 2)))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "table.md", markdown_tables(summary))
    from mixioc.experiments.plots import plot_dynamics_error, plot_mujoco_returns

    plot_dynamics_error(summary, out / f"fig2a_{config.task}.png")
    plot_mujoco_returns(summary, out / f"fig2b_{config.task}.png")
    return summary


def summarise(config, refs, dynamics_rows, return_rows) -> dict:
    dynamics: dict = {}
    for r in dynamics_rows:
        dynamics.setdefault(float(r["suboptimal_fraction"]), {}).setdefault(
            int(r["n_pairs"]), []).append((float(r["error_optimal"]),
                                           float(r["error_suboptimal"])))
    dynamics_lines = []
    for fraction, by_n in sorted(dynamics.items()):
        points = []
        for n, values in sorted(by_n.items()):
            v = np.array(values)
            points.append({"n_pairs": n, "optimal_mean": float(v[:, 0].mean()),
                           "optimal_std": float(v[:, 0].std()),
                           "suboptimal_mean": float(v[:, 1].mean()),
                           "suboptimal_std": float(v[:, 1].std()), "seeds": len(v)})
        dynamics_lines.append({"suboptimal_fraction": fraction, "points": points})
    returns: dict = {}
    for r in return_rows:
        returns.setdefault((r["method"], float(r["suboptimal_fraction"])), {}).setdefault(
            int(r["n_pairs"]), []).append((float(r["average_return"]),
                                           float(r["normalized_score"]),
                                           float(r["policy_error"])))
    lines = []
    for (method, fraction), by_n in sorted(returns.items()):
        points = []
        for n, values in sorted(by_n.items()):
            v = np.array(values)
            points.append({"n_pairs": n, "mean": float(v[:, 0].mean()),
                           "std": float(v[:, 0].std()), "normalized": float(v[:, 1].mean()),
                           "policy_error": float(v[:, 2].mean()), "seeds": len(v)})
        lines.append({"method": method, "suboptimal_fraction": fraction,
                      "label": label(method, fraction), "points": points})
    return {"task": config.task, "references": refs, "dynamics": dynamics_lines,
            "lines": lines, "episodes": config.episodes, "seeds": list(config.seeds)}


def label(method: str, fraction: float) -> str:
    names = {"iocfdmq": "IOCfDMQ", "iocfod": "IOCfOD", "bc": "BC",
             "label-blind": "label-blind IOCfOD"}
    if method in ("iocfdmq", "label-blind"):
        return f"{names[method]} {100 - 100 * fraction:.0f}/{100 * fraction:.0f}"
    return names[method]


def markdown_tables(summary: dict) -> str:
    refs = summary["references"]
    ns = sorted({p["n_pairs"] for line in summary["dynamics"] for p in line["points"]})
    out = [f"### {summary['task']}: Fig. 2a, next-state L2 error of the dynamic network",
           "", "| sub-optimal share | test set | " + " | ".join(f"N={n}" for n in ns) + " |",
           "|" + "---|" * (len(ns) + 2)]
    for line in summary["dynamics"]:
        by_n = {p["n_pairs"]: p for p in line["points"]}
        for which in ("optimal", "suboptimal"):
            cells = [f"{by_n[n][which + '_mean']:.3f} ± {by_n[n][which + '_std']:.3f}"
                     if n in by_n else "" for n in ns]
            out.append(f"| {line['suboptimal_fraction']:.0%} | {which} | " + " | ".join(cells)
                       + " |")
    ns = sorted({p["n_pairs"] for line in summary["lines"] for p in line["points"]})
    out += ["", f"### {summary['task']}: Fig. 2b, average return (normalised score)", "",
            "| method | " + " | ".join(f"N={n}" for n in ns) + " |", "|" + "---|" * (len(ns) + 1)]
    for line in summary["lines"]:
        by_n = {p["n_pairs"]: p for p in line["points"]}
        cells = [f"{by_n[n]['mean']:.0f} ± {by_n[n]['std']:.0f} ({by_n[n]['normalized']:.2f})"
                 if n in by_n else "" for n in ns]
        out.append(f"| {line['label']} | " + " | ".join(cells) + " |")
    out += ["", f"### {summary['task']}: policy error at held-out expert states (RMS, "
            "control units; the controls' own RMS is "
            f"{summary.get('control_rms', float('nan')):.2f})", "",
            "| method | " + " | ".join(f"N={n}" for n in ns) + " |", "|" + "---|" * (len(ns) + 1)]
    for line in summary["lines"]:
        by_n = {p["n_pairs"]: p for p in line["points"]}
        cells = [f"{by_n[n]['policy_error']:.3f}" if n in by_n else "" for n in ns]
        out.append(f"| {line['label']} | " + " | ".join(cells) + " |")
    out += ["", f"Mean ± std over {len(summary['seeds'])} seeds of the average return over "
            f"{summary['episodes']} test episodes. Expert {refs['expert']['mean']:.0f} ± "
            f"{refs['expert']['std']:.0f}, random {refs['random']['mean']:.0f} ± "
            f"{refs['random']['std']:.0f}."]
    return "\n".join(out) + "\n"


# --- the hyper-parameter search --------------------------------------------------------------

SEARCH_GRIDS = {
    "iocfod": [{"learning_rate": lr, "output_gain": g}
               for lr in (1e-3, 3e-3, 1e-2) for g in (1.0, 30.0, 1000.0)],
    "iocfdmq": [{"lambda_minus": lm, "margin": mg}
                for lm in (0.1, 1.0, 10.0) for mg in (0.1, 0.5, 2.0)],
    "bc": [{"learning_rate": lr} for lr in (1e-3, 3e-3, 1e-2)],
}
"""As the pendulum's: IOCfDMQ varies its own two settings on top of the learning rate and
output gain that IOCfOD's search chose (the same network and optimiser)."""
SEARCH_SEEDS = (1000, 1001)
"""Demonstration seeds of the search, disjoint from the sweep's."""
SEARCH_PAIRS = (120, 1000)
SEARCH_FRACTION = 0.1
"""IOCfDMQ's mix during the search; the choice is shared by every mix."""


def search(config: MujocoConfig, out_dir, episodes: int = 10, progress: bool = True,
           record=CHOSEN_HYPERPARAMETERS) -> dict:
    """Choose each method's settings by the mean return over validation episodes (seeds from
    VALIDATION_SEED, never the test ones) at SEARCH_PAIRS, with demonstration seeds
    SEARCH_SEEDS; record them under the task in `record` (None: don't)."""
    config.validate()
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    actor, _ = mujoco.load_expert(config.task)
    pools = load_or_make_pools(config, out, actor)
    task = mujoco.get_task(config.task)
    chosen: dict = {}
    scores: dict = {}
    order = [m for m in ("iocfod", "iocfdmq", "bc") if m in SEARCH_GRIDS]
    bar = tqdm(total=len(order) * len(SEARCH_PAIRS), desc=f"{config.task} search",
               disable=not progress)
    for method in order:
        base = dict(chosen.get("iocfod", {})) if method == "iocfdmq" else {}
        grid = SEARCH_GRIDS[method]
        totals = np.zeros(len(grid))
        fraction = SEARCH_FRACTION if method == "iocfdmq" else 0.0
        for n in SEARCH_PAIRS:
            cells = [(method, fraction, seed, config.fit_config().replace(**base, **point))
                     for point in grid for seed in SEARCH_SEEDS]
            policies, fitted = _fit_group(config, pools, task, n, cells)
            returns = _evaluate_group(task, policies, len(fitted), episodes,
                                      mujoco.VALIDATION_SEED)
            totals += returns.reshape(len(grid), len(SEARCH_SEEDS)).sum(axis=1)
            bar.update(1)
        means = totals / (len(SEARCH_PAIRS) * len(SEARCH_SEEDS))
        best = int(np.argmax(means))
        chosen[method] = {**base, **grid[best]}
        scores[method] = [{"settings": point, "validation_return": float(m)}
                          for point, m in zip(grid, means, strict=True)]
    bar.close()
    result = {"chosen": chosen, "scores": scores, "seconds": time.perf_counter() - started,
              "pairs": list(SEARCH_PAIRS), "seeds": list(SEARCH_SEEDS), "episodes": episodes,
              "sampling": config.sampling}
    if record is not None:
        record = Path(record)
        recorded = json.loads(record.read_text()) if record.is_file() else {}
        recorded[config.task] = result
        atomic_write_text(record, json.dumps(recorded, indent=2) + "\n")
    return result
