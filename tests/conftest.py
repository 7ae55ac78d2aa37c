import numpy as np
import pytest

import mixioc


@pytest.fixture(scope="session")
def lq_problem():
    """A 3-state, 2-control linear-quadratic problem and its Riccati solution."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-0.5, -1.0, -0.3]])
    b = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    q = np.eye(3)
    r = np.diag([0.5, 1.0])
    tau = 5.0
    p, gain = mixioc.discounted_lqr(a, b, q, r, tau)
    system = mixioc.linear_system(a, b, r, tau, name=None)
    return {"a": a, "b": b, "q": q, "r": r, "tau": tau, "P": p, "K": gain, "system": system}


@pytest.fixture(scope="session")
def lq_demos(lq_problem):
    rng = np.random.default_rng(0)
    states = rng.normal(size=(600, 3))
    controls = -states @ lq_problem["K"].T
    return mixioc.Demonstrations(states, controls, np.ones(600, dtype=bool))
