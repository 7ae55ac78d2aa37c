"""MuJoCo tasks: the batched rollout against gymnasium itself, the sub-optimal segmentation,
the shipped experts, and a tiny run of each `reproduce` command."""

import dataclasses

import gymnasium
import numpy as np
import pytest

from mixioc.cli import main
from mixioc.core.errors import MixiocError
from mixioc.core.io import read_npz
from mixioc.experiments.protocols import default_config
from mixioc.tasks import actors, get_task, gym, mujoco, stepping


def _replayed(env_id, episodes, seeds):
    """Each recorded episode's controls replayed through gymnasium's own (wrapped) `step`,
    every observation checked against the record; returns each episode's (return, fell)."""
    env = gymnasium.make(env_id)
    replays = []
    for i, seed in enumerate(seeds):
        observation, _ = env.reset(seed=seed)
        total, terminated = 0.0, False
        for t in range(episodes.lengths[i]):
            np.testing.assert_array_equal(observation, episodes.states[i, t])
            observation, reward, terminated, _, _ = env.step(episodes.controls[i, t])
            np.testing.assert_array_equal(observation, episodes.next_states[i, t])
            total += reward
        assert not episodes.states[i, episodes.lengths[i]:].any()  # nothing after the end
        replays.append((total, terminated))
    return replays


@pytest.mark.parametrize("task", ["hopper", "walker2d", "inverted-pendulum",
                                  "inverted-double-pendulum"])
def test_batched_rollout_matches_gymnasium_step_by_step(task):
    env_id = get_task(task).env_id
    episodes = gym.run_episodes(env_id, None, [3, 4, 5], record=True, random_key=11)
    for i, (total, fell) in enumerate(_replayed(env_id, episodes, (3, 4, 5))):
        assert fell == episodes.terminated[i]
        assert total == pytest.approx(episodes.returns[i], rel=1e-12)


@pytest.mark.parametrize("task", ["hopper", "walker2d"])
def test_locomotion_stepper_is_gymnasium_step_bit_for_bit(task):
    """Hopper and Walker2d are stepped without gymnasium's `step` (`LocomotionStepper`): on
    the expert's noisy episodes (long ones, some falling) every observation, return and
    fall equals gymnasium's own, exactly."""
    env_id = get_task(task).env_id
    assert isinstance(stepping.stepper_for(gym.environments(env_id, 2)),
                      stepping.LocomotionStepper)
    actor, _ = actors.load_expert(task)
    seeds = [7, 8, 9, 10, 11]  # at least two per thread: stepped in slices
    episodes = gym.run_episodes(env_id, gym.jax_policy(actor), seeds, max_steps=300,
                                record=True, action_noise=1.0, threads=2)
    assert episodes.lengths.max() > 100 and episodes.terminated.any()
    for i, (total, fell) in enumerate(_replayed(env_id, episodes, seeds)):
        assert fell == episodes.terminated[i]
        assert total == episodes.returns[i]


def test_fall_segments_keep_exactly_the_last_five_pairs_of_falls():
    seeds = range(40, 60)
    full = gym.run_episodes("Hopper-v5", None, seeds, record=True, random_key=7)
    segments = gym.fall_segments("Hopper-v5", seeds)
    assert full.terminated.all() and not segments.optimal.any()
    for i, seed in enumerate(seeds):
        rows = segments.episode_ids == seed
        length = full.lengths[i]
        assert rows.sum() == min(gym.SEGMENT, length)
        last = slice(max(0, length - 5), length)
        np.testing.assert_array_equal(segments.states[rows], full.states[i, last])
        np.testing.assert_array_equal(segments.controls[rows], full.controls[i, last])
        # the final, fallen state is the last pair's x_{t+1}
        np.testing.assert_array_equal(segments.next_states[rows][-1],
                                      full.next_states[i, length - 1])
    # an episode's random actions are its own, whoever runs beside it
    alone = gym.run_episodes("Hopper-v5", None, [45], record=True, random_key=7)
    np.testing.assert_array_equal(alone.controls[0], full.controls[5, :alone.lengths[0]])
    # episodes cut by the time limit did not fall: they give no pairs
    short = gym.run_episodes("Hopper-v5", None, seeds, max_steps=12, record=True,
                             random_key=7)
    kept = gym.fall_segments("Hopper-v5", seeds, max_steps=12)
    assert set(np.unique(kept.episode_ids)) == {s for s, t in zip(seeds, short.terminated,
                                                                  strict=True) if t}
    assert short.terminated.sum() < len(seeds)


