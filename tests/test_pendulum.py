"""The pendulum task: gymnasium's Pendulum-v1 to float precision, the paper's reward, the expert,
and the demonstrations built from it."""

import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixioc.core.errors import MixiocError
from mixioc.tasks import pendulum


@pytest.fixture(scope="module")
def gym_pendulum():
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def expert(tmp_path_factory):
    return pendulum.solve_expert(bounded=True, grid=201,
                                 cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.mark.parametrize("bounded", [True, False])
def test_step_matches_gymnasium(gym_pendulum, bounded):
    rng = np.random.default_rng(0)
    states = np.stack([rng.uniform(-math.pi, math.pi, 200), rng.uniform(-8, 8, 200)], axis=1)
    controls = rng.uniform(-3.0, 3.0, (200, 1))  # beyond the torque limit too
    ours = np.asarray(pendulum.step(states, controls, bounded))
    compared = 0
    for state, control, mine in zip(states, controls, ours, strict=True):
        if not bounded and abs(control[0]) > 2.0:
            continue  # gymnasium always clips: compare the unbounded step where it does not bind
        gym_pendulum.state = state.copy()
        _, gym_reward, *_ = gym_pendulum.step(control)
        compared += 1
        theta, speed = gym_pendulum.state
        assert abs(mine[1] - speed) < 1e-5
        # gymnasium keeps theta unwrapped; ours is wrapped to [-pi, pi).
        assert -math.pi <= mine[0] < math.pi
        wrapped = (theta + math.pi) % (2 * math.pi) - math.pi
        assert abs(math.remainder(mine[0] - wrapped, 2 * math.pi)) < 1e-5
        # The paper's reward divides theta by pi where gymnasium's does not:
        # ours - gym's = theta^2 (1 - 1 / pi^2), theta wrapped.
        theta0 = (state[0] + math.pi) % (2 * math.pi) - math.pi
        ours_reward = float(pendulum.reward(state, control, bounded))
        assert abs(ours_reward - gym_reward - theta0**2 * (1 - 1 / math.pi**2)) < 1e-4
    assert compared > 100


def test_unbounded_step_does_not_clip_torque_but_clips_speed():
    state = np.array([0.0, 0.0])
    # u = 5: theta_dot' = 3 * 5 * 0.05 = 0.75, theta' = 0.75 * 0.05 = 0.0375.
    np.testing.assert_allclose(pendulum.step(state, [5.0], bounded=False), [0.0375, 0.75],
                               rtol=1e-6)
    # Bounded, the torque clips to 2: theta_dot' = 0.3.
    np.testing.assert_allclose(pendulum.step(state, [5.0])[1], 0.3, rtol=1e-6)
    # u = 100 would give theta_dot' = 15; the speed clip holds it at 8.
    np.testing.assert_allclose(pendulum.step(state, [100.0], bounded=False), [0.4, 8.0],
                               rtol=1e-6)


def test_reward_by_hand():
    # theta = pi / 2, theta_dot = 2, u = 3 (clipped to 2):
    # -(1/2)^2 - 0.1 * 4 - 0.001 * 4 = -0.25 - 0.4 - 0.004 = -0.654.
    np.testing.assert_allclose(pendulum.reward(jnp.array([math.pi / 2, 2.0]), jnp.array([3.0])),
                               -0.654, rtol=1e-6)
    # Unbounded the torque stays 3: -0.25 - 0.4 - 0.009 = -0.659.
    np.testing.assert_allclose(pendulum.reward(jnp.array([math.pi / 2, 2.0]), jnp.array([3.0]),
                                               bounded=False), -0.659, rtol=1e-6)
    # theta = 3 pi / 2 wraps to -pi / 2: q = -0.25.
    np.testing.assert_allclose(pendulum.state_reward(jnp.array([1.5 * math.pi, 0.0])), -0.25,
                               rtol=1e-6)


def test_start_states_are_pendulum_v1_resets():
    states = np.asarray(pendulum.sample_start_states(jax.random.key(0), 10_000))
    assert states.shape == (10_000, 2)
    assert np.all(np.abs(states[:, 0]) <= math.pi) and np.all(np.abs(states[:, 1]) <= 1.0)
    assert abs(states[:, 0].std() - 2 * math.pi / math.sqrt(12)) < 0.05


def test_rollout_shapes_and_agrees_with_repeated_steps():
    start = pendulum.sample_start_states(jax.random.key(1), 4)

    def push(states):  # pushes past the torque limit, to check the applied control is clipped
        return 3.0 * jnp.ones((states.shape[0], 1))

    result = pendulum.rollout(push, start, steps=7)
    assert result.states.shape == (4, 7, 2)
    assert result.controls.shape == (4, 7, 1)
    assert result.rewards.shape == (4, 7)
    np.testing.assert_array_equal(result.controls, 2.0)
    states = start
    for t in range(7):
        np.testing.assert_allclose(result.states[:, t], states, atol=1e-6)
        np.testing.assert_allclose(result.rewards[:, t],
                                   pendulum.reward(states, result.controls[:, t]), atol=1e-6)
        states = pendulum.step(states, push(states))
    returns = pendulum.evaluate(pendulum.zero_policy, jax.random.key(2), episodes=3)
    zero = pendulum.rollout(pendulum.zero_policy,
                            pendulum.sample_start_states(jax.random.key(2), 3))
    np.testing.assert_allclose(returns, zero.rewards.sum(axis=1), rtol=1e-6)


def test_rollout_refuses_bad_input():
    with pytest.raises(MixiocError, match="start_states"):
        pendulum.rollout(pendulum.zero_policy, jnp.zeros((3, 3)))
    with pytest.raises(MixiocError, match="steps"):
        pendulum.rollout(pendulum.zero_policy, jnp.zeros((3, 2)), steps=0)


@pytest.mark.slow
def test_expert_return(expert):
    # Measured over 100 episodes (seed 0): expert -41.7 +- 21.6, zero torque -317.8 +- 93.8,
    # random torque -325.9 +- 103.0. Over these 20 episodes: expert -35.4, zero -309.5.
    returns = pendulum.evaluate(expert.policy, jax.random.key(0), episodes=20)
    zero = pendulum.evaluate(pendulum.zero_policy, jax.random.key(0), episodes=20)
    assert returns.mean() > -50.0
    assert np.all(returns > zero - 1e-3)
    assert np.all(np.abs(expert.policy(jnp.zeros((1, 2)))) < 1e-3)  # at rest upright: no torque


@pytest.mark.slow
def test_expert_cache_is_reused_and_survives_corruption(tmp_path):
    first = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    (path,) = tmp_path.iterdir()
    assert path.name.startswith("pendulum-expert-") and path.suffix == ".npz"
    again = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    np.testing.assert_array_equal(again.values, first.values)
    assert pendulum.solve_expert(grid=25, cache_dir=tmp_path) is not None
    assert len(list(tmp_path.iterdir())) == 2  # another setting, another file
    path.write_bytes(b"not an npz")
    recomputed = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    np.testing.assert_array_equal(recomputed.values, first.values)
    again = pendulum.solve_expert(grid=21, cache_dir=tmp_path)  # rewritten, readable again
    np.testing.assert_array_equal(again.values, first.values)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["rollout", "label-flip"])
