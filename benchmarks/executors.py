"""The Ray executor's overhead on this machine, and what a cluster would buy, on paper.

Measured: `mixioc reproduce TASK --quick` (default: the pendulum) run as a user runs it, in a
fresh process each, with the local executor and with Ray on a local cluster of two workers;
cold (JAX's persistent compilation cache off, so every process compiles) and warm (the
cache filled by a first run). Prints wall seconds, cells per second and the ratio to local,
and checks that every table equals the local one in every column but `fit_seconds`.

On paper (`--runs DIR ...`, finished sweep folders of this machine): the engine's unit of
work is one block per N (one compiled program per trainer for all of that N's fits, kept so
that a table does not depend on where it ran), so a sweep has as many parallel units as it
has N. With a block's time taken as the sum of its cells' `fit_seconds` (the fits' share of
the wall time; evaluation runs in the same block), the longest-first schedule of every
block of the given sweeps on K nodes of this size gives the makespan. A search runs its
methods one after another (each builds on another's choice), each as one block per N of its
protocol; a 20-seed search is taken as 10 times the recorded 2-seed search's seconds, split
over its N as the pendulum sweep's fit seconds are.

    .venv/bin/python benchmarks/executors.py [--task pendulum] \
        [--runs runs/ladder2/pendulum-learned ...] [--search runs/verdicts/search-pendulum.json]
"""

from __future__ import annotations

import argparse
import csv
import heapq
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

MIXIOC = str(Path(sys.executable).with_name("mixioc"))


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as stream:
        return [{k: v for k, v in row.items() if k != "fit_seconds"}
                for row in csv.DictReader(stream)]


def _table(out: Path) -> Path:
    return next(p for p in (out / "results.csv", out / "returns.csv") if p.is_file())


def measure(task: str, executor: str, out: Path, cache: str | None) -> float:
    env = dict(os.environ)
    if cache is None:
        env["MIXIOC_NO_JAX_CACHE"] = "1"
    else:
        env.pop("MIXIOC_NO_JAX_CACHE", None)
        env["MIXIOC_CACHE"] = cache
    argv = [MIXIOC, "reproduce", task, "--quick", "--out", str(out), "--no-progress"]
    if executor != "local":
        argv += ["--executor", "ray", "--workers", executor.removeprefix("ray-")]
    started = time.perf_counter()
    subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def measured(task: str) -> None:
    work = Path(tempfile.mkdtemp(prefix="mixioc-executors-"))
    warm = work / "cache"
    # The task's expert and pools, which every run reads, are made once beforehand.
    home = Path(os.environ.get("MIXIOC_CACHE") or Path.home() / ".cache" / "mixioc")
    warm.mkdir()
    for item in home.glob("*.npz"):
        shutil.copy(item, warm)
    measure(task, "local", work / "fill", str(warm))  # fills the warm cache
    reference = None
    print(f"| {task} --quick | executor | seconds | cells/s | local / this |")
    print("|---|---|---|---|---|")
    for cache_name, cache in (("cold", None), ("warm", str(warm))):
        local = None
        for executor in ("local", "ray-2", "ray-1"):
            out = work / f"{cache_name}-{executor}"
            seconds = measure(task, executor, out, cache)
            rows = _rows(_table(out))
            reference = reference or rows
            if rows != reference:
                raise SystemExit(f"{out}: the table differs from the local one")
            local = local or seconds
            print(f"| {cache_name} | {executor} | {seconds:.1f} | {len(rows) / seconds:.2f} | "
                  f"{local / seconds:.2f} |", flush=True)
    print(f"\nEvery table equals the local one in every column but fit_seconds "
          f"({len(reference)} rows each).")
    shutil.rmtree(work)


def makespan(blocks: list[float], nodes: int) -> float:
    """Longest block first, each onto the node that frees up first."""
    free = [0.0] * nodes
    for seconds in sorted(blocks, reverse=True):
        heapq.heapreplace(free, free[0] + seconds)
    return max(free)


def block_seconds(run: Path) -> dict[int, float]:
    """Per N, the sum of the cells' fit seconds in a finished sweep's table."""
    per_n: dict[int, float] = defaultdict(float)
    with _table(run).open(newline="") as stream:
        for row in csv.DictReader(stream):
            per_n[int(row["n_pairs"])] += float(row["fit_seconds"])
    return dict(per_n)


def on_paper(runs: list[Path], search: Path | None, nodes=(1, 10, 100)) -> None:
    print("\n| sweep | blocks | one node (s) | longest block (s) | "
          + " | ".join(f"{k} nodes (s)" for k in nodes) + " |")
    print("|---|---|---|---|" + "---|" * len(nodes))
    every = []
    shares = None
    for run in runs:
        per_n = block_seconds(run)
        blocks = list(per_n.values())
        every += blocks
        if run.name == "pendulum":  # the search's N are split as this sweep's
            shares = per_n
        print(f"| {run.name} | {len(blocks)} | {sum(blocks):.0f} | {max(blocks):.0f} | "
              + " | ".join(f"{makespan(blocks, k):.0f}" for k in nodes) + " |")
    if len(runs) > 1:
        print(f"| all of them at once | {len(every)} | {sum(every):.0f} | {max(every):.0f} | "
              + " | ".join(f"{makespan(every, k):.0f}" for k in nodes) + " |")
    if search is None:
        return
    record = next(iter(json.loads(search.read_text()).values()))
    protocol_n = record["protocol"]["n_pairs"]
    methods = len(record["chosen"])
    total = 10 * float(record["seconds"])  # 20 seeds instead of 2
    if shares is None or any(n not in shares for n in protocol_n):
        raise SystemExit(f"--search needs a sweep folder named pendulum among --runs, with "
                         f"N = {protocol_n}, for its shares")
    weights = [shares[n] for n in protocol_n]
    per_method = [total / methods * w / sum(weights) for w in weights]
    print(f"\n20-seed search ({search}: {record['seconds']:.0f} s for 2 seeds, {methods} "
          f"methods one after another, each one block per N = {protocol_n}):")
    print("| nodes | seconds |\n|---|---|")
    for k in nodes:
        print(f"| {k} | {methods * makespan(per_method, k):.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="pendulum")
    parser.add_argument("--runs", nargs="*", type=Path, default=[])
    parser.add_argument("--search", type=Path)
    parser.add_argument("--no-measure", action="store_true")
    args = parser.parse_args()
    if not args.no_measure:
        measured(args.task)
    if args.runs:
        on_paper(args.runs, args.search)


if __name__ == "__main__":
    main()
