import numpy as np
import pytest

import mixioc
from mixioc import MixiocError


def _fitted_gain(model, rng):
    states = rng.normal(size=(500, 3))
    controls = model.policy(states)
    return -np.linalg.lstsq(states, controls, rcond=None)[0].T


@pytest.mark.parametrize("method", ["iocfod", "iocfdmq"])
def test_lq_fit_recovers_riccati_gain(lq_problem, method):
    # d_x = 3, d_u = 2; IOCfDMQ also sees flipped (clearly sub-optimal) controls.
    rng = np.random.default_rng(1)
    states = rng.normal(size=(600, 3))
    optimal = rng.random(600) > 0.1
    controls = -states @ lq_problem["K"].T
    controls[~optimal] *= -1.0
    demos = mixioc.Demonstrations(states, controls, optimal)
    model = mixioc.fit(lq_problem["system"], demos, method=method, seed=0)
    error = np.abs(_fitted_gain(model, rng) - lq_problem["K"]).max() / np.abs(lq_problem["K"]).max()
    assert error < 0.02, error  # reached about 0.001-0.003


def test_label_blind_is_ruined_by_flipped_pairs(lq_problem):
    rng = np.random.default_rng(1)
    states = rng.normal(size=(600, 3))
    optimal = rng.random(600) > 0.3
    controls = -states @ lq_problem["K"].T
    controls[~optimal] *= -1.0
    demos = mixioc.Demonstrations(states, controls, optimal)
    blind = mixioc.fit(lq_problem["system"], demos, method="label-blind", seed=0)
    error = np.abs(_fitted_gain(blind, rng) - lq_problem["K"]).max() / np.abs(lq_problem["K"]).max()
    assert error > 0.3, error  # the flipped 30% pull the gain towards zero (about 0.6)


def test_behaviour_cloning_fits_linear_policy(lq_problem, lq_demos):
    model = mixioc.fit(lq_problem["system"], lq_demos, method="bc", seed=0)
    rng = np.random.default_rng(2)
    error = np.abs(_fitted_gain(model, rng) - lq_problem["K"]).max() / np.abs(lq_problem["K"]).max()
    assert error < 0.03, error
    with pytest.raises(MixiocError, match="no value function"):
        model.value(np.zeros((1, 3)))


def test_reward_recovered_on_fully_actuated_lq():
    # With G = I every direction of grad V is identified, so q = -x'Qx is recovered up to
    # the constant that B fixes; correlation over fresh states reached about 0.999.
    a = np.array([[0.0, 1.0], [-1.0, -0.2]])
    q = np.diag([1.0, 0.5])
    r = np.eye(2)
    _, gain = mixioc.discounted_lqr(a, np.eye(2), q, r, 4.0)
    system = mixioc.linear_system(a, np.eye(2), r, 4.0)
    rng = np.random.default_rng(3)
    states = rng.normal(size=(600, 2))
    model = mixioc.fit(system, mixioc.Demonstrations(states, -states @ gain.T,
                                                     np.ones(600, bool)), method="iocfod")
    test = rng.normal(size=(300, 2))
    truth = -np.einsum("ni,ij,nj->n", test, q, test)
    assert np.corrcoef(model.reward(test), truth)[0, 1] > 0.99


def test_same_seed_same_model_and_fit_many_matches_fit(lq_problem, lq_demos):
    config = mixioc.FitConfig(max_steps=300)
    one = mixioc.fit(lq_problem["system"], lq_demos, method="iocfod", seed=3, config=config)
    two = mixioc.fit(lq_problem["system"], lq_demos, method="iocfod", seed=3, config=config)
    states = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_array_equal(one.policy(states), two.policy(states))
    many = mixioc.fit_many(lq_problem["system"], lq_demos, method="iocfod", seeds=[3, 4],
                           grid={"learning_rate": [3e-3, 1e-3]}, config=config)
    assert len(many) == 2 and len(many[0]) == 2
    np.testing.assert_allclose(many[0][0].policy(states), one.policy(states), rtol=1e-4,
                               atol=1e-4)
    assert not np.allclose(many[1][0].policy(states), one.policy(states))


