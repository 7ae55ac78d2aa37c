"""The dynamic network: its likelihood by hand, recovery of a known control-affine system,
padding, the learned system inside the value fit, save/load and bad input."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mixioc
from mixioc.core import dynamics as dyn
from mixioc.core.builtin import PENDULUM_DT as DT
from mixioc.core.dynamics import fit_dynamics_many
from mixioc.core.programs import built
from mixioc.tasks import pendulum


def _pendulum_transitions(n, seed=0):
    """Pendulum steps away from the angle wrap and the speed clip, where one step is exactly
    control-affine: d theta = dt w + dt^2 (15 sin theta + 3 u), d w = dt (15 sin theta + 3 u)."""
    rng = np.random.default_rng(seed)
    states = np.stack([rng.uniform(-2.5, 2.5, n), rng.uniform(-5, 5, n)], 1).astype(np.float32)
    controls = rng.uniform(-2, 2, (n, 1)).astype(np.float32)
    next_states = np.asarray(pendulum.step(jnp.asarray(states), jnp.asarray(controls)))
    return mixioc.Demonstrations(states, controls, np.ones(n, bool), next_states=next_states)


def test_negative_log_likelihood_matches_the_gaussian_by_hand():
    demos = _pendulum_transitions(7)
    data = dyn.transitions_of(demos)
    model = dyn._initial(jax.random.key(3), 2, 1, (8, 8), dyn.make_normaliser(data))
    n = model.normaliser
    expected = []
    for x, u, y in zip(demos.states, demos.controls, demos.next_states, strict=True):
        f, g, log_var = (np.asarray(a) for a in model._normalised(jnp.asarray(x)))
        target = (y - x - np.asarray(n.delta_shift)) / np.asarray(n.delta_scale)
        mean = f + g @ (u / np.asarray(n.control_scale))
        expected.append(0.5 * np.sum((target - mean) ** 2 / np.exp(log_var) + log_var))
    assert float(model.negative_log_likelihood(data)) == pytest.approx(np.mean(expected),
                                                                        rel=1e-5)
    # physical units: the mean next state is x + F + G u, with F and G un-normalised
    x, u = jnp.asarray(demos.states[0]), jnp.asarray(demos.controls[0])
    f, g, _ = model.increment(x)
    fn, gn, _ = model._normalised(x)
    direct = x + n.delta_shift + n.delta_scale * (fn + gn @ (u / n.control_scale))
    np.testing.assert_allclose(model.predict(x, u), direct, rtol=1e-5)
    np.testing.assert_allclose(model.predict(x, u), x + f + g @ u, rtol=1e-5)


def test_log_variance_stays_within_its_soft_bounds():
    raw = jnp.linspace(-100.0, 100.0, 101)
    bounded = dyn._soft_bound(raw)
    assert float(bounded.min()) >= dyn.MIN_LOG_VARIANCE - 1e-4
    assert float(bounded.max()) <= dyn.MAX_LOG_VARIANCE + 1e-4
    assert np.all(np.diff(np.asarray(bounded)) >= 0)  # monotone
    inside = np.asarray(dyn._soft_bound(jnp.linspace(-5.0, -1.0, 9)))
    assert np.all(np.diff(inside) > 0.3)  # and it still learns well inside the bounds


@pytest.mark.slow
def test_recovers_the_pendulum_control_matrix_and_drift():
    model = dyn.fit_dynamics(_pendulum_transitions(2000))
    test = _pendulum_transitions(300, seed=1)
    states = jnp.asarray(test.states)
    g = np.asarray(jax.vmap(model.control_matrix)(states))
    truth = np.array([[3 * DT**2], [3 * DT]])
    # G to 5% of its largest entry at every test state, and its mean to 1%
    assert np.abs(g - truth).max() < 0.05 * 3 * DT
    np.testing.assert_allclose(g.mean(0), truth, rtol=0.01, atol=1e-4)
    f = np.asarray(jax.vmap(model.drift)(states))
    f_true = np.asarray(pendulum.step(states, jnp.zeros((300, 1)))) - test.states
    assert np.abs(f - f_true).max() < 0.05 * np.abs(f_true).max()
    errors = dyn.prediction_error(model, test.states, test.controls, test.next_states)
    # against a typical step of 0.2: the learned model predicts the next state to 0.5%
    assert np.abs(test.next_states - test.states).mean() > 0.1
    assert errors.mean() < 0.005


@pytest.mark.slow
def test_stacked_fits_of_sets_of_other_sizes_equal_single_fits():
    small, large = _pendulum_transitions(30, seed=2), _pendulum_transitions(50, seed=3)
    config = dyn.DynamicsConfig(steps=200)
    stacked = fit_dynamics_many([small, large], [0, 1], config)
    for index, (demos, seed) in enumerate(((small, 0), (large, 1))):
        alone = dyn.fit_dynamics(demos, seed=seed, config=config)
        one = jax.tree_util.tree_map(lambda a, i=index: a[i] if hasattr(a, "shape") else a,
                                     stacked)
        x = jnp.asarray(demos.states)
        np.testing.assert_allclose(jax.vmap(one.control_matrix)(x),
                                   jax.vmap(alone.control_matrix)(x), rtol=2e-3, atol=1e-6)


@pytest.mark.slow
def test_learned_system_fits_a_policy_and_shares_the_compiled_fit():
    """A value fit on the learned pendulum model: the policy it gives is close to the one
    fitted on the true model, and a second learned system reuses the compiled program."""
    transitions = _pendulum_transitions(1500)
    learned = [dyn.fit_dynamics(transitions, seed=s) for s in (0, 1)]
    expert = pendulum.solve_expert(bounded=True)
    demos = pendulum.make_demonstrations(expert, jax.random.key(0), 200, 0.05)
    true_system = mixioc.pendulum_system(bounded=True)
    systems = [m.as_system([[0.002]], true_system.tau, true_system.control_bounds, dt=DT,
                           name=None) for m in learned]
    inside = demos.subset(np.flatnonzero(np.abs(demos.states[:, 0]) < 2.5))
    models = []
    for system in systems:
        before = built("fit")
        models.append(mixioc.fit(system, inside, "iocfdmq", seed=0, max_steps=800,
                                 periodic_features=False))
        grew = built("fit") - before
    assert grew == 0  # the second learned system shares the first one's compiled fit
    reference = mixioc.fit(true_system, inside, "iocfdmq", seed=0, max_steps=800,
                           periodic_features=False)
    states = inside.optimal_only().states
    target = reference.policy(states)
    for model in models:
        error = np.sqrt(np.mean((model.policy(states) - target) ** 2))
        assert error < 0.25 * np.sqrt(np.mean(target**2))


def test_a_periodic_dimension_steps_the_short_way_round():
    periods = (2 * np.pi, 0.0)
    state = jnp.array([3.1, 1.0])
    after = jnp.array([-3.1, 1.5])  # a step of +0.083 across the wrap at pi
    np.testing.assert_allclose(dyn.increment(state, after, periods),
                               [2 * np.pi - 6.2, 0.5], atol=1e-5)
    np.testing.assert_allclose(dyn.increment(state, after), [-6.2, 0.5], atol=1e-5)
    model = dyn._initial(jax.random.key(0), 2, 1, (8, 8), dyn._identity_normaliser(2, 1),
                         periods)
    # the network sees (speed, cos theta, sin theta): one state, two angles a period apart
    np.testing.assert_allclose(model.drift(jnp.array([0.5, 2.0])),
                               model.drift(jnp.array([0.5 - 2 * np.pi, 2.0])), atol=1e-5)
    with pytest.raises(mixioc.MixiocError, match="periods"):
        dyn.fit_dynamics(_pendulum_transitions(5), periods=(1.0,))


@pytest.mark.slow
def test_the_learned_dynamics_pendulum_recovers_g_from_its_own_demonstrations():
    """The ladder's first rung on a small budget: 400 of the task's own pairs (10% flipped,
    crossings of the angle's wrap included), 1000 steps. With the angle periodic, G_nu is
    within 25% (relative RMS) of the simulator's one-step G at held-out expert states
    (measured 0.18; 0.08 at the default 3000 steps); read as a plain number, the angle's
    wrap costs several times that (measured 0.97)."""
    from mixioc.experiments.dynamics_table import control_matrix_error

    task = pendulum.PendulumTask(learned_dynamics=True)
    expert = task.prepare(None)
    test, _ = task.held_out(expert)
    truth = task.true_control_matrix(expert, test.states, test.controls)
    demos = task.demonstrations(expert, 0.1, 400, 0)
    assert np.any(np.abs(demos.next_states[:, 0] - demos.states[:, 0]) > np.pi)
    errors = [control_matrix_error(dyn.fit_dynamics(demos, steps=1000, periods=periods),
                                   truth, test.states) for periods in (task.periods, ())]
    assert errors[0] < 0.25
    assert errors[1] > 2 * errors[0]


def test_save_load_round_trip_and_refusals(tmp_path):
    demos = _pendulum_transitions(20)
    model = dyn.fit_dynamics(demos, steps=5)
    path = tmp_path / "dyn.npz"
    model.save(path)
    loaded = dyn.DynamicsModel.load(path)
    x = jnp.asarray(demos.states)
    np.testing.assert_array_equal(jax.vmap(loaded.control_matrix)(x),
                                  jax.vmap(model.control_matrix)(x))
    periodic = dyn.fit_dynamics(demos, steps=5, periods=(2 * np.pi, 0.0))
    periodic.save(path)
    back = dyn.DynamicsModel.load(path)
    assert back.periods == (2 * np.pi, 0.0)
    np.testing.assert_array_equal(jax.vmap(back.drift)(x), jax.vmap(periodic.drift)(x))
    assert periodic.as_system([[1.0]], 1.0).periods == (2 * np.pi, 0.0)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(mixioc.MixiocError, match="corrupt or truncated"):
        dyn.DynamicsModel.load(path)
    with pytest.raises(mixioc.MixiocError, match="next_states"):
        dyn.fit_dynamics(dataclasses.replace(demos, next_states=None))
    with pytest.raises(mixioc.MixiocError, match="learning_rate"):
        dyn.fit_dynamics(demos, learning_rate=float("nan"))
