"""Mixed data as a user records it (issue 30): what the sub-optimal pairs may and may not do
to a fit. The invariant: they reach IOCfDMQ's value network only through the hinge L-
(weighted by lambda_minus) and every fit's dynamics only as transitions, so that with
lambda_minus = 0 IOCfDMQ on D+ and D- is IOCfOD, bit for bit, and IOCfOD given both is
IOCfOD on D+ wherever the dynamics are given."""

import csv
import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import mixioc
from mixioc.core.fit import make_batch, stratified_rows

DT = 0.05
TESTS = Path(__file__).parent
PLAIN = {"suboptimal_in_normaliser": False, "suboptimal_in_regulariser": False,
         "max_steps": 300, "hidden": (16, 16)}


def _mixed(lq_problem, n_plus=120, n_minus=90, far=0.0, seed=0):
    """Expert pairs u = -K x (with a noisy executed control and an Euler step) and random
    pairs whose states lie `far` away, labelled sub-optimal."""
    rng = np.random.default_rng(seed)
    states = np.concatenate([rng.normal(size=(n_plus, 3)), far + rng.normal(size=(n_minus, 3))])
    controls = np.concatenate([-states[:n_plus] @ lq_problem["K"].T,
                               rng.uniform(-2, 2, size=(n_minus, 2))])
    executed = controls + 0.3 * rng.normal(size=controls.shape)
    next_states = states + DT * (states @ lq_problem["a"].T + executed @ lq_problem["b"].T)
    optimal = np.arange(n_plus + n_minus) < n_plus
    return mixioc.Demonstrations(states, controls, optimal, next_states=next_states,
                                 executed_controls=executed)


def _test_states(seed=1):
    return np.random.default_rng(seed).normal(size=(200, 3))


@pytest.mark.parametrize("batch_size", [None, 32])
def test_without_the_hinge_iocfdmq_is_iocfod_given_the_same_pairs(lq_problem, batch_size):
    demos = _mixed(lq_problem)
    system = lq_problem["system"]
    config = mixioc.FitConfig(batch_size=batch_size, **PLAIN)
    states = _test_states()
    plain = mixioc.fit(system, demos, "iocfod", seed=3, config=config).policy(states)
    blind = mixioc.fit(system, demos, "iocfdmq", seed=3, config=config,
                       lambda_minus=0.0).policy(states)
    np.testing.assert_array_equal(blind, plain)
    hinged = mixioc.fit(system, demos, "iocfdmq", seed=3, config=config,
                        lambda_minus=1.0).policy(states)
    assert np.max(np.abs(hinged - plain)) > 1e-4  # the hinge is what tells them apart


def test_on_mini_batches_iocfod_given_d_minus_is_iocfod_on_d_plus(lq_problem):
    demos = _mixed(lq_problem)
    system = lq_problem["system"]
    config = mixioc.FitConfig(batch_size=32, **PLAIN)
    states = _test_states()
    alone = mixioc.fit(system, demos.optimal_only(), "iocfod", seed=5, config=config)
    given = mixioc.fit(system, demos, "iocfod", seed=5, config=config)
    np.testing.assert_array_equal(given.policy(states), alone.policy(states))
    # and IOCfDMQ without the hinge on both files is that same fit
    mixed = mixioc.fit(system, demos, "iocfdmq", seed=5, config=config, lambda_minus=0.0)
    np.testing.assert_array_equal(mixed.policy(states), alone.policy(states))


def test_a_joint_fit_without_the_hinge_is_iocfods_and_reads_every_transition(lq_problem):
    demos = _mixed(lq_problem)
    learned = mixioc.fit_dynamics(demos, steps=200).as_system(lq_problem["r"],
                                                             lq_problem["tau"], dt=DT)
    config = mixioc.FitConfig(batch_size=32, joint_dynamics=True, **PLAIN).replace(
        max_steps=100)
    states = _test_states()
    plain = mixioc.fit(learned, demos, "iocfod", seed=2, config=config)
    blind = mixioc.fit(learned, demos, "iocfdmq", seed=2, config=config, lambda_minus=0.0)
    np.testing.assert_array_equal(blind.policy(states), plain.policy(states))
    # IOCfOD's refined dynamics read the D- transitions: given D+ alone they end elsewhere
    alone = mixioc.fit(learned, demos.optimal_only(), "iocfod", seed=2, config=config)
    g_given = np.asarray(plain.system.control_matrix(states[0]))
    g_alone = np.asarray(alone.system.control_matrix(states[0]))
    assert np.max(np.abs(g_given - g_alone)) > 1e-6


