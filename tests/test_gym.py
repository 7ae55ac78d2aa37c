"""A gymnasium environment mixioc has never seen (tests/envs.py), end to end from the command
line: record a policy's episodes (clean and noisy), fit with dynamics learned from the files,
save, load and evaluate; and everything such a user can get wrong, refused in one line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import envs
import numpy as np
import pytest

import mixioc
from mixioc import cli
from mixioc.tasks import get_task, gym

TESTS = Path(__file__).parent
POLICIES = TESTS / "envs.py"


@pytest.fixture(autouse=True)
def no_jax_cache(monkeypatch):
    monkeypatch.setenv(cli.NO_JAX_CACHE, "1")


def run(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def assert_refused(status, err, *words):
    assert status == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mixioc: error:"), err
    for word in words:
        assert word in lines[0], lines[0]


def test_an_unknown_environment_becomes_a_task_without_registering(caplog):
    with caplog.at_level("INFO", logger="mixioc.tasks"):
        task = get_task(envs.ENV_ID)
    assert [r.getMessage() for r in caplog.records] == [
        f"{envs.ENV_ID} is no registered task: the environment as gymnasium makes it, with no "
        "expert and the identity control cost"]
    caplog.clear()
    with caplog.at_level("INFO", logger="mixioc.tasks"):
        assert get_task("Hopper-v5").env_id == "Hopper-v5"
    assert "(the registered hopper, hopper-coverage" in caplog.records[0].getMessage()
    with caplog.at_level("INFO", logger="mixioc.tasks"):
        get_task("hopper")  # a registered task is said nothing of
    assert len(caplog.records) == 1
    assert (task.state_dim, task.control_dim, task.dt, task.episode_steps) == (2, 1, 0.05, 100)
    np.testing.assert_array_equal(task.control_cost, np.eye(1))
    assert task.system() is None and not task.has_expert()
    np.testing.assert_array_equal(task.control_bounds[1], [1.0])


def test_record_keeps_clean_and_executed_controls(tmp_path, capsys):
    clean, noisy = tmp_path / "clean.npz", tmp_path / "noisy.npz"
    status, out, _ = run(capsys, "record", envs.ENV_ID, "--policy",
                         f"{POLICIES}:numpy_expert", "--episodes", 3, "--seed", 5, "--label",
                         "optimal", "--out", clean, "--no-progress")
    assert status == 0 and "300 optimal pairs" in out  # 3 episodes held up for 100 steps
    demos = mixioc.Demonstrations.load(clean)
    assert demos.n == 300 and demos.optimal.all() and demos.executed_controls is None
    assert set(np.unique(demos.episode_ids)) == {5, 6, 7}
    np.testing.assert_allclose(demos.controls, envs.numpy_expert(demos.states))
    # each pair's next state is the environment's step from it
    env = envs.Balance()
    env.reset(seed=0)
    env.state = demos.states[10].astype(np.float64)
    np.testing.assert_allclose(env.step(demos.controls[10])[0], demos.next_states[10])

    status, _, _ = run(capsys, "record", envs.ENV_ID, "--policy", f"{POLICIES}:numpy_expert",
                       "--episodes", 3, "--seed", 5, "--label", "optimal", "--noise", 0.5,
                       "--out", noisy, "--no-progress")
    assert status == 0
    shaken = mixioc.Demonstrations.load(noisy)
    # the demonstrated control is the policy's own at each visited state; the executed one
    # carries the noise, clipped to the action box, and drove the environment
    np.testing.assert_allclose(shaken.controls, envs.numpy_expert(shaken.states), atol=1e-12)
    executed = shaken.executed_controls
    assert np.abs(executed - shaken.controls).mean() > 0.1 and np.abs(executed).max() <= 1.0
    env.state = shaken.states[20].astype(np.float64)
    np.testing.assert_allclose(env.step(executed[20])[0], shaken.next_states[20])
    assert not np.allclose(env.step(shaken.controls[20])[0], shaken.next_states[20])

    # Labelled sub-optimal, the same noisy episodes demonstrate what was done: the executed
    # control is the one the hinge keeps the policy away from, not the expert's own.
    worse = tmp_path / "worse.npz"
    status, _, _ = run(capsys, "record", envs.ENV_ID, "--policy", f"{POLICIES}:numpy_expert",
                       "--episodes", 3, "--seed", 5, "--label", "suboptimal", "--noise", 0.5,
                       "--out", worse, "--no-progress")
    assert status == 0
    bad = mixioc.Demonstrations.load(worse)
    assert not bad.optimal.any() and bad.executed_controls is None
    np.testing.assert_array_equal(bad.states, shaken.states)
    np.testing.assert_array_equal(bad.controls, executed)

    # Unlabelled (a pool nobody judged): what was done, marked so that no hinge reads it.
    pool = tmp_path / "pool.npz"
    assert run(capsys, "record", envs.ENV_ID, "--policy", f"{POLICIES}:numpy_expert",
               "--episodes", 3, "--seed", 5, "--label", "unlabelled", "--noise", 0.5,
               "--out", pool, "--no-progress")[0] == 0
    pooled = mixioc.Demonstrations.load(pool)
    assert pooled.unlabelled.all() and not pooled.optimal.any()
    assert not pooled.labelled_suboptimal.any() and pooled.metadata["label"] == "unlabelled"
    np.testing.assert_array_equal(pooled.controls, executed)


@pytest.mark.slow
def test_record_fit_save_load_evaluate_with_learned_dynamics(tmp_path, capsys):
    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    model_path = tmp_path / "model.npz"
    assert run(capsys, "record", envs.ENV_ID, "--policy", f"{POLICIES}:numpy_expert",
               "--episodes", 8, "--label", "optimal", "--noise", 0.3, "--out", good,
               "--no-progress")[0] == 0
    assert run(capsys, "record", envs.ENV_ID, "--policy", f"{POLICIES}:push_right",
               "--episodes", 8, "--seed", 100, "--label", "suboptimal", "--out", bad,
               "--no-progress")[0] == 0
    status, out, err = run(capsys, "fit", good, bad, "--env", envs.ENV_ID, "--method",
                           "iocfdmq", "--out", model_path, "--set", "max_steps=1500")
    assert status == 0 and "dynamics learned from the files" in out, out
    # the note that the id named no registered task, said once, after the command's output
    assert err.count(f"mixioc: note: {envs.ENV_ID} is no registered task") == 1, err
    model = mixioc.load(model_path)  # no system given: the file holds the learned dynamics
    assert isinstance(model.system, mixioc.LearnedSystem)
    assert model.metadata["env_id"] == envs.ENV_ID
    # the defaults on a learned system, as the file keeps them: the squashed joint fit, the
    # sub-optimal pairs in L- alone, mini-batches drawn by label
    config = model.config
    assert (config.squashed, config.joint_dynamics) == (True, True)
    assert not config.suboptimal_in_normaliser and not config.suboptimal_in_regulariser
    assert config.stratified_batches
    # the learned G is the environment's one-step control matrix, [dt^2 2, dt 2] / dt
    g = np.asarray(model.system.control_matrix(np.zeros(2, np.float32)))[:, 0]
    np.testing.assert_allclose(g, [2 * envs.DT, 2.0], rtol=0.1, atol=0.02)

    report_path = tmp_path / "report.json"
    status, out, _ = run(capsys, "evaluate", model_path, "--env", envs.ENV_ID, "--episodes", 10,
                         "--json", report_path)
    assert status == 0 and "return" in out
    report = json.loads(report_path.read_text())
    assert set(report) >= {"mean_return", "std_return", "episodes"}
    assert report["episodes"] == 10
    # balancing pays 1 per step for 100 steps; a fall ends that early: the fit holds it up
    assert report["mean_return"] > 90, report  # reached about 99
    falls = gym.evaluate(envs.ENV_ID, envs.push_right, 10)
    assert falls.mean() < 40

    # the same policy from the model file and from the fit, bit for bit
    states = np.random.default_rng(0).uniform(-0.5, 0.5, (64, 2))
    again = mixioc.load(model_path)
    np.testing.assert_array_equal(again.policy(states), model.policy(states))


def test_bad_input_is_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "demos.npz"
    policy = f"{POLICIES}:numpy_expert"
    base = ["record", envs.ENV_ID, "--episodes", 1, "--label", "optimal", "--no-progress",
            "--out", out]
    assert_refused(*run(capsys, "record", "NoSuchEnv-v9", "--policy", policy, "--episodes", 1,
                        "--label", "optimal", "--out", out)[::2], "unknown environment")
    assert_refused(*run(capsys, "record", "CartPole-v1", "--policy", policy, "--episodes", 1,
                        "--label", "optimal", "--out", out)[::2], "not a Box")
    assert_refused(*run(capsys, *base, "--policy", tmp_path / "missing.py:f")[::2],
                   "does not exist")
    broken = tmp_path / "broken.py"
    broken.write_text("def policy(x):\n    return x +\n")
    assert_refused(*run(capsys, *base, "--policy", f"{broken}:policy")[::2], "SyntaxError")
    assert_refused(*run(capsys, *base, "--policy", f"{POLICIES}:no_such")[::2],
                   "no function 'no_such'")
    assert_refused(*run(capsys, *base, "--policy", f"{POLICIES}:wrong_shape")[::2],
                   "shape (1, 3)")
    assert_refused(*run(capsys, *base, "--policy", "no-colon")[::2], "FILE.py:NAME")
    assert_refused(*run(capsys, *base, "--policy", f"{POLICIES}:raises")[::2],
                   "the policy raised ZeroDivisionError")
    assert not out.exists()

    # files of different state sizes; a file of another environment
    two = tmp_path / "two.npz"
    three = tmp_path / "three.npz"
    rng = np.random.default_rng(0)
    for path, d_x in ((two, 2), (three, 3)):
        states = rng.normal(size=(30, d_x))
        mixioc.Demonstrations(states, rng.normal(size=(30, 1)), np.ones(30, bool),
                              next_states=states + 0.01).save(path)
    model = tmp_path / "model.npz"
    assert_refused(*run(capsys, "fit", two, three, "--env", envs.ENV_ID, "--out", model)[::2],
                   "d_x = 3")
    assert_refused(*run(capsys, "fit", three, "--env", envs.ENV_ID, "--out", model)[::2],
                   "d_x = 3", "d_x = 2")
    assert_refused(*run(capsys, "fit", two, "--env", envs.ENV_ID, "--control-cost", "-1",
                        "--out", model)[::2], "--control-cost")
    assert not model.exists()

    # a model evaluated on an environment it was not fitted for
    assert run(capsys, "fit", two, "--env", envs.ENV_ID, "--method", "bc", "--out", model,
               "--set", "max_steps=50")[0] == 0
    assert_refused(*run(capsys, "evaluate", model, "--env", "pendulum")[::2],
                   "fitted for mixioc-test/Balance-v0")
    assert_refused(*run(capsys, "evaluate", model, "--env", "Pendulum-v1")[::2],
                   "fitted for mixioc-test/Balance-v0")
    assert run(capsys, "evaluate", model, "--episodes", 2)[0] == 0  # its own, from the file
    # the same environment under its other name (module:id) is the same environment
    status, _, err = run(capsys, "evaluate", model, "--episodes", 2, "--env",
                         f"envs:{envs.ENV_ID}")
    assert status == 0, err
    picture = tmp_path / "bc.png"
    assert run(capsys, "plot", model, "--out", picture)[0] == 0  # no V: the policy only
    assert picture.stat().st_size > 10_000


def test_concatenated_files_keep_episodes_apart():
    rng = np.random.default_rng(0)

    def part(n, ids, executed=False):
        states = rng.normal(size=(n, 2))
        controls = rng.normal(size=(n, 1))
        return mixioc.Demonstrations(states, controls, np.ones(n, bool), episode_ids=ids,
                                     next_states=states + 1,
                                     executed_controls=controls + 1 if executed else None)

    a, b = part(4, np.array([0, 0, 1, 1])), part(3, np.array([0, 0, 0]), executed=True)
    both = mixioc.Demonstrations.concatenate([a, b])
    assert both.n == 7 and len(np.unique(both.episode_ids)) == 3
    # a part without executed controls executed its demonstrated ones
    np.testing.assert_array_equal(both.executed_controls[:4], a.controls)
    np.testing.assert_array_equal(both.executed_controls[4:], b.executed_controls)
    with pytest.raises(mixioc.MixiocError, match="d_x"):
        mixioc.Demonstrations.concatenate([a, mixioc.Demonstrations(
            np.zeros((2, 3)), np.zeros((2, 1)), np.ones(2, bool))])


def test_seeds_search_and_test_pairs_never_share_an_episode_or_a_pair(tmp_path):
    """Every demonstration seed draws from episodes of its own; the search's seeds (1000 and
    1001), the held-out test pairs and the test and validation episodes use none of them."""
    task = gym.GymTask(env_id=envs.ENV_ID, expert="tests/envs.py:expert", expert_episodes=2,
                       fall_episodes=30, test_pairs=20)
    sweep, search = (0, 1, 2), (1000, 1001)
    data = task.prepare(tmp_path, seeds=sweep + search)
    pools = data["pools"]
    episodes = {s: set(np.unique(np.concatenate([pools.of(s).optimal.episode_ids,
                                                 pools.of(s).suboptimal.episode_ids])))
                for s in sweep + search}
    episodes["test"] = set(np.unique(np.concatenate([pools.test_optimal.episode_ids,
                                                     pools.test_suboptimal.episode_ids])))
    names = list(episodes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not episodes[a] & episodes[b], (a, b)
    evaluation = set(range(gym.TEST_SEED, gym.TEST_SEED + 1000)) | set(
        range(gym.VALIDATION_SEED, gym.VALIDATION_SEED + 1000))
    assert not evaluation & set().union(*episodes.values())
    states = {s: {tuple(x) for x in task.demonstrations(data, 0.2, 60, s).states}
              for s in sweep + search}
    for i, a in enumerate(states):
        for b in list(states)[i + 1:]:
            assert not states[a] & states[b], (a, b)
    again = task.prepare(tmp_path, seeds=(1,))  # read back from the folder, the same pairs
    np.testing.assert_array_equal(again["pools"].of(1).optimal.states,
                                  pools.of(1).optimal.states)


def test_a_damaged_or_stale_pool_is_remade_and_a_good_one_read_back(tmp_path, monkeypatch):
    task = gym.GymTask(env_id=envs.ENV_ID, expert="tests/envs.py:expert", expert_episodes=2,
                       fall_episodes=20, test_pairs=10)
    first = task.prepare(tmp_path, seeds=(0,))["pools"].of(0)
    made = []
    original = gym.GymTask.make_pool
    monkeypatch.setattr(gym.GymTask, "make_pool",
                        lambda self, expert, seed: made.append(seed) or original(self, expert,
                                                                                 seed))
    task.prepare(tmp_path, seeds=(0,))
    assert made == []  # read back
    (tmp_path / "pools-seed0" / "optimal.npz").write_bytes(b"not a pool")
    again = task.prepare(tmp_path, seeds=(0,))["pools"].of(0)
    assert made == [0]
    np.testing.assert_array_equal(again.optimal.states, first.optimal.states)
    bigger = dataclasses.replace(task, expert_episodes=3)  # another pool size: remade
    assert bigger.prepare(tmp_path, seeds=(0,))["pools"].of(0).optimal.n > first.optimal.n


def _fields(demos) -> dict:
    return {name: getattr(demos, name) for name in
            ("states", "controls", "optimal", "episode_ids", "next_states", "executed_controls")}


def test_pools_made_side_by_side_are_the_pools_made_one_by_one(monkeypatch):
    """prepare makes the test pools and each seed's on threads; every array of every pool is
    what one thread, pool after pool, makes (here with the coverage protocol's noisy expert,
    whose noise, like the random falls' actions, is drawn per episode)."""
    task = gym.GymTask(env_id=envs.ENV_ID, expert="tests/envs.py:expert", expert_episodes=2,
                       fall_episodes=20, test_pairs=10, coverage_noise=0.3)
    made = {}
    for threads in (3, 1):
        monkeypatch.setattr(gym, "available_cpus", lambda threads=threads: threads)
        made[threads] = task.prepare(None, seeds=(0, 1))["pools"]
    side_by_side, one_by_one = made[3], made[1]
    pairs = [(side_by_side.test_optimal, one_by_one.test_optimal),
             (side_by_side.test_suboptimal, one_by_one.test_suboptimal)]
    pairs += [(getattr(side_by_side.of(s), kind), getattr(one_by_one.of(s), kind))
              for s in (0, 1) for kind in ("optimal", "suboptimal")]
    for a, b in pairs:
        assert a.n > 0
        for name, array in _fields(a).items():
            other = _fields(b)[name]
            if array is None:
                assert other is None, name
            else:
                np.testing.assert_array_equal(array, other, err_msg=name)
