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


@pytest.mark.parametrize("method", ["iocfdmq", "iocfod-kernel", "bc", "bc-tuned"])
def test_save_load_round_trip(tmp_path, pendulum_demos, method):
    system = mixioc.pendulum_system()
    model = mixioc.fit(system, pendulum_demos, method=method, max_steps=200)
    model.save(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz")
    states = pendulum_demos.states[:17]
    np.testing.assert_array_equal(back.policy(states), model.policy(states))
    assert back.method == method and back.config == model.config
    if not method.startswith("bc"):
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


def _learned_system(seed=0):
    """A dynamic network fit (briefly) to pendulum steps, as a system."""
    rng = np.random.default_rng(seed)
    states = np.column_stack([rng.uniform(-2, 2, 300), rng.uniform(-3, 3, 300)])
    controls = rng.uniform(-2, 2, (300, 1))
    from mixioc.tasks import pendulum

    next_states = np.asarray(pendulum.step(states, controls))
    demos = mixioc.Demonstrations(states, controls, np.ones(300, bool), next_states=next_states)
    dynamics = mixioc.fit_dynamics(demos, seed=seed, steps=200)
    return dynamics.as_system([[0.002]], 5.0, ([-2.0], [2.0]), dt=0.05)


@pytest.mark.parametrize("method", ["iocfdmq", "iocfod-kernel"])
def test_a_model_on_learned_dynamics_round_trips_bit_for_bit(tmp_path, pendulum_demos, method):
    system = _learned_system()
    model = mixioc.fit(system, pendulum_demos, method=method, max_steps=200)
    model.save(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz")  # no system: the file holds the dynamic network
    assert isinstance(back.system, mixioc.LearnedSystem) and back.system.dt == 0.05
    states = pendulum_demos.states
    np.testing.assert_array_equal(back.policy(states), model.policy(states))
    np.testing.assert_array_equal(back.value(states), model.value(states))
    np.testing.assert_array_equal(back.reward(states), model.reward(states))
    # two learned systems of one shape share one compiled policy: the network is data, not
    # part of the program's static structure
    import jax

    other = _learned_system(seed=1)
    assert jax.tree_util.tree_structure(other) == jax.tree_util.tree_structure(system)
    assert not np.array_equal(other.control_matrix(np.ones(2, np.float32)),
                              system.control_matrix(np.ones(2, np.float32)))


def test_a_cloned_policy_without_a_model_round_trips(tmp_path, pendulum_demos):
    system = mixioc.core.system.NominalSystem(2, [[0.002]], 5.0, ([-2.0], [2.0]), name="mine")
    model = mixioc.fit(system, pendulum_demos, method="bc", max_steps=100)
    model.save(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.policy(pendulum_demos.states),
                                  model.policy(pendulum_demos.states))
    with pytest.raises(MixiocError, match=r"G\(x\) is zero"):
        mixioc.fit(system, pendulum_demos, method="iocfod")  # G = 0 informs no V


def test_history_and_state_range_are_kept_and_saved(tmp_path, pendulum_demos):
    model = mixioc.fit(mixioc.pendulum_system(), pendulum_demos, max_steps=300, check_every=50,
                       patience=100)
    history = model.history
    np.testing.assert_array_equal(history["step"], [50, 100, 150, 200, 250, 300])
    assert set(history) == {"step", "loss", "positive", "negative", "regulariser"}
    # the loss is the weighted sum of its parts, chunk by chunk (to float32 rounding)
    config = model.config
    combined = (history["positive"] + config.lambda_minus * history["negative"]
                + config.lambda_value * history["regulariser"])
    np.testing.assert_allclose(combined, history["loss"], rtol=1e-4)
    assert history["loss"][-1] < history["loss"][0]
    assert history["loss"][-1] == pytest.approx(model.info["loss"])
    np.testing.assert_allclose(model.metadata["state_low"], pendulum_demos.states.min(0))
    model.save(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz")
    for name, values in history.items():
        np.testing.assert_array_equal(back.history[name], values)
    assert back.metadata == model.metadata


def test_unknown_method_is_refused_with_the_known_ones(pendulum_demos):
    with pytest.raises(MixiocError, match="unknown method 'gail'; choose from iocfdmq, iocfod"):
        mixioc.fit(mixioc.pendulum_system(), pendulum_demos, method="gail")
    with pytest.raises(MixiocError, match="unknown method"):
        mixioc.get_method("IOCfDMQ")
    for name, method in mixioc.METHODS.items():
        assert method.name == name and method.trainer.produces in ("value", "policy")
