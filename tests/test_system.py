import jax.numpy as jnp
import numpy as np
import pytest

import mixioc
from mixioc import MixiocError


def _drift(x):
    return -x


def _g(x):
    return jnp.eye(2)


def test_pendulum_policy_is_eq5():
    system = mixioc.pendulum_system(bounded=False)
    # R^-1 G^T grad V = 500 * [0, 3] . [0.1, 0.002] = 500 * 0.006 = 3.0
    u = system.raw_policy(jnp.array([0.1, 0.002]), jnp.array([0.3, 0.0]))
    assert float(u[0]) == pytest.approx(3.0, rel=1e-6)
    # tau from exp(-dt / tau) = 0.99 with dt = 0.05
    assert np.exp(-0.05 / system.tau) == pytest.approx(0.99)


def test_bounded_policy_clips():
    system = mixioc.pendulum_system(bounded=True)
    u = system.clip(system.raw_policy(jnp.array([0.0, 0.01]), jnp.zeros(2)))  # raw 15
    assert float(u[0]) == 2.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"control_cost": [[1.0, 0.0], [0.0, -1.0]]}, "positive definite"),
        ({"control_cost": [[1.0, 0.5], [0.0, 1.0]]}, "symmetric"),
        ({"control_cost": [[np.nan, 0.0], [0.0, 1.0]]}, "NaN"),
        ({"control_cost": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "d_u"),
        ({"tau": 0.0}, "tau"),
        ({"tau": float("inf")}, "tau"),
        ({"control_bounds": ([1.0, 1.0], [0.0, 2.0])}, "low < high"),
        ({"control_cost": [[1.0, 0.2], [0.2, 1.0]], "control_bounds": ([-1, -1], [1, 1])},
         "diagonal R"),
        ({"drift": lambda x: x[:1]}, "drift returns shape"),
        ({"state_dim": 0}, "state_dim"),
    ],
)
def test_bad_systems_are_refused(kwargs, message):
    args = {"drift": _drift, "control_matrix": _g, "control_cost": np.eye(2), "tau": 1.0,
            "state_dim": 2}
    args.update(kwargs)
    with pytest.raises(MixiocError, match=message):
        mixioc.ControlAffineSystem(**args)


def test_discounted_riccati_satisfies_hjb(lq_problem):
    # HJB residual of V = -x'Px under u = -Kx at random states must vanish (eq. 3).
    a, b, q, r, tau, p, k = (lq_problem[n] for n in ("a", "b", "q", "r", "tau", "P", "K"))
    rng = np.random.default_rng(1)
    for x in rng.normal(size=(5, 3)):
        u = -k @ x
        grad_v = -2 * p @ x
        hamiltonian = -x @ q @ x - 0.5 * u @ r @ u + grad_v @ (a @ x + b @ u)
        assert hamiltonian == pytest.approx(-(x @ p @ x) / tau, rel=1e-8, abs=1e-10)
