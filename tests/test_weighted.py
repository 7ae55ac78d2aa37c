"""DWBC and ISW-BC (mixioc.core.methods.weighted): their objectives by hand, their reduction to
behaviour cloning on a separable expert set, which pairs they read, and a small fit; and the
likelihood BC they build on."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mixioc
from mixioc.core.errors import MixiocError
from mixioc.core.fit import make_batch, stratified_rows
from mixioc.core.methods import BC_ALL, BC_LIKELIHOOD, DWBC, IOCFDMQ, ISWBC
from mixioc.core.methods.weighted import (
    dwbc_loss,
    gradient_penalty,
    initial_policy,
    iswbc_loss,
    likelihood,
    likelihood_cloning_loss,
    weighted_mean,
)
from mixioc.core.value import make_input_map

BOUND = 3.0


def _system(lq_problem):
    return mixioc.linear_system(lq_problem["a"], lq_problem["b"], lq_problem["r"],
                                lq_problem["tau"], name=None,
                                control_bounds=(-BOUND * np.ones(2), BOUND * np.ones(2)))


def _mixed(lq_problem, n=400, seed=0):
    """Expert pairs (the clipped LQR policy) and as many random-control pairs."""
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(2 * n, 3))
    controls = np.clip(-states @ lq_problem["K"].T, -BOUND, BOUND)
    controls[n:] = rng.uniform(-BOUND, BOUND, size=(n, 2))
    return mixioc.Demonstrations(states, controls, np.arange(2 * n) < n)


def _model(system, states, extra, actor_bias, logit):
    """A policy whose actor outputs `actor_bias` (mean, raw log std) everywhere and whose
    discriminator outputs `logit` everywhere: the last layers' weights zeroed."""
    input_map = make_input_map(states, system.periods)
    model = initial_policy(extra)(jax.random.key(0), input_map, 1.0, system, mixioc.FitConfig())
    last = model.net.actor.layers[-1]
    model = eqx.tree_at(lambda m: (m.net.actor.layers[-1].weight, m.net.actor.layers[-1].bias),
                        model, (jnp.zeros_like(last.weight), jnp.asarray(actor_bias, jnp.float32)))
    last = model.net.discriminator.layers[-1]
    return eqx.tree_at(lambda m: (m.net.discriminator.layers[-1].weight,
                                  m.net.discriminator.layers[-1].bias),
                       model, (jnp.zeros_like(last.weight), jnp.full((1,), logit, jnp.float32)))


def _by_hand(controls, mean, raw_log_std):
    """The shifted negative log-likelihood of eq. `likelihood`, written out."""
    log_std = -5.0 + np.log1p(np.exp(np.asarray(raw_log_std) + 5.0))
    pre = np.arctanh(np.asarray(controls) / BOUND)
    z = (pre - np.asarray(mean)) / np.exp(log_std)
    return np.sum(0.5 * z**2 + log_std + 5.0, axis=-1)


TINY_STATES = np.array([[0.5, -1.0, 0.2], [1.0, 0.3, -0.4], [-0.7, 0.1, 0.9]])
TINY_CONTROLS = np.array([[0.6, -1.5], [2.1, 0.3], [-2.7, 1.2]])
MEAN, RAW_LOG_STD = [0.2, -0.4], [-0.5, 0.3]


def _tiny_batch(system, method):
    demos = mixioc.Demonstrations(TINY_STATES, TINY_CONTROLS, np.array([True, True, False]))
    return make_batch(system, demos, method, 1.0)


def test_dwbc_objective_matches_a_hand_computation(lq_problem):
    system = _system(lq_problem)
    logit = 0.3
    model = _model(system, TINY_STATES, True, [*MEAN, *RAW_LOG_STD], logit)
    settings = mixioc.FitConfig()
    total, parts = dwbc_loss(model, system, _tiny_batch(system, "dwbc"), settings)
    nll = _by_hand(TINY_CONTROLS, MEAN, RAW_LOG_STD)
    d = 1.0 / (1.0 + math.exp(-logit))  # 0.574: inside [0.1, 0.9], and above 0.5
    alpha, eta = 7.5, 0.5
    discriminator = -math.log(d) - math.log(1 - d) / eta + math.log(1 - d)
    policy = (alpha - 1 - eta / (d * (1 - d))) * nll[:2].mean() + (1 / (1 - d) - 1) * nll[2]
    assert float(parts["discriminator"]) == pytest.approx(discriminator, rel=1e-5)
    assert float(parts["policy"]) == pytest.approx(policy, rel=1e-5)
    assert float(parts["cloning"]) == pytest.approx(nll[:2].mean(), rel=1e-5)
    assert float(total) == pytest.approx(policy + discriminator, rel=1e-5)


