"""How well does the dynamic network learn G, the only part of the dynamics the policy uses?

For each task, N and sub-optimal share, fits the dynamic network on the sweep's training pairs
(seeds 0-2) and compares its G_nu(x) with the simulator's own dx_{t+1}/du (central differences
of gymnasium's step at the demonstrated control) on the held-out optimal and sub-optimal pairs.
Prints the relative Frobenius error ||G_nu - G_sim|| / ||G_sim||, averaged over test states.

    .venv/bin/python benchmarks/probes/mujoco_g_error.py [TASK ...]   (default: hopper walker2d)

The balancing tasks of the model-free ladder (inverted-pendulum, inverted-double-pendulum and
their -coverage variants) work too: their MuJoCo state is rebuilt from the observation.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.dynamics import fit_dynamics_many
from mixioc.core.trees import take
from mixioc.experiments.protocols import default_config
from mixioc.tasks import get_task, gym, mujoco

N_PAIRS = (120, 1000, 10000)
FRACTIONS = (0.0, 0.3)
SEEDS = (0, 1, 2)


def main(tasks=("hopper", "walker2d")) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for task in tasks:
            config = default_config(task)
            pools = config.task.prepare(Path(folder) / task, seeds=SEEDS)["pools"]
            tests = {"optimal": pools.test_optimal, "sub-optimal": pools.test_suboptimal}
            truth = {name: mujoco.simulator_control_matrix(config.task, t.states, t.controls)
                     for name, t in tests.items()}
            for n in N_PAIRS:
                for fraction in FRACTIONS:
                    sets = [gym.draw(pools.of(s), n, fraction, s, config.task.sampling)
                            for s in SEEDS]
                    models = fit_dynamics_many(sets, list(SEEDS), config.dynamics)
                    errors = {}
                    for name, t in tests.items():
                        states = jnp.asarray(t.states, jnp.float32)
                        learned = np.stack([
                            np.asarray(jax.vmap(take(models, i).control_matrix)(
                                states)) for i in range(len(SEEDS))])
                        gap = np.linalg.norm(learned - truth[name][None], axis=(2, 3))
                        size = np.linalg.norm(truth[name], axis=(1, 2))[None]
                        errors[name] = float(np.mean(gap / size))
                    rows.append((task, n, fraction, errors["optimal"], errors["sub-optimal"]))
    print_table(rows)
    print()
    noisy_control(tasks)


def print_table(rows) -> None:
    print(f"{'task':<26} {'N':>6} {'sub-opt share':>13} {'G error, optimal':>17} "
          f"{'G error, sub-optimal':>21}")
    print("-" * 87)
    for task, n, fraction, optimal, suboptimal in rows:
        print(f"{task:<26} {n:>6} {fraction:>13.0%} {optimal:>17.2f} {suboptimal:>21.2f}")
    print("\nrelative Frobenius error ||G_nu - G_sim|| / ||G_sim||, mean over 100 held-out "
          f"pairs and seeds {SEEDS}")


NOISE = 0.3
NOISY_EPISODES = 5


def noisy_control(tasks=("hopper", "walker2d")) -> None:
    """The positive control: dynamics learned from the 10^4 expert pairs plus transitions of
    the expert with Gaussian action noise (std NOISE; NOISY_EPISODES episodes from their own
    seeds), whose controls vary near the expert's states. Prints G's error at the held-out
    expert states and the return of IOCfOD fitted on the same 10^4 optimal pairs with each
    model (20 test episodes, seed 0)."""
    import mixioc
    from mixioc.core.data import Demonstrations
    from mixioc.core.dynamics import fit_dynamics

    print(f"{'task':<26} {'dynamics learned from':<44} {'G error':>8} {'IOCfOD return':>14}")
    print("-" * 95)
    with tempfile.TemporaryDirectory() as folder:
        for task in tasks:
            config, spec, actor, pools, optimal = _expert_pairs(task, Path(folder))
            test = pools.test_optimal
            truth = mujoco.simulator_control_matrix(spec, test.states, test.controls)
            seeds = range(3_000_000, 3_000_000 + NOISY_EPISODES)
            low, high = spec.control_bounds
            noisy = gym.run_episodes(spec.env_id, gym.jax_policy(actor), seeds, record=True,
                                     random_key=3, action_noise=NOISE * (high - low) / 2)
            keep = [(noisy.states[i, :n], noisy.controls[i, :n], noisy.next_states[i, :n])
                    for i, n in enumerate(noisy.lengths)]
            mixed = Demonstrations(
                np.concatenate([optimal.states] + [k[0] for k in keep]),
                np.concatenate([optimal.controls] + [k[1] for k in keep]),
                np.concatenate([optimal.optimal, np.zeros(sum(noisy.lengths), bool)]),
                next_states=np.concatenate([optimal.next_states] + [k[2] for k in keep]))
            fit = config.fit_config("iocfod")
            for name, data in ((f"{optimal.n} expert pairs", optimal),
                               (f"+ {mixed.n - optimal.n} noisy-expert pairs (std {NOISE})",
                                mixed)):
                model = fit_dynamics(data, config=config.dynamics)
                learned = np.asarray(jax.vmap(model.control_matrix)(
                    jnp.asarray(test.states, jnp.float32)))
                error = np.mean(np.linalg.norm(learned - truth, axis=(1, 2))
                                / np.linalg.norm(truth, axis=(1, 2)))
                system = model.as_system(spec.control_cost, spec.tau, spec.control_bounds,
                                         dt=spec.dt)
                policy = mixioc.fit(system, optimal, "iocfod", seed=0, config=fit)
                returns = gym.evaluate(spec.env_id, gym.jax_policy(policy.policy_fn()), 20)
                print(f"{task:<26} {name:<44} {error:>8.2f} {returns.mean():>14.0f}")
    print(f"\nIOCfOD sees only the {10_000} optimal pairs; only the dynamics' data differ. "
          f"Noise std {NOISE} of the action box's half-width.")
    print()
    oracle_control(tasks)


def oracle_control(tasks=("hopper", "walker2d"), episodes: int = 10) -> None:
    """IOCfOD on the 10^4 expert pairs with the simulator's own G (central differences at
    u = 0), at training and at every step of the test episodes, against the same fit with the
    learned G (linearised the same way for a fair comparison of the policy class)."""
    import equinox as eqx

    from mixioc.core.dynamics import fit_dynamics
    from mixioc.core.fit import compiled_train, jit_train, prepare

    print(f"{'task':<26} {'G at training and test':<28} {'IOCfOD return':>14} "
          f"{'episode steps':>14}")
    print("-" * 85)
    with tempfile.TemporaryDirectory() as folder:
        for task in tasks:
            config, spec, _, pools, optimal = _expert_pairs(task, Path(folder))
            probe = spec.make_env(disable_env_checker=True).unwrapped
            probe.reset(seed=0)
            zeros = np.zeros_like(optimal.controls)
            truth = mujoco.simulator_control_matrix(spec, optimal.states, zeros, env=probe)
            dynamics = fit_dynamics(optimal, config=config.dynamics)
            system = dynamics.as_system(spec.control_cost, spec.tau, spec.control_bounds,
                                        dt=spec.dt)
            fit = config.fit_config("iocfod")
            ready = prepare(system, optimal, "iocfod", fit)
            gain = np.linalg.inv(spec.control_cost) / spec.dt
            for name in ("learned", "simulator"):
                batch = ready.batch
                if name == "simulator":
                    columns = jnp.asarray(np.swapaxes(truth, 1, 2) / spec.dt, jnp.float32)
                    batch = eqx.tree_at(lambda b: b.columns, batch, columns)
                train = compiled_train(system, fit, "iocfod")
                value = jit_train(train, jax.random.key(0), batch, ready.input_map,
                                  jnp.float32(ready.output_scale), fit.hyper()).model
                policy = _value_policy(spec, value, gain, probe if name == "simulator"
                                       else dynamics)
                returns, steps = _rollouts(spec, policy, episodes)
                print(f"{task:<26} {name:<28} {returns.mean():>14.0f} {steps.mean():>14.0f}")
    print(f"\n{episodes} test episodes (seeds 0-{episodes - 1}) per line.")


def _expert_pairs(task: str, folder: Path):
    """(config, task, expert, pools, the sweep's 10^4 optimal pairs of seed 0)."""
    config = default_config(task)
    data = config.task.prepare(folder / task, seeds=(0,))
    pools = data["pools"]
    optimal = gym.draw(pools.of(0), 10_000, 0.0, 0, config.task.sampling)
    return config, get_task(task), data["expert"], pools, optimal


def _value_policy(spec, value, gain, source):
    """clip(R^-1 (G / dt)^T grad V) with G from `source`: a learned DynamicsModel, or an
    environment to take the simulator's central differences in."""
    import equinox as eqx

    from mixioc.core.dynamics import DynamicsModel

    derivatives = eqx.filter_jit(lambda v, x, c: v.values_and_derivatives(x, c)[1])

    def policy(states):
        x = jnp.asarray(states, jnp.float32)
        if isinstance(source, DynamicsModel):
            g = np.asarray(jax.vmap(source.control_matrix)(x))
        else:
            g = mujoco.simulator_control_matrix(
                spec, states, np.zeros((len(states), spec.control_dim)), env=source)
        columns = jnp.asarray(np.swapaxes(g, 1, 2), jnp.float32)
        low, high = spec.control_bounds
        return np.clip(np.asarray(derivatives(value, x, columns)) @ gain.T, low, high)

    return policy


def _rollouts(spec, policy, episodes: int):
    """Episodes side by side with a numpy policy (this one steps a simulator itself)."""
    envs = [spec.make_env(disable_env_checker=True).unwrapped for _ in range(episodes)]
    observations = np.stack([env.reset(seed=s)[0] for s, env in enumerate(envs)])
    returns, steps = np.zeros(episodes), np.zeros(episodes)
    alive = np.ones(episodes, bool)
    for _ in range(spec.episode_steps):
        live = np.flatnonzero(alive)
        actions = policy(observations[live])
        for k, i in enumerate(live):
            observations[i], reward, fell, _, _ = envs[i].step(actions[k])
            returns[i] += reward
            steps[i] += 1
            alive[i] = not fell
        if not alive.any():
            break
    return returns, steps


if __name__ == "__main__":
    main(tuple(sys.argv[1:]) or ("hopper", "walker2d"))
