"""What the fits' eager (op-by-op) JAX calls cost, against one compiled program, and whether
compiling them would change a result's bits.

`mixioc.core.fit.make_batch` computes G(x)^T at the pairs eagerly (`control_columns`), as do
`data_scales` and the sweeps' policy errors: a learned system's network is traced op by op,
and each op is compiled once per new shape. A sweep meets a new shape at every N, so each
block pays those compiles again. This times `control_columns` for a learned Hopper-shaped
system (d_x 11, d_u 3) at new batch sizes, eagerly and under `eqx.filter_jit`, and prints
the largest difference between the two. Where there is one (at some sizes), compiling
`control_columns` would move the fits' last digits, and no recorded table would be
reproduced bit for bit. The first row's eager call also carries one-off warm-up.

    .venv/bin/python benchmarks/probes/eager_columns.py
"""

from __future__ import annotations

import time

import equinox as eqx
import numpy as np

import mixioc
from mixioc.core.dynamics import fit_dynamics
from mixioc.core.policy import control_columns

SIZES = (300, 512, 1000, 3000)


def main() -> None:
    rng = np.random.default_rng(0)
    d_x, d_u, n = 11, 3, 300
    states = rng.normal(size=(n, d_x))
    demos = mixioc.Demonstrations(states, rng.uniform(-1, 1, size=(n, d_u)), np.ones(n, bool),
                                  next_states=states + 0.01 * rng.normal(size=(n, d_x)))
    dynamics = fit_dynamics(demos, config=mixioc.DynamicsConfig(steps=50))
    system = dynamics.as_system(np.eye(d_u), 1.0, (-np.ones(d_u), np.ones(d_u)), dt=0.008)
    compiled = eqx.filter_jit(control_columns)
    print("| pairs | eager, first call (s) | eager, again (s) | compiled, first call (s) "
          "| largest difference |")
    print("|---|---|---|---|---|")
    for size in SIZES:
        x = np.asarray(rng.normal(size=(size, d_x)), np.float32)
        times, outputs = [], []
        for function in (control_columns, control_columns, compiled):
            started = time.perf_counter()
            outputs.append(np.asarray(function(system, x)))
            times.append(time.perf_counter() - started)
        difference = float(np.max(np.abs(outputs[0] - outputs[2])))
        print(f"| {size} | {times[0]:.2f} | {times[1]:.3f} | {times[2]:.2f} | {difference:.1e} |")


if __name__ == "__main__":
    main()
