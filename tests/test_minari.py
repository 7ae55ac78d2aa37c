import sys
import warnings

import numpy as np
import pytest

minari = pytest.importorskip("minari")

import gymnasium as gym  # noqa: E402
from minari.data_collector import EpisodeBuffer  # noqa: E402

import mixioc  # noqa: E402
from mixioc import MixiocError  # noqa: E402
from mixioc.core.minari_io import from_minari, to_minari  # noqa: E402


@pytest.fixture(autouse=True)
def minari_home(tmp_path, monkeypatch):
    """Every dataset of a test lives in its own folder; nothing touches ~/.minari."""
    home = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(home))
    return home


def _mixed_demos(**changes):
    """Five episodes of different lengths and qualities, 14 pairs, as stored in this order:

    7: 5 steps, optimal;  3: 2 steps, sub-optimal;  11: 4 steps, optimal then sub-optimal;
    4: steps 0, 1 and 3 of a trajectory (a gap: two Minari episodes);
    5: 2 steps whose joint is -0.0 in next_states and +0.0 in states (not the same bits: two).
    """
    rng = np.random.default_rng(0)
    states, next_states, ids, labels = [], [], [], []

    def add(episode, path, keep, label):
        states.append(path[:-1][keep])
        next_states.append(path[1:][keep])
        ids.extend([episode] * len(keep))
        labels.extend(np.broadcast_to(label, len(keep)))

    def walk(steps):
        return np.cumsum(rng.normal(size=(steps + 1, 2)), axis=0)

    add(7, walk(5), np.arange(5), True)
    add(3, walk(2), np.arange(2), False)
    add(11, walk(4), np.arange(4), [True, True, False, False])
    add(4, walk(4), np.array([0, 1, 3]), True)
    joint = np.array([[1.0, 2.0], [0.0, 3.0], [4.0, 5.0]])
    add(5, joint, np.arange(2), False)
    next_states[-1][0, 0] = -0.0
    fields = dict(states=np.concatenate(states), controls=rng.normal(size=(16, 1)).astype(
        np.float32), optimal=np.array(labels), episode_ids=np.array(ids),
        next_states=np.concatenate(next_states), metadata={"task": "toy", "units": "m, m/s"})
    fields.update(changes)
    return mixioc.Demonstrations(**fields)