def test_fit_refuses_bad_input(lq_problem, lq_demos):
    system = lq_problem["system"]
    no_optimal = mixioc.Demonstrations(lq_demos.states, lq_demos.controls,
                                       np.zeros(lq_demos.n, bool))
    with pytest.raises(MixiocError, match="no optimal pairs"):
        mixioc.fit(system, no_optimal, method="iocfdmq")
    wrong_du = mixioc.Demonstrations(lq_demos.states, lq_demos.controls[:, :1],
                                     lq_demos.optimal)
    with pytest.raises(MixiocError, match="d_u"):
        mixioc.fit(system, wrong_du)
    with pytest.raises(MixiocError, match="unknown method"):
        mixioc.fit(system, lq_demos, method="gail")
    with pytest.raises(MixiocError, match="unknown fit setting"):
        mixioc.fit(system, lq_demos, learning_rat=1.0)
    with pytest.raises(MixiocError, match="margin must be positive"):
        mixioc.fit(system, lq_demos, margin=-1.0)
    for flag in ("squashed", "saturated", "periodic_features"):
        with pytest.raises(MixiocError, match=f"{flag} must be True,? (or )?False.* got 'false'"):
            mixioc.fit(system, lq_demos, **{flag: "false"})


def test_fit_trains_only_the_network_not_its_normalisers(lq_problem, lq_demos):
    from mixioc.core.fit import prepare

    ready = prepare(lq_problem["system"], lq_demos, "iocfod", mixioc.FitConfig())
    input_map = ready.input_map
    model = mixioc.fit(lq_problem["system"], lq_demos, method="iocfod", max_steps=200)
    assert float(model.value_model.output_scale) == np.float32(ready.output_scale)
    np.testing.assert_array_equal(model.value_model.input_map.shift, input_map.shift)
    np.testing.assert_array_equal(model.value_model.input_map.scale, input_map.scale)
    # The policy error is the RMS over pairs and control dimensions, in control units.
    states = np.random.default_rng(5).normal(size=(40, 3))
    off = mixioc.Demonstrations(states, model.policy(states) + np.array([0.3, 0.4]),
                                np.ones(40, bool))
    assert mixioc.policy_error(model, off) == pytest.approx(np.sqrt((0.09 + 0.16) / 2),
                                                            rel=1e-5)


def test_bad_network_settings_refused(lq_problem, lq_demos):
    with pytest.raises(MixiocError, match="unknown activation"):
        mixioc.fit(lq_problem["system"], lq_demos, activations=("swish", "tanh"))
    with pytest.raises(MixiocError, match="one of activations per layer"):
        mixioc.fit(lq_problem["system"], lq_demos, hidden=(32,))
    with pytest.raises(MixiocError, match="learning_rate must be positive"):
        mixioc.fit_many(lq_problem["system"], lq_demos, grid={"learning_rate": [1e-3, -1.0]})
    with pytest.raises(MixiocError, match="kernel_centers"):
        mixioc.fit(lq_problem["system"], lq_demos, method="iocfod-kernel", kernel_centers=0)


def test_mini_batches_recover_the_gain_and_a_whole_batch_changes_nothing(lq_problem, lq_demos):
    full = mixioc.fit(lq_problem["system"], lq_demos, "iocfod", seed=0, max_steps=300)
    whole = mixioc.fit(lq_problem["system"], lq_demos, "iocfod", seed=0, max_steps=300,
                       batch_size=600)  # no smaller than the data: every pair, every step
    states = np.random.default_rng(3).normal(size=(50, 3))
    np.testing.assert_array_equal(full.policy(states), whole.policy(states))
    sampled = mixioc.fit(lq_problem["system"], lq_demos, "iocfod", seed=0, batch_size=64)
    error = (np.abs(_fitted_gain(sampled, np.random.default_rng(1)) - lq_problem["K"]).max()
             / np.abs(lq_problem["K"]).max())
    assert error < 0.05, error
    assert not np.array_equal(sampled.policy(states), full.policy(states))
    with pytest.raises(MixiocError, match="batch_size"):
        mixioc.fit(lq_problem["system"], lq_demos, "iocfod", batch_size=0)