def test_threads_do_not_change_the_episodes():
    """MuJoCo episodes are stepped on threads in slices; every array is the one thread's,
    noise, falls and the time limit included. A thread count below one is refused."""
    seeds = range(20, 37)  # an odd count: unequal slices
    runs = [gym.run_episodes("Hopper-v5", None, seeds, max_steps=15, record=True,
                             random_key=3, threads=t) for t in (1, 2, 3)]
    assert runs[0].terminated.any() and not runs[0].terminated.all()
    for other in runs[1:]:
        for one, many in zip(runs[0], other, strict=True):
            if one is not None:
                np.testing.assert_array_equal(one, many)
    with pytest.raises(MixiocError, match="threads must be at least 1"):
        gym.run_episodes("Hopper-v5", None, seeds, threads=0)


@pytest.mark.parametrize("task,threshold", [
    ("hopper", 600.0), ("walker2d", 600.0),
    # +1 per step alive: the poles stay up for all 250 steps (IDP: up to 9.4 a step)
    ("inverted-pendulum", 249.5), ("inverted-double-pendulum", 2000.0)])
def test_shipped_expert_acts_as_sbx_did_and_walks(task, threshold):
    actor, header = actors.load_expert(task)
    _, arrays = read_npz(actors.expert_path(task), actors.EXPERT_FORMAT,
                         actors.EXPERT_VERSION, "expert file")
    np.testing.assert_allclose(np.asarray(actor(arrays["probe_states"])),
                               arrays["probe_actions"], atol=1e-4)
    # three short episodes of 250 steps, far above the random policy's whole-episode ~20
    returns = gym.evaluate(get_task(task).env_id, gym.jax_policy(actor), episodes=3,
                           seed=gym.VALIDATION_SEED, max_steps=250)
    assert returns.min() > threshold, returns
    assert header["env_id"] == get_task(task).env_id


def test_an_actor_maps_its_tanh_onto_its_action_box():
    rng = np.random.default_rng(0)
    arrays = {"w0": rng.normal(size=(4, 8)), "b0": rng.normal(size=8),
              "w1": rng.normal(size=(8, 2)), "b1": rng.normal(size=2)}
    for i, width in enumerate((4, 8)):
        arrays.update({f"norm_mean{i}": np.zeros(width), f"norm_var{i}": np.ones(width),
                       f"norm_scale{i}": np.ones(width), f"norm_bias{i}": np.zeros(width)})
    arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
    states = rng.normal(size=(5, 4)).astype(np.float32)
    unit = np.asarray(actors.actor_from_arrays(arrays)(states))  # files without a box: [-1, 1]
    boxed = actors.actor_from_arrays({**arrays, **actors.action_box_arrays([-3.0, 0.0],
                                                                          [3.0, 2.0])})
    np.testing.assert_allclose(np.asarray(boxed(states)),
                               np.stack([3 * unit[:, 0], 1 + unit[:, 1]], 1), rtol=1e-6)


def test_expert_loader_refuses_garbage(tmp_path):
    path = tmp_path / "expert.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(MixiocError, match="corrupt or truncated"):
        actors.load_expert(path)
    with pytest.raises(MixiocError, match="no expert is shipped"):
        actors.load_expert("cheetah")
    with pytest.raises(MixiocError, match="unknown environment 'cheetah'.*hopper"):
        get_task("cheetah")