def _same_bits(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_round_trip_preserves_every_pair_bit_for_bit():
    demos = _mixed_demos()
    assert demos.n == 16
    to_minari(demos, "mixioc/toy-v0", rewards=np.arange(16.0))
    back = from_minari("mixioc/toy-v0")
    for name in ("states", "controls", "optimal", "episode_ids", "next_states"):
        assert _same_bits(getattr(back, name), getattr(demos, name)), name
    assert back.metadata == demos.metadata


def test_executed_controls_are_minari_actions_and_come_back():
    demos = _mixed_demos()
    executed = (demos.controls + 0.5).astype(np.float32)
    noisy = mixioc.Demonstrations(demos.states, demos.controls, demos.optimal, demos.episode_ids,
                                  demos.next_states, demos.metadata, executed)
    dataset = to_minari(noisy, "mixioc/noisy-v0")
    # Minari's actions are what drove the environment; the clean controls ride in the infos
    first = next(iter(dataset.iterate_episodes()))
    rows = np.flatnonzero(noisy.episode_ids == 7)
    np.testing.assert_array_equal(first.actions, executed[rows])
    back = from_minari("mixioc/noisy-v0")
    assert _same_bits(back.controls, noisy.controls)
    assert _same_bits(back.executed_controls, noisy.executed_controls)


def test_minari_layout_of_an_export():
    dataset = to_minari(_mixed_demos(), "toy-v0")
    episodes = list(dataset.iterate_episodes())
    # 7, 3, 11 whole; 4 split at its gap; 5 split at its -0.0 / +0.0 joint.
    assert [len(e) for e in episodes] == [5, 2, 4, 2, 1, 1, 1]
    facts = list(dataset.storage.get_episode_metadata(range(7)))
    assert [f["mixioc_episode_id"] for f in facts] == [7, 3, 11, 4, 4, 5, 5]
    # A homogeneous episode also carries its label; the mixed one (11) only per step.
    assert [f.get("optimal") for f in facts] == [True, False, None, True, True, False, False]
    mixed = episodes[2]
    assert mixed.observations.shape == (5, 2) and mixed.actions.shape == (4, 1)
    assert mixed.infos["optimal"].tolist() == [True, True, False, False, False]
    assert all(e.truncations[-1] and not e.terminations.any() for e in episodes)
    assert np.all(mixed.rewards == 0.0)
    assert isinstance(dataset.observation_space, gym.spaces.Box)


def test_terminated_episodes_come_from_metadata_and_return():
    metadata = {"task": "toy", "terminated_episodes": [4, 3]}
    demos = _mixed_demos(metadata=metadata)
    dataset = to_minari(demos, "toy-v0")
    ends = [(bool(e.terminations[-1]), bool(e.truncations[-1]))
            for e in dataset.iterate_episodes()]
    # Only the last piece of episode 4 (the fifth Minari episode) ends in its terminal state.
    assert ends == [(False, True), (True, False), (False, True), (False, True), (True, False),
                    (False, True), (False, True)]
    assert from_minari("toy-v0").metadata == metadata


def test_pairs_without_episode_ids_chain_into_trajectories():
    demos = _mixed_demos(episode_ids=None)
    dataset = to_minari(demos, "toy-v0")
    # Without ids, 7 and 3 (and the rest) still break where next state != next row's state.
    assert dataset.total_episodes == 7
    back = from_minari(dataset)
    assert back.episode_ids is None
    assert _same_bits(back.states, demos.states) and _same_bits(back.optimal, demos.optimal)


def _unlabelled_dataset(dataset_id="other/walk-v0", observations=None,
                        observation_space=None, rewards=None):
    """Four 3-step episodes written by Minari itself, with no quality labels anywhere.

    Rewards per step are return / 3, so the returns are -10, -5, -1 and 0.
    """
    rng = np.random.default_rng(1)
    buffers = []
    for episode_return in (-10.0, -5.0, -1.0, 0.0):
        buffers.append(EpisodeBuffer(
            observations=rng.normal(size=(4, 3)) if observations is None else observations,
            actions=rng.normal(size=(3, 2)),
            rewards=np.full(3, episode_return / 3 if rewards is None else rewards),
            terminations=np.array([False, False, True]), truncations=np.zeros(3, bool)))
    box = gym.spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Minari's nags about author etc.
        minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=observation_space or box,
            action_space=gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64))
    return dataset_id


def test_return_quantile_rule_on_an_unlabelled_dataset():
    demos = from_minari(_unlabelled_dataset(), quality={"return_quantile": 0.5})
    # median of (-10, -5, -1, 0) = (-5 + -1) / 2 = -3: episodes 2 and 3 (returns -1, 0).
    assert demos.optimal.tolist() == [False] * 6 + [True] * 6
    assert demos.episode_ids.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    assert demos.states.shape == (12, 3) and demos.controls.shape == (12, 2)
    assert demos.metadata == {"minari_dataset_id": "other/walk-v0",
                              "terminated_episodes": [0, 1, 2, 3],
                              "quality_rule": {"return_quantile": 0.5}}
    dataset = minari.load_dataset("other/walk-v0")
    first = dataset[0]
    assert _same_bits(demos.next_states[:3], first.observations[1:])


def test_episode_rule_on_an_unlabelled_dataset():
    demos = from_minari(_unlabelled_dataset(), quality={"episodes": [0, 2]})
    assert demos.optimal.tolist() == [True] * 3 + [False] * 3 + [True] * 3 + [False] * 3


def test_rule_overrides_stored_labels():
    to_minari(_mixed_demos(), "toy-v0")
    demos = from_minari("toy-v0", quality={"episodes": [3]})
    assert demos.optimal.tolist() == [False] * 5 + [True] * 2 + [False] * 9


def test_unlabelled_dataset_without_rule_refused():
    with pytest.raises(MixiocError, match=r"4 of 4 episodes of Minari dataset 'other/walk-v0' "
                                          r"have no quality labels; pass quality="):
        from_minari(_unlabelled_dataset())