def test_iswbc_objective_matches_a_hand_computation(lq_problem):
    system = _system(lq_problem)
    logit = -0.8
    model = _model(system, TINY_STATES, False, [*MEAN, *RAW_LOG_STD], logit)
    settings = mixioc.FitConfig(iswbc_penalty=2.0)
    total, parts = iswbc_loss(model, system, _tiny_batch(system, "iswbc"), settings)
    nll = _by_hand(TINY_CONTROLS, MEAN, RAW_LOG_STD)
    p = 1.0 / (1.0 + math.exp(-logit))
    weight = 1.0 / (1.0 / (p + 1e-3) - 1.0 + 1e-3)
    softplus = lambda v: math.log1p(math.exp(v))  # noqa: E731
    discriminator = softplus(-logit) + softplus(logit)  # D_E's mean, then D_U's (all three)
    policy = weight * nll.mean()  # every pair is in the union
    assert float(parts["discriminator"]) == pytest.approx(discriminator, rel=1e-5)
    assert float(parts["policy"]) == pytest.approx(policy, rel=1e-5)
    assert float(parts["penalty"]) == pytest.approx(1.0, abs=1e-5)  # a flat c: ||grad|| = 0
    assert float(total) == pytest.approx(policy + discriminator + 2.0, rel=1e-5)


def test_the_likelihood_bc_objective_matches_a_hand_computation(lq_problem):
    system = _system(lq_problem)
    model = _model(system, TINY_STATES, False, [*MEAN, *RAW_LOG_STD], 0.0)
    demos = mixioc.Demonstrations(TINY_STATES, TINY_CONTROLS, np.array([True, True, False]))
    pairs = BC_LIKELIHOOD.training_pairs(demos)  # D+ alone: the third pair is not given
    assert pairs.n == 2 and pairs.optimal.all()
    total, parts = likelihood_cloning_loss(model, system, make_batch(
        system, pairs, BC_LIKELIHOOD, 1.0), mixioc.FitConfig())
    nll = _by_hand(TINY_CONTROLS, MEAN, RAW_LOG_STD)
    assert float(total) == pytest.approx(nll[:2].mean(), rel=1e-5)
    assert float(parts["cloning"]) == float(total)


def test_the_gradient_penalty_interpolates_each_row_with_its_partners():
    a = jnp.array([0.6, -0.8, 2.0])
    linear = gradient_penalty(lambda x: jnp.atleast_1d(a @ x), jnp.ones((4, 3)), jnp.ones(4))
    assert float(linear) == pytest.approx((float(jnp.linalg.norm(a)) - 1) ** 2, rel=1e-6)
    rows = np.arange(12.0).reshape(4, 3) / 10
    present = np.array([1.0, 1.0, 1.0, 0.0])  # the last row is padding
    quadratic = gradient_penalty(lambda x: jnp.atleast_1d(0.5 * x @ x), jnp.asarray(rows),
                                 jnp.asarray(present))
    t = (np.arange(4) + 0.5)[:, None] / 4
    within = ((2 * np.arange(4)) % 4 + 0.5)[:, None] / 4  # (0, 1) in each half
    half, nxt = np.roll(rows, -2, axis=0), np.roll(rows, 1, axis=0)
    mixed = np.concatenate([within * rows + (1 - within) * half, (1 - t) * rows + t * nxt])
    both = np.concatenate([present * np.roll(present, -2), present * np.roll(present, 1)])
    # rows 0, 1 (the expert half) meet rows 2, 3 at expert shares 1/8, 5/8 and 7/8, 3/8
    assert sorted(np.r_[within[:2, 0], 1 - within[2:, 0]]) == [0.125, 0.375, 0.625, 0.875]
    expected = np.sum(both * (np.linalg.norm(mixed, axis=1) - 1) ** 2) / both.sum()
    assert float(quadratic) == pytest.approx(expected, rel=1e-5)