@pytest.mark.slow
# Hopper only: Walker2d's sweep runs the same code (its rollouts and expert are tested above),
# and its smoke run cost 70 s of the suite.
@pytest.mark.parametrize("task", ["hopper"])
def test_reproduce_smoke_run_writes_everything_and_resumes(task, tmp_path, capsys):
    args = ["reproduce", task, "--quick", "--out", str(tmp_path), "--n-pairs", "40",
            "--extended-pairs", "60", "--seeds", "0", "--episodes", "2", "--max-steps", "100",
            "--no-progress"]
    assert main(args) == 0
    for name in ("dynamics.csv", "returns.csv", f"fig2a_{task}.png", f"fig2b_{task}.png",
                 "table.md", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0
    returns = (tmp_path / "returns.csv").read_text()
    assert returns.count("\n") == 1 + 2 * (1 + 2 + 1)  # N in {40, 60}: iocfdmq x2, iocfod, bc
    capsys.readouterr()
    assert main(args) == 0  # a second run finds everything done and changes nothing
    assert (tmp_path / "returns.csv").read_text() == returns


def _fake_pools():
    from mixioc.core.data import Demonstrations

    def make(n, optimal, ids):
        states = np.arange(n, dtype=float)[:, None] * np.ones((1, 3))
        return Demonstrations(states, np.zeros((n, 2)), np.full(n, optimal), episode_ids=ids,
                              next_states=states + 1)

    optimal = make(500, True, np.repeat(np.arange(5), 100))
    suboptimal = make(200, False, np.repeat(np.arange(40), 5))
    return gym.DataPools({0: gym.SeedPool(optimal, suboptimal)}, optimal.subset(np.arange(10)),
                         suboptimal.subset(np.arange(10)))


def _rows(demos, optimal):
    return set(demos.states[demos.optimal == optimal, 0].astype(int).tolist())


def test_draw_takes_consecutive_expert_pairs_and_whole_fall_segments():
    draw = gym.draw
    pools = _fake_pools().of(0)
    demos = draw(pools, 60, 0.3, seed=2)
    assert demos.n == 60 and demos.n_suboptimal == 18
    rows = demos.states[demos.optimal, 0].astype(int)
    np.testing.assert_array_equal(np.diff(rows), 1)  # one stretch of the expert's pairs
    sub = demos.states[~demos.optimal, 0].astype(int)
    episodes = sub // 5
    counts = np.unique(episodes, return_counts=True)[1]
    assert sorted(counts)[1:] == [5] * (len(counts) - 1)  # whole segments, one trimmed
    uniform = draw(pools, 60, 0.0, seed=2, sampling="uniform")
    assert np.any(np.diff(uniform.states[:, 0]) > 1)
    assert len(np.unique(uniform.states[:, 0])) == 60  # without replacement
    again = draw(pools, 60, 0.3, seed=2)
    np.testing.assert_array_equal(again.states, demos.states)  # seeded
    with pytest.raises(MixiocError, match="pools hold"):
        draw(pools, 1000, 0.1, seed=0)


@pytest.mark.parametrize("sampling", ["consecutive", "uniform"])
def test_draws_of_one_seed_and_n_are_paired_across_shares(sampling):
    """Common random numbers: every share's optimal pairs are among the N that IOCfOD's share
    0 gets, its first N - N f of them, and a larger share's sub-optimal pairs hold a smaller
    one's."""
    pools = _fake_pools().of(0)
    sets = {f: gym.draw(pools, 100, f, seed=3, sampling=sampling) for f in (0.0, 0.1, 0.3, 0.5)}
    for f, demos in sets.items():
        assert demos.n == 100 and demos.n_suboptimal == round(100 * f)
        assert _rows(demos, True) <= _rows(sets[0.0], True)
    assert _rows(sets[0.1], False) <= _rows(sets[0.3], False) <= _rows(sets[0.5], False)
    if sampling == "consecutive":  # the first N (1 - f) of the N-pair stretch
        start = sets[0.0].states[0, 0]
        np.testing.assert_array_equal(sets[0.3].states[sets[0.3].optimal, 0],
                                      start + np.arange(70))
    other = gym.draw(pools, 100, 0.0, seed=4, sampling=sampling)
    assert _rows(other, True) != _rows(sets[0.0], True)  # another seed, another draw


@pytest.mark.slow
def test_demos_command_writes_a_cell_and_a_minari_dataset(tmp_path, monkeypatch, capsys):
    from mixioc.core.data import Demonstrations
    from mixioc.core.minari_io import from_minari

    monkeypatch.setenv("MIXIOC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    out = tmp_path / "hopper.npz"
    assert main(["demos", "hopper", "--pairs", "60", "--suboptimal-fraction", "0.3",
                 "--seed", "1", "--out", str(out), "--minari", "mixioc/hopper-test-v0"]) == 0
    demos = Demonstrations.load(out)
    assert demos.n == 60 and demos.n_suboptimal == 18 and demos.next_states is not None
    back = from_minari("mixioc/hopper-test-v0")
    np.testing.assert_array_equal(back.states, demos.states)
    np.testing.assert_array_equal(back.optimal, demos.optimal)
    assert main(["demos", "hopper", "--pairs", "60", "--suboptimal-fraction", "0.3",
                 "--seed", "1", "--out", str(tmp_path / "again.npz")]) == 0  # pools reused
    np.testing.assert_array_equal(Demonstrations.load(tmp_path / "again.npz").states,
                                  demos.states)


@pytest.mark.parametrize("task", ["hopper", "inverted-pendulum", "inverted-double-pendulum"])
def test_simulator_control_matrix_predicts_small_control_changes(task):
    """dx_{t+1}/du by central differences: stepping with u + delta moves the next state by
    G delta, to first order, from states on a real episode, each rebuilt from its
    observation alone."""
    task = get_task(task)
    actor, _ = actors.load_expert(task.expert)
    episode = gym.run_episodes(task.env_id, gym.jax_policy(actor), [gym.VALIDATION_SEED],
                               max_steps=40, record=True)
    states, controls = episode.states[0, 10:40:10], episode.controls[0, 10:40:10]
    g = mujoco.simulator_control_matrix(task, states, controls)
    env = gymnasium.make(task.env_id).unwrapped
    env.reset(seed=0)
    low, high = task.control_bounds
    delta = 0.01 * (high - low) * np.linspace(1.0, -0.5, len(low))
    rebuild = mujoco.MUJOCO_STATES[task.env_id]
    for x, u, matrix in zip(states, controls, g, strict=True):
        ends = []
        env.set_state(*rebuild(x, env.model.nq))
        seen = env._get_obs()[:8]  # the observation back (IDP's 9th is a constraint force)
        np.testing.assert_allclose(seen, x[:8], atol=1e-9)
        for push in (np.zeros_like(delta), delta):
            env.set_state(*rebuild(x, env.model.nq))
            ends.append(env.step(np.clip(u + push, low, high))[0])
        moved = ends[1] - ends[0]
        assert np.linalg.norm(moved) > 0
        assert np.linalg.norm(moved - matrix @ delta) < 0.1 * np.linalg.norm(moved) + 1e-6
    assert task.dynamics_metrics == ("g_error",)


def test_draw_and_sweep_refuse_impossible_requests():
    pools = {"pools": _fake_pools()}
    with pytest.raises(MixiocError, match="no optimal pair"):
        gym.draw(pools["pools"].of(0), 3, 0.9, seed=0)
    with pytest.raises(MixiocError, match="pools of seed 0 hold"):
        mujoco.HOPPER.check_pairs(pools, [(40, 0.1), (600, 0.0)])
    with pytest.raises(MixiocError, match="needs 600 optimal"):  # IOCfOD's 600 at the share
        mujoco.HOPPER.check_pairs(pools, [(600, 0.5)])
    mujoco.HOPPER.check_pairs(pools, [(40, 0.5), (300, 0.1)])  # fits
    with pytest.raises(MixiocError, match="no pool was made for demonstration seed 7"):
        pools["pools"].of(7)
    with pytest.raises(MixiocError, match="demonstration seeds lie in"):
        gym.pool_seeds("optimal", gym.MAX_DEMONSTRATION_SEED + 1, 3)


def test_the_coverage_protocol_labels_noisy_states_with_the_clean_expert_control():
    """DART-style pools: the expert driven with action noise, every visited state labelled
    with the expert's own control and the executed one kept for the dynamics; sub-optimal
    pairs are the noisier expert's last pairs before its falls, labelled with what it did."""
    from mixioc.experiments.task_protocols import settings_key

    task = dataclasses.replace(get_task("inverted-pendulum-coverage"), expert_episodes=2,
                               fall_episodes=6)
    expert = task.load_expert()
    pool = task.make_pool(expert, seed=0)
    optimal, falls = pool.optimal, pool.suboptimal
    clean = np.clip(np.asarray(expert(optimal.states)), -3.0, 3.0)
    np.testing.assert_allclose(optimal.controls, clean, atol=1e-5)
    assert optimal.executed_controls is not None
    noise = optimal.executed_controls - optimal.controls
    assert 0.5 < noise.std() < 1.2  # 0.3 of the half-width 3, less what the box clips
    # the executed controls are what drove the environment: replay the first episode
    env = gymnasium.make(task.env_id)
    first = optimal.episode_ids == optimal.episode_ids[0]
    observation, _ = env.reset(seed=int(optimal.episode_ids[0]))
    for state, executed, after in zip(optimal.states[first][:50],
                                      optimal.executed_controls[first][:50],
                                      optimal.next_states[first][:50], strict=True):
        np.testing.assert_array_equal(observation, state)
        observation = env.step(executed)[0]
        np.testing.assert_array_equal(observation, after)
    # falls: at most the last 5 pairs of each episode that fell, labelled with the executed
    # (noisy) control, which is not what the expert would have done
    assert falls.executed_controls is None and not falls.optimal.any()
    ids, counts = np.unique(falls.episode_ids, return_counts=True)
    assert len(ids) >= 3 and counts.max() <= 5
    assert np.abs(falls.controls - np.clip(np.asarray(expert(falls.states)), -3, 3)).max() > 0.5
    # a mix keeps every pair's executed control, which the dynamic network learns from
    mixed = gym.draw(pool, 40, 0.25, seed=0)
    assert mixed.n_suboptimal == 10
    np.testing.assert_array_equal(mixed.executed_controls[:30],
                                  gym.draw(pool, 40, 0.0, seed=0).executed_controls[:30])
    np.testing.assert_array_equal(mixed.executed_controls[30:], mixed.controls[30:])
    assert task._pool_digest(0) != dataclasses.replace(task, coverage_noise=0.0,
                                                       fall_noise=None)._pool_digest(0)
    assert settings_key(task) == "inverted-pendulum"
    with pytest.raises(MixiocError, match="coverage_noise"):
        dataclasses.replace(task, coverage_noise=-1.0)
    with pytest.raises(MixiocError, match="does not have: episode"):
        default_config(dataclasses.replace(task, sweep=(("episode", 5),)))
