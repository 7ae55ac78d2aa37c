"""How well is the state reward q(x) recovered from V (eq. 6)? Prints a table.

Policy matching identifies only G(x)^T grad V(x). Where G has full row rank every direction of
grad V is pinned and q follows up to the constant that B fixes; elsewhere V + h(x) with
G^T grad h = 0 fits the demonstrations equally, and q inherits h's freedom. The table reports,
on fresh states, the correlation of the recovered q with the true one and the R^2 of the best
affine map from recovered to true (q is only defined up to scale with the policy).

    .venv/bin/python benchmarks/probes/reward_recovery.py
"""

from __future__ import annotations

import jax
import numpy as np

import mixioc
from mixioc.experiments.protocols import default_config
from mixioc.tasks import PENDULUM, pendulum


def affine_r2(recovered: np.ndarray, truth: np.ndarray) -> float:
    design = np.column_stack([recovered, np.ones_like(recovered)])
    fitted = design @ np.linalg.lstsq(design, truth, rcond=None)[0]
    return 1.0 - np.sum((truth - fitted) ** 2) / np.sum((truth - truth.mean()) ** 2)


def lq_case(b: np.ndarray, label: str, rng) -> tuple:
    d_x = b.shape[0]
    a = -0.3 * np.eye(d_x) + np.diag(np.ones(d_x - 1), 1)
    q = np.eye(d_x)
    r = np.eye(b.shape[1])
    _, gain = mixioc.discounted_lqr(a, b, q, r, 4.0)
    system = mixioc.linear_system(a, b, r, 4.0)
    states = rng.normal(size=(800, d_x))
    model = mixioc.fit(system, mixioc.Demonstrations(states, -states @ gain.T,
                                                     np.ones(800, bool)), method="iocfod")
    test = rng.normal(size=(500, d_x))
    truth = -np.einsum("ni,ij,nj->n", test, q, test)
    recovered = model.reward(test)
    return label, np.corrcoef(recovered, truth)[0, 1], affine_r2(recovered, truth)


def main() -> None:
    rng = np.random.default_rng(0)
    rows = [
        lq_case(np.eye(2), "LQ, d_x = 2, G = I (fully actuated)", rng),
        lq_case(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), "LQ, d_x = 3, d_u = 2", rng),
        lq_case(np.array([[0.0], [0.0], [1.0]]), "LQ, d_x = 3, d_u = 1 (chain)", rng),
    ]
    expert = PENDULUM.prepare(None)
    config = default_config(PENDULUM)
    for method in ("iocfod", "iocfdmq"):
        fraction = 0.0 if method == "iocfod" else 0.05
        demos = PENDULUM.demonstrations(expert, fraction, 800, 0)
        model = mixioc.fit(mixioc.pendulum_system(), demos, method=method, seed=0,
                           config=config.fit_config(method))
        test = np.array(pendulum.sample_start_states(jax.random.key(3), 500))
        test[:, 1] *= 4.0  # cover the speeds the pendulum reaches
        truth = np.asarray(pendulum.state_reward(test))
        recovered = model.reward(test)
        rows.append((f"pendulum, {method}, N = 800", np.corrcoef(recovered, truth)[0, 1],
                     affine_r2(recovered, truth)))
    width = max(len(r[0]) for r in rows)
    print(f"{'problem':<{width}}  {'corr(q_hat, q)':>14}  {'affine R^2':>10}")
    print("-" * (width + 28))
    for label, correlation, r2 in rows:
        print(f"{label:<{width}}  {correlation:>14.3f}  {r2:>10.3f}")


if __name__ == "__main__":
    main()