def _separating(model, steepness=50.0):
    """The discriminator set by hand to logit = steepness * z_0: expert pairs (z_0 >= 1) at
    the top of DWBC's clip, the others (z_0 <= -1) at its bottom."""
    disc = model.net.discriminator
    w0 = jnp.zeros_like(disc.layers[0].weight).at[0, 0].set(1.0).at[1, 0].set(-1.0)
    w1 = jnp.zeros_like(disc.layers[1].weight).at[0, 0].set(1.0).at[1, 1].set(1.0)
    w2 = jnp.zeros_like(disc.layers[2].weight).at[0, 0].set(steepness).at[0, 1].set(-steepness)
    return eqx.tree_at(
        lambda m: tuple(x for layer in m.net.discriminator.layers for x in (layer.weight,
                                                                             layer.bias)),
        model, (w0, jnp.zeros_like(disc.layers[0].bias), w1, jnp.zeros_like(disc.layers[1].bias),
                w2, jnp.zeros_like(disc.layers[2].bias)))


@pytest.mark.parametrize("method", ["dwbc", "iswbc"])
def test_on_a_separable_expert_set_the_weighted_cloning_is_cloning_on_the_experts(lq_problem,
                                                                                   method):
    system = _system(lq_problem)
    rng = np.random.default_rng(1)
    states = rng.normal(size=(40, 3))
    states[:20, 0] = 2.0 + np.abs(states[:20, 0])  # expert states, far on one side
    states[20:, 0] = -2.0 - np.abs(states[20:, 0])
    controls = rng.uniform(-2.5, 2.5, size=(40, 2))
    demos = mixioc.Demonstrations(states, controls, np.arange(40) < 20)
    input_map = mixioc.core.value.InputMap(jnp.zeros(3), jnp.ones(3), system.periods)
    model = initial_policy(method == "dwbc")(jax.random.key(3), input_map, 1.0, system,
                                             mixioc.FitConfig())
    model = _separating(model)
    batch = make_batch(system, demos, method, 1.0)
    loss = dwbc_loss if method == "dwbc" else iswbc_loss

    def objective(actor):
        candidate = eqx.tree_at(lambda m: m.net.actor, model, actor)
        return loss(candidate, system, batch, mixioc.FitConfig())[0]

    def cloning(actor):  # BC's likelihood on the expert pairs alone
        candidate = eqx.tree_at(lambda m: m.net.actor, model, actor)
        nll, _ = likelihood(candidate, batch.states, batch.controls)
        return weighted_mean(nll, batch.positive_weight)

    flat = lambda tree: jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(  # noqa
        eqx.filter(tree, eqx.is_inexact_array))])
    weighted = flat(eqx.filter_grad(objective)(model.net.actor))
    plain = flat(eqx.filter_grad(cloning)(model.net.actor))
    if method == "dwbc":  # d = 0.9 on every expert pair, 0.1 (weight 0) on every other
        np.testing.assert_allclose(weighted, (7.5 - 1 - 0.5 / 0.09) * plain, rtol=1e-4,
                                   atol=1e-6)
    else:  # w = 1e6 on the experts, 1e-3 on the others: the direction is BC's
        cosine = weighted @ plain / (jnp.linalg.norm(weighted) * jnp.linalg.norm(plain))
        assert float(cosine) > 1 - 1e-6