def test_a_state_box_normaliser_ignores_the_data_and_still_recovers_the_gain(lq_problem,
                                                                           lq_demos, tmp_path):
    from mixioc.core.fit import prepare

    box = ((-3.0, 3.0), (-1.0, 5.0), (0.0, 2.0))
    config = mixioc.FitConfig(state_box=box)
    as_lists = mixioc.FitConfig(state_box=[[-3, 3], [-1, 5], [0, 2]])  # e.g. from JSON
    assert as_lists == config and hash(as_lists) == hash(config)
    ready = prepare(lq_problem["system"], lq_demos, "iocfod", config)
    np.testing.assert_allclose(ready.input_map.shift, [0.0, 2.0, 1.0])
    np.testing.assert_allclose(ready.input_map.scale, np.array([6.0, 6.0, 2.0]) / np.sqrt(12))
    shifted = mixioc.Demonstrations(lq_demos.states[:300] + 1.0, lq_demos.controls[:300],
                                    lq_demos.optimal[:300])
    other = prepare(lq_problem["system"], shifted, "iocfod", config)
    np.testing.assert_array_equal(other.input_map.shift, ready.input_map.shift)
    np.testing.assert_array_equal(other.input_map.scale, ready.input_map.scale)
    model = mixioc.fit(lq_problem["system"], lq_demos, "iocfod", seed=0,
                       state_box=((-4.0, 4.0),) * 3)
    error = (np.abs(_fitted_gain(model, np.random.default_rng(1)) - lq_problem["K"]).max()
             / np.abs(lq_problem["K"]).max())
    assert error < 0.05, error
    model.save(tmp_path / "box.npz")
    back = mixioc.load(tmp_path / "box.npz", system=lq_problem["system"])
    assert back.config == model.config
    some = lq_demos.states[:5]
    np.testing.assert_array_equal(back.policy(some), model.policy(some))
    for bad, why in [(((0.0, 1.0),) * 2, "3-dimensional state"),
                     (((1.0, 1.0),) * 3, "low < high"), (((0.0, np.nan),) * 3, "finite"),
                     (((0.0, 1.0), (2.0,), (0.0, 1.0)), "one finite")]:
        with pytest.raises(MixiocError, match=why):
            mixioc.fit(lq_problem["system"], lq_demos, "iocfod", state_box=bad)


def test_the_hinge_uses_what_the_suboptimal_pairs_say():
    """x' = u, R = 1, the optimal law u* = -x demonstrated only at x in [0.3, 1]; the flipped
    control u = x demonstrated (as sub-optimal) at x in [-1, -0.3], where no optimal pair is.
    Only the hinge L- can read those pairs: it pushes the policy away from the flipped
    control, towards the truth. With lambda^- = 0 (B and the normaliser still see the pairs)
    the policy there is an extrapolation. Mean policy error on [-1, -0.3] over five seeds
    reached 0.126 with the hinge against 0.251 without; a fit that silences L- gives a ratio
    of 1."""
    rng = np.random.default_rng(0)
    system = mixioc.linear_system([[0.0]], [[1.0]], [[1.0]], 5.0)
    x_opt, x_sub = rng.uniform(0.3, 1.0, (200, 1)), rng.uniform(-1.0, -0.3, (100, 1))
    demos = mixioc.Demonstrations(np.vstack([x_opt, x_sub]), np.vstack([-x_opt, x_sub]),
                                  np.r_[np.ones(200, bool), np.zeros(100, bool)])
    models = mixioc.fit_many(system, demos, "iocfdmq", seeds=range(5),
                             grid={"lambda_minus": [0.0, 1.0]},
                             config=mixioc.FitConfig(margin=1.0, max_steps=1000))
    test = np.linspace(-1.0, -0.3, 50)[:, None]

    def error(model):
        return np.sqrt(np.mean((model.policy(test) + test) ** 2))

    without = np.mean([error(row[0]) for row in models])
    with_hinge = np.mean([error(row[1]) for row in models])
    assert with_hinge < 0.7 * without, (with_hinge, without)