@pytest.mark.parametrize("quality, message", [
    ({"episode": [0]}, r"quality must be \{'episodes'"),
    ({"episodes": [0], "return_quantile": 0.5}, "quality must be"),
    ("episodes", "quality must be"),
    ({"episodes": [0.5]}, "list of episode ids"),
    ({"episodes": "0"}, "list of episode ids"),
    ({"return_quantile": 1.5}, r"number in \[0, 1\]"),
    ({"return_quantile": "high"}, r"number in \[0, 1\]"),
    ({"episodes": [0, 9]}, r"episodes not in Minari dataset 'other/walk-v0': \[9\]"),
])
def test_bad_quality_rules_refused(quality, message):
    dataset_id = _unlabelled_dataset()
    with pytest.raises(MixiocError, match=message):
        from_minari(dataset_id, quality=quality)


@pytest.mark.parametrize("dataset_id, changes, rewards, message", [
    ("toy-v0", {"next_states": None}, None, "needs next_states"),
    ("toy", {}, None, "dataset_id must look like"),
    ("toy-v0", {}, np.zeros(15), r"rewards must have shape \(16,\)"),
    ("toy-v0", {}, np.full(16, np.nan), "rewards contain NaN"),
    ("toy-v0", {"metadata": {"terminated_episodes": [8]}}, None, r"not in the .*\[8\]"),
    ("toy-v0", {"metadata": {"terminated_episodes": [7]}, "episode_ids": None}, None,
     "no episode_ids"),
])
def test_bad_exports_refused_and_leave_nothing(minari_home, dataset_id, changes, rewards,
                                               message):
    with pytest.raises(MixiocError, match=message):
        to_minari(_mixed_demos(**changes), dataset_id, rewards=rewards)
    assert not (minari_home / "toy-v0").exists()


def test_existing_dataset_not_overwritten():
    to_minari(_mixed_demos(), "toy-v0")
    with pytest.raises(MixiocError, match="'toy-v0' already exists"):
        to_minari(_mixed_demos(), "toy-v0")
    assert from_minari("toy-v0").n == 16


def test_bad_minari_datasets_refused():
    with pytest.raises(MixiocError, match="no local Minari dataset 'absent-v0'.*never downloads"):
        from_minari("absent-v0")
    with pytest.raises(MixiocError, match="dataset id or a minari.MinariDataset"):
        from_minari(42)
    nan = np.ones((4, 3))
    nan[2, 1] = np.nan
    with pytest.raises(MixiocError, match="NaN"):
        from_minari(_unlabelled_dataset("nan-v0", observations=nan), {"episodes": [0]})
    with pytest.raises(MixiocError, match="NaN or inf rewards"):
        from_minari(_unlabelled_dataset("inf-v0", rewards=np.inf), {"return_quantile": 0.5})
    discrete = _unlabelled_dataset("grid-v0", observations=np.array([0, 1, 2, 1]),
                                   observation_space=gym.spaces.Discrete(3))
    with pytest.raises(MixiocError, match=r"observation space Discrete\(3\); mixioc reads only "
                                          r"Box"):
        from_minari(discrete, {"episodes": [0]})


def test_missing_minari_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)
    with pytest.raises(MixiocError, match=r"needs `pip install mixioc\[minari\]`"):
        to_minari(_mixed_demos(), "toy-v0")
    with pytest.raises(MixiocError, match=r"needs `pip install mixioc\[minari\]`"):
        from_minari("toy-v0")


def test_cli_exports_and_fits_from_minari(tmp_path, monkeypatch, capsys):
    from mixioc.cli import main

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("MIXIOC_NO_JAX_CACHE", "1")
    assert main(["demos", "pendulum", "--pairs", "40", "--suboptimal-fraction", "0.1",
                 "--seed", "0", "--out", str(tmp_path / "d.npz"),
                 "--minari", "mixioc/pendulum-v0"]) == 0
    assert main(["fit", "mixioc/pendulum-v0", "--minari", "--system", "pendulum",
                 "--method", "iocfod", "--set", "max_steps=50", "--out",
                 str(tmp_path / "m.npz")]) == 0
    assert (tmp_path / "m.npz").is_file()
    assert main(["fit", str(tmp_path / "d.npz"), "--optimal-episodes", "1", "--system",
                 "pendulum", "--out", str(tmp_path / "x.npz")]) == 2
    assert "need --minari" in capsys.readouterr().err
