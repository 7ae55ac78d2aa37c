import numpy as np
import pytest

import mixioc
from mixioc import MixiocError


@pytest.fixture(scope="module")
def pendulum_demos():
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-np.pi, np.pi, 200), rng.uniform(-3, 3, 200)])
    controls = np.clip(-4 * states[:, :1] - states[:, 1:], -2, 2)
    return mixioc.Demonstrations(states, controls, rng.random(200) > 0.1)


@pytest.mark.parametrize("method", ["iocfdmq", "iocfod-kernel", "bc"])
def test_save_load_round_trip(tmp_path, pendulum_demos, method):
    system = mixioc.pendulum_system()
    model = mixioc.fit(system, pendulum_demos, method=method, max_steps=200)
    model.save(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz")
    states = pendulum_demos.states[:17]
    np.testing.assert_array_equal(back.policy(states), model.policy(states))
    assert back.method == method and back.config == model.config
    if method != "bc":
        np.testing.assert_array_equal(back.value(states), model.value(states))
        np.testing.assert_array_equal(back.reward(states), model.reward(states))


def test_policy_respects_bounds_and_stays_finite_far_away(pendulum_demos):
    model = mixioc.fit(mixioc.pendulum_system(), pendulum_demos, max_steps=200)
    far = np.array([[1e6, 1e6], [-1e6, 0.0], [0.0, -1e6]])
    controls = model.policy(far)
    assert np.all(np.isfinite(controls)) and np.all(np.abs(controls) <= 2.0)
    assert model.policy(np.zeros(2)).shape == (1,)


def test_user_system_needs_system_on_load(tmp_path, lq_problem, lq_demos):
    model = mixioc.fit(lq_problem["system"], lq_demos, method="iocfod", max_steps=100)
    model.save(tmp_path / "m.npz")
    with pytest.raises(MixiocError, match="system=..."):
        mixioc.load(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz", system=lq_problem["system"])
    np.testing.assert_array_equal(back.policy(lq_demos.states), model.policy(lq_demos.states))
    other = mixioc.linear_system(lq_problem["a"], lq_problem["b"], 2 * lq_problem["r"], 5.0)
    with pytest.raises(MixiocError, match="other R"):
        mixioc.load(tmp_path / "m.npz", system=other)


def test_corrupt_model_refused_and_nothing_overwritten(tmp_path, pendulum_demos):
    path = tmp_path / "m.npz"
    mixioc.fit(mixioc.pendulum_system(), pendulum_demos, max_steps=100).save(path)
    data = path.read_bytes()
    for cut in [0, 10, len(data) // 3, len(data) // 2, len(data) - 1]:
        (tmp_path / "cut.npz").write_bytes(data[:cut])
        with pytest.raises(MixiocError, match="corrupt|truncated|not a mixioc"):
            mixioc.load(tmp_path / "cut.npz")
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(MixiocError):
        mixioc.load(tmp_path / "flip.npz")
    assert path.read_bytes() == data
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []


def test_policy_refuses_bad_states(pendulum_demos):
    model = mixioc.fit(mixioc.pendulum_system(), pendulum_demos, method="bc", max_steps=50)
    with pytest.raises(MixiocError, match="shape"):
        model.policy(np.zeros((3, 3)))
    with pytest.raises(MixiocError, match="NaN"):
        model.policy(np.array([[np.nan, 0.0]]))
