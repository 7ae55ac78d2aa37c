"""Benchmark one IOCfDMQ fit on the pendulum (a 2-D system) at n = 400 and n = 1600 pairs.

Prints: compile time (cold, and warm from JAX's persistent compilation cache), steps per second,
wall time to convergence, and the FLOP/s achieved while training next to the FLOP/s of a large
matmul measured in the same run. Each configuration runs in a fresh subprocess so that "cold"
and "warm" mean what they say.

    .venv/bin/python benchmarks/bench_fit.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, sys, time
t_import = time.perf_counter()
import jax, jax.numpy as jnp, numpy as np, equinox as eqx
jax.config.update("jax_compilation_cache_dir", sys.argv[2])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
import mixioc
from mixioc.core import fit as F

n = int(sys.argv[1])
rng = np.random.default_rng(0)
system = mixioc.pendulum_system(bounded=True)
# Demonstrations from a stabilising saturated feedback; 10% of them flipped (sub-optimal).
states = np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-4, 4, n)])
controls = np.clip(-8 * np.sin(states[:, :1]) - 2 * states[:, 1:], -2, 2)
optimal = rng.random(n) > 0.1
controls[~optimal] *= -1
demos = mixioc.Demonstrations(states, controls, optimal)
config = mixioc.FitConfig()
ready = F.prepare(system, demos, "iocfdmq", config)
batch, input_map, s = ready.batch, ready.input_map, ready.output_scale
train = F.make_train(system, config, "iocfdmq")
args = (jax.random.key(0), batch, input_map, jnp.float32(s), config.hyper())

started = time.perf_counter()
compiled = jax.jit(train).lower(*args).compile()
compile_seconds = time.perf_counter() - started
started = time.perf_counter()
model, steps, loss, _ = jax.block_until_ready(compiled(*args))
train_seconds = time.perf_counter() - started

# FLOPs of one optimiser step, from XLA's cost model of the same loss and gradient.
from mixioc.core.losses import iocfdmq_loss
one = mixioc.MLPValue(input_map, s, jax.random.key(0))
params, static = eqx.partition(one, eqx.is_inexact_array)
def step_loss(p):
    return iocfdmq_loss(eqx.combine(p, static), system, batch, 1.0, 1.0, 1e-4)[0]
cost = jax.jit(jax.value_and_grad(step_loss)).lower(params).compile().cost_analysis()
cost = cost[0] if isinstance(cost, list) else cost
flops_per_step = float(cost["flops"])

size = 2048
a = jnp.ones((size, size), jnp.float32)
matmul = jax.jit(lambda x: x @ x)
jax.block_until_ready(matmul(a))
started = time.perf_counter()
for _ in range(5):
    out = matmul(a)
jax.block_until_ready(out)
matmul_flops = 5 * 2 * size**3 / (time.perf_counter() - started)
print(json.dumps({"n": n, "compile": compile_seconds, "train": train_seconds,
                  "steps": int(steps), "flops_per_step": flops_per_step,
                  "matmul_flops": matmul_flops, "loss": float(loss)}))
"""


def run(n: int, cache: str) -> dict:
    started = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, str(n), cache], check=True,
                         capture_output=True, text=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    result["process"] = time.perf_counter() - started
    return result


def main() -> None:
    rows = []
    for n in (400, 1600):
        with tempfile.TemporaryDirectory() as cache:
            rows.append(("cold", run(n, cache)))
            rows.append(("warm", run(n, cache)))
    header = (f"{'n':>5} {'cache':>5} {'compile s':>9} {'train s':>8} {'fit s':>6} {'steps':>6} "
              f"{'steps/s':>8} {'GFLOP/s':>8} {'matmul GFLOP/s':>14} {'% matmul':>8}")
    print(header)
    print("-" * len(header))
    for cache, r in rows:
        achieved = r["flops_per_step"] * r["steps"] / r["train"]
        print(f"{r['n']:>5} {cache:>5} {r['compile']:>9.2f} {r['train']:>8.2f} "
              f"{r['compile'] + r['train']:>6.2f} {r['steps']:>6} "
              f"{r['steps'] / r['train']:>8.0f} {achieved / 1e9:>8.1f} "
              f"{r['matmul_flops'] / 1e9:>14.1f} {100 * achieved / r['matmul_flops']:>7.0f}%")
    print(f"\nmachine: {os.cpu_count()} CPUs; fit s = compile + train, in a fresh process")


if __name__ == "__main__":
    main()
