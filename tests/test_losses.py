import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import mixioc
from mixioc.core.losses import Batch
from mixioc.core.value import InputMap, make_input_map


def test_positive_loss_hand_computed():
    residual = jnp.array([[1.0, 2.0], [3.0, 0.0], [9.0, 9.0]])
    weight = jnp.array([1.0, 1.0, 0.0])  # the third row is padding
    # (1 + 4 + 9 + 0) / 2 = 7
    assert float(mixioc.positive_loss(residual, weight)) == pytest.approx(7.0)


def test_negative_loss_hinge_hand_computed():
    distance = jnp.array([0.25, 3.0, 1.0])
    weight = jnp.ones(3)
    # margin 1: 1/2 [1 - 0.25]_+ = 0.375; the others are at or beyond the margin: mean 0.125
    assert float(mixioc.negative_loss(distance, weight, 1.0)) == pytest.approx(0.125)


def test_negative_loss_zero_exactly_beyond_margin_and_positive_inside():
    distance = jnp.array([1.5, 2.0, 10.0])
    assert float(mixioc.negative_loss(distance, jnp.ones(3), 1.0)) == 0.0
    assert float(mixioc.negative_loss(distance.at[0].set(0.999), jnp.ones(3), 1.0)) > 0.0


def test_value_regulariser_hand_computed():
    # (4 + 1) / 2
    assert float(mixioc.value_regulariser(jnp.array([2.0, -1.0]), jnp.ones(2))) == 2.5


def test_saturated_residual_at_bounds():
    bounds = (np.array([-2.0]), np.array([2.0]))
    controls = jnp.array([[2.0], [2.0], [-2.0], [0.5]])
    predicted = jnp.array([[5.0], [1.5], [-1.0], [3.0]])
    residual = mixioc.optimal_residual(predicted, controls, bounds, saturated=True)
    # at +2 predicted 5: clipping gives exactly +2 -> 0; predicted 1.5 falls short by 0.5;
    # at -2 predicted -1 falls short by 1 (sign kept); interior 0.5 vs 3.0 raw difference -2.5
    np.testing.assert_allclose(np.asarray(residual)[:, 0], [0.0, 0.5, -1.0, -2.5])
    raw = mixioc.optimal_residual(predicted, controls, bounds, saturated=False)
    np.testing.assert_allclose(np.asarray(raw)[:, 0], [-3.0, 0.5, -1.0, -2.5])


def test_saturated_distance_is_signed_past_the_bound():
    bounds = (np.array([-2.0]), np.array([2.0]))
    controls = jnp.array([[-2.0], [-2.0], [0.0]])
    predicted = jnp.array([[-3.0], [1.0], [1.5]])
    distance = mixioc.suboptimal_distance(predicted, controls, bounds, saturated=True)
    # policy past -2 on the sub-optimal side: closed loop equals it, so signed -(1)^2 = -1;
    # predicted 1 is 3 inside: +9; interior: 1.5^2
    np.testing.assert_allclose(np.asarray(distance), [-1.0, 9.0, 2.25])


def _mlp(periods=(0.0, 0.0)):
    states = np.random.default_rng(0).normal(size=(50, 2))
    return mixioc.MLPValue(make_input_map(states, periods), 0.7, jax.random.key(1))


@pytest.mark.parametrize("periods", [(0.0, 0.0), (2 * np.pi, 0.0)])
def test_mlp_value_gradient_matches_finite_differences(periods):
    model = _mlp(periods)
    x = jnp.array([0.3, -0.4])
    check_grads(lambda s: model(s), (x,), order=1, modes=["rev", "fwd"], eps=1e-2, atol=2e-2,
                rtol=2e-2)


@pytest.mark.parametrize("periods", [(0.0, 0.0), (2 * np.pi, 0.0)])
@pytest.mark.parametrize("k", [1, 3])  # one direction by forward mode, several by the gradient
def test_batched_derivatives_match_autodiff_and_train_alike(periods, k):
    model = _mlp(periods)
    states = jnp.asarray(np.random.default_rng(2).normal(size=(7, 2)), jnp.float32)
    directions = jnp.asarray(np.random.default_rng(3).normal(size=(7, k, 2)), jnp.float32)
    values, derivatives = model.values_and_derivatives(states, directions)
    gradients = jax.vmap(jax.grad(model))(states)
    np.testing.assert_allclose(values, jax.vmap(model)(states), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(derivatives, jnp.einsum("nkd,nd->nk", directions, gradients),
                               rtol=1e-4, atol=1e-5)
    if k == 1:  # one control runs the forward-mode pass exactly as before
        z, dz = model.input_map.batched(states, directions)
        _, tangents = model.net.batched_with_tangents(z, dz)
        np.testing.assert_array_equal(derivatives, model.output_scale * tangents[:, :, 0])

    # What a fit differentiates: a loss of V and its derivatives, by the network's weights.
    def loss(net, batched):
        candidate = eqx.tree_at(lambda m: m.net, model, net)
        if batched:
            v, d = candidate.values_and_derivatives(states, directions)
        else:
            v = jax.vmap(candidate)(states)
            d = jnp.einsum("nkd,nd->nk", directions, jax.vmap(jax.grad(candidate))(states))
        return jnp.sum(jnp.sin(d)) + 0.1 * jnp.sum(v**2)

    ours, reference = (jax.grad(loss)(model.net, b) for b in (True, False))
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(reference),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_kernel_value_gradient_matches_eq11_and_finite_differences():
    input_map = InputMap(jnp.zeros(2), jnp.ones(2), (0.0, 0.0))
    centers = jnp.array([[0.0, 0.0], [1.0, -1.0]])
    alpha = jnp.array([1.5, -0.5])
    model = mixioc.KernelValue(input_map, centers, alpha, width=0.8, beta=2.0)
    x = jnp.array([0.4, 0.1])
    check_grads(lambda s: model(s), (x,), order=1, modes=["rev"], eps=1e-2, atol=1e-2, rtol=1e-2)
    # eq. 11: grad k = -(beta / sigma^2) (x - y) exp(-|x - y|^2 / (2 sigma^2))
    expected = sum(-a * 2.0 / 0.64 * (x - c) * jnp.exp(-jnp.sum((x - c) ** 2) / (2 * 0.64))
                   for a, c in zip(alpha, centers, strict=True))
    np.testing.assert_allclose(jax.grad(model)(x), expected, rtol=1e-5)


def test_iocfdmq_loss_parts_combine_as_eq14():
    system = mixioc.pendulum_system(bounded=False)
    model = _mlp((2 * np.pi, 0.0))
    states = jnp.asarray(np.random.default_rng(4).normal(size=(6, 2)), jnp.float32)
    batch = Batch(states, jnp.ones((6, 1)), jnp.array([1, 1, 1, 0, 0, 0.0]),
                  jnp.array([0, 0, 0, 1, 1, 1.0]), jnp.float32(2.0))
    total, parts = mixioc.iocfdmq_loss(model, system, batch, 0.3, 0.5, 0.01, saturated=False)
    assert float(total) == pytest.approx(float(parts["positive"] + 0.3 * parts["negative"]
                                               + 0.01 * parts["regulariser"]), rel=1e-6)
    # L+ by hand: predicted = 500 * 3 * dV/dtheta_dot at each state, residual / c with c = 2
    gradients = jax.vmap(jax.grad(model))(states[:3])
    predicted = 1500.0 * gradients[:, 1]
    assert float(parts["positive"]) == pytest.approx(float(jnp.mean(((1 - predicted) / 2) ** 2)),
                                                     rel=1e-4)
