"""The squashed policy m + b tanh((phi - m) / b): its barrier cost, its matching loss, its fit."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from jax.test_util import check_grads

import mixioc
from mixioc import MixiocError
from mixioc.core.losses import Batch, matching_loss, squashed_distance
from mixioc.core.system import barrier_cost
from mixioc.core.value import make_input_map

SYMMETRIC = (np.array([-2.0]), np.array([2.0]))
SHIFTED = (np.array([-1.0, 0.5]), np.array([3.0, 1.5]))  # centres 1 and 1, half widths 2, 0.5


def _squash(phi, bounds):
    low, high = bounds
    centre, half = (low + high) / 2, (high - low) / 2
    return centre + half * np.tanh((phi - centre) / half)


@pytest.mark.parametrize("bounds", [SYMMETRIC, SHIFTED])
def test_matching_loss_gradient_is_twice_the_squashed_residual(bounds):
    d_u = len(bounds[0])
    rng = np.random.default_rng(0)
    low, high = bounds
    controls = jnp.asarray(rng.uniform(low, high, size=(5, d_u)), jnp.float32)
    predicted = jnp.asarray(rng.normal(size=(5, d_u)) * 2, jnp.float32)
    gradient = jax.grad(lambda p: jnp.sum(matching_loss(p, controls, bounds)))(predicted)
    np.testing.assert_allclose(gradient, 2 * (_squash(np.asarray(predicted), bounds) - controls),
                               rtol=1e-4, atol=1e-5)
    check_grads(lambda p: matching_loss(p, controls, bounds), (predicted,), order=2,
                modes=["rev"], eps=1e-2, atol=2e-2, rtol=2e-2)


@pytest.mark.parametrize("bounds", [SYMMETRIC, SHIFTED])
def test_matching_loss_is_zero_only_at_the_inverse_squash(bounds):
    low, high = bounds
    centre, half = (low + high) / 2, (high - low) / 2
    controls = jnp.asarray(np.stack([low + 0.3 * (high - low), low + 0.9 * (high - low)]),
                           jnp.float32)
    inverse = centre + half * np.arctanh((np.asarray(controls) - centre) / half)
    np.testing.assert_allclose(matching_loss(jnp.asarray(inverse, jnp.float32), controls,
                                             bounds), 0.0, atol=1e-5)
    for shift in (-0.5, 0.2, 3.0):
        assert np.all(np.asarray(matching_loss(jnp.asarray(inverse + shift, jnp.float32),
                                               controls, bounds)) > 0)


def test_matching_loss_near_the_centre_is_the_squared_residual():
    controls = jnp.array([[0.01], [-0.02]])
    predicted = jnp.array([[0.03], [0.01]])
    np.testing.assert_allclose(matching_loss(predicted, controls, SYMMETRIC),
                               np.sum((np.asarray(controls) - np.asarray(predicted)) ** 2, -1),
                               rtol=1e-3)


def test_matching_loss_at_a_bound_is_finite_and_falls_towards_it():
    controls = jnp.array([[2.0], [-2.0]])
    losses = [np.asarray(matching_loss(jnp.array([[z], [-z]]), controls, SYMMETRIC))
              for z in (0.0, 1.0, 4.0, 20.0)]
    # at phi = m the loss is 2 b^2 log 2 (h(1) = log 2); then it falls towards 0 at infinity
    np.testing.assert_allclose(losses[0], 2 * 4 * np.log(2), rtol=1e-5)
    assert all(np.all(a > b) for a, b in zip(losses[:-1], losses[1:], strict=True))
    assert np.all(np.isfinite(losses)) and np.all(losses[-1] < 1e-3)


def test_squashed_distance_uses_the_closed_loop_control():
    controls = jnp.array([[1.0], [-2.0]])
    predicted = jnp.array([[0.5], [10.0]])
    expected = (1.0 - 2 * np.tanh(0.25)) ** 2, (-2.0 - 2 * np.tanh(5.0)) ** 2
    np.testing.assert_allclose(squashed_distance(predicted, controls, SYMMETRIC), expected,
                               rtol=1e-5)


@pytest.mark.parametrize("bounds", [SYMMETRIC, SHIFTED])
def test_barrier_cost_has_the_atanh_marginal_and_the_squash_maximises_its_hamiltonian(bounds):
    d_u = len(bounds[0])
    r = np.diag([0.7, 1.3][:d_u])
    system = mixioc.linear_system(np.zeros((2, 2)), np.eye(2)[:, :d_u], r, 5.0,
                                  control_bounds=bounds)
    low, high = bounds
    centre, half = (low + high) / 2, (high - low) / 2
    u = jnp.asarray(low + 0.37 * (high - low), jnp.float32)
    assert float(barrier_cost(system, jnp.zeros(d_u))) == pytest.approx(0.0, abs=1e-6)
    marginal = jax.grad(lambda v: barrier_cost(system, v))(u)
    np.testing.assert_allclose(marginal, np.diag(r) * (centre + half * np.arctanh(
        (np.asarray(u) - centre) / half)), rtol=1e-4, atol=1e-5)
    # max over u of -c(u) + grad V^T G u, by brute force on a grid per coordinate (the
    # problem separates with a diagonal R and G = I)
    gradient = jnp.asarray([1.9, -0.8][:d_u] + [0.0] * (2 - d_u), jnp.float32)
    value, control = system.hamiltonian_control_part(gradient, jnp.zeros(2), squashed=True)
    raw = np.linalg.solve(r, np.asarray(gradient)[:d_u])
    np.testing.assert_allclose(control, _squash(raw, bounds), rtol=1e-5)
    best = 0.0
    for i in range(d_u):
        grid = np.linspace(low[i], high[i], 20001)[1:-1]
        one = np.zeros((len(grid), d_u))
        one[:, i] = grid
        costs = jax.vmap(lambda v: barrier_cost(system, v))(jnp.asarray(one, jnp.float32))
        best += np.max(float(gradient[i]) * grid - np.asarray(costs))
    assert float(value) == pytest.approx(best, rel=1e-4, abs=1e-5)


def test_squashed_iocfdmq_loss_gradient_matches_finite_differences():
    system = mixioc.pendulum_system()
    rng = np.random.default_rng(4)
    states = rng.normal(size=(8, 2))
    model = mixioc.MLPValue(make_input_map(states, (2 * np.pi, 0.0)), 0.05, jax.random.key(1),
                           (8, 8))
    batch = Batch(jnp.asarray(states, jnp.float32),
                  jnp.asarray(rng.uniform(-2, 2, size=(8, 1)), jnp.float32),
                  jnp.array([1, 1, 1, 1, 1, 0, 0, 0.0]), jnp.array([0, 0, 0, 0, 0, 1, 1, 1.0]),
                  jnp.float32(1.2))
    flat, unravel = ravel_pytree(model.net)

    @jax.jit
    def loss(parameters):
        with_net = eqx.tree_at(lambda m: m.net, model, unravel(parameters))
        return mixioc.iocfdmq_loss(with_net, system, batch, 0.5, 3.0, 0.01, squashed=True)[0]

    check_grads(loss, (flat,), order=1, modes=["rev"], eps=1e-3, atol=2e-2, rtol=2e-2)
    total, parts = mixioc.iocfdmq_loss(model, system, batch, 0.5, 3.0, 0.01, squashed=True)
    assert float(parts["negative"]) > 0 and np.isfinite(float(total))


def _squashed_demos(n=300, seed=0):
    """Pendulum pairs whose controls are 2 tanh((-4 theta - theta_dot) / 2): of the squashed
    form for a quadratic V, so a squashed fit can represent them exactly."""
    rng = np.random.default_rng(seed)
    states = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-3, 3, n)])
    controls = 2 * np.tanh((-4 * states[:, :1] - states[:, 1:]) / 2)
    return mixioc.Demonstrations(states, controls, np.ones(n, dtype=bool))


def test_a_squashed_fit_learns_squashed_demonstrations_and_round_trips(tmp_path):
    system = mixioc.pendulum_system()
    demos = _squashed_demos()
    model = mixioc.fit(system, demos, method="iocfod", max_steps=600, squashed=True)
    assert model.squashed
    test = _squashed_demos(100, seed=1)
    controls = model.policy(test.states)
    error = np.sqrt(np.mean((controls - test.controls) ** 2) / np.mean(test.controls**2))
    assert error < 0.05, error
    assert np.all(np.abs(controls) < 2.0)  # strictly inside: a squash never reaches the bound
    model.save(tmp_path / "m.npz")
    back = mixioc.load(tmp_path / "m.npz")
    assert back.squashed
    np.testing.assert_array_equal(back.policy(test.states), controls)
    np.testing.assert_array_equal(back.reward(test.states), model.reward(test.states))
    # the policy is the squash of the raw closed form, and the reward uses the barrier cost
    raw = np.asarray(jax.vmap(lambda x: mixioc.raw_policy(system, model.value_model, x))(
        jnp.asarray(test.states, jnp.float32)))
    np.testing.assert_allclose(controls, _squash(raw, SYMMETRIC), rtol=1e-5, atol=1e-6)
    clipped = mixioc.fit(system, demos, method="iocfod", max_steps=600)
    assert not np.allclose(model.reward(test.states), clipped.reward(test.states))


def test_squashed_is_refused_without_bounds_and_by_the_kernel_baseline():
    demos = _squashed_demos(50)
    with pytest.raises(MixiocError, match="squashed needs control bounds"):
        mixioc.fit(mixioc.pendulum_system(bounded=False), demos, squashed=True, max_steps=10)
    with pytest.raises(MixiocError, match="kernel baseline fits the clipped policy only"):
        mixioc.fit(mixioc.pendulum_system(), demos, method="iocfod-kernel", squashed=True)