def test_stratified_rows_keep_d_plus_whole_and_give_the_rest_no_positive_weight(lq_problem):
    demos = _mixed(lq_problem, n_plus=10, n_minus=30)
    system = lq_problem["system"]
    batch = make_batch(system, demos, "iocfdmq", 1.0)
    seen = stratified_rows(batch, jax.random.key(0), 64)
    assert seen.states.shape == (128, 3)
    assert np.all(np.asarray(seen.positive_weight[:64]) == 1)  # the first half is D+
    assert np.all(np.asarray(seen.negative_weight[:64]) == 0)
    assert np.all(np.asarray(seen.positive_weight[64:]) == 0)
    assert np.all(np.asarray(seen.negative_weight[64:]) == 1)  # the second half is D-
    first = {tuple(x) for x in np.asarray(seen.states[:64])}
    assert first <= {tuple(x) for x in demos.states[:10].astype(np.float32)}
    # with no D-, the second half comes from every row, all of them out of L+ and L-
    lone = stratified_rows(make_batch(system, demos.optimal_only(), "iocfod", 1.0),
                           jax.random.key(0), 64)
    assert np.all(np.asarray(lone.positive_weight[64:]) == 0)
    assert np.all(np.asarray(lone.negative_weight) == 0)


def test_far_off_sub_optimal_pairs_leave_the_policy_at_the_optimal_states_alone(lq_problem):
    """Random pairs far from every optimal state, labelled sub-optimal, with the defaults
    (the hinge on): the policy error at the optimal states is no worse than without them."""
    demos = _mixed(lq_problem, n_plus=200, n_minus=200, far=25.0)
    system = lq_problem["system"]
    states = _test_states()
    target = -states @ lq_problem["K"].T

    def error(model):
        return float(np.sqrt(np.mean((model.policy(states) - target) ** 2)))

    config = mixioc.FitConfig(max_steps=600, hidden=(16, 16))
    without = error(mixioc.fit(system, demos.optimal_only(), "iocfod", seed=0, config=config))
    with_them = error(mixioc.fit(system, demos, "iocfdmq", seed=0, config=config))
    assert with_them <= 1.05 * without, (with_them, without)


# --- the user mixes as a sweep (mixioc.tasks.mixes) -------------------------------------------

def _balance_mix(**changes):
    from mixioc.tasks.mixes import MixedTask

    sys.path.insert(0, str(TESTS))
    import envs

    fields = dict(env_id=envs.ENV_ID, task_name="balance-mixed", expert="tests/envs.py:expert",
                  expert_episodes=2, fall_episodes=30, test_pairs=20, coverage_noise=0.3,
                  segment=100_000, settings_of="balance-mixed")
    return MixedTask(**{**fields, **changes})


def test_every_share_of_a_user_mix_adds_whole_episodes_to_the_same_optimal_pairs(tmp_path):
    task = _balance_mix()
    data = task.prepare(tmp_path, seeds=(0,))
    base = task.demonstrations(data, 0.0, 60, 0)
    assert (base.n, base.n_suboptimal) == (60, 0)
    for share in (0.1, 0.5):
        mixed = task.demonstrations(data, share, 60, 0)
        np.testing.assert_array_equal(mixed.optimal_only().states, base.states)
        assert mixed.n_suboptimal == round(60 * share / (1 - share))
        assert mixed.n_suboptimal / mixed.n == pytest.approx(share, abs=0.01)
    # sub-optimal episodes come whole, but for one cut to fit, which keeps its end (the fall)
    sub = task.demonstrations(data, 0.5, 60, 0)
    sub = sub.subset(~sub.optimal)
    pool = data["pools"].of(0).suboptimal
    cut = 0
    for episode in np.unique(sub.episode_ids):
        kept, whole = (pool.states[pool.episode_ids == episode],
                       sub.states[sub.episode_ids == episode])
        cut += len(whole) < len(kept)
        np.testing.assert_array_equal(whole, kept[len(kept) - len(whole):])
    assert cut <= 1
    with pytest.raises(mixioc.MixiocError, match="need .* sub-optimal pairs on top"):
        task.check_pairs(data, [(60, 0.999)])


