"""Benchmark the pendulum reproduction end to end, each in a fresh process and folder.

Prints wall time of: the 201 x 201 HJB expert solve (cold, no cache), the quick reproduction
(`mixioc reproduce pendulum --quick`), the full one (`mixioc reproduce pendulum`), each with a
cold and a warm JAX compilation cache, and the recorded cost of the hyper-parameter search.

    .venv/bin/python benchmarks/bench_pendulum.py [--skip-full]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MIXIOC = str(Path(sys.executable).with_name("mixioc"))


def timed(command: list[str], env: dict) -> float:
    started = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    skip_full = "--skip-full" in sys.argv
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, MIXIOC_CACHE=cache)
        solve = ("import time, mixioc.tasks as t; s = time.perf_counter(); "
                 "t.solve_expert(); print(time.perf_counter() - s)")
        out = subprocess.run([sys.executable, "-c", solve], check=True, env=env,
                             capture_output=True, text=True)
        rows.append(("HJB expert solve, 201 x 201 (cold: compile included, then cached)",
                     float(out.stdout.strip().splitlines()[-1])))
        runs = [("quick", ["--quick"])] + ([] if skip_full else [("full", [])])
        for name, flags in runs:
            for cache_state in ("cold", "warm"):
                with tempfile.TemporaryDirectory() as out_dir:
                    seconds = timed([MIXIOC, "reproduce", "pendulum", *flags, "--out", out_dir,
                                     "--no-progress"], env)
                rows.append((f"reproduce pendulum {name}, {cache_state} compile cache "
                             "(expert cached)", seconds))
    from mixioc.experiments.pendulum import CHOSEN_HYPERPARAMETERS

    if CHOSEN_HYPERPARAMETERS.is_file():
        recorded = json.loads(CHOSEN_HYPERPARAMETERS.read_text()).get("bounded", {})
        if "seconds" in recorded:
            rows.append(("hyper-parameter search (recorded by `mixioc search pendulum`)",
                         recorded["seconds"]))
    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'seconds':>8}")
    print("-" * (width + 10))
    for what, seconds in rows:
        print(f"{what:<{width}}  {seconds:>8.1f}")
    print(f"\nmachine: {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
