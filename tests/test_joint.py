"""The joint fit (`FitConfig.joint_dynamics`): its loss's gradient into both networks, the LQ
case where only it recovers the policy, its stacks and files, and what it refuses."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from jax.test_util import check_grads

import mixioc
from mixioc import MixiocError
from mixioc.core import dynamics as dyn
from mixioc.core.batched import fit_stack
from mixioc.core.dynamics import MIN_LOG_VARIANCE
from mixioc.core.fit import make_batch
from mixioc.core.joint import joint_loss
from mixioc.core.methods import VALUE_TRAINER
from mixioc.core.value import make_input_map

DT = 0.05


def _lq_transitions(lq_problem, n, noise, seed=0):
    """Expert pairs u = -K x of the LQ problem with one Euler step of dt each; with `noise`
    the executed control is u plus Gaussian noise (the pair keeps the clean u)."""
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(n, 3))
    controls = -states @ lq_problem["K"].T
    executed = controls + noise * rng.normal(size=controls.shape)
    next_states = states + DT * (states @ lq_problem["a"].T + executed @ lq_problem["b"].T)
    return mixioc.Demonstrations(states, controls, np.ones(n, bool), next_states=next_states,
                                 executed_controls=executed if noise else None)


def _learned(lq_problem, demos, steps=2000):
    model = dyn.fit_dynamics(demos, steps=steps)
    return model.as_system(lq_problem["r"], lq_problem["tau"], dt=DT)


def _relative_policy_error(model, lq_problem, seed=1):
    states = np.random.default_rng(seed).normal(size=(300, 3))
    target = -states @ lq_problem["K"].T
    return float(np.sqrt(np.mean((model.policy(states) - target) ** 2) / np.mean(target**2)))


def test_joint_loss_is_eq14_plus_the_shifted_nll_and_its_gradient_matches_finite_differences(
        lq_problem):
    demos = _lq_transitions(lq_problem, 8, 0.3)
    system = _learned(lq_problem, demos, steps=50)
    value = mixioc.MLPValue(make_input_map(demos.states, system.periods), 0.5,
                            jax.random.key(1), (8, 8))
    batch = make_batch(system, demos, "iocfod", 1.3, joint=True)
    hyper = {**mixioc.FitConfig().hyper(), "dynamics_weight": jnp.float32(0.7)}
    config = mixioc.FitConfig()
    settings = config.traced(hyper)
    total, parts = joint_loss(VALUE_TRAINER, value, system, batch, settings)
    # beta (NLL - NLL_min): NLL_min = MIN_LOG_VARIANCE d_x / 2 = -8 * 3 / 2 = -12
    nll = system.dynamics.negative_log_likelihood(batch.transitions)
    np.testing.assert_allclose(parts["nll"], nll, rtol=1e-6)
    np.testing.assert_allclose(total, parts["ioc"] + 0.7 * (nll - 0.5 * MIN_LOG_VARIANCE * 3),
                               rtol=1e-5)
    separate = VALUE_TRAINER.loss(value, system, make_batch(system, demos, "iocfod", 1.3),
                                  settings)[0]
    np.testing.assert_allclose(parts["ioc"], separate, rtol=1e-5)  # eq. 14 on the same G
    arrays, static = eqx.partition((value.net, system.dynamics.net), eqx.is_inexact_array)
    flat, unravel = ravel_pytree(arrays)

    def loss(parameters):
        value_net, dynamics_net = eqx.combine(unravel(parameters), static)
        candidate = eqx.tree_at(lambda m: m.net, value, value_net)
        learned = eqx.tree_at(lambda s: s.dynamics.net, system, dynamics_net)
        return joint_loss(VALUE_TRAINER, candidate, learned, batch, settings)[0]

    _, dynamics_gradient = unravel(jax.grad(loss)(flat))
    leaves = jax.tree_util.tree_leaves(eqx.filter(dynamics_gradient, eqx.is_inexact_array))
    assert max(float(jnp.abs(leaf).max()) for leaf in leaves) > 0  # G learns from both terms
    check_grads(jax.jit(loss), (flat,), order=1, modes=["rev"], eps=1e-3, atol=2e-2, rtol=2e-2)


@pytest.mark.slow
def test_only_the_joint_fit_recovers_the_lq_policy_when_the_data_leave_g_free(lq_problem):
    """Noise-free expert transitions determine F + G u only along u = -K x, so the NLL leaves
    G free in the other directions and the separately learned G is 0.61 off; IOC on it misses
    the policy by 0.32 (relative RMS). Fitted jointly (beta 0.1), V and G match the policy to
    0.015 while the next-state error stays at the separate fit's (measured 1.04 times it).
    With executed controls that vary (noise 0.3), both fits recover it (0.021, 0.020)."""
    demos = _lq_transitions(lq_problem, 600, 0.0)
    system = _learned(lq_problem, demos)
    separate = mixioc.fit(system, demos, "iocfod", seed=0, joint_dynamics=False)
    joint = mixioc.fit(system, demos, "iocfod", seed=0, dynamics_weight=0.1)  # the default
    assert joint.config.joint_dynamics is True and separate.config.joint_dynamics is False
    assert _relative_policy_error(separate, lq_problem) > 0.15
    assert _relative_policy_error(joint, lq_problem) < 0.05
    assert joint.system.dynamics is not system.dynamics

    def next_state_error(model):
        return dyn.prediction_error(model.system.dynamics, demos.states, demos.controls,
                                    demos.next_states).mean()

    assert next_state_error(joint) < 1.25 * next_state_error(separate)
    noisy = _lq_transitions(lq_problem, 600, 0.3)
    noisy_system = _learned(lq_problem, noisy)
    for joint_dynamics in (False, True):
        model = mixioc.fit(noisy_system, noisy, "iocfod", seed=0, joint_dynamics=joint_dynamics)
        assert _relative_policy_error(model, lq_problem) < 0.05


def test_joint_fits_stack_save_and_load(lq_problem, tmp_path):
    """fit_many vmaps joint fits over a grid of beta, each with its own refined network; the
    file keeps the refined network, so the loaded policy is the fitted one."""
    demos = _lq_transitions(lq_problem, 64, 0.3)
    system = _learned(lq_problem, demos, steps=200)
    config = mixioc.FitConfig(max_steps=200, joint_dynamics=True)
    one = mixioc.fit(system, demos, "iocfdmq", seed=2, config=config.replace(dynamics_weight=0.1))
    many = mixioc.fit_many(system, demos, "iocfdmq", seeds=[2],
                           grid={"dynamics_weight": [0.1, 0.0]}, config=config)[0]
    states = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_allclose(many[0].policy(states), one.policy(states), rtol=1e-4,
                               atol=1e-4)
    drift = [np.abs(np.asarray(m.system.dynamics.net.layers[0].weight)
                    - np.asarray(system.dynamics.net.layers[0].weight)).max() for m in many]
    assert 0 < drift[0] < drift[1]  # beta = 0 lets G move furthest
    one.save(tmp_path / "joint.npz")
    loaded = mixioc.load(tmp_path / "joint.npz")
    np.testing.assert_array_equal(loaded.policy(states), one.policy(states))
    assert loaded.config.joint_dynamics and loaded.config.dynamics_weight == 0.1


def test_a_stack_of_joint_fits_equals_the_single_fits(lq_problem):
    """The sweeps' path (`fit_stack`): one program for fits on data sets with their own
    learned systems, each refined on its own; the same as fitting each alone."""
    sets = [_lq_transitions(lq_problem, 64, 0.3, seed=s) for s in (0, 1)]
    systems = [_learned(lq_problem, d, steps=200) for d in sets]
    config = mixioc.FitConfig(max_steps=200, joint_dynamics=True)
    stacked, _ = fit_stack(systems, sets, ["iocfod", "iocfod"], [0, 1], [config, config])
    states = np.random.default_rng(0).normal(size=(20, 3))
    controls = np.asarray(stacked(jnp.asarray(np.tile(states, (2, 1)), jnp.float32)))
    for i, (system, demos) in enumerate(zip(systems, sets, strict=True)):
        alone = mixioc.fit(system, demos, "iocfod", seed=i, config=config)
        np.testing.assert_allclose(controls[20 * i:20 * (i + 1)], alone.policy(states),
                                   rtol=1e-4, atol=1e-4)


def test_a_joint_fit_refuses_what_it_cannot_refine(lq_problem):
    demos = _lq_transitions(lq_problem, 16, 0.3)
    with pytest.raises(MixiocError, match="given, not learned"):
        mixioc.fit(lq_problem["system"], demos, "iocfod", joint_dynamics=True)
    system = _learned(lq_problem, demos, steps=20)
    with pytest.raises(MixiocError, match="closed form"):
        mixioc.fit(system, demos, "iocfod-kernel", joint_dynamics=True)
    with pytest.raises(MixiocError, match="next_states"):
        mixioc.fit(system, mixioc.Demonstrations(demos.states, demos.controls, demos.optimal),
                   "iocfod", joint_dynamics=True)
    for weight in (-1.0, float("nan"), float("inf")):
        with pytest.raises(MixiocError, match="dynamics_weight"):
            mixioc.fit(system, demos, "iocfod", joint_dynamics=True, dynamics_weight=weight)
    # behaviour cloning reads no G: the setting changes nothing there
    mixioc.fit(system, demos, "bc", joint_dynamics=True, max_steps=10)