def test_demonstrations(expert, mode):
    demos = pendulum.make_demonstrations(expert, jax.random.key(3), n_pairs=301,
                                         suboptimal_fraction=0.1, mode=mode)
    assert demos.states.shape == (301, 2) and demos.controls.shape == (301, 1)
    assert demos.n_suboptimal == 30  # round(30.1)
    assert demos.optimal[:271].all() and not demos.optimal[271:].any()
    # u* at optimal pairs, -u* at the others. Re-evaluated outside the rollout's compiled scan,
    # float32 rounding moves the lookahead's argmax where Q is flat in u (measured: 1 to 5
    # pairs of 301 differ by 0.002 to 0.03), so most, not all, must agree to 1e-3.
    optimal_controls = np.asarray(expert.policy(demos.states))
    expected = np.where(demos.optimal[:, None], optimal_controls, -optimal_controls)
    assert np.mean(np.abs(demos.controls - expected) < 1e-3) > 0.95
    assert np.all(np.abs(demos.controls - expected) < 0.1)
    np.testing.assert_allclose(demos.next_states, pendulum.step(demos.states, demos.controls),
                               atol=1e-6)
    assert demos.episode_ids[demos.optimal].max() < demos.episode_ids[~demos.optimal].min()
    again = pendulum.make_demonstrations(expert, jax.random.key(3), n_pairs=301,
                                         suboptimal_fraction=0.1, mode=mode)
    np.testing.assert_array_equal(again.states, demos.states)
    np.testing.assert_array_equal(again.controls, demos.controls)
    other = pendulum.make_demonstrations(expert, jax.random.key(4), n_pairs=301,
                                         suboptimal_fraction=0.1, mode=mode)
    assert not np.array_equal(other.states, demos.states)


@pytest.mark.slow
def test_rollout_and_label_flip_visit_different_states(expert):
    kwargs = dict(n_pairs=400, suboptimal_fraction=0.5)
    rollout = pendulum.make_demonstrations(expert, jax.random.key(5), mode="rollout", **kwargs)
    flip = pendulum.make_demonstrations(expert, jax.random.key(5), mode="label-flip", **kwargs)
    # The expert keeps the pendulum near upright; the flipped policy throws it down. Measured:
    # |theta| < 0.5 at 0.875 of label-flip pairs, 0.09 of rollout pairs.
    upright = lambda d: np.mean(np.abs(d.states[~d.optimal, 0]) < 0.5)  # noqa: E731
    assert upright(flip) > 0.5 > upright(rollout)


