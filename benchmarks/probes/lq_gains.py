"""Known answer: every method's fitted gain against the discounted Riccati gain. Prints a table.

The problem of tests/test_fit.py: x' = A x + B u with d_x = 3, d_u = 2, q = -x^T x,
R = diag(0.5, 1), tau = 5; 600 states from N(0, I), 10% of them with the flipped control
+K x labelled sub-optimal. The fitted gain is the least-squares linear fit of each policy on
500 fresh states.

    .venv/bin/python benchmarks/probes/lq_gains.py
"""

from __future__ import annotations

import numpy as np

import mixioc


def main() -> None:
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-0.5, -1.0, -0.3]])
    b = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    r = np.diag([0.5, 1.0])
    _, gain = mixioc.discounted_lqr(a, b, np.eye(3), r, 5.0)
    system = mixioc.linear_system(a, b, r, 5.0)
    rng = np.random.default_rng(1)
    states = rng.normal(size=(600, 3))
    optimal = rng.random(600) > 0.1
    controls = -states @ gain.T
    controls[~optimal] *= -1.0
    demos = mixioc.Demonstrations(states, controls, optimal)
    print(f"{'method':<14} {'max rel. gain error':>19} {'steps':>6} {'fit s':>6}")
    for method in mixioc.METHODS:
        model = mixioc.fit(system, demos, method=method, seed=0)
        test = rng.normal(size=(500, 3))
        fitted = -np.linalg.lstsq(test, model.policy(test), rcond=None)[0].T
        error = np.abs(fitted - gain).max() / np.abs(gain).max()
        print(f"{method:<14} {error:>19.4f} {model.info['steps']:>6} "
              f"{model.info['fit_seconds']:>6.1f}")


if __name__ == "__main__":
    main()
