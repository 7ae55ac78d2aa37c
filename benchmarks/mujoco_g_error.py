"""How well does the dynamic network learn G, the only part of the dynamics the policy uses?

For each task, N and sub-optimal share, fits the dynamic network on the sweep's training pairs
(seeds 0-2) and compares its G_nu(x) with the simulator's own dx_{t+1}/du (central differences
of gymnasium's step at the demonstrated control) on the held-out optimal and sub-optimal pairs.
Prints the relative Frobenius error ||G_nu - G_sim|| / ||G_sim||, averaged over test states.

    .venv/bin/python benchmarks/mujoco_g_error.py
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mixioc.experiments import mujoco as experiment
from mixioc.tasks import mujoco

N_PAIRS = (120, 1000, 10000)
FRACTIONS = (0.0, 0.3)
SEEDS = (0, 1, 2)


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for task in ("hopper", "walker2d"):
            config = experiment.default_config(task)
            actor, _ = mujoco.load_expert(task)
            pools = experiment.load_or_make_pools(config, Path(folder) / task, actor)
            tests = {"optimal": pools.test_optimal, "sub-optimal": pools.test_suboptimal}
            truth = {name: mujoco.simulator_control_matrix(task, t.states, t.controls)
                     for name, t in tests.items()}
            for n in N_PAIRS:
                for fraction in FRACTIONS:
                    sets = [experiment.draw(pools, n, fraction, s, config.sampling)
                            for s in SEEDS]
                    models = experiment.fit_dynamics_many(sets, list(SEEDS), config.dynamics)
                    errors = {}
                    for name, t in tests.items():
                        states = jnp.asarray(t.states, jnp.float32)
                        learned = np.stack([
                            np.asarray(jax.vmap(experiment._pick(models, i).control_matrix)(
                                states)) for i in range(len(SEEDS))])
                        gap = np.linalg.norm(learned - truth[name][None], axis=(2, 3))
                        size = np.linalg.norm(truth[name], axis=(1, 2))[None]
                        errors[name] = float(np.mean(gap / size))
                    rows.append((task, n, fraction, errors["optimal"], errors["sub-optimal"]))
    print_table(rows)
    print()
    noisy_control()


def print_table(rows) -> None:
    print(f"{'task':<9} {'N':>6} {'sub-opt share':>13} {'G error, optimal':>17} "
          f"{'G error, sub-optimal':>21}")
    print("-" * 70)
    for task, n, fraction, optimal, suboptimal in rows:
        print(f"{task:<9} {n:>6} {fraction:>13.0%} {optimal:>17.2f} {suboptimal:>21.2f}")
    print("\nrelative Frobenius error ||G_nu - G_sim|| / ||G_sim||, mean over 100 held-out "
          f"pairs and seeds {SEEDS}")


NOISE = 0.3
NOISY_EPISODES = 5


def noisy_control() -> None:
    """The positive control: dynamics learned from the 10^4 expert pairs plus transitions of
    the expert with Gaussian action noise (std NOISE; NOISY_EPISODES episodes from their own
    seeds), whose controls vary near the expert's states. Prints G's error at the held-out
    expert states and the return of IOCfOD fitted on the same 10^4 optimal pairs with each
    model (20 test episodes, seed 0)."""
    import mixioc
    from mixioc.core.data import Demonstrations
    from mixioc.core.dynamics import fit_dynamics

    print(f"{'task':<9} {'dynamics learned from':<44} {'G error':>8} {'IOCfOD return':>14}")
    print("-" * 78)
    with tempfile.TemporaryDirectory() as folder:
        for task in ("hopper", "walker2d"):
            config = experiment.default_config(task)
            spec = mujoco.get_task(task)
            actor, _ = mujoco.load_expert(task)
            pools = experiment.load_or_make_pools(config, Path(folder) / task, actor)
            test = pools.test_optimal
            truth = mujoco.simulator_control_matrix(task, test.states, test.controls)
            optimal = experiment.draw(pools, 10_000, 0.0, 0, config.sampling)
            seeds = range(3_000_000, 3_000_000 + NOISY_EPISODES)
            noisy = mujoco.run_episodes(task, actor, seeds, record=True, random_key=3,
                                        action_noise=NOISE)
            keep = [(noisy.states[i, :n], noisy.controls[i, :n], noisy.next_states[i, :n])
                    for i, n in enumerate(noisy.lengths)]
            mixed = Demonstrations(
                np.concatenate([optimal.states] + [k[0] for k in keep]),
                np.concatenate([optimal.controls] + [k[1] for k in keep]),
                np.concatenate([optimal.optimal, np.zeros(sum(noisy.lengths), bool)]),
                next_states=np.concatenate([optimal.next_states] + [k[2] for k in keep]))
            fit = dict(config.fit_overrides) | dict(dict(config.method_overrides).get(
                "iocfod", ()))
            for name, data in ((f"{optimal.n} expert pairs", optimal),
                               (f"+ {mixed.n - optimal.n} noisy-expert pairs (std {NOISE})",
                                mixed)):
                model = fit_dynamics(data, config=config.dynamics)
                learned = np.asarray(jax.vmap(model.control_matrix)(
                    jnp.asarray(test.states, jnp.float32)))
                error = np.mean(np.linalg.norm(learned - truth, axis=(1, 2))
                                / np.linalg.norm(truth, axis=(1, 2)))
                system = model.as_system(spec.control_cost, experiment.TAU, (-1.0, 1.0),
                                         dt=spec.dt)
                policy = mixioc.fit(system, optimal, "iocfod", seed=0, **fit)
                returns = mujoco.evaluate(task, policy.policy_fn(), episodes=20)
                print(f"{task:<9} {name:<44} {error:>8.2f} {returns.mean():>14.0f}")
    print(f"\nIOCfOD sees only the {10_000} optimal pairs; only the dynamics' data differ.")


if __name__ == "__main__":
    main()