def test_demonstrations_refuse_bad_input(tmp_path):
    expert = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    key = jax.random.key(0)
    with pytest.raises(MixiocError, match="mode"):
        pendulum.make_demonstrations(expert, key, 10, 0.1, mode="flip")
    with pytest.raises(MixiocError, match="suboptimal_fraction"):
        pendulum.make_demonstrations(expert, key, 10, 1.5)
    with pytest.raises(MixiocError, match="n_pairs"):
        pendulum.make_demonstrations(expert, key, 0, 0.1)
    with pytest.raises(MixiocError, match="pool"):
        pendulum.make_demonstrations(expert, key, 100, 0.1, episode_steps=5, pool_episodes=2)


def test_every_demonstration_set_reuses_the_compiled_rollouts(tmp_path):
    # The flipped demonstrator is a module, not a fresh closure: a new set of the same size
    # must not trace or compile a rollout of its own (it used to cost seconds per set).
    expert = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    pendulum.make_demonstrations(expert, jax.random.key(0), 100, 0.3)
    compiled = pendulum._rollout._cached._cache_size()
    for seed in (1, 2, 3):
        pendulum.make_demonstrations(expert, jax.random.key(seed), 100, 0.3)
    assert pendulum._rollout._cached._cache_size() == compiled


def _pairs(demos, optimal):
    rows = np.concatenate([demos.states, demos.controls], axis=1)[demos.optimal == optimal]
    return {tuple(row) for row in rows.tolist()}


@pytest.mark.parametrize("mode", ["rollout", "label-flip"])
def test_shares_of_one_seed_and_n_are_paired(tmp_path, mode):
    """Common random numbers: at one (N, seed) every share's optimal pairs are among the N of
    IOCfOD's share 0, and a larger share's sub-optimal pairs hold a smaller one's."""
    expert = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    task = pendulum.PendulumTask(mode=mode, expert_grid=21)
    sets = {f: task.demonstrations(expert, f, 120, 7) for f in (0.0, 0.05, 0.1, 0.3)}
    for f, demos in sets.items():
        assert demos.n_suboptimal == round(120 * f)
        assert _pairs(demos, True) <= _pairs(sets[0.0], True)
    assert _pairs(sets[0.05], False) <= _pairs(sets[0.1], False) <= _pairs(sets[0.3], False)


def test_seeds_and_the_search_never_share_a_pair(tmp_path):
    """Each sweep seed (0-9 and the search's 1000 and 1001) draws its own pairs; none is a
    test or validation start state."""
    expert = pendulum.solve_expert(grid=21, cache_dir=tmp_path)
    task = pendulum.PendulumTask(expert_grid=21)
    seeds = list(range(10)) + [1000, 1001]
    pairs = {s: _pairs(task.demonstrations(expert, 0.3, 200, s), True)
             | _pairs(task.demonstrations(expert, 0.3, 200, s), False) for s in seeds}
    for i, a in enumerate(seeds):
        for b in seeds[i + 1:]:
            assert not pairs[a] & pairs[b], (a, b)
    starts = set()
    for key in pendulum.SPLIT_KEYS.values():
        starts |= {tuple(x) for x in np.asarray(
            pendulum.sample_start_states(jax.random.key(key), 100)).tolist()}
    states = {pair[:2] for s in seeds for pair in pairs[s]}
    assert not starts & states


def test_the_learned_dynamics_variant_draws_the_known_tasks_pairs(expert):
    from mixioc.experiments.task_protocols import settings_key

    known, learned = pendulum.PendulumTask(), pendulum.PendulumTask(learned_dynamics=True)
    assert learned.system() is None and known.system() is not None
    assert learned.name == "pendulum-learned" and settings_key(learned) == "pendulum"
    assert learned.draws() == known.draws()
    a, b = (task.demonstrations(expert, 0.1, 100, 3) for task in (known, learned))
    for field in ("states", "controls", "next_states", "optimal"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    # behaviour cloning sees the same state space (the angle periodic) with or without G
    assert learned.nominal_system().periods == known.system().periods
    assert known.held_out(expert) is None
    optimal, flipped = learned.held_out(expert)
    assert optimal.n == flipped.n == pendulum.HELD_OUT_PAIRS
    assert optimal.optimal.all() and not flipped.optimal.any()
    # the flipped policy's own controls (re-evaluated in another batch, the interpolated
    # expert can differ by float rounding at a few states on its switching curves)
    flip = np.clip(-np.asarray(expert.policy(flipped.states)), -2, 2)
    assert np.mean(np.abs(flipped.controls - flip) < 1e-4) > 0.95
    # held-out pairs come from their own episodes: none is a state some seed demonstrates
    drawn = np.concatenate([learned.demonstrations(expert, 0.3, 1600, s).states
                            for s in range(5)])
    held = np.concatenate([optimal.states, flipped.states])
    assert not (held[:, None, :] == drawn[None, :, :]).all(-1).any()
    # the simulator's one-step G is the gain times (dt^2, dt)
    g = learned.true_control_matrix(expert, optimal.states[:3], optimal.controls[:3])
    np.testing.assert_allclose(g[0, :, 0], [3 * 0.05**2, 3 * 0.05], rtol=1e-6)
