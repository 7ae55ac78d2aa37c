import dataclasses

import numpy as np
import pytest

import mixioc
from mixioc import MixiocError


def _demos(n=10):
    rng = np.random.default_rng(0)
    return mixioc.Demonstrations(rng.normal(size=(n, 2)), rng.normal(size=(n, 1)),
                                 np.arange(n) % 3 != 0, np.arange(n) // 5,
                                 rng.normal(size=(n, 2)), {"task": "test"})


@pytest.mark.parametrize(
    "change, message",
    [
        ({"states": np.zeros((0, 2)), "controls": np.zeros((0, 1)), "optimal": np.zeros(0, bool),
          "episode_ids": None, "next_states": None}, "empty"),
        ({"states": np.full((10, 2), np.nan)}, "NaN"),
        ({"controls": np.full((10, 1), np.inf)}, "NaN or inf"),
        ({"controls": np.zeros((9, 1))}, "controls has 9"),
        ({"optimal": np.ones(10)}, "boolean"),
        ({"optimal": np.ones(9, bool)}, r"shape \(10,\)"),
        ({"episode_ids": np.zeros(10) + 0.5}, "integers"),
        ({"next_states": np.zeros((10, 3))}, "next_states has shape"),
        ({"states": np.array(["a"] * 10)}, "numeric"),
        ({"states": np.zeros((10, 2, 2))}, r"shape \(n, d\)"),
    ],
)
def test_bad_demonstrations_refused(change, message):
    good = _demos()
    fields = {"states": good.states, "controls": good.controls, "optimal": good.optimal,
              "episode_ids": good.episode_ids, "next_states": good.next_states}
    fields.update(change)
    with pytest.raises(MixiocError, match=message):
        mixioc.Demonstrations(**fields)


def test_demonstrations_are_immutable_copies():
    states = np.zeros((4, 2))
    demos = mixioc.Demonstrations(states, np.zeros((4, 1)), np.ones(4, bool))
    states[0, 0] = 7.0
    assert demos.states[0, 0] == 0.0
    with pytest.raises(ValueError):
        demos.states[0, 0] = 1.0


def test_round_trip_is_bit_exact(tmp_path):
    demos = _demos()
    demos.save(tmp_path / "d.npz")
    back = mixioc.Demonstrations.load(tmp_path / "d.npz")
    for name in ("states", "controls", "optimal", "episode_ids", "next_states"):
        np.testing.assert_array_equal(getattr(back, name), getattr(demos, name))
    assert back.metadata == {"task": "test"}


def test_unlabelled_pairs_survive_a_round_trip_and_concatenation_and_are_checked(tmp_path):
    demos = _demos()
    pool = dataclasses.replace(demos, optimal=np.zeros(demos.n, bool),
                               unlabelled=np.arange(demos.n) % 2 == 0)
    pool.save(tmp_path / "pool.npz")
    back = mixioc.Demonstrations.load(tmp_path / "pool.npz")
    np.testing.assert_array_equal(back.unlabelled, pool.unlabelled)
    np.testing.assert_array_equal(back.labelled_suboptimal, ~pool.unlabelled)
    both = mixioc.Demonstrations.concatenate([demos, pool])
    np.testing.assert_array_equal(both.unlabelled, np.r_[np.zeros(demos.n, bool),
                                                         pool.unlabelled])
    assert both.subset(np.arange(demos.n, 2 * demos.n)).unlabelled.tolist() == \
        pool.unlabelled.tolist()
    assert mixioc.Demonstrations.concatenate([demos, demos]).unlabelled is None
    assert both.relabelled_optimal().unlabelled is None
    with pytest.raises(MixiocError, match="both optimal and unlabelled"):
        dataclasses.replace(demos, unlabelled=np.ones(demos.n, bool))
    with pytest.raises(MixiocError, match="unlabelled must be a boolean array"):
        dataclasses.replace(pool, unlabelled=np.ones(demos.n))
    with pytest.raises(MixiocError, match="to_minari cannot store unlabelled pairs"):
        mixioc.to_minari(pool, "mixioc-test/unlabelled-v0")


def test_truncated_file_refused_and_original_kept(tmp_path):
    path = tmp_path / "d.npz"
    _demos().save(path)
    data = path.read_bytes()
    for cut in range(0, len(data), max(1, len(data) // 40)):
        broken = tmp_path / "broken.npz"
        broken.write_bytes(data[:cut])
        with pytest.raises(MixiocError, match="corrupt|truncated|not a mixioc"):
            mixioc.Demonstrations.load(broken)
    with pytest.raises(MixiocError, match="not a demonstration file"):
        mixioc.fit(mixioc.pendulum_system(), _demos()).save(tmp_path / "m.npz")
        mixioc.Demonstrations.load(tmp_path / "m.npz")
    assert path.read_bytes() == data


def test_subsets():
    demos = _demos()
    assert demos.optimal_only().n == demos.n_optimal
    assert demos.relabelled_optimal().n_optimal == demos.n