def test_a_user_mix_sweep_runs_iocfod_on_every_share_and_pairs_share_with_share(tmp_path):
    """The tiny sweep of a user mix: IOCfOD at share 0 and at every share of IOCfDMQ's draw,
    BC at share 0; on the library's defaults; IOCfDMQ paired with
    IOCfOD at its own share, IOCfOD at each share with itself at share 0; each fit's own G
    measured against the environment's."""
    from mixioc.experiments.protocols import default_config
    from mixioc.experiments.sweep import run_sweep

    task = _balance_mix()
    config = default_config(task, quick=True, n_pairs=(40,), seeds=(0,), episodes=1,
                            methods=("iocfdmq", "iocfod", "bc"))
    assert config.shared_draws and config.fit.squashed is None  # the library's defaults
    assert config.suboptimal_fractions == (0.1, 0.5)
    # One share is enough to pair share with share; tiny fits and dynamic networks (the
    # joint fit, the default, is the slowest to compile, and not the subject here).
    config = dataclasses.replace(
        config, suboptimal_fractions=(0.5,), dynamics_fractions=(0.0, 0.5),
        dynamics=mixioc.DynamicsConfig(steps=100), fit=config.fit.replace(
            max_steps=30, hidden=(8, 8), bc_activations=("tanh", "tanh"),
            joint_dynamics=False))
    cells = {(c.method, c.fraction) for c in config.cells()}
    assert cells == {("iocfdmq", 0.5), ("iocfod", 0.0), ("iocfod", 0.5), ("bc", 0.0)}
    summary = run_sweep(config, tmp_path / "sweep", progress=False)
    labels = {line["label"] for line in summary["paired"]}
    assert "IOCfDMQ 50/50 − IOCfOD (net) 50/50" in labels
    assert "IOCfOD (net) 50/50 − IOCfOD (net)" in labels
    assert "IOCfDMQ 50/50 − BC" in labels
    text = (tmp_path / "sweep" / "returns.csv").read_text()
    rows = list(csv.DictReader(text.splitlines()))
    assert len(rows) == len(cells) and "fit_g_error" in rows[0]  # NaN: no simulator G here


def test_each_fit_is_scored_by_its_own_g(lq_problem):
    """`fit_g_errors`: a joint fit's refined G against a reference G, per fit of a
    stack; zero against its own, NaN for a fit without a network of its own (BC)."""
    from mixioc.core.batched import fit_stack
    from mixioc.core.trees import take
    from mixioc.experiments.blocks import fit_g_errors
    demos = _mixed(lq_problem)
    first, second = (mixioc.fit_dynamics(demos, seed=s, steps=50).as_system(
        lq_problem["r"], lq_problem["tau"], dt=DT) for s in (0, 1))
    # two networks, one per fit (as a sweep's draws have), not refined: no joint compile
    config = mixioc.FitConfig(batch_size=32, max_steps=20, hidden=(8, 8), joint_dynamics=False)
    stacked, _ = fit_stack([first, second], [demos, demos], ["iocfdmq", "iocfod"], [0, 1],
                           [config, config])
    states = demos.states[:20]
    own = np.stack([np.asarray(jax.vmap(take(stacked.system, 0).dynamics
                                 .control_matrix)(states.astype(np.float32)))])[0]
    held_out = (mixioc.Demonstrations(states, demos.controls[:20], np.ones(20, bool)), None)
    errors = fit_g_errors([stacked], (held_out, own))
    assert errors[0] == pytest.approx(0.0, abs=1e-6) and errors[1] > 1e-4
    assert np.isnan(fit_g_errors([stacked], (held_out, None))).all()
    clone, _ = fit_stack(lq_problem["system"], [demos], ["bc"], [0], [config])
    assert np.isnan(fit_g_errors([clone], (held_out, own))).all()
