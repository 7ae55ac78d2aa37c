"""Benchmark the pendulum reproduction end to end, each in a fresh process and folder.

Prints wall time of: the 201 x 201 HJB expert solve (cold, no cache), the quick reproduction
(`mixioc reproduce pendulum --quick`), the full one (`mixioc reproduce pendulum`), each with a
cold and a warm JAX compilation cache, and the recorded cost of the hyper-parameter search.

With `--baseline DIR` (a checkout of another revision, e.g. `git worktree add DIR REV`), every
reproduction is also run from DIR's code, alternating with this one's in the same run, so the
two compare on one machine at one time (its speed varies by up to 2x between days); the table
gives each pair's ratio, and whether their results.csv agree in every column but fit_seconds.

    .venv/bin/python benchmarks/bench_pendulum.py [--skip-full] [--baseline DIR]
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MIXIOC = str(Path(sys.executable).with_name("mixioc"))


def timed(command: list[str], env: dict, cwd=None) -> float:
    started = time.perf_counter()
    subprocess.run(command, check=True, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - started


def _results(folder: str) -> list[list[str]]:
    """results.csv without its last column (fit_seconds, wall time)."""
    with open(Path(folder) / "results.csv", newline="") as stream:
        return [row[:-1] for row in csv.reader(stream)]


def main() -> None:
    skip_full = "--skip-full" in sys.argv
    baseline = sys.argv[sys.argv.index("--baseline") + 1] if "--baseline" in sys.argv else None
    rows = []
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as old_cache:
        env = dict(os.environ, MIXIOC_CACHE=cache)
        # The baseline's code first on the path, with its own compile cache; it runs in its
        # own folder, since `python -c` and `-m` put the working folder before PYTHONPATH.
        old_env = dict(os.environ, MIXIOC_CACHE=old_cache, PYTHONPATH=str(baseline))
        if baseline:  # make sure the baseline's runs import the baseline's code
            where = subprocess.run([sys.executable, "-c", "import mixioc; print(mixioc.__file__)"],
                                   check=True, env=old_env, cwd=baseline, capture_output=True,
                                   text=True).stdout.strip()
            if not Path(where).resolve().is_relative_to(Path(baseline).resolve()):
                raise SystemExit(f"--baseline {baseline} imports mixioc from {where}")
        solve = ("import time; from mixioc.tasks.pendulum import solve_expert; "
                 "s = time.perf_counter(); solve_expert(); print(time.perf_counter() - s)")
        for variant, variant_env in [("", env)] + ([(" [baseline]", old_env)] if baseline
                                                   else []):
            out = subprocess.run([sys.executable, "-c", solve], check=True, env=variant_env,
                                 capture_output=True, text=True,
                                 cwd=baseline if variant else None)
            rows.append((f"HJB expert solve, 201 x 201 (cold, then cached){variant}",
                         float(out.stdout.strip().splitlines()[-1]), ""))
        runs = [("quick", ["--quick"])] + ([] if skip_full else [("full", [])])
        for name, flags in runs:
            for cache_state in ("cold", "warm"):
                with tempfile.TemporaryDirectory() as new, tempfile.TemporaryDirectory() as old:
                    command = [MIXIOC, "reproduce", "pendulum", *flags, "--no-progress", "--out"]
                    seconds = timed(command + [new], env)
                    rows.append((f"reproduce pendulum {name}, {cache_state} compile cache",
                                 seconds, ""))
                    if baseline:
                        old_seconds = timed([sys.executable, "-m", "mixioc.cli",
                                             *command[1:], old], old_env, cwd=baseline)
                        same = _results(new) == _results(old)
                        rows.append((f"reproduce pendulum {name}, {cache_state} compile cache "
                                     "[baseline]", old_seconds,
                                     f"this / baseline {seconds / old_seconds:.2f}; results "
                                     + ("identical" if same else "DIFFER")))
    from mixioc.experiments.protocols import RECORDED

    recorded = json.loads(RECORDED.read_text()).get("pendulum", {})
    if "seconds" in recorded:
        rows.append(("hyper-parameter search (recorded by `mixioc search pendulum`)",
                     recorded["seconds"], ""))
    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'seconds':>8}  note")
    print("-" * (width + 30))
    for what, seconds, note in rows:
        print(f"{what:<{width}}  {seconds:>8.1f}  {note}")
    print(f"\nmachine: {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
