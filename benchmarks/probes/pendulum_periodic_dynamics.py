"""Does the dynamic network need to know that the pendulum's angle is periodic?

Fits the dynamic network on the learned-dynamics pendulum's own training pairs (seeds 0-2,
sub-optimal share 0.1, N = 200 and 400, the default 3000 steps and the tests' 1000) once with the
angle read as a plain number and once as periodic (`periods=(2 pi, 0)`: it enters as
(cos, sin), and its increment is taken the short way round the wrap at +-pi). Prints, on the
task's held-out pairs, the learned one-step G against the simulator's (relative RMS of
||G_nu - G||_F) and the next-state errors, with the transitions of the training set that cross
the wrap.

    .venv/bin/python benchmarks/probes/pendulum_periodic_dynamics.py
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mixioc.core.dynamics import fit_dynamics, increment
from mixioc.experiments.dynamics_table import control_matrix_error
from mixioc.tasks import PENDULUM_LEARNED

SEEDS = (0, 1, 2)
CELLS = ((200, 1000), (400, 1000), (400, 3000))
FRACTION = 0.1


def main() -> None:
    task = PENDULUM_LEARNED
    expert = task.prepare(None)
    optimal, flipped = task.held_out(expert)
    truth = task.true_control_matrix(expert, optimal.states, optimal.controls)
    print("| N | steps | angle | wrap crossings | G error | next-state error, optimal | "
          "sub-optimal |")
    print("|---|---|---|---|---|---|---|")
    for n, steps in CELLS:
        for periods, name in (((), "plain"), (task.periods, "periodic")):
            measured = []
            for seed in SEEDS:
                demos = task.demonstrations(expert, FRACTION, n, seed)
                model = fit_dynamics(demos, seed=seed, steps=steps, periods=periods)
                crossings = int(np.sum(np.abs(demos.next_states[:, 0] - demos.states[:, 0])
                                       > np.pi))
                errors = [float(np.mean(_short_error(model, d, task.periods)))
                          for d in (optimal, flipped)]
                measured.append([crossings, control_matrix_error(model, truth, optimal.states),
                                 *errors])
            m = np.mean(measured, axis=0)
            print(f"| {n} | {steps} | {name} | {m[0]:.1f} | {m[1]:.3f} | {m[2]:.4f} | "
                  f"{m[3]:.4f} |")
    print(f"\nmean over seeds {SEEDS}, {FRACTION:.0%} sub-optimal pairs; held-out pairs: "
          f"{optimal.n} optimal, {flipped.n} flipped")


def _short_error(model, demos, periods):
    """The next-state error with the angle's miss taken the short way round, for either model
    (a plain model is not charged for the wrap itself, only for what it predicts)."""
    predicted = jax.vmap(model.predict)(jnp.asarray(demos.states), jnp.asarray(demos.controls))
    miss = increment(predicted, jnp.asarray(demos.next_states, jnp.float32), periods)
    return np.linalg.norm(np.asarray(miss), axis=-1)


if __name__ == "__main__":
    main()