def test_a_fit_never_runs_past_max_steps(lq_problem, lq_demos):
    """150 steps in chunks of 100: one chunk of 100, then one of 50 (the loop used to run a
    whole second chunk, 200 steps); the same 150 steps in chunks of 50 give the same model."""
    settings = dict(max_steps=150, patience=100, tolerance=0.0, loss_floor=0.0)
    long = mixioc.fit(lq_problem["system"], lq_demos, "iocfod", check_every=100, **settings)
    short = mixioc.fit(lq_problem["system"], lq_demos, "iocfod", check_every=50, **settings)
    assert long.info["steps"] == short.info["steps"] == 150
    np.testing.assert_array_equal(long.history["step"], [100, 150])
    np.testing.assert_array_equal(short.history["step"], [50, 100, 150])
    states = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_allclose(long.policy(states), short.policy(states), rtol=1e-5, atol=1e-6)


def test_tuned_cloning_holds_out_the_last_pairs_and_keeps_its_best_step(lq_problem, lq_demos):
    from mixioc.core.methods.bc import BC_TUNED

    train, held = BC_TUNED.weights(lq_demos)
    assert held[:480].sum() == 0 and held[480:].all() and (train + held == 1).all()
    assert BC_TUNED.weights(lq_demos.subset(np.arange(20)))[1].sum() == 0  # 4 < 5: none
    # On the linear problem it clones the gain as plain BC does.
    model = mixioc.fit(lq_problem["system"], lq_demos, method="bc-tuned", seed=0)
    error = np.abs(_fitted_gain(model, np.random.default_rng(2)) - lq_problem["K"]).max()
    assert error < 0.05 * np.abs(lq_problem["K"]).max(), error
    # Held-out pairs labelled with half the gain: as the fit walks from zero to the gain, their
    # loss falls and then rises again, and the step kept is the one where it was lowest,
    # about half-way, not the last.
    states = lq_demos.states
    half = np.concatenate([-states[:480] @ lq_problem["K"].T,
                           -0.5 * states[480:] @ lq_problem["K"].T])
    model = mixioc.fit(lq_problem["system"], mixioc.Demonstrations(states, half, lq_demos.optimal),
                       method="bc-tuned", seed=0, learning_rate=5e-5, tolerance=0.0)
    validation = model.history["validation"]
    lowest = int(np.argmin(validation))
    assert 0 < lowest < len(validation) - 1 and validation[-1] > 2 * validation[lowest]
    gain = np.abs(_fitted_gain(model, np.random.default_rng(2))).max()
    assert 0.3 < gain / np.abs(lq_problem["K"]).max() < 0.8
    # keep_best 0: the last step instead, near the whole gain
    last = mixioc.fit(lq_problem["system"], mixioc.Demonstrations(states, half, lq_demos.optimal),
                      method="bc-tuned", seed=0, learning_rate=5e-5, tolerance=0.0,
                      keep_best=0.0)
    gain = np.abs(_fitted_gain(last, np.random.default_rng(2))).max()
    assert gain / np.abs(lq_problem["K"]).max() > 0.85
    with pytest.raises(MixiocError, match="keep_best"):
        mixioc.fit(lq_problem["system"], lq_demos, method="bc-tuned", keep_best=0.5)


def test_weight_decay_shrinks_the_cloned_network(lq_problem, lq_demos):
    import equinox as eqx
    import jax

    def size(model):
        leaves = jax.tree_util.tree_leaves(eqx.filter(model.cloned_policy.net, eqx.is_array))
        return float(sum(np.sum(np.asarray(a) ** 2) for a in leaves))

    light, heavy = (mixioc.fit(lq_problem["system"], lq_demos, method="bc-tuned", seed=0,
                               weight_decay=wd, max_steps=600) for wd in (0.0, 0.3))
    assert size(heavy) < 0.7 * size(light)
    with pytest.raises(MixiocError, match="weight_decay"):
        mixioc.fit(lq_problem["system"], lq_demos, method="bc-tuned", weight_decay=-1.0)