def test_which_pairs_each_reads_and_how_a_step_draws_them(lq_problem):
    demos = _mixed(lq_problem, n=50)  # pairs 0-49 expert, 50-99 random
    for method in (DWBC, ISWBC):
        assert method.training_pairs(demos) is demos and not method.every_transition
    expert, other = DWBC.weights(demos)
    np.testing.assert_array_equal(expert, demos.optimal)
    np.testing.assert_array_equal(other, ~demos.optimal)
    expert, union = ISWBC.weights(demos)
    np.testing.assert_array_equal(expert, demos.optimal)
    np.testing.assert_array_equal(union, np.ones(demos.n))
    pool = dataclasses.replace(demos, unlabelled=np.arange(demos.n) >= 75)  # half of D- unjudged
    for method, other in ((DWBC, ~pool.optimal), (ISWBC, np.ones(pool.n, bool)),
                          (IOCFDMQ, pool.labelled_suboptimal)):
        expert, second = method.weights(pool)
        np.testing.assert_array_equal(expert, pool.optimal)
        np.testing.assert_array_equal(second, other)
    assert not IOCFDMQ.weights(pool)[1][75:].any()  # no hinge on an unlabelled pair
    system = _system(lq_problem)
    for method in (DWBC, ISWBC):  # they always step on paired mini-batches
        assert mixioc.FitConfig().resolved(system, method).batch_size == 256
        assert mixioc.FitConfig(batch_size=64).resolved(system, method).batch_size == 64
    assert mixioc.FitConfig().resolved(system, BC_ALL).batch_size is None
    every, none = BC_ALL.weights(pool)  # BC-all: every pair as if optimal
    assert BC_ALL.training_pairs(pool) is pool and every.all() and not none.any()
    system = _system(lq_problem)
    batch = make_batch(system, demos, ISWBC, 1.0)
    seen = stratified_rows(batch, jax.random.key(0), 64, "union")
    head, tail = slice(0, 64), slice(64, 128)
    assert np.all(np.asarray(seen.positive_weight[head]) == 1)  # 64 expert pairs first
    assert np.all(np.asarray(seen.negative_weight[head]) == 0)  # ... outside the union half
    assert np.all(np.asarray(seen.positive_weight[tail]) == 0)
    assert np.all(np.asarray(seen.negative_weight[tail]) == 1)
    drawn = {tuple(row) for row in np.asarray(seen.states[tail])}
    expert_states = {tuple(row) for row in demos.states[demos.optimal].astype(np.float32)}
    assert drawn & expert_states and drawn - expert_states  # the union holds both kinds


def test_both_recover_the_expert_where_cloning_every_pair_fails_and_save_and_load(
        lq_problem, tmp_path):
    system = _system(lq_problem)
    demos = _mixed(lq_problem)
    rng = np.random.default_rng(5)
    test = rng.normal(size=(300, 3))
    truth = np.clip(-test @ lq_problem["K"].T, -BOUND, BOUND)
    error = lambda model: float(np.sqrt(np.mean((model.policy(test) - truth) ** 2)))  # noqa
    settings = dict(max_steps=600, batch_size=128, patience=100)
    every = error(mixioc.fit(system, demos.relabelled_optimal(), "bc", **settings))
    for method in ("dwbc", "iswbc", "bc-likelihood"):
        model = mixioc.fit(system, demos, method, seed=0, **settings)
        assert error(model) < 0.5 * every, (method, error(model), every)
        path = tmp_path / f"{method}.npz"
        model.save(path)
        again = mixioc.load(path, system=system)
        np.testing.assert_array_equal(again.policy(test), model.policy(test))
        assert again.config.dwbc_alpha == 7.5 and again.method == method


def test_bad_settings_for_the_weighted_methods_are_refused(lq_problem):
    system = _system(lq_problem)
    demos = _mixed(lq_problem, n=20)
    with pytest.raises(MixiocError, match="dwbc_eta must be in"):
        mixioc.fit(system, demos, "dwbc", dwbc_eta=1.5)
    with pytest.raises(MixiocError, match=r"dwbc_alpha must exceed 1 \+ dwbc_eta / 0.09 = 6.56"):
        mixioc.fit(system, demos, "dwbc", dwbc_alpha=6.5)  # eta 0.5
    with pytest.raises(MixiocError, match="iswbc_penalty must be non-negative"):
        mixioc.fit(system, demos, "iswbc", iswbc_penalty=-1.0)
    with pytest.raises(MixiocError, match="no optimal pairs"):
        mixioc.fit(system, demos.subset(np.flatnonzero(~demos.optimal)), "dwbc")


def test_a_vmapped_grid_of_seeds_and_alphas_fits_as_one_fit_does(lq_problem):
    system = _system(lq_problem)
    demos = _mixed(lq_problem, n=60)
    config = mixioc.FitConfig(max_steps=60, check_every=20, batch_size=32)
    many = mixioc.fit_many(system, demos, "dwbc", seeds=(0, 1),
                           grid={"dwbc_alpha": [7.5, 15.0]}, config=config)
    one = mixioc.fit(system, demos, "dwbc", seed=1, config=config, dwbc_alpha=15.0)
    # equal up to the rounding of batched products (a few 1e-6 of controls of size 3)
    np.testing.assert_allclose(many[1][1].policy(demos.states), one.policy(demos.states),
                               rtol=1e-4, atol=1e-4)
    assert not np.allclose(many[1][0].policy(demos.states), one.policy(demos.states))
